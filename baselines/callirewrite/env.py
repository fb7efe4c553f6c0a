"""CalliRewrite's droplet tool and per-stroke refinement environment, as a ``gymnasium.Env``.

One episode refines one coarse stroke. All lengths are in *normalised canvas units* (the image
height is 1; on the 256 px default canvas one unit is 256 px = 80 mm).

* The coarse path is resampled to T points ``s_t`` about ``step_spacing`` apart
  (T <= ``max_steps``: a longer stroke gets a coarser spacing, so an episode never runs longer
  than the cap; the cap is also enforced as ``truncated``).
* Action ``[r', theta']`` in [-1, 1]^2: the stamp point is ``p_t = s_t + r' * offset_scale *
  (cos(theta' pi), sin(theta' pi))`` (offset_scale = 0.022).
* The droplet tool at ``p_t``: a circle of radius ``r`` = the distance from ``p_t`` to the
  target ink's contour (bilinear on the distance field, clipped to [0, r_max], r_max = 0.064),
  plus a tip of length ``l = tip_a + tip_b r`` (0.003 + 2.021 r): the convex hull of the circle
  and the apex at distance l from the centre, trailing against the direction of travel (the
  bristle tip lags behind the handle). Stamps are binary at pixel centres, combined by max.
* Observation (8,): ``[period, r, l, theta/360, curvature, r', v_x, v_y]`` = progress t/(T-1);
  radius and tip length of the last stamp; direction of the path at s_t in degrees / 360 in
  [0, 1); turning angle of the path at s_t / pi in [-1, 1]; the last action's r'; the unit
  tangent (v_x, v_y) of the path at s_t (image axes: u right, v down).
* Step reward ``-c_s (1/sqrt(r + 1e-4) - 0.5/sqrt(r_max))^1.5`` (c_s = 0.08): a stamp near the
  contour (small r) costs more, which keeps the tool on the stroke's medial axis.
* Terminal reward ``c_t (-(rec^0.4 - 0.5) + 0.2)`` (c_t = 80) with ``rec = sum((canvas -
  target)^2) / sum(target)``, the squared canvas error over the target area.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from scipy import ndimage

from .coarse import CoarseError, CoarseStroke, coarse_strokes, radius_field, sample_field

__all__ = [
    "EnvParams",
    "StrokeTask",
    "DropletEnv",
    "OBS_SIZE",
    "tip_length",
    "step_reward",
    "terminal_reward",
    "stamp_droplet",
    "tasks_from_image",
    "resample_path",
    "tasks_from_font_strokes",
]

_CFG = json.loads(Path(__file__).with_name("config.json").read_text(encoding="utf-8"))["env"]
OBS_SIZE = 8


@dataclass(frozen=True)
class EnvParams:
    """The environment's constants (normalised canvas units; see the module docstring)."""

    r_max: float = float(_CFG["r_max"])
    tip_a: float = float(_CFG["tip_a"])
    tip_b: float = float(_CFG["tip_b"])
    offset_scale: float = float(_CFG["offset_scale"])
    step_spacing: float = float(_CFG["step_spacing"])
    max_steps: int = int(_CFG["max_steps"])
    step_coef: float = float(_CFG["step_coef"])
    terminal_coef: float = float(_CFG["terminal_coef"])


def tip_length(r: float, p: EnvParams = EnvParams()) -> float:
    """Droplet tip length l = tip_a + tip_b r (normalised units)."""
    return p.tip_a + p.tip_b * r


def step_reward(r: float, p: EnvParams = EnvParams()) -> float:
    """-c_s (1/sqrt(r + 1e-4) - 0.5/sqrt(r_max))^1.5 for a stamp of radius r (clipped to [0, r_max])."""
    r = float(np.clip(r, 0.0, p.r_max))
    base = 1.0 / np.sqrt(r + 1e-4) - 0.5 / np.sqrt(p.r_max)  # > 0 for every r <= r_max
    return float(-p.step_coef * base**1.5)


def terminal_reward(rec: float, p: EnvParams = EnvParams()) -> float:
    """c_t (-(rec^0.4 - 0.5) + 0.2) for the squared canvas error ``rec`` over the target area."""
    return float(p.terminal_coef * (-(max(rec, 0.0) ** 0.4 - 0.5) + 0.2))


