"""CalliTraj-synth: width -> depth calibration and footprint offsets measured on the brush
that writes the scans (v2: the world's footprint brush; the ``none`` control and v1: the
particle brush, run by :mod:`.world.particle`).

A brush writes straight strokes at a range of tip depths, leaning ``tilt`` rad toward the
left of its motion (tilt azimuth +90 deg from the motion direction). On the steady middle
part of each stroke we measure, per frame, the footprint contour's

* width across the motion (the ink width the stroke will get),
* centroid offset from the tip along the lean direction (the tilt offset),
* centroid offset from the tip against the motion (the drag lag of trailing bristles).

The planner inverts the width curve to choose depths and uses the two offsets to place the
tip so that the footprint centre, not the tip, follows the median (the Fig. 1 effect).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ...sim import BrushParams  # the data type only: the particle runs live in world/particle.py
from ...trajectory import Trajectory
from .geometry import lean_quat
from .world.footprint import FootprintBrush, footprints

__all__ = ["Calibration", "calibrate", "CALIBRATION_DEPTHS_MM"]

# Tip depths probed, mm: from a light touch to a heavy press (the default brush is about
# 1 mm wide at 0.5 mm and 8 mm wide at 6 mm).
CALIBRATION_DEPTHS_MM = (0.3, 0.6, 1.0, 1.5, 2.0, 2.7, 3.5, 4.5, 5.5, 6.5, 7.5)
_FRAMES = 110
_STEADY = slice(55, 80)  # frames after the press-in transient settles, before the lift


@dataclass(frozen=True)
class Calibration:
    """Measured footprint response of one brush at one tilt.

    Attributes:
        depths_mm: (D,) tip depths below the paper, mm, increasing.
        width_mm: (D,) footprint width across the motion, mm (made non-decreasing).
        tilt_offset_mm: (D,) footprint centroid offset from the tip along the lean direction, mm.
        drag_offset_mm: (D,) footprint centroid offset from the tip against the motion, mm.
        tilt: the tilt it was measured at, rad.
    """

    depths_mm: np.ndarray
    width_mm: np.ndarray
    tilt_offset_mm: np.ndarray
    drag_offset_mm: np.ndarray
    tilt: float

    def depth_for_width(self, width_mm: np.ndarray) -> np.ndarray:
        """Tip depth (mm, >= 0) that gives footprint width ``width_mm`` (any shape), by
        linear interpolation of the measured curve, clamped to the probed range."""
        return np.interp(np.asarray(width_mm, float), self.width_mm, self.depths_mm)

    def width_for_depth(self, depth_mm: np.ndarray) -> np.ndarray:
        """Footprint width (mm) at tip depth ``depth_mm`` (any shape)."""
        return np.interp(np.asarray(depth_mm, float), self.depths_mm, self.width_mm)

    def slope(self, depth_mm: np.ndarray) -> np.ndarray:
        """d width / d depth (dimensionless) at ``depth_mm``, floored so Newton steps stay bounded."""
        g = np.gradient(self.width_mm, self.depths_mm)
        return np.maximum(np.interp(np.asarray(depth_mm, float), self.depths_mm, g), 0.3)

    def offset(self, depth_mm: np.ndarray, tilt: np.ndarray, azimuth: np.ndarray, heading: np.ndarray) -> np.ndarray:
        """Footprint centre minus tip, (..., 2) mm, for depth (mm), tilt (rad), lean azimuth
        (rad) and motion heading (rad), all broadcast together.

        The lean part scales with tan(tilt) / tan(calibration tilt) (the horizontal reach of
        the folded bristles grows with the handle's horizontal component); a vertical brush
        has none.
        """
        d = np.clip(np.asarray(depth_mm, float), 0.0, None)
        tilt = np.asarray(tilt, float)
        ref = np.tan(max(self.tilt, 1e-3))
        a = np.interp(d, self.depths_mm, self.tilt_offset_mm) * np.tan(tilt) / ref
        b = np.interp(d, self.depths_mm, self.drag_offset_mm)
        # Where the tip barely touches the footprint is a point: no offset at depth 0.
        fade = np.clip(d / self.depths_mm[0], 0.0, 1.0)
        az, hd = np.asarray(azimuth, float), np.asarray(heading, float)
        ox = fade * (a * np.cos(az) - b * np.cos(hd))
        oy = fade * (a * np.sin(az) - b * np.sin(hd))
        return np.stack(np.broadcast_arrays(ox, oy), axis=-1)


def _probe(depth: float, tilt: float, rate_hz: float, speed_mm_s: float) -> Trajectory:
    n = _FRAMES
    t = np.arange(n) / rate_hz
    x = 10.0 + speed_mm_s * t
    s = np.linspace(0.0, 1.0, n)
    z = np.interp(s, [0.0, 0.15, 0.3, 0.85, 1.0], [1.0, 1.0, -depth, -depth, 1.0])
    pos = np.stack([x, np.full(n, 40.0), z], axis=-1)
    q = np.tile(lean_quat(tilt, np.pi / 2, 0.0), (n, 1))
    return Trajectory(t, pos, q)


@lru_cache(maxsize=64)
def calibrate(params: BrushParams | FootprintBrush, tilt: float, seed: int = 0, rate_hz: float = 120.0,
              speed_mm_s: float = 45.0) -> Calibration:
    """Measure the :class:`Calibration` of brush ``params`` at ``tilt`` rad (cached).

    len(CALIBRATION_DEPTHS_MM) straight strokes of 110 frames at ``rate_hz`` and
    ``speed_mm_s``: for a FootprintBrush (v2 world) through :func:`footprints` (milliseconds);
    for BrushParams one batched particle simulation (about 1-3 s for the default brush).
    """
    tilt = float(round(tilt, 3))
    trajs = [_probe(d, tilt, rate_hz, speed_mm_s) for d in CALIBRATION_DEPTHS_MM]
    if isinstance(params, FootprintBrush):
        res = [(footprints(tr, params).contours, tr.pos) for tr in trajs]
    else:
        from .world.particle import particle_probe_contours

        res = particle_probe_contours(params, trajs, seed)
    widths, lean, drag = [], [], []
    for tr, (contours, sim_pos) in zip(trajs, res):
        c = contours[_STEADY]
        ok = np.all(np.isfinite(c[:, :, 0]), axis=1)
        if not np.any(ok):
            widths.append(0.0)
            lean.append(0.0)
            drag.append(0.0)
            continue
        c = c[ok]
        tip = sim_pos[_STEADY][ok, :2]
        widths.append(float(np.mean(c[:, :, 1].max(1) - c[:, :, 1].min(1))))
        off = np.mean(c.mean(axis=1) - tip, axis=0)
        lean.append(float(off[1]))  # lean direction is +y for motion along +x
        drag.append(float(-off[0]))
    w = np.maximum.accumulate(np.asarray(widths))
    # Strictly increasing for interpolation in depth_for_width.
    w = w + 1e-5 * np.arange(len(w))
    # Rounded to 1 nm: the same brush must calibrate to the same bits in every process.
    return Calibration(
        depths_mm=np.asarray(CALIBRATION_DEPTHS_MM, float),
        width_mm=np.round(w, 6),
        tilt_offset_mm=np.round(np.asarray(lean), 6),
        drag_offset_mm=np.round(np.asarray(drag), 6),
        tilt=tilt,
    )
