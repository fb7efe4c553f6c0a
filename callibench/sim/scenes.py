"""Small trajectories that exercise the simulator: a straight stroke with press-in and
lift, and a static press. Used by the tests, the benchmark and calibration scripts.

Orientation is given as a tilt of the handle away from the vertical (rad) toward the
azimuth ``tilt_dir`` (rad, from +x), followed by a rotation ``roll`` (rad) of the brush
about its own handle axis.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..trajectory import Trajectory

__all__ = ["brush_quat", "straight_stroke", "static_press"]


def brush_quat(tilt: float = 0.0, tilt_dir: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Unit quaternion (4,) xyzw of a brush whose handle leans by ``tilt`` rad toward the
    paper-plane azimuth ``tilt_dir`` rad, rolled by ``roll`` rad about its own axis."""
    axis = np.array([-np.sin(tilt_dir), np.cos(tilt_dir), 0.0])  # rotating e_z about it leans toward tilt_dir
    lean = Rotation.from_rotvec(axis * tilt)
    return (lean * Rotation.from_rotvec([0.0, 0.0, roll])).as_quat()


def straight_stroke(
    depth_mm: float,
    *,
    n_frames: int = 384,
    start_mm: tuple[float, float] = (20.0, 40.0),
    end_mm: tuple[float, float] = (60.0, 40.0),
    lift_mm: float = 3.0,
    rate_hz: float = 100.0,
    tilt: float = 0.0,
    tilt_dir: float = 0.0,
    roll: float = 0.0,
) -> Trajectory:
    """A straight stroke from ``start_mm`` to ``end_mm`` (xy, mm) at constant speed: the tip
    starts ``lift_mm`` above the paper, presses in to ``depth_mm`` below it over the first
    10-20 % of the frames, holds, and lifts over the last 20-10 %. ``n_frames`` frames at
    ``rate_hz``; constant orientation."""
    s = np.linspace(0.0, 1.0, n_frames)
    a, b = np.asarray(start_mm, float), np.asarray(end_mm, float)
    xy = a + s[:, None] * (b - a)
    z = np.interp(s, [0.0, 0.1, 0.2, 0.8, 0.9, 1.0], [lift_mm, lift_mm, -depth_mm, -depth_mm, lift_mm, lift_mm])
    pos = np.concatenate([xy, z[:, None]], axis=-1)
    q = np.tile(brush_quat(tilt, tilt_dir, roll), (n_frames, 1))
    return Trajectory(np.arange(n_frames) / rate_hz, pos, q)


def static_press(
    depth_mm: float,
    *,
    n_frames: int = 60,
    at_mm: tuple[float, float] = (40.0, 40.0),
    lift_mm: float = 2.0,
    rate_hz: float = 100.0,
    tilt: float = 0.0,
    tilt_dir: float = 0.0,
    roll: float = 0.0,
) -> Trajectory:
    """The tip descends vertically at ``at_mm`` from ``lift_mm`` above the paper to
    ``depth_mm`` below it over the first half of the frames and rests there."""
    s = np.linspace(0.0, 1.0, n_frames)
    z = np.interp(s, [0.0, 0.5, 1.0], [lift_mm, -depth_mm, -depth_mm])
    pos = np.concatenate([np.tile(np.asarray(at_mm, float), (n_frames, 1)), z[:, None]], axis=-1)
    q = np.tile(brush_quat(tilt, tilt_dir, roll), (n_frames, 1))
    return Trajectory(np.arange(n_frames) / rate_hz, pos, q)
