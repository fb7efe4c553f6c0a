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
* ``ink``: the ink image (dark ink on light paper), static.

Open the file with ``rerun FILE.rrd``; check it with ``rerun rrd verify FILE.rrd``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..geometry import quat_to_matrix
from ..trajectory import Trajectory

__all__ = ["record_trajectory", "progress_colors"]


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


def record_trajectory(
    path: str | os.PathLike,
    trajectory: Trajectory,
    *,
    executed: Trajectory | None = None,
    image: np.ndarray | None = None,
    arm_t: np.ndarray | None = None,
    arm_points_mm: np.ndarray | None = None,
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
        axis_mm: length of the brush-axis arrows, mm (default: the bristle length).
        arrow_every: draw a static brush-axis arrow every this many frames.
        name: the recording's application id.

    Returns the path written. Raises ValueError for mismatched arm arrays.
    """
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(name, recording_id=f"{name}-{path.stem}")
    rec.save(path)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    _log_path(rec, "world/target", trajectory, None, axis_mm, arrow_every)
    if executed is not None:
        _log_path(rec, "world/executed", executed, np.array([240, 120, 30], np.uint8), axis_mm, arrow_every)
    if image is not None:
        im = np.asarray(image, dtype=np.float32)
        if im.ndim != 2:
            raise ValueError(f"image must be (H, W) coverage, got shape {im.shape}")
        rec.log("ink", rr.Image(np.round((1.0 - np.clip(im, 0, 1)) * 255).astype(np.uint8)), static=True)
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
