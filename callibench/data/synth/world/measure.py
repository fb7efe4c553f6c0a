"""CalliTraj-synth v2 measurement model: what a motion-capture rig would log of the true
brush motion.

Per recorded sheet (ranges fixed in issue 16):

* registration error between the mocap frame and the scanned sheet: a rotation about z of
  up to 1 deg, a scale error of up to 1 % and a shift of up to 0.5 mm, applied about the
  centre of the character cell to x, y (and the rotation to the orientation);
* a constant latency of 5-15 ms: the pose logged at clock time t is the true pose at
  t - latency (clamped to the first pose);
* white marker noise per frame: sd 0.1-0.2 mm per position axis, and a random rotation
  whose angle has an rms of 0.3-0.5 deg.

Contact flags are the true ones delayed by the same latency (to the nearest frame).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ....trajectory import Trajectory

__all__ = ["MeasurementParams", "draw_measurement_params", "exact_measurement", "record"]


@dataclass(frozen=True)
class MeasurementParams:
    """One sheet's measurement errors (stored in the log metadata as ``extra.measurement``).

    Attributes:
        pos_sd_mm: marker position noise sd per axis, mm.
        rot_sd_deg: orientation noise, rms rotation angle, deg.
        latency_s: constant delay of the log behind the motion, s.
        reg_rot_deg: registration rotation about z, deg.
        reg_scale: registration scale (1 = exact).
        reg_shift_mm: (dx, dy) registration shift, mm.
        centre_mm: (x, y) point the rotation and scale are about, mm.
    """

    pos_sd_mm: float
    rot_sd_deg: float
    latency_s: float
    reg_rot_deg: float
    reg_scale: float
    reg_shift_mm: tuple[float, float]
    centre_mm: tuple[float, float]

    @property
    def exact(self) -> bool:
        return (self.pos_sd_mm == 0 and self.rot_sd_deg == 0 and self.latency_s == 0 and self.reg_rot_deg == 0
                and self.reg_scale == 1 and self.reg_shift_mm == (0.0, 0.0))

    def to_dict(self) -> dict[str, Any]:
        return {k: ([round(float(x), 9) for x in v] if isinstance(v, tuple) else round(float(v), 9)) for k, v in asdict(self).items()}


def exact_measurement(size_mm: float) -> MeasurementParams:
    """No measurement error (the ``none``, ``brush`` and ``ink`` world-gap settings)."""
    c = 0.5 * float(size_mm)
    return MeasurementParams(0.0, 0.0, 0.0, 0.0, 1.0, (0.0, 0.0), (c, c))


def draw_measurement_params(rng: np.random.Generator, size_mm: float) -> MeasurementParams:
    """One sheet's errors, uniform in the fixed ranges (shift uniform over a 0.5 mm disc)."""
    c = 0.5 * float(size_mm)
    r = 0.5 * math.sqrt(float(rng.random()))
    a = float(rng.uniform(0.0, 2.0 * math.pi))
    return MeasurementParams(
        pos_sd_mm=float(rng.uniform(0.1, 0.2)),
        rot_sd_deg=float(rng.uniform(0.3, 0.5)),
        latency_s=float(rng.uniform(0.005, 0.015)),
        reg_rot_deg=float(rng.uniform(-1.0, 1.0)),
        reg_scale=float(1.0 + rng.uniform(-0.01, 0.01)),
        reg_shift_mm=(r * math.cos(a), r * math.sin(a)),
        centre_mm=(c, c),
    )


def record(true: Trajectory, m: MeasurementParams, rng: np.random.Generator) -> Trajectory:
    """The trajectory the rig logs for the true one, on the same clock (T frames).

    Positions are rounded to 1 nm and quaternions to 1e-12 so the same seed gives the same
    bytes in every process.
    """
    t = np.asarray(true.t, float)
    T = len(t)
    if m.exact:
        return Trajectory(t.copy(), true.pos.copy(), true.quat.copy(), None if true.contact is None else true.contact.copy())
    # Latency: sample the true motion at t - latency.
    ts = np.clip(t - m.latency_s, t[0], t[-1])
    pos = np.stack([np.interp(ts, t, true.pos[:, k]) for k in range(3)], -1)
    rots = Rotation.from_quat(true.quat)
    rot = Slerp(t, rots)(ts) if T > 1 else rots
    contact = None
    if true.contact is not None:
        j = np.clip(np.round((ts - t[0]) / max(np.median(np.diff(t)) if T > 1 else 1.0, 1e-9)).astype(int), 0, T - 1)
        contact = np.asarray(true.contact, bool)[j]
    # Registration: similarity about the cell centre.
    th = math.radians(m.reg_rot_deg)
    c = np.asarray(m.centre_mm, float)
    Rz = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    pos[:, :2] = (pos[:, :2] - c) @ Rz.T * m.reg_scale + c + np.asarray(m.reg_shift_mm, float)
    rot = Rotation.from_rotvec([0.0, 0.0, th]) * rot
    # Marker noise.
    pos = pos + m.pos_sd_mm * rng.standard_normal((T, 3))
    rv = math.radians(m.rot_sd_deg) / math.sqrt(3.0) * rng.standard_normal((T, 3))
    rot = rot * Rotation.from_rotvec(rv)
    q = rot.as_quat()
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return Trajectory(t.copy(), np.round(pos, 6), np.round(q, 12), contact)
