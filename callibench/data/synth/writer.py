"""CalliTraj-synth: the writing planner. A character's medians, target widths and a
calligrapher's habits -> a full 6-DoF brush trajectory in writing order.

Per stroke (see docs/synth.md):

* orientation: the handle tilts by the habit's tilt toward a lean azimuth that partly
  follows the stroke's turning (``azimuth_follow``), and the brush rolls about its axis
  with the turning (``twist_gain``);
* tip path: the footprint centre, not the tip, follows the median: the tip is placed at
  ``median - offset(depth, tilt, azimuth, heading)`` with the calibrated lean and drag
  offsets (plus a measured correction), so the tip leaves the ink centreline where the
  brush tilts, presses and turns (the paper's Fig. 1);
* depth: from the target width through the simulator's width -> depth calibration,
  refined by simulate-and-compare passes (``build``);
* speed: slow entry, pauses at turns (turning angle over +-1.5 mm above ``corner``), a
  quick exit; press-in at the start (reverse entry from ``entry_back_mm`` behind) and a
  lift with a flick at the end;
* between strokes an airborne arc peaking at ``air_height_mm``; in Running script, strokes
  whose next start is within ``join_mm`` are joined by a hairline link that stays on the paper.

Everything is planned on dense nodes in continuous time and resampled once onto the
motion-capture clock (``rate_hz``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ...trajectory import Centerline, Trajectory, arc_length, resample_polyline
from .calib import Calibration
from .geometry import lean_quat
from .styles import Habits

__all__ = ["PHASE_AIR", "PHASE_PRESS", "PHASE_DRAW", "PHASE_LIFT", "PHASE_LINK", "StrokeGeometry", "CharacterPlan",
           "stroke_geometry", "centerline_strokes", "plan_segments", "plan_character", "detect_corners"]

PHASE_AIR, PHASE_PRESS, PHASE_DRAW, PHASE_LIFT, PHASE_LINK = 0, 1, 2, 3, 4

NODE_MM = 0.25  # spacing of the planning nodes along a median, mm
HOVER_MM = 1.5  # height where the press-in starts and the lift ends, mm
CORNER_WINDOW_MM = 1.5  # half window of the turning-angle test, mm
MIN_CORNER_GAP_MM = 3.0  # two turns closer than this are one turn, mm
MIN_WIDTH_MM = 0.8  # thinnest target width (a hairline of the brush tip), mm
MAX_DEPTH_MM = 7.0  # deepest press the planner asks for, mm


@dataclass
class StrokeGeometry:
    """One stroke's median on planning nodes.

    Attributes:
        xy: (N, 2) median points, mm, NODE_MM apart.
        s: (N,) arc length, mm.
        width: (N,) target full width, mm.
        heading: (N,) unwrapped, smoothed direction of travel, rad.
        corners: indices of detected turns.
    """

    xy: np.ndarray
    s: np.ndarray
    width: np.ndarray
    heading: np.ndarray
    corners: np.ndarray


def detect_corners(xy: np.ndarray, heading: np.ndarray, corner: float) -> np.ndarray:
    """Indices (K,) of turns on a polyline (N, 2) mm with heading (N,) rad: local maxima of
    the turning angle |h(s + w) - h(s - w)| (w = 1.5 mm) above ``corner`` rad, at least 3 mm apart."""
    s = arc_length(xy)
    if len(s) < 3 or s[-1] < 2 * CORNER_WINDOW_MM:
        return np.zeros(0, dtype=int)
    hp = np.interp(np.clip(s + CORNER_WINDOW_MM, 0, s[-1]), s, heading)
    hm = np.interp(np.clip(s - CORNER_WINDOW_MM, 0, s[-1]), s, heading)
    turn = np.abs(hp - hm)
    cand = np.flatnonzero(turn > corner)
    out: list[int] = []
    for i in cand[np.argsort(-turn[cand], kind="stable")]:
        if all(abs(s[i] - s[j]) >= MIN_CORNER_GAP_MM for j in out):
            out.append(int(i))
    return np.asarray(sorted(out), dtype=int)


def stroke_geometry(median: np.ndarray, width: np.ndarray, weight: float, corner: float) -> StrokeGeometry:
    """Resample one median (M, 2) mm with font widths (M,) mm onto planning nodes; target
    width = ``weight`` x font width, floored at a hairline."""
    med = np.asarray(median, float)
    L = float(arc_length(med)[-1])
    n = max(3, int(np.ceil(L / NODE_MM)) + 1)
    xy, w = resample_polyline(med, n, np.asarray(width, float))
    s = arc_length(xy)
    d = np.gradient(xy, axis=0)
    h = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    # Font medians have kinks from their few control points; smooth over ~0.5 mm.
    h = gaussian_filter1d(h, 2.0, mode="nearest")
    return StrokeGeometry(xy=xy, s=s, width=np.maximum(weight * w, MIN_WIDTH_MM), heading=h,
                          corners=detect_corners(xy, h, corner))


def plan_segments(strokes: list[StrokeGeometry], habits: Habits) -> list[list[int]]:
    """Pen-down segments: lists of stroke indices written without lifting. Regular script
    (join_mm = 0) lifts after every stroke; Running joins stroke k+1 to k when its start is
    within ``join_mm`` of k's end."""
    segs: list[list[int]] = []
    for k, st in enumerate(strokes):
        if segs and habits.join_mm > 0:
            prev = strokes[segs[-1][-1]]
            if float(np.linalg.norm(st.xy[0] - prev.xy[-1])) < habits.join_mm:
                segs[-1].append(k)
                continue
        segs.append([k])
    return segs