def stamp_droplet(canvas: np.ndarray, center_uv: np.ndarray, r_px: float, l_px: float, direction: np.ndarray) -> None:
    """Stamp (in place, max) a droplet on ``canvas`` (H, W) float32: the convex hull of the disc
    (centre ``center_uv`` px, radius ``r_px``) and the apex at ``center - l_px * direction``
    (``direction`` a unit (2,) vector of travel). Pixels count when their centre is inside."""
    H, W = canvas.shape
    c = np.asarray(center_uv, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    apex = c - l_px * d
    reach = max(r_px, 0.0) + 1.0
    lo = np.floor(np.minimum(c - reach, apex - 1.0)).astype(int)
    hi = np.ceil(np.maximum(c + reach, apex + 1.0)).astype(int)
    u0, v0 = max(lo[0], 0), max(lo[1], 0)
    u1, v1 = min(hi[0], W), min(hi[1], H)
    if u0 >= u1 or v0 >= v1 or r_px <= 0:
        return
    pu, pv = np.meshgrid(np.arange(u0, u1) + 0.5, np.arange(v0, v1) + 0.5)
    inside = (pu - c[0]) ** 2 + (pv - c[1]) ** 2 <= r_px**2
    L = float(l_px)
    if L > r_px:
        # Cone from the apex tangent to the disc, cut at the chord through the tangent points.
        qx, qy = pu - apex[0], pv - apex[1]
        proj = qx * d[0] + qy * d[1]
        perp = np.abs(-qx * d[1] + qy * d[0])
        tan_a = r_px / np.sqrt(L * L - r_px * r_px)
        inside |= (proj >= 0) & (perp <= proj * tan_a) & (proj <= (L * L - r_px * r_px) / L)
    np.maximum(canvas[v0:v1, u0:u1], inside.astype(np.float32), out=canvas[v0:v1, u0:u1])


def resample_path(points: np.ndarray, spacing: float, max_steps: int) -> np.ndarray:
    """Resample a polyline (N, 2) to T equally spaced points, T = ceil(len/spacing)+1 in [2, max_steps]."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) == 1:
        pts = np.vstack([pts, pts])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    T = int(np.clip(np.ceil(s[-1] / spacing) + 1, 2, max_steps))
    if s[-1] == 0:
        return np.repeat(pts[:1], T, axis=0)
    q = np.linspace(0.0, s[-1], T)
    return np.column_stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])])


@dataclass
class StrokeTask:
    """One stroke to refine.

    Attributes:
        path: (N, 2) coarse path in px (u, v) on the target's image.
        target: (H, W) bool, the ink this stroke is responsible for.
        rad: (H, W) float64 distance to the ink's contour, px (:func:`coarse.radius_field`).
        label: free text (character, stroke index) for logs.
    """

    path: np.ndarray
    target: np.ndarray
    rad: np.ndarray
    label: str = ""

    @property
    def size(self) -> int:
        """Image height in px: the normalised unit."""
        return int(self.target.shape[0])


def tasks_from_image(
    image: np.ndarray, strokes: list[CoarseStroke] | None = None, label: str = ""
) -> tuple[list[StrokeTask], list[CoarseStroke]]:
    """One task per coarse stroke of ``image`` (H, W) coverage: its target is the part of the
    ink nearer to this stroke's path than to any other (a Voronoi split of the ink), the
    distance field is the whole ink's. Dots get no task. Returns (tasks, strokes); raises
    :class:`coarse.CoarseError` for an image without strokes."""
    ink = np.asarray(image) >= 0.5
    strokes = coarse_strokes(image) if strokes is None else strokes
    rad = radius_field(ink)
    H, W = ink.shape
    seeds = np.zeros(ink.shape, dtype=np.int32)
    for k, st in enumerate(strokes):
        rc = np.clip(np.round(st.points[:, ::-1] - 0.5).astype(int), 0, [H - 1, W - 1])
        seeds[rc[:, 0], rc[:, 1]] = k + 1
    _, (ir, ic) = ndimage.distance_transform_edt(seeds == 0, return_indices=True)
    owner = seeds[ir, ic]
    tasks = []
    for k, st in enumerate(strokes):
        if st.is_dot:
            continue
        tasks.append(StrokeTask(st.points.copy(), ink & (owner == k + 1), rad, f"{label}#{k}"))
    return tasks, strokes


class DropletEnv(gym.Env):
    """Refine one coarse stroke per episode with the droplet tool (see the module docstring).

    ``tasks`` is the pool an episode is drawn from (seeded through ``reset(seed=...)``);
    ``reset(options={"task": i})`` picks task i, ``options={"path": (N, 2) px}`` replaces its path.
    After an episode, :attr:`points` (T, 2) px and :attr:`radii` (T,) px hold the stamps.
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, tasks: Sequence[StrokeTask], params: EnvParams = EnvParams(), render_mode: str | None = None):
        if not tasks:
            raise ValueError("DropletEnv needs at least one StrokeTask")
        self.tasks = list(tasks)
        self.p = params
        self.render_mode = render_mode
        pm = params
        lo = np.array([0, 0, pm.tip_a, 0, -1, -1, -1, -1], dtype=np.float32)
        hi = np.array([1, pm.r_max, pm.tip_a + pm.tip_b * pm.r_max, 1, 1, 1, 1, 1], dtype=np.float32)
        self.observation_space = spaces.Box(lo, hi, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._task: StrokeTask = self.tasks[0]
        self._t = 0

    # ---------------------------------------------------------------- helpers
    def _radius(self, uv_px: np.ndarray) -> float:
        r = float(sample_field(self._task.rad, uv_px)[0]) / self._task.size
        return float(np.clip(r, 0.0, self.p.r_max))

    def _obs(self) -> np.ndarray:
        t = min(self._t, self._T - 1)
        v = self._tan[t]
        theta = (np.degrees(np.arctan2(v[1], v[0])) % 360.0) / 360.0
        o = [t / (self._T - 1), self._r_prev, tip_length(self._r_prev, self.p), min(theta, np.nextafter(1.0, 0.0)),
             self._kappa[t], self._a_prev, v[0], v[1]]
        return np.clip(np.asarray(o, dtype=np.float32), self.observation_space.low, self.observation_space.high)

    # ---------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        i = int(options["task"]) if "task" in options else int(self.np_random.integers(len(self.tasks)))
        self._task = self.tasks[i]
        path = np.asarray(options.get("path", self._task.path), dtype=np.float64)
        n = self._task.size
        spacing = self.p.step_spacing * n
        self._s = resample_path(path, spacing, self.p.max_steps)
        self._T = len(self._s)
        d = np.gradient(self._s, axis=0) if self._T > 1 else np.zeros_like(self._s)
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        self._tan = np.where(norm > 0, d / np.maximum(norm, 1e-12), np.array([1.0, 0.0]))
        ang = np.arctan2(self._tan[:, 1], self._tan[:, 0])
        turn = np.zeros(self._T)
        turn[1:-1] = (np.angle(np.exp(1j * (ang[2:] - ang[:-2]))) / 2.0) / np.pi  # turning per step / pi
        self._kappa = np.clip(turn, -1.0, 1.0)
        self._canvas = np.zeros(self._task.target.shape, dtype=np.float32)
        self._t = 0
        self._r_prev = self._radius(self._s[0])
        self._a_prev = 0.0
        self.points = np.zeros((0, 2))
        self.radii = np.zeros(0)
        self._pts: list[np.ndarray] = []
        self._rad: list[float] = []
        return self._obs(), {"steps": self._T, "task": i}

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        n = self._task.size
        ang = a[1] * np.pi
        p = self._s[self._t] + a[0] * self.p.offset_scale * n * np.array([np.cos(ang), np.sin(ang)])
        r = self._radius(p)
        l = tip_length(r, self.p)
        stamp_droplet(self._canvas, p, r * n, l * n, self._tan[self._t])
        reward = step_reward(r, self.p)
        self._pts.append(p)
        self._rad.append(r * n)
        self._r_prev, self._a_prev = r, float(a[0])
        self._t += 1
        terminated = self._t >= self._T
        truncated = (not terminated) and self._t >= self.p.max_steps  # never reached: T <= max_steps
        info: dict[str, Any] = {}
        if terminated or truncated:
            rec = self.rec()
            reward += terminal_reward(rec, self.p)
            info["rec"] = rec
            self.points = np.asarray(self._pts)
            self.radii = np.asarray(self._rad)
        return self._obs(), float(reward), bool(terminated), bool(truncated), info

    def rec(self) -> float:
        """Squared canvas error over the target area, sum((canvas - target)^2) / sum(target)."""
        tgt = self._task.target.astype(np.float32)
        return float(((self._canvas - tgt) ** 2).sum() / max(float(tgt.sum()), 1.0))

    @property
    def canvas(self) -> np.ndarray:
        """The stamps of the current episode, (H, W) float32 in {0, 1}."""
        return self._canvas

    def render(self):
        """RGB (H, W, 3) uint8: target in grey, stamps in black."""
        img = np.full(self._canvas.shape + (3,), 255, dtype=np.uint8)
        img[self._task.target] = 190
        img[self._canvas > 0] = 0
        return img


def tasks_from_font_strokes(masks: np.ndarray, label: str = "") -> tuple[list[StrokeTask], int]:
    """Tasks from per-stroke font masks (S, H, W): each stroke's own mask is its ink. Returns
    (tasks, skipped) where skipped counts masks without a traceable stroke."""
    tasks, skipped = [], 0
    for k, m in enumerate(masks):
        try:
            ts, _ = tasks_from_image(m, label=f"{label}/{k}")
        except CoarseError:
            skipped += 1
            continue
        tasks.extend(ts)
    return tasks, skipped

