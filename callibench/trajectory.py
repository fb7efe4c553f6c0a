"""Trajectory (6-DoF brush poses over time), Centerline (2D strokes with widths),
resampling, and stroke segmentation by contact.

Units: mm, s, radians. Poses follow DESIGN.md: ``pos`` is the tip of the
undeformed brush in the paper frame, ``quat`` the brush frame in xyzw order,
+z of the brush frame running up the handle (a vertical brush is the identity).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator, Sequence

import numpy as np

from .geometry import normalize_quat, quat_continuity, quat_slerp

__all__ = [
    "Trajectory",
    "Centerline",
    "SegmentationParams",
    "segment_strokes",
    "arc_length",
    "resample_polyline",
]

# Norm tolerance for a stored quaternion to count as unit. Mocap exports carry
# 6-7 significant digits, so 1e-3 accepts rounding but rejects garbage.
UNIT_QUAT_TOL = 1e-3


def arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length (N,) of a polyline (N, D), starting at 0."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) == 0:
        return np.zeros(0)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=-1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample_polyline(points: np.ndarray, n: int, *values: np.ndarray) -> tuple[np.ndarray, ...]:
    """Resample a polyline (N, D) to ``n`` points equally spaced in arc length.

    Endpoints are kept exactly. Extra per-point arrays ``values`` (N, ...) are linearly
    interpolated at the same arc-length positions. A polyline of zero length returns
    ``n`` copies of its first point. Returns (points, *values).
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or len(p) < 1:
        raise ValueError(f"points must have shape (N, D) with N >= 1, got {p.shape}")
    if n < 2:
        raise ValueError(f"n must be >= 2, got {n}")
    s = arc_length(p)
    total = s[-1]
    if total <= 0.0 or len(p) == 1:
        return (np.repeat(p[:1], n, axis=0),) + tuple(np.repeat(np.asarray(v)[:1], n, axis=0) for v in values)
    # Drop repeated points so that interpolation abscissae are strictly increasing.
    keep = np.concatenate([[True], np.diff(s) > 0])
    s_k, p_k = s[keep], p[keep]
    target = np.linspace(0.0, total, n)
    out_p = np.stack([np.interp(target, s_k, p_k[:, d]) for d in range(p.shape[1])], axis=-1)
    out_p[0], out_p[-1] = p_k[0], p_k[-1]
    outs = [out_p]
    for v in values:
        v = np.asarray(v, dtype=np.float64)[keep]
        flat = v.reshape(len(v), -1)
        iv = np.stack([np.interp(target, s_k, flat[:, j]) for j in range(flat.shape[1])], axis=-1)
        outs.append(iv.reshape((n,) + v.shape[1:]))
    return tuple(outs)