@dataclass
class CharacterPlan:
    """A planned character.

    Attributes:
        trajectory: the 6-DoF Trajectory at the motion-capture rate (contact from the plan:
            tip below the paper).
        stroke: (T,) stroke index of drawing frames, -1 elsewhere.
        s_mm: (T,) arc length along that stroke's median, mm (NaN off drawing frames).
        phase: (T,) int8 PHASE_* of each frame.
        heading: (T,) planned direction of travel, rad.
        median_xy: (T, 2) the median point each drawing frame serves, mm (NaN elsewhere).
        segments: pen-down segments as lists of stroke indices.
        air_peaks_mm: peak height of every airborne transition between segments, mm.
        rate_hz: the clock.
    """

    trajectory: Trajectory
    stroke: np.ndarray
    s_mm: np.ndarray
    phase: np.ndarray
    heading: np.ndarray
    median_xy: np.ndarray
    segments: list[list[int]]
    air_peaks_mm: list[float] = field(default_factory=list)
    rate_hz: float = 120.0

    @property
    def n_segments(self) -> int:
        return len(self.segments)


class _Nodes:
    """Dense planning nodes appended piece by piece on one running clock."""

    def __init__(self) -> None:
        self.cols: dict[str, list[np.ndarray]] = {k: [] for k in ("t", "x", "y", "z", "tilt", "az", "roll", "stroke", "s", "phase", "heading")}
        self.clock = 0.0
        self.last: dict[str, float] | None = None

    def add(self, dt: np.ndarray, **cols: np.ndarray) -> None:
        """Append nodes at times clock + cumsum-free offsets ``dt`` (strictly increasing, > 0)."""
        n = len(dt)
        self.cols["t"].append(self.clock + dt)
        for k in self.cols:
            if k == "t":
                continue
            v = cols.get(k)
            if v is None:
                v = np.full(n, np.nan if k == "s" else (-1 if k == "stroke" else 0.0))
            self.cols[k].append(np.broadcast_to(np.asarray(v, float), (n,)).copy())
        self.clock = float(self.clock + dt[-1])
        self.last = {k: float(v[-1][-1]) for k, v in self.cols.items()}

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.concatenate(v) for k, v in self.cols.items()}


def _ease(u: np.ndarray) -> np.ndarray:
    """Cosine ease 0 -> 1 with zero slope at both ends."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(u, 0.0, 1.0))


def _minjerk(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk progress 0 -> 1 (zero velocity and acceleration at both ends)."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u * u)


def _wrap(a: np.ndarray | float) -> np.ndarray:
    return (np.asarray(a, float) + np.pi) % (2.0 * np.pi) - np.pi


def _speed_profile(st: StrokeGeometry, h: Habits) -> np.ndarray:
    """Writing speed (N,) mm/s along one stroke: slow entry, dips at turns, quick exit."""
    s, L = st.s, st.s[-1]
    v = np.full(len(s), h.speed_mm_s)
    entry = np.clip(s / max(h.entry_mm, 1e-6), 0.0, 1.0)
    v *= h.entry_slow + (1.0 - h.entry_slow) * _ease(entry)
    for c in st.corners:
        # A writer slows into a turn and out of it over about +-2 mm.
        v *= 1.0 - 0.65 * np.exp(-0.5 * ((s - s[c]) / 1.2) ** 2)
    tail = np.clip((s - 0.75 * L) / max(0.25 * L, 1e-6), 0.0, 1.0)
    v *= 1.0 + (h.exit_boost - 1.0) * _ease(tail)
    return np.maximum(v, 3.0)


def _orientation(st: StrokeGeometry, h: Habits, tilt: float, az0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-node tilt, lean azimuth and roll (rad) of one stroke."""
    turn = st.heading - st.heading[0]
    az = az0 + h.azimuth_follow * turn
    roll = h.twist_bias + h.twist_gain * turn
    return np.full(len(st.s), tilt), az, roll


