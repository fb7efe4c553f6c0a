"""CalliTraj-synth v2 world brush: a footprint-level deformable brush (the virtual-brush
family), not particles. It shares nothing with ``callibench.sim``.

Per frame the footprint on the paper is a teardrop:

* a round belly of width w(d) = w_1 (d / 1 mm)^p (1 + k sin(tilt)) at press depth d (mm,
  tip below the paper) and handle tilt (rad from vertical), centred where the undeformed
  brush axis crosses the paper (p_xy + d tan(tilt) towards the handle's lean);
* a tapered tip of length ``tip_len`` x w from the belly centre, pointing in direction
  phi; phi relaxes toward the direction *against* the recent motion with time constant
  ``tau_s``, so where the motion turns the tip still points back along the old path: turns
  flare and stroke ends hook.

The outline is the convex hull of the belly (radius r = w / 2) and the tip point at
L = tip_len x w from the belly centre: in polar form around the centre, at angle a from phi,
rho(a) = r / cos(|a| - beta) for |a| < beta and r beyond, with cos(beta) = r / L (the two
tangents from the tip to the belly). Its width across the tip direction is exactly w.
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ....geometry import quat_to_matrix
from ....trajectory import Trajectory

__all__ = ["FootprintBrush", "Footprints", "draw_footprint_brush", "footprints", "N_CONTOUR"]

N_CONTOUR = 128  # contour points per frame, as the benchmark's contact contours
_MIN_SPEED_MM_S = 2.0  # below this the motion direction is held (a pause has no direction)


@dataclass(frozen=True)
class FootprintBrush:
    """One calligrapher's world brush (ranges fixed in issue 16, drawn per calligrapher).

    Attributes:
        w1_mm: belly width at 1 mm press, vertical brush, mm, in [1.2, 1.8].
        power: exponent p of the width-depth law, in [0.7, 1.0].
        tilt_gain: k, widening by 1 + k sin(tilt), in [0.2, 0.6].
        tau_s: time constant of the tip direction's relaxation, s, in [0.02, 0.08].
        tip_len: tip length from the belly centre in belly widths, in [1.5, 3].
    """

    w1_mm: float
    power: float
    tilt_gain: float
    tau_s: float
    tip_len: float

    def width_mm(self, depth_mm: np.ndarray, tilt: np.ndarray) -> np.ndarray:
        """Belly width (mm) at press depth ``depth_mm`` (mm, <= 0 means off the paper) and
        tilt (rad); any broadcastable shapes."""
        d = np.clip(np.asarray(depth_mm, float), 0.0, None)
        return self.w1_mm * d**self.power * (1.0 + self.tilt_gain * np.sin(np.asarray(tilt, float)))

    def to_dict(self) -> dict[str, Any]:
        return {"model": "footprint-teardrop", **{k: round(float(v), 6) for k, v in asdict(self).items()}}


def draw_footprint_brush(calligrapher: str, seed: int) -> FootprintBrush:
    """The calligrapher's world brush, drawn uniformly from the fixed ranges; the same
    (calligrapher, dataset seed) always gives the same brush."""
    rng = np.random.default_rng([seed, 0xB2, zlib.crc32(calligrapher.encode())])
    return FootprintBrush(
        w1_mm=float(rng.uniform(1.2, 1.8)),
        power=float(rng.uniform(0.7, 1.0)),
        tilt_gain=float(rng.uniform(0.2, 0.6)),
        tau_s=float(rng.uniform(0.020, 0.080)),
        tip_len=float(rng.uniform(1.5, 3.0)),
    )


@dataclass
class Footprints:
    """Per-frame footprints of one trajectory.

    Attributes:
        contours: (T, N_CONTOUR, 2) outline in paper mm, NaN where off the paper.
        in_contact: (T,) bool, press depth > 0.
        centre: (T, 2) belly centre, mm.
        width: (T,) belly width, mm (0 off the paper).
        tip_dir: (T,) direction the tapered tip points, rad.
        motion_dir: (T,) direction of the tip's motion, rad (held through pauses).
    """

    contours: np.ndarray
    in_contact: np.ndarray
    centre: np.ndarray
    width: np.ndarray
    tip_dir: np.ndarray
    motion_dir: np.ndarray


def _motion_direction(t: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(T,) direction of travel (rad) from central differences; held where slower than 2 mm/s."""
    T = len(t)
    if T < 2:
        return np.zeros(T)
    v = np.gradient(xy, t, axis=0)
    speed = np.linalg.norm(v, axis=1)
    ang = np.arctan2(v[:, 1], v[:, 0])
    moving = speed > _MIN_SPEED_MM_S
    if not np.any(moving):
        return np.zeros(T)
    # Forward-fill the last known direction (back-fill before the first motion).
    idx = np.where(moving, np.arange(T), -1)
    idx = np.maximum.accumulate(idx)
    idx[idx < 0] = int(np.flatnonzero(moving)[0])
    return ang[idx]


def footprints(traj: Trajectory, brush: FootprintBrush) -> Footprints:
    """The world brush's footprint at every frame of ``traj`` (mm, s, xyzw).

    The tip-direction lag is a first-order relaxation on the angle (shortest way round):
    phi_t = phi_{t-1} + (1 - exp(-dt / tau)) wrap(theta_t + pi - phi_{t-1}), theta the motion
    direction; one sequential pass over frames, everything else vectorised.
    """
    t = np.asarray(traj.t, float)
    pos = np.asarray(traj.pos, float)
    T = len(t)
    R = quat_to_matrix(np.asarray(traj.quat, float))
    axis = R[:, :, 2]  # handle direction, tip -> top
    az = np.clip(axis[:, 2], 1e-3, None)
    tilt = np.arccos(np.clip(axis[:, 2], -1.0, 1.0))
    depth = np.clip(-pos[:, 2], 0.0, None)
    in_contact = depth > 0.0
    # Where the undeformed axis crosses the paper: d / cos(tilt) up the axis from the tip.
    centre = pos[:, :2] + (depth / az)[:, None] * axis[:, :2]
    width = np.where(in_contact, brush.width_mm(depth, tilt), 0.0)
    theta = _motion_direction(t, pos[:, :2])
    target = theta + np.pi
    dt = np.diff(t, prepend=t[0])
    alpha = 1.0 - np.exp(-dt / brush.tau_s)
    phi = np.empty(T)
    cur = float(target[0]) if T else 0.0
    for i in range(T):  # a scalar recursion: ~1 us per frame
        d = (target[i] - cur + np.pi) % (2.0 * np.pi) - np.pi
        cur = cur + alpha[i] * d
        phi[i] = cur
    phi = np.round(phi, 9)
    a = np.linspace(0.0, 2.0 * np.pi, N_CONTOUR, endpoint=False)
    rel = np.abs((a[None, :] - phi[:, None] + np.pi) % (2.0 * np.pi) - np.pi)
    beta = np.arccos(0.5 / brush.tip_len)  # tangent angle; tip_len >= 1.5 keeps the tip outside the belly
    r = 0.5 * width[:, None] / np.cos(np.minimum(rel, beta) - beta)
    contours = centre[:, None, :] + r[..., None] * np.stack([np.cos(a), np.sin(a)], -1)[None]
    # Rounded to 1 nm: the rasteriser and the planner see the same bits in every process.
    contours = np.round(contours, 6)
    contours[~in_contact] = np.nan
    return Footprints(contours=contours, in_contact=in_contact, centre=centre, width=width, tip_dir=phi, motion_dir=theta)