@dataclass
class Trajectory:
    """A 6-DoF brush trajectory.

    Attributes:
        t: (T,) timestamps in s, strictly increasing.
        pos: (T, 3) tip position in the paper frame, mm.
        quat: (T, 4) brush orientation, unit quaternions xyzw; signs made continuous.
        contact: optional (T,) bool, True where the brush touches the paper.
    """

    t: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    contact: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=np.float64)
        self.pos = np.asarray(self.pos, dtype=np.float64)
        self.quat = np.asarray(self.quat, dtype=np.float64)
        T = self.t.shape[0] if self.t.ndim == 1 else -1
        if self.t.ndim != 1:
            raise ValueError(f"Trajectory.t must have shape (T,), got {self.t.shape}")
        if self.pos.shape != (T, 3):
            raise ValueError(f"Trajectory.pos must have shape (T, 3) = ({T}, 3) in mm, got {self.pos.shape}")
        if self.quat.shape != (T, 4):
            raise ValueError(f"Trajectory.quat must have shape (T, 4) = ({T}, 4) xyzw, got {self.quat.shape}")
        for name, arr in (("t", self.t), ("pos", self.pos)):
            finite = np.isfinite(arr) if arr.ndim == 1 else np.all(np.isfinite(arr), axis=-1)
            if not np.all(finite):
                raise ValueError(f"Trajectory.{name} has a non-finite value at frame {int(np.argmin(finite))}")
        if T > 1:
            dt = np.diff(self.t)
            if np.any(dt <= 0):
                i = int(np.argmax(dt <= 0)) + 1
                raise ValueError(
                    f"Trajectory.t is not strictly increasing at frame {i} "
                    f"({self.t[i - 1]!r} s then {self.t[i]!r} s); sort the frames or drop duplicates"
                )
        self.quat = quat_continuity(normalize_quat(self.quat, name="Trajectory.quat", tol=UNIT_QUAT_TOL))
        if self.contact is not None:
            self.contact = np.asarray(self.contact, dtype=bool)
            if self.contact.shape != (T,):
                raise ValueError(f"Trajectory.contact must have shape (T,) = ({T},), got {self.contact.shape}")

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """Duration in s."""
        return float(self.t[-1] - self.t[0]) if len(self) else 0.0

    def slice(self, start: int, stop: int) -> "Trajectory":
        """Frames [start, stop) as a new Trajectory (times unchanged)."""
        c = None if self.contact is None else self.contact[start:stop]
        return Trajectory(self.t[start:stop], self.pos[start:stop], self.quat[start:stop], c)

    def at_times(self, t_new: np.ndarray) -> "Trajectory":
        """Sample at times ``t_new`` (s) inside [t0, t_end]: positions linearly, orientations by slerp,
        contact by nearest-earlier frame."""
        t_new = np.asarray(t_new, dtype=np.float64)
        if len(self) < 2:
            raise ValueError("resampling needs a trajectory of at least 2 frames")
        if t_new.min() < self.t[0] - 1e-12 or t_new.max() > self.t[-1] + 1e-12:
            raise ValueError(
                f"requested times [{t_new.min()}, {t_new.max()}] s leave the trajectory's range "
                f"[{self.t[0]}, {self.t[-1]}] s"
            )
        t_new = np.clip(t_new, self.t[0], self.t[-1])
        i = np.clip(np.searchsorted(self.t, t_new, side="right") - 1, 0, len(self) - 2)
        s = (t_new - self.t[i]) / (self.t[i + 1] - self.t[i])
        pos = self.pos[i] + s[:, None] * (self.pos[i + 1] - self.pos[i])
        quat = quat_slerp(self.quat[i], self.quat[i + 1], s)
        contact = None
        if self.contact is not None:
            contact = np.where(s >= 1.0, self.contact[i + 1], self.contact[i])
        return Trajectory(t_new, pos, quat, contact)

    def resample_time(self, rate_hz: float | None = None, *, n: int | None = None) -> "Trajectory":
        """Uniform resampling in time: either at ``rate_hz`` (first frame kept, last frame
        appended if it does not fall on the grid) or to exactly ``n`` frames spanning the
        whole duration."""
        if (rate_hz is None) == (n is None):
            raise ValueError("give exactly one of rate_hz or n")
        if n is not None:
            if n < 2:
                raise ValueError(f"n must be >= 2, got {n}")
            return self.at_times(np.linspace(self.t[0], self.t[-1], n))
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        grid = self.t[0] + np.arange(0.0, self.duration + 1e-12, 1.0 / rate_hz)
        if self.t[-1] - grid[-1] > 1e-9:
            grid = np.append(grid, self.t[-1])
        return self.at_times(grid)

    def resample_arclength(self, n: int) -> "Trajectory":
        """Resample to ``n`` frames equally spaced along the 3D tip path. Times and
        orientations are interpolated at the same arc-length positions (orientation
        by slerp between the bracketing frames). Endpoints are kept."""
        if len(self) < 2:
            raise ValueError("resampling needs a trajectory of at least 2 frames")
        s = arc_length(self.pos)
        if s[-1] <= 0:
            return self.resample_time(n=n)
        target = np.linspace(0.0, s[-1], n)
        # Frame index and fraction for every target, along the path.
        i = np.clip(np.searchsorted(s, target, side="right") - 1, 0, len(self) - 2)
        seg = s[i + 1] - s[i]
        frac = np.where(seg > 0, (target - s[i]) / np.where(seg > 0, seg, 1.0), 0.0)
        t_new = self.t[i] + frac * (self.t[i + 1] - self.t[i])
        pos = self.pos[i] + frac[:, None] * (self.pos[i + 1] - self.pos[i])
        pos[0], pos[-1] = self.pos[0], self.pos[-1]
        quat = quat_slerp(self.quat[i], self.quat[i + 1], frac)
        # Zero-length segments at the ends can repeat a time; nudge to keep t strictly increasing.
        t_new = np.maximum.accumulate(t_new)
        dup = np.diff(t_new) <= 0
        if np.any(dup):
            eps = 1e-9 * max(1.0, self.duration)
            t_new = t_new + eps * np.arange(n)
        contact = None
        if self.contact is not None:
            contact = np.where(frac >= 1.0, self.contact[i + 1], self.contact[i])
        return Trajectory(t_new, pos, quat, contact)

    def speed(self) -> np.ndarray:
        """Tip speed (T,) in mm/s by finite differences (central inside, one-sided at the ends)."""
        if len(self) < 2:
            return np.zeros(len(self))
        v = np.gradient(self.pos, self.t, axis=0)
        return np.linalg.norm(v, axis=-1)


