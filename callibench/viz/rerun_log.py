"""Rerun recordings (.rrd) of a sample: the tip path, brush poses, the ink, and optionally
what a robot arm executed. Written straight to a file; no viewer is needed.

Everything is logged in the paper frame in millimetres (``world`` has right-handed z-up
view coordinates), on the timeline ``time`` (trajectory seconds):

* ``world/target/path``: the tip path as LineStrips3D, one segment per frame pair,
  coloured from blue (start) to yellow (end) by progress; static.
* ``world/target/brush_axis``: Arrows3D of the brush axis (tip -> bristle root, +z of the
  brush frame, ``axis_mm`` long) at every ``arrow_every``-th frame; static.
* ``world/target/brush``: the brush frame as a Transform3D per frame (with a short axis arrow).
* ``world/executed/...``: the same for an executed trajectory (orange path), when given.
* ``world/arm``: the arm as a LineStrips3D polyline per frame, when joint skeletons are given.
* ``world/prediction/...``: a saved prediction beside the reference: a 6-DoF prediction as
  a green path with its brush frames, a Centerline as green LineStrips3D on the paper
  (z = 0) and as LineStrips2D over the ink (``ink/prediction``).
* ``ink``: the reference ink image (dark ink on light paper), static; ``prediction_ink``:
  the prediction's stored render beside it, static.
* ``world/footprint/<name>`` and ``ink/footprint/<name>``: the simulator's contact
  footprint of each frame (LineStrips3D on the paper plane, LineStrips2D in pixels over
  the ink), cleared on frames without contact.

Open the file with ``rerun FILE.rrd``; check it with ``rerun rrd verify FILE.rrd``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..canvas import DEFAULT_CANVAS, Canvas
from ..geometry import quat_to_matrix
from ..trajectory import Centerline, Trajectory

__all__ = ["record_trajectory", "progress_colors", "Footprints", "FOOTPRINT_COLORS"]

PREDICTION_COLOR = np.array([40, 170, 80], np.uint8)
EXECUTED_COLOR = np.array([240, 120, 30], np.uint8)
FOOTPRINT_COLORS: dict[str, tuple[int, int, int]] = {"target": (200, 40, 40), "executed": (240, 120, 30),
                                                      "prediction": (40, 170, 80)}


@dataclass(frozen=True)
class Footprints:
    """The simulator's contact footprints of one simulated trajectory.

    Attributes:
        name: entity name under ``world/footprint/`` and ``ink/footprint/`` ("target", ...).
        t: (T,) frame times, s (the simulated, resampled trajectory's).
        contours: (T, M, 2) footprint contours in the paper frame, mm; NaN rows off contact
            (``callibench.sim.SimResult.contours``).
    """

    name: str
    t: np.ndarray
    contours: np.ndarray


def progress_colors(n: int) -> np.ndarray:
    """(n, 3) uint8 RGB from blue (start) to yellow (end)."""
    s = np.linspace(0.0, 1.0, max(n, 1))[:, None]
    start, end = np.array([40, 70, 200]), np.array([250, 210, 40])
    return np.round(start + s * (end - start)).astype(np.uint8)


def _log_path(rec: object, base: str, traj: Trajectory, color: np.ndarray | None, axis_mm: float, arrow_every: int) -> None:
    import rerun as rr

    p = traj.pos
    if len(p) >= 2:
        segs = np.stack([p[:-1], p[1:]], axis=1)
        cols = progress_colors(len(segs)) if color is None else np.tile(color, (len(segs), 1))
        rec.log(f"{base}/path", rr.LineStrips3D(segs, colors=cols, radii=0.2), static=True)
    R = quat_to_matrix(traj.quat)
    idx = np.arange(0, len(traj), max(1, arrow_every))
    rec.log(
        f"{base}/brush_axis",
        rr.Arrows3D(origins=p[idx], vectors=R[idx, :, 2] * axis_mm, radii=0.15,
                    colors=progress_colors(len(idx)) if color is None else np.tile(color, (len(idx), 1))),
        static=True,
    )
    rec.log(f"{base}/brush/axis", rr.Arrows3D(origins=[[0.0, 0.0, 0.0]], vectors=[[0.0, 0.0, axis_mm]], radii=0.4), static=True)
    for i in range(len(traj)):
        rec.set_time("time", duration=float(traj.t[i]))
        rec.log(f"{base}/brush", rr.Transform3D(translation=p[i], quaternion=rr.Quaternion(xyzw=traj.quat[i])))


def _log_footprints(rec: object, fp: Footprints, canvas: Canvas, every: int) -> None:
    """Per frame: the closed footprint contour on the paper (3D, z = 0) and over the ink (px)."""
    import rerun as rr

    c = np.asarray(fp.contours, dtype=np.float64)
    t = np.asarray(fp.t, dtype=np.float64)
    if c.ndim != 3 or c.shape[-1] != 2 or t.shape != (len(c),):
        raise ValueError(f"footprint {fp.name!r}: contours must be (T, M, 2) with t (T,); got {c.shape} and {t.shape}")
    color = [FOOTPRINT_COLORS.get(fp.name, (200, 40, 40))]
    was_on = False
    for k in range(0, len(c), every):
        ring = c[k][np.all(np.isfinite(c[k]), axis=1)]
        on = len(ring) >= 2
        if not on and not was_on:
            continue  # nothing to draw and nothing to clear
        rec.set_time("time", duration=float(t[k]))
        if on:
            ring = np.vstack([ring, ring[:1]])
            rec.log(f"world/footprint/{fp.name}", rr.LineStrips3D([np.column_stack([ring, np.zeros(len(ring))])],
                                                                 radii=0.08, colors=color))
            rec.log(f"ink/footprint/{fp.name}", rr.LineStrips2D([canvas.mm_to_px(ring)], radii=0.4, colors=color))
        else:
            rec.log(f"world/footprint/{fp.name}", rr.Clear(recursive=False))
            rec.log(f"ink/footprint/{fp.name}", rr.Clear(recursive=False))
        was_on = on


def record_trajectory(
    path: str | os.PathLike,
    trajectory: Trajectory,
    *,
    executed: Trajectory | None = None,
    image: np.ndarray | None = None,
    arm_t: np.ndarray | None = None,
    arm_points_mm: np.ndarray | None = None,
    prediction: Trajectory | Centerline | None = None,
    prediction_image: np.ndarray | None = None,
    footprints: list[Footprints] | None = None,
    canvas: Canvas = DEFAULT_CANVAS,
    footprint_every: int = 1,
    axis_mm: float = 25.0,
    arrow_every: int = 10,
    name: str = "callibench",
) -> Path:
    """Write a rerun recording of ``trajectory`` (paper frame, mm) to ``path`` (.rrd).

    Args:
        trajectory: the target / recorded trajectory.
        executed: optionally the trajectory a robot executed (drawn in orange).
        image: optional (H, W) ink coverage in [0, 1] (1 = ink), logged as ``ink``.
        arm_t, arm_points_mm: optional (K,) times in s and (K, J, 3) arm skeleton points in mm
            (e.g. :meth:`callibench.robot.scene.Scene.skeleton_mm`), one polyline per time.
        prediction: optionally a saved prediction (:func:`callibench.evaluate.load_prediction`)
            drawn beside the reference in green.
        prediction_image: optional (H, W) coverage of the prediction's render, logged as ``prediction_ink``.
        footprints: optional simulator footprints per frame (:class:`Footprints`).
        canvas: the Canvas of ``image``, used to draw mm geometry over it in pixels.
        footprint_every: log every this many footprint frames.
        axis_mm: length of the brush-axis arrows, mm (default: the bristle length).
        arrow_every: draw a static brush-axis arrow every this many frames.
        name: the recording's application id.

    Returns the path written. Raises ValueError for mismatched arm or footprint arrays, or an
    image that is not 2D.
    """
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(name, recording_id=f"{name}-{path.stem}")
    rec.save(path)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    _log_path(rec, "world/target", trajectory, None, axis_mm, arrow_every)
    if executed is not None:
        _log_path(rec, "world/executed", executed, EXECUTED_COLOR, axis_mm, arrow_every)
    for entity, im in (("ink", image), ("prediction_ink", prediction_image)):
        if im is not None:
            im = np.asarray(im, dtype=np.float32)
            if im.ndim != 2:
                raise ValueError(f"{entity} image must be (H, W) coverage, got shape {im.shape}")
            rec.log(entity, rr.Image(np.round((1.0 - np.clip(im, 0, 1)) * 255).astype(np.uint8)), static=True)
    if isinstance(prediction, Trajectory):
        _log_path(rec, "world/prediction", prediction, PREDICTION_COLOR, axis_mm, arrow_every)
    elif isinstance(prediction, Centerline):
        strokes = [np.asarray(s, float) for s in prediction.strokes if len(s)]
        rec.log("world/prediction/centerline",
                rr.LineStrips3D([np.column_stack([s, np.zeros(len(s))]) for s in strokes], radii=0.3,
                                colors=[PREDICTION_COLOR]), static=True)
        rec.log("ink/prediction", rr.LineStrips2D([canvas.mm_to_px(s) for s in strokes], radii=0.5,
                                                  colors=[PREDICTION_COLOR]), static=True)
    for fp in footprints or []:
        _log_footprints(rec, fp, canvas, max(1, footprint_every))
    if arm_points_mm is not None:
        pts = np.asarray(arm_points_mm, dtype=np.float64)
        at = np.asarray(arm_t, dtype=np.float64) if arm_t is not None else None
        if pts.ndim != 3 or pts.shape[-1] != 3 or at is None or at.shape != (len(pts),):
            raise ValueError(f"arm_points_mm must be (K, J, 3) with arm_t (K,); got {pts.shape} and {None if at is None else at.shape}")
        for k in range(len(pts)):
            rec.set_time("time", duration=float(at[k]))
            rec.log("world/arm", rr.LineStrips3D([pts[k]], radii=3.0, colors=[[120, 170, 205]]))
    rec.flush()
    rec.disconnect()
    return path