def plan_character(
    strokes: list[StrokeGeometry],
    habits: Habits,
    calib: Calibration,
    depths: list[np.ndarray],
    *,
    tip_corrections: list[np.ndarray] | None = None,
    stroke_tilt: np.ndarray | None = None,
    stroke_azimuth: np.ndarray | None = None,
    rate_hz: float = 120.0,
) -> CharacterPlan:
    """Plan one character.

    Args:
        strokes: the character's strokes in writing order (``stroke_geometry``).
        habits: the writer's habits for this character.
        calib: width/offset calibration of the brush that will write it.
        depths: per stroke, (N_k,) tip depth below the paper at each node, mm (>= 0).
        tip_corrections: per stroke, (N_k, 2) extra xy shift of the tip, mm (from the
            simulate-and-compare passes); zeros when None.
        stroke_tilt, stroke_azimuth: (S,) per-stroke tilt and lean azimuth, rad (the habit's
            values when None; the builder passes seeded per-stroke jitter).
        rate_hz: motion-capture rate, Hz.

    Returns:
        The CharacterPlan, frames at exactly 1 / rate_hz apart.
    """
    if not 1.0 <= rate_hz <= 2000.0:
        raise ValueError(f"rate_hz must be a motion-capture rate in [1, 2000] Hz, got {rate_hz}")
    S = len(strokes)
    if S == 0:
        raise ValueError("a character needs at least one stroke")
    tilts = np.full(S, habits.tilt) if stroke_tilt is None else np.asarray(stroke_tilt, float)
    azs = np.full(S, habits.tilt_azimuth) if stroke_azimuth is None else np.asarray(stroke_azimuth, float)
    corr = tip_corrections or [np.zeros((len(st.s), 2)) for st in strokes]
    segments = plan_segments(strokes, habits)
    fine_dt = 1.0 / (4.0 * rate_hz)  # planning nodes 4x denser than the clock
    nodes = _Nodes()
    air_peaks: list[float] = []

    # Per stroke: tip xy, depth, orientation at every node.
    tip_xy, orient = [], []
    for k, st in enumerate(strokes):
        tl, az, rl = _orientation(st, habits, float(tilts[k]), float(azs[k]))
        d = np.clip(np.asarray(depths[k], float), 0.0, MAX_DEPTH_MM)
        off = calib.offset(d, tl, az, st.heading)
        tip_xy.append(st.xy - off + corr[k])
        orient.append((tl, az, rl))

    def n_of(duration: float) -> int:
        return max(3, int(np.ceil(duration / fine_dt)))

    def touch_point(k: int) -> np.ndarray:
        st = strokes[k]
        back = np.array([np.cos(st.heading[0]), np.sin(st.heading[0])])
        return tip_xy[k][0] - habits.entry_back_mm * back

    def orient_at(k: int, i: int) -> tuple[float, float, float]:
        tl, az, rl = orient[k]
        return float(tl[i]), float(az[i]), float(rl[i])

    def add_transition(p0: np.ndarray, p1: np.ndarray, o0: tuple, o1: tuple, duration: float, phase: int,
                       z_of: Callable[[np.ndarray], np.ndarray], bulge: float) -> None:
        n = n_of(duration)
        u = np.arange(1, n + 1) / n
        m = _minjerk(u)
        chord = p1[:2] - p0[:2]
        normal = np.array([-chord[1], chord[0]])
        xy = p0[:2] + m[:, None] * chord + (bulge * 4.0 * m * (1.0 - m))[:, None] * normal
        e = _ease(u)
        nodes.add(
            u * duration,
            x=xy[:, 0], y=xy[:, 1], z=z_of(m),
            tilt=o0[0] + e * (o1[0] - o0[0]),
            az=o0[1] + e * _wrap(o1[1] - o0[1]),
            roll=o0[2] + e * (o1[2] - o0[2]),
            phase=phase,
            heading=np.arctan2(chord[1], chord[0]) if np.linalg.norm(chord) > 1e-9 else 0.0,
        )

    def arc_z(z0: float, z1: float, peak: float, u_peak: float = 0.45) -> Callable[[np.ndarray], np.ndarray]:
        def f(m: np.ndarray) -> np.ndarray:
            up = z0 + (peak - z0) * _ease(m / u_peak)
            down = peak - (peak - z1) * _ease((m - u_peak) / (1.0 - u_peak))
            return np.where(m <= u_peak, up, down)
        return f

    # Start: the brush descends from the lift height above the first touch point.
    first = segments[0][0]
    p_touch = touch_point(first)
    o_first = orient_at(first, 0)
    start_h = habits.air_height_mm
    nodes.add(np.array([0.0]), x=p_touch[0], y=p_touch[1], z=start_h, tilt=o_first[0], az=o_first[1], roll=o_first[2],
              heading=strokes[first].heading[0])
    nodes.clock = 0.0
    add_transition(np.r_[p_touch, start_h], np.r_[p_touch, HOVER_MM], o_first, o_first, 0.25, PHASE_AIR,
                   lambda m: start_h + (HOVER_MM - start_h) * m, 0.0)

    for g, seg in enumerate(segments):
        for j, k in enumerate(seg):
            st = strokes[k]
            d = np.clip(np.asarray(depths[k], float), 0.0, MAX_DEPTH_MM)
            tl, az, rl = orient[k]
            if j == 0:
                # Press-in: from hover behind the start down into the stroke's first depth.
                p0 = np.r_[touch_point(k), HOVER_MM]
                p1 = np.r_[tip_xy[k][0], -d[0]]
                o = orient_at(k, 0)
                add_transition(p0, p1, o, o, habits.press_in_s, PHASE_PRESS,
                               lambda m, a=HOVER_MM, b=-d[0]: a + (b - a) * _ease(m), 0.0)
            # Stroke body along the median, with pauses at turns.
            v = _speed_profile(st, habits)
            ds = np.diff(st.s)
            dt = ds / (0.5 * (v[1:] + v[:-1]))
            pause = np.zeros(len(st.s) - 1)
            for c in st.corners:
                pause[max(c - 1, 0)] += habits.pause_s
            # A pause is a plateau in s(t): the extra time lands on the node at the turn.
            tt = np.cumsum(dt + pause)
            body = slice(1, None)
            nodes.add(
                tt,
                x=tip_xy[k][body, 0], y=tip_xy[k][body, 1], z=-d[body],
                tilt=tl[body], az=az[body], roll=rl[body],
                stroke=k, s=st.s[body], phase=PHASE_DRAW, heading=st.heading[body],
            )
            if j + 1 < len(seg):
                # Running: a hairline link on the paper to the next stroke's start.
                k2 = seg[j + 1]
                p0 = np.r_[tip_xy[k][-1], -d[-1]]
                d2 = float(np.clip(depths[k2][0], 0.0, MAX_DEPTH_MM))
                p1 = np.r_[tip_xy[k2][0], -d2]
                dist = float(np.linalg.norm(p1[:2] - p0[:2]))
                link = habits.link_depth_mm

                def z_link(m: np.ndarray, a: float = -d[-1], b: float = -d2, c: float = -link) -> np.ndarray:
                    return np.where(m <= 0.5, a + (c - a) * _ease(m / 0.5), c + (b - c) * _ease((m - 0.5) / 0.5))

                add_transition(p0, p1, orient_at(k, -1), orient_at(k2, 0), 0.05 + dist / (1.3 * habits.speed_mm_s),
                               PHASE_LINK, z_link, 0.12)
        # Lift with a flick along the last heading.
        k = seg[-1]
        st = strokes[k]
        d_end = float(np.clip(depths[k][-1], 0.0, MAX_DEPTH_MM))
        hd = st.heading[-1]
        p0 = np.r_[tip_xy[k][-1], -d_end]
        p1 = np.r_[tip_xy[k][-1] + habits.exit_flick_mm * np.array([np.cos(hd), np.sin(hd)]), HOVER_MM]
        o = orient_at(k, -1)
        add_transition(p0, p1, o, o, habits.lift_s, PHASE_LIFT, lambda m, a=-d_end: a + (HOVER_MM - a) * _ease(m), 0.0)
        # Airborne arc to the next segment, or up to the lift height after the last one.
        p_end = p1
        if g + 1 < len(segments):
            k2 = segments[g + 1][0]
            q = np.r_[touch_point(k2), HOVER_MM]
            dist = float(np.linalg.norm(q[:2] - p_end[:2]))
            peak = habits.air_height_mm
            air_peaks.append(peak)
            add_transition(p_end, q, o, orient_at(k2, 0), 0.2 + dist / habits.air_speed_mm_s + peak / 150.0,
                           PHASE_AIR, arc_z(HOVER_MM, HOVER_MM, peak), 0.08)
        else:
            q = np.r_[p_end[:2], habits.air_height_mm]
            add_transition(p_end, q, o, o, 0.25, PHASE_AIR, lambda m: HOVER_MM + (habits.air_height_mm - HOVER_MM) * m, 0.0)

    return _resample(nodes.arrays(), strokes, segments, air_peaks, rate_hz)


