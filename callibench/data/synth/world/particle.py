"""CalliTraj-synth's control world: the evaluator's own particle brush (``callibench.sim``).

This is the one module of ``callibench.data.synth`` that runs ``callibench.sim``; the
import test (tests/test_synth_world.py) holds it to that. It serves

* the ``none`` and ``measurement`` world-gap settings (v2): the benchmark's default
  ``BrushParams`` write the scans, so oracle under /s should nearly reproduce them;
* the ``ink`` setting: the same particle brush's footprint contours inked by the world ink;
* v1 (``callibench.synth 1.0``): :func:`world_brush`, the jittered 600-bristle brush v1
  roots were written with (kept so their metadata can be reproduced and read).
"""

from __future__ import annotations

from dataclasses import replace
import numpy as np

from ....canvas import Canvas
from ....sim import BrushParams, simulate, simulate_batch
from ....trajectory import Trajectory
from ..styles import CalligrapherStyle

__all__ = ["WORLD_BRISTLES", "WORLD_PARTICLES", "world_brush", "control_brush", "particle_windows", "particle_probe_contours"]

# v1's world-brush resolution (600 x 50 = 30,000 particles against the default 25,000).
WORLD_BRISTLES = 600
WORLD_PARTICLES = 50


def world_brush(style: CalligrapherStyle, seed: int, *, n_bristles: int = WORLD_BRISTLES,
                n_particles: int = WORLD_PARTICLES) -> BrushParams:
    """v1's calligrapher brush: BrushParams drawn around the defaults from ``seed``.

    Relative spreads (1 sd): size from the style's brush_scale mean, compliance 5 %,
    damping, friction and spreading 10 %, taper and tip fraction 10 %, fold fan 15 %.
    ``n_bristles`` / ``n_particles`` set the resolution (tests pass small values).
    """
    rng = np.random.default_rng([seed, 0x5EED, sum(map(ord, style.name))])
    d = BrushParams()

    def jit(v: float, rel: float, lo: float, hi: float) -> float:
        return float(np.clip(v * (1.0 + rel * rng.standard_normal()), lo, hi))

    scale = float(np.clip(style.brush_scale.mean * (1.0 + 0.02 * rng.standard_normal()), 0.8, 1.2))
    return replace(
        d,
        n_bristles=int(n_bristles),
        n_particles=int(n_particles),
        n_kinematic=max(1, int(round(d.n_kinematic * n_particles / d.n_particles))),
        length_mm=d.length_mm * scale,
        root_radius_mm=d.root_radius_mm * scale,
        compliance_root=jit(d.compliance_root, 0.05, 0.5, 1.0),
        compliance_tip=jit(d.compliance_tip, 0.05, 0.2, 1.0),
        damping=jit(d.damping, 0.1, 0.0, 0.9),
        friction=jit(d.friction, 0.1, 0.0, 0.9),
        spreading=jit(d.spreading, 0.1, 0.0, 20.0),
        taper_power=jit(d.taper_power, 0.1, 0.2, 2.0),
        tip_fraction=jit(d.tip_fraction, 0.1, 0.0, 0.2),
        fold_fan=jit(d.fold_fan, 0.15, 0.0, 1.0),
    )


def control_brush(n_bristles: int | None = None, n_particles: int | None = None) -> BrushParams:
    """The evaluator's default brush; ``n_bristles`` / ``n_particles`` override only the
    resolution (tests use small ones; builds use the defaults)."""
    d = BrushParams()
    nb = d.n_bristles if n_bristles is None else int(n_bristles)
    npart = d.n_particles if n_particles is None else int(n_particles)
    if (nb, npart) == (d.n_bristles, d.n_particles):
        return d
    return replace(d, n_bristles=nb, n_particles=npart, n_kinematic=max(1, int(round(d.n_kinematic * npart / d.n_particles))))


SEGMENT_MARGIN_FRAMES = 6  # airborne frames simulated before and after each pen-down window


def particle_windows(traj: Trajectory, active: np.ndarray, brush: BrushParams, canvas: Canvas, seed: int,
                     ink: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Simulate only the pen-down windows of ``traj`` (frames where ``active``, plus a few
    airborne frames either side), each from a brush at rest, and merge them.

    Airborne frames are about 40 % of a character and deposit nothing; between windows the
    brush travels 10-25 mm through the air, over which the simulator's bristles return to
    rest within a few frames (projection gains 0.55-0.95 per frame), so starting each window
    at rest changes little and saves that share of the particle updates. Ink merges by
    saturating coverage, 1 - prod(1 - ink_w), as eq. (5) does within one run.

    Returns (contours (T, 128, 2) mm NaN off contact, in_contact (T,), ink (H, W) or None).
    """
    T = len(traj)
    edges = np.flatnonzero(np.diff(np.r_[0, np.asarray(active).astype(np.int8), 0]))
    contours = np.full((T, 128, 2), np.nan)
    contact = np.zeros(T, dtype=bool)
    paper = np.ones(canvas.shape, dtype=np.float32)
    for a, b in zip(edges[::2], edges[1::2]):
        lo, hi = max(a - SEGMENT_MARGIN_FRAMES, 0), min(b + SEGMENT_MARGIN_FRAMES, T)
        r = simulate(traj.slice(lo, hi), brush, canvas, seed=seed, ink=ink)
        contours[lo:hi] = r.contours
        contact[lo:hi] |= r.in_contact
        if ink:
            paper *= np.float32(1.0) - r.ink
    return contours, contact, ((np.float32(1.0) - paper).astype(np.float32) if ink else None)


def particle_probe_contours(params: BrushParams, trajs: list[Trajectory], seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """(contours (T, 128, 2) mm, simulated tip pos (T, 3) mm) of each probe stroke, from one
    batched simulation without ink (the calibration caches its result)."""
    return [(r.contours, r.pos) for r in simulate_batch(trajs, params, seed=seed, ink=False)]
