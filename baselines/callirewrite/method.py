"""``callirewrite``: CalliRewrite (Luo et al., ICRA 2024), reimplemented.

Per image:

1. Coarse strokes from the ink (:func:`.coarse.coarse_strokes`: the substitute for the original's
   learned sketching model) and one task per stroke: the stroke's share of the ink (a Voronoi
   split of the ink between the strokes' paths) and the ink's distance-to-contour field.
2. Each stroke is refined by rolling the trained SAC actor (deterministic) through the droplet
   environment (:mod:`.env`). Up to ``max_episodes_per_stroke`` (3) episodes per stroke; the
   stamp points of an episode become the path of the next, and the episode with the lowest
   canvas error ``rec`` on the stroke's share of the ink is kept. With ``keep_coarse`` (version
   2, the default) the coarse path itself (one zero-action episode) is a candidate of that same
   choice, so refinement never ends worse than its start by the environment's own objective.
   At most ``max_strokes`` (64) strokes get episodes (longest first); any others, and one-point
   dots, keep their coarse path. So an image costs at most 64 x (3 + 1) = 256 episodes of at
   most 96 steps each.
3. Output: a :class:`Centerline` in mm, strokes in the coarse order, points = the kept
   episode's stamp points, widths = 2 r (the droplet radius; the tip is not part of /m).

An image without ink, or with only isolated dots, raises :class:`.coarse.CoarseError` (the
evaluation records it as the sample's failure). A policy file of another observation size
raises :class:`.policy.PolicyFileError` naming the file, in :meth:`CalliRewriteMethod.setup`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from callibench.canvas import Canvas
from callibench.methods import Method
from callibench.trajectory import Centerline

from .coarse import CoarseStroke, coarse_strokes, radius_field, sample_field
from .env import DropletEnv, EnvParams, StrokeTask, tasks_from_image
from .policy import Actor, load_actor

__all__ = ["CalliRewriteMethod", "refine_tasks", "rollout"]

CONFIG = json.loads(Path(__file__).with_name("config.json").read_text(encoding="utf-8"))
HERE = Path(__file__).parent


def rollout(env: DropletEnv, task: int, actor: Actor | None, path: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float, int]:
    """One deterministic episode on ``task``: (points (T, 2) px, radii (T,) px, rec, steps).
    ``actor=None`` takes the zero action (the coarse path itself)."""
    opts: dict = {"task": task}
    if path is not None:
        opts["path"] = path
    obs, _ = env.reset(seed=0, options=opts)
    steps = 0
    while True:
        a = np.zeros(2, np.float32) if actor is None else actor(obs).astype(np.float32)
        obs, _, term, trunc, info = env.step(a)
        steps += 1
        if term or trunc:
            return env.points.copy(), env.radii.copy(), float(info["rec"]), steps


def refine_tasks(
    tasks: list[StrokeTask], actor: Actor | None, *, episodes: int, params: EnvParams = EnvParams(),
    keep_coarse: bool = False,
) -> tuple[list[tuple[np.ndarray, np.ndarray, float]], dict]:
    """Refine every task: per task the best by ``rec`` of ``episodes`` chained episodes (path
    updated between them) and, with ``keep_coarse``, of the coarse path (one zero-action episode,
    the first candidate; ties keep it). Returns ([(points px, radii px, rec)], cost {episodes,
    steps, seconds})."""
    t0 = time.perf_counter()
    if not tasks:
        return [], {"episodes": 0, "steps": 0, "seconds": 0.0}
    env = DropletEnv(tasks, params)
    out, n_ep, n_steps = [], 0, 0
    for i in range(len(tasks)):
        best, path = None, None
        if keep_coarse and actor is not None:
            pts, rad, rec, steps = rollout(env, i, None)
            n_ep, n_steps = n_ep + 1, n_steps + steps
            best = (pts, rad, rec)
        for _ in range(max(1, episodes) if actor is not None else 1):
            pts, rad, rec, steps = rollout(env, i, actor, path)
            n_ep, n_steps = n_ep + 1, n_steps + steps
            if best is None or rec < best[2]:
                best = (pts, rad, rec)
            path = pts
        out.append(best)
    return out, {"episodes": n_ep, "steps": n_steps, "seconds": round(time.perf_counter() - t0, 4)}


class CalliRewriteMethod(Method):
    """Coarse skeleton strokes refined by a SAC policy with CalliRewrite's droplet tool."""

    name = CONFIG["name"]
    version = CONFIG["version"]
    output = "centerline"
    uses_reference = False

    def __init__(self, policy: str | Path | None = None, *, refine: bool = True):
        self.policy_path = Path(policy) if policy is not None else HERE / CONFIG["policy"]
        self.refine = refine
        self.actor: Actor | None = None
        self.last_cost: dict = {}

    def setup(self, device: str = "cpu") -> None:
        """Load the actor (numpy; ``device`` is ignored: a 2 x 128 MLP runs on the CPU)."""
        if self.refine and self.actor is None:
            self.actor = load_actor(self.policy_path)

    def predict(self, image: np.ndarray, canvas: Canvas, *, sample_id: str) -> Centerline:
        """Centerline (mm, writing order, full widths 2 r in mm) of ``image`` (H, W) coverage."""
        if self.refine and self.actor is None:
            self.setup()
        strokes = coarse_strokes(image)
        tasks, _ = tasks_from_image(image, strokes, label=sample_id)
        # Which coarse stroke each task belongs to (dots have none).
        owners = [k for k, st in enumerate(strokes) if not st.is_dot]
        cap = int(CONFIG["inference"]["max_strokes"])
        chosen = sorted(range(len(tasks)), key=lambda i: -len(tasks[i].path))[:cap]
        refined, cost = refine_tasks([tasks[i] for i in chosen], self.actor if self.refine else None,
                                     episodes=int(CONFIG["inference"]["max_episodes_per_stroke"]),
                                     keep_coarse=bool(CONFIG["inference"]["keep_coarse"]))
        by_stroke = {owners[i]: r for i, r in zip(chosen, refined)}
        self.last_cost = {**cost, "strokes": len(strokes), "refined": len(chosen)}
        return _to_centerline(strokes, by_stroke, image, canvas)


def _to_centerline(strokes: list[CoarseStroke], refined: dict, image: np.ndarray, canvas: Canvas) -> Centerline:
    rad = radius_field(np.asarray(image) >= float(CONFIG["threshold"]))
    xs, ws = [], []
    for k, st in enumerate(strokes):
        if k in refined:
            pts, r, _ = refined[k]
        else:  # a dot, or a stroke beyond the episode cap: its coarse path, r from the ink
            pts, r = st.points, np.maximum(sample_field(rad, st.points), 0.5)
        xs.append(canvas.px_to_mm(pts))
        ws.append(2.0 * np.asarray(r) * canvas.mm_per_px)
    return Centerline(xs, ws)