def _resample(a: dict[str, np.ndarray], strokes: list[StrokeGeometry], segments: list[list[int]], air_peaks: list[float], rate_hz: float) -> CharacterPlan:
    t = a["t"]
    # Nodes are strictly increasing by construction except where a piece starts exactly
    # where the last ended; keep the later node there.
    keep = np.concatenate([np.diff(t) > 1e-12, [True]])
    a = {k: v[keep] for k, v in a.items()}
    t = a["t"]
    n = int(np.floor(t[-1] * rate_hz + 1e-9)) + 1
    grid = np.arange(n) / rate_hz
    lin = {k: np.interp(grid, t, a[k]) for k in ("x", "y", "z", "tilt", "az", "roll", "heading")}
    # Round to 1 nm and 1 nrad: float64 reductions differ in the last bits between processes
    # (SIMD paths depend on memory alignment), and the same seed must give the same bytes.
    for k, dec in (("x", 6), ("y", 6), ("z", 6), ("tilt", 9), ("az", 9), ("roll", 9)):
        lin[k] = np.round(lin[k], dec)
    # Discrete labels from the next node at or after each frame (the piece the frame is in).
    j = np.clip(np.searchsorted(t, grid, side="left"), 0, len(t) - 1)
    stroke = a["stroke"][j].astype(int)
    phase = a["phase"][j].astype(np.int8)
    draw = phase == PHASE_DRAW
    # Arc length between the bracketing nodes when both belong to the same stroke body,
    # else the later node's (the first frame after a press-in).
    i = np.maximum(j - 1, 0)
    same = (a["phase"][i] == PHASE_DRAW) & (a["stroke"][i] == a["stroke"][j]) & (j > 0)
    span = np.where(t[j] > t[i], t[j] - t[i], 1.0)
    f = np.clip((grid - t[i]) / span, 0.0, 1.0)
    s_r = np.nan_to_num(a["s"][j])
    s_l = np.nan_to_num(a["s"][i])
    s = np.where(draw, np.where(same, s_l + f * (s_r - s_l), s_r), np.nan)
    mxy = np.full((n, 2), np.nan)
    heading = lin["heading"].copy()
    for k in np.unique(stroke[draw]):
        sel = draw & (stroke == k)
        st = strokes[k]
        mxy[sel] = np.stack([np.interp(s[sel], st.s, st.xy[:, 0]), np.interp(s[sel], st.s, st.xy[:, 1])], axis=-1)
        heading[sel] = np.interp(s[sel], st.s, st.heading)
    pos = np.stack([lin["x"], lin["y"], lin["z"]], axis=-1)
    quat = lean_quat(lin["tilt"], lin["az"], lin["roll"])
    traj = Trajectory(grid, pos, quat, pos[:, 2] < 0.0)
    return CharacterPlan(
        trajectory=traj,
        stroke=np.where(draw, stroke, -1),
        s_mm=s,
        phase=phase,
        heading=heading,
        median_xy=mxy,
        segments=segments,
        air_peaks_mm=air_peaks,
        rate_hz=rate_hz,
    )


def centerline_strokes(cl: Centerline, habits: Habits) -> list[StrokeGeometry]:
    """All strokes of a font Centerline as StrokeGeometry for ``habits`` (weight, corner)."""
    return [stroke_geometry(s, w, habits.weight, habits.corner) for s, w in cl]