@dataclass
class Centerline:
    """What a 2D method outputs: strokes in writing order with local widths.

    Attributes:
        strokes: list of (N_i, 2) xy polylines in mm in the paper frame, pen up between strokes.
        widths: list of (N_i,) full local stroke widths in mm.
    """

    strokes: list[np.ndarray] = field(default_factory=list)
    widths: list[np.ndarray] = field(default_factory=list)

    def __post_init__(self) -> None:
        if len(self.strokes) != len(self.widths):
            raise ValueError(
                f"Centerline has {len(self.strokes)} strokes but {len(self.widths)} width arrays; give one per stroke"
            )
        strokes, widths = [], []
        for k, (s, w) in enumerate(zip(self.strokes, self.widths)):
            s = np.asarray(s, dtype=np.float64)
            w = np.asarray(w, dtype=np.float64)
            if s.ndim != 2 or s.shape[1] != 2 or len(s) < 1:
                raise ValueError(f"Centerline stroke {k} must have shape (N, 2) in mm with N >= 1, got {s.shape}")
            if w.shape != (len(s),):
                raise ValueError(f"Centerline widths[{k}] must have shape ({len(s)},) in mm, got {w.shape}")
            if not (np.all(np.isfinite(s)) and np.all(np.isfinite(w))):
                raise ValueError(f"Centerline stroke {k} has non-finite points or widths")
            if np.any(w < 0):
                raise ValueError(f"Centerline widths[{k}] has a negative width; widths are full widths in mm, >= 0")
            strokes.append(s)
            widths.append(w)
        self.strokes, self.widths = strokes, widths

    def __len__(self) -> int:
        return len(self.strokes)

    def __iter__(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        return iter(zip(self.strokes, self.widths))

    def total_length(self) -> float:
        """Sum of stroke arc lengths in mm."""
        return float(sum(arc_length(s)[-1] for s in self.strokes))

    def resample_arclength(self, spacing_mm: float) -> "Centerline":
        """Resample every stroke to points about ``spacing_mm`` apart (at least 2 per stroke),
        widths interpolated; endpoints kept."""
        if not spacing_mm > 0:
            raise ValueError(f"spacing_mm must be positive, got {spacing_mm}")
        strokes, widths = [], []
        for s, w in self:
            n = max(2, int(np.ceil(arc_length(s)[-1] / spacing_mm)) + 1)
            rs, rw = resample_polyline(s, n, w)
            strokes.append(rs)
            widths.append(rw)
        return Centerline(strokes, widths)


@dataclass(frozen=True)
class SegmentationParams:
    """Parameters of contact-based stroke segmentation.

    Attributes:
        z_down_mm: a frame enters contact when the tip height z falls below this (mm).
            Negative means pressed into the paper; -0.2 mm sits above mocap noise.
        z_up_mm: a stroke ends when z rises above this (mm). z_up_mm > z_down_mm gives
            hysteresis, so noise around the paper does not split one stroke into many.
        min_duration_s: pen-down segments shorter than this are dropped as touches (s).
        min_gap_s: pen-up gaps shorter than this are bridged into one stroke (s).
    """

    z_down_mm: float = -0.2
    z_up_mm: float = 0.2
    min_duration_s: float = 0.05
    min_gap_s: float = 0.02

    def __post_init__(self) -> None:
        if not self.z_up_mm >= self.z_down_mm:
            raise ValueError(f"z_up_mm ({self.z_up_mm}) must be >= z_down_mm ({self.z_down_mm})")
        if self.min_duration_s < 0 or self.min_gap_s < 0:
            raise ValueError("min_duration_s and min_gap_s must be >= 0 s")


def _hysteresis_contact(z: np.ndarray, params: SegmentationParams) -> np.ndarray:
    down = np.zeros(len(z), dtype=bool)
    state = False
    for i, zi in enumerate(z):  # a 2-state machine; T is at most a few thousand frames
        if state and zi > params.z_up_mm:
            state = False
        elif not state and zi < params.z_down_mm:
            state = True
        down[i] = state
    return down


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index pairs of the True runs of a bool array."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def segment_strokes(
    traj: Trajectory,
    params: SegmentationParams = SegmentationParams(),
    *,
    use_contact: bool = False,
) -> list[tuple[int, int]]:
    """Split a character trajectory into strokes by contact.

    Contact is decided per frame from the tip height with hysteresis (``params``), or taken
    from ``traj.contact`` when ``use_contact`` is set. Gaps shorter than ``min_gap_s`` are
    bridged, then segments shorter than ``min_duration_s`` dropped.

    Returns a list of [start, stop) frame index pairs in writing order.
    """
    if use_contact:
        if traj.contact is None:
            raise ValueError("use_contact=True but the trajectory has no contact flags")
        down = traj.contact.copy()
    else:
        down = _hysteresis_contact(traj.pos[:, 2], params)
    runs = _runs(down)
    merged: list[list[int]] = []
    for a, b in runs:
        if merged and traj.t[a] - traj.t[merged[-1][1]] < params.min_gap_s:  # first up frame -> next down frame
            merged[-1][1] = b
        else:
            merged.append([a, b])
    return [
        (a, b) for a, b in merged if traj.t[b - 1] - traj.t[a] >= params.min_duration_s
    ]


def stroke_views(traj: Trajectory, segments: Sequence[tuple[int, int]]) -> list[Trajectory]:
    """The Trajectory of each [start, stop) segment."""
    return [traj.slice(a, b) for a, b in segments]
