"""CalliTraj-synth: one sample (plan -> simulate-and-compare passes on the world brush ->
world ink and scan -> recorded trajectory -> log), and a whole dataset root, resumable and
reproducible from a seed.

v2 (``callibench.synth 2.0``): the world-gap setting (:mod:`.world.gap`) picks the brush
(the footprint world brush, or the evaluator's particle brush as the control), the ink and
the measurement; the planner's calibration and passes run on that same brush. This module
never runs ``callibench.sim`` itself: the particle control lives in :mod:`.world.particle`.

Reproducibility: the dataset plan (which calligrapher writes which character) depends only
on (seed, sample index), and every random step of a sample draws from
``numpy.random.default_rng([seed, index, ...])``, so sample i is the same bytes whatever N,
worker count or order it is built in, and a prefix of a larger dataset equals the smaller one.
"""

from __future__ import annotations

import math
import os
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ...canvas import DEFAULT_CANVAS, Canvas
from ...metrics.image import iou
from ...sim import BrushParams  # the data type only
from ...trajectory import Trajectory
from ..mcap_io import Sample, SampleMeta, read_meta
from .truth import TRUE_POSE_TOPIC, write_v2_log
from .calib import Calibration, calibrate
from .styles import CALLIGRAPHERS, CalligrapherStyle, Habits, calligrapher, draw_habits
from .world.footprint import FootprintBrush, draw_footprint_brush, footprints
from .world.gap import DEFAULT_WORLD_GAP, WorldSetup, world_setup
from .world.ink import InkParams, deposit, draw_ink_params
from .world.measure import draw_measurement_params, exact_measurement, record
from .world.scan import SUPERSAMPLE, diffuse_along_fibres, draw_paper_params, draw_scan_params, render_scan
from .writer import MAX_DEPTH_MM, PHASE_AIR, PHASE_DRAW, CharacterPlan, StrokeGeometry, centerline_strokes, plan_character

__all__ = [
    "GENERATOR_NAME",
    "GENERATOR_VERSION",
    "GENERATOR",
    "DATASET_LABEL",
    "SynthConfig",
    "SampleSpec",
    "plan_dataset",
    "candidate_characters",
    "stroke_count",
    "distance_to_polyline",
    "write_character",
    "WorldSim",
    "WorldRender",
    "TRUE_POSE_TOPIC",
    "measure_widths",
    "synth_sample",
    "synth_log",
    "SynthLog",
    "world_for",
    "dataset_version",
    "build_dataset",
]

GENERATOR_NAME = "callibench.synth"
GENERATOR_VERSION = "2.0"
GENERATOR = f"{GENERATOR_NAME} {GENERATOR_VERSION}"
DATASET_LABEL = "CalliTraj-synth"


def dataset_version(n: int, seed: int, world_gap: str = DEFAULT_WORLD_GAP) -> str:
    """The root's dataset version, e.g. ``callitraj-synth-n1000-seed0-v2.0`` (other world-gap
    settings append ``-gap-<name>``)."""
    base = f"callitraj-synth-n{n}-seed{seed}-v{GENERATOR_VERSION}"
    return base if world_gap == DEFAULT_WORLD_GAP else f"{base}-gap-{world_gap}"


@dataclass(frozen=True)
class SynthConfig:
    """Settings of a CalliTraj-synth build.

    Attributes:
        seed: master seed of the dataset.
        rate_hz: motion-capture rate of the trajectories, Hz (100-240 for real rigs).
        passes: simulate-and-compare depth/tip corrections before the final render.
        gain: step size of each correction (1 = a full Newton step on the calibration slope).
        world_gap: which sim-to-real gap sources the world has (:data:`.world.gap.WORLD_GAPS`).
        world_bristles, world_particles: resolution of the particle control brush (the
            ``none``, ``ink`` and ``measurement`` settings); the defaults are BrushParams'
            own, smaller values are for tests only.
        canvas: the character cell.
        max_strokes: characters with more strokes are not drawn into the dataset plan
            (keeps the per-character cost bounded).
    """

    seed: int = 0
    rate_hz: float = 120.0
    passes: int = 1
    gain: float = 0.8
    world_gap: str = DEFAULT_WORLD_GAP
    world_bristles: int = BrushParams().n_bristles
    world_particles: int = BrushParams().n_particles
    canvas: Canvas = DEFAULT_CANVAS
    max_strokes: int = 16

    def __post_init__(self) -> None:
        if not 100.0 <= self.rate_hz <= 240.0:
            raise ValueError(f"rate_hz must be a motion-capture rate in [100, 240] Hz, got {self.rate_hz}")
        if self.passes < 0:
            raise ValueError(f"passes must be >= 0, got {self.passes}")
        world_setup(self.world_gap)  # an unknown name fails here, naming the choices


@dataclass(frozen=True)
class SampleSpec:
    """One planned sample: index in the dataset, writer, character and id."""

    index: int
    calligrapher: str
    char: str

    @property
    def sample_id(self) -> str:
        return f"{self.calligrapher}-{self.index:05d}-{ord(self.char):05x}"

    def path(self, root: Path) -> Path:
        return Path(root) / "logs" / self.calligrapher / f"{self.sample_id}.mcap"


def candidate_characters(data: str | os.PathLike[str] | None = None, *, exclude_test: bool = True) -> list[str]:
    """Characters CalliTraj-synth draws from: the stroke data's GB2312 level-1 characters,
    sorted by code point, minus (``exclude_test``) every character of the built script test
    sets, so that synthetic training data never contains a test character.

    Raises FileNotFoundError when ``exclude_test`` is set and no test set is built: the
    pool, and so the dataset, would silently change once the sets appear.
    """
    from ..fontdata import test_characters
    from ..fontdata.sets import candidate_chars

    held_out = test_characters(data) if exclude_test else set()
    if exclude_test and not held_out:
        raise FileNotFoundError(
            "no script test sets are built, so CalliTraj-synth cannot keep their characters out; "
            "run `callibench data prepare` (it builds them), or pass --keep-test-chars"
        )
    return [c for c in candidate_chars(data) if c not in held_out]


def stroke_count(char: str, data: str | os.PathLike[str] | None = None) -> int:
    """Number of strokes of ``char`` in the stroke data."""
    from ..fontdata.strokes import stroke_outlines_mm

    return len(stroke_outlines_mm(char, DEFAULT_CANVAS, data)[1])


def plan_dataset(
    n: int,
    seed: int,
    chars: Sequence[str],
    writers: Sequence[CalligrapherStyle] = CALLIGRAPHERS,
    *,
    max_strokes: int | None = None,
    strokes_of: Callable[[str], int] | None = None,
) -> list[SampleSpec]:
    """The first ``n`` samples of the seed's plan.

    Characters are walked in a seeded shuffle of ``chars``; with ``max_strokes`` set,
    characters with more strokes (``strokes_of(char)``) are skipped. Each character is
    written twice, by two different calligraphers, so that styles can be compared on the
    same character: samples 2j and 2j+1 write the j-th character, and writer indices rotate
    so every writer gets about n / len(writers) samples. The plan for n is a prefix of the
    plan for any larger n.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if not chars:
        raise ValueError("no candidate characters; run `callibench data prepare` first")
    if len(writers) < 2:
        raise ValueError(f"plan_dataset needs at least 2 calligraphers (each character is written by two), got {len(writers)}")
    order = np.random.default_rng([seed, 0xC4A2]).permutation(len(chars))
    picked: list[str] = []
    for i in order:
        if len(picked) * 2 >= n:
            break
        c = chars[int(i)]
        if max_strokes is not None and strokes_of is not None and strokes_of(c) > max_strokes:
            continue
        picked.append(c)
    if not picked:
        raise ValueError(f"no candidate character has at most {max_strokes} strokes")
    C = len(writers)
    specs = []
    for i in range(n):
        j = i // 2
        w = (3 * j) % C if i % 2 == 0 else (3 * j + 1 + (j % (C - 1))) % C
        specs.append(SampleSpec(i, writers[w].name, picked[j % len(picked)]))
    return specs


def distance_to_polyline(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Euclidean distance (P,) mm from each point (P, 2) to the nearest point of the
    polyline (N, 2) (segments, not just vertices)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("ni,ni->n", ab, ab), 1e-18)
    ap = points[:, None, :] - a[None]
    u = np.clip(np.einsum("pni,ni->pn", ap, ab) / L2, 0.0, 1.0)
    near = a[None] + u[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - near, axis=-1).min(axis=1)


def _normal(h: np.ndarray) -> np.ndarray:
    return np.stack([-np.sin(h), np.cos(h)], axis=-1)


def measure_widths(plan: CharacterPlan, contours: np.ndarray, in_contact: np.ndarray, strokes: list[StrokeGeometry]) -> tuple[list[np.ndarray], list[np.ndarray], dict[str, np.ndarray]]:
    """Per stroke and node, the simulated footprint width across the motion (N_k,) mm and
    the footprint centroid's offset from the median across the motion (N_k, 2) mm, from a
    simulation's (T, 128, 2) contours; nodes no frame covered are interpolated along s.

    Also returns per-frame arrays for drawing frames in contact: "frame", "width", "target".
    """
    draw = (plan.phase == PHASE_DRAW) & in_contact & np.all(np.isfinite(contours[:, :, 0]), axis=1)
    frames = np.flatnonzero(draw)
    nrm = _normal(plan.heading[frames])
    c = contours[frames]
    proj = np.einsum("tpi,ti->tp", c, nrm)
    width = proj.max(axis=1) - proj.min(axis=1)
    cen = c.mean(axis=1)
    resid = np.einsum("ti,ti->t", plan.median_xy[frames] - cen, nrm)[:, None] * nrm
    widths, resids, targets = [], [], np.zeros(len(frames))
    for k, st in enumerate(strokes):
        sel = plan.stroke[frames] == k
        N = len(st.s)
        if not np.any(sel):
            widths.append(np.full(N, np.nan))
            resids.append(np.zeros((N, 2)))
            continue
        idx = np.clip(np.round(np.interp(plan.s_mm[frames[sel]], st.s, np.arange(N))).astype(int), 0, N - 1)
        targets[sel] = st.width[idx]
        cnt = np.bincount(idx, minlength=N)
        have = cnt > 0
        w = np.bincount(idx, weights=width[sel], minlength=N)
        rx = np.bincount(idx, weights=resid[sel, 0], minlength=N)
        ry = np.bincount(idx, weights=resid[sel, 1], minlength=N)
        w, rx, ry = (np.interp(st.s, st.s[have], a[have] / cnt[have]) for a in (w, rx, ry))
        # The footprint is several mm long, so per-node noise is smoothed over ~1 mm.
        widths.append(gaussian_filter1d(w, 4.0, mode="nearest"))
        resids.append(np.stack([gaussian_filter1d(rx, 4.0, mode="nearest"), gaussian_filter1d(ry, 4.0, mode="nearest")], -1))
    return widths, resids, {"frame": frames, "width": width, "target": targets}


def write_character(
    strokes: list[StrokeGeometry],
    habits: Habits,
    render: "WorldRender",
    calib: Calibration,
    *,
    rate_hz: float = 120.0,
    passes: int = 1,
    gain: float = 0.8,
    stroke_tilt: np.ndarray | None = None,
    stroke_azimuth: np.ndarray | None = None,
    ink: bool = True,
) -> tuple[CharacterPlan, "WorldSim", dict[str, Any]]:
    """Plan a character, correct depths and tip placement with ``passes`` simulate-and-compare
    passes on the world brush ``render`` runs, and run the final plan (ink when ``ink``).

    Returns (plan, final WorldSim, stats) with stats: "width_mae_mm", "width_rel_err" (mean
    |w_sim - w_target| / w_target over drawing frames in contact), "tip_median_mm" (mean
    distance of the tip from its stroke's median over drawing frames), "passes_width_mae_mm"
    (the width error after each simulation).
    """
    depths = [np.round(calib.depth_for_width(st.width), 6) for st in strokes]
    corr = [np.zeros((len(st.s), 2)) for st in strokes]
    history = []
    res = plan = None
    for p in range(passes + 1):
        plan = plan_character(strokes, habits, calib, depths, tip_corrections=corr, stroke_tilt=stroke_tilt,
                              stroke_azimuth=stroke_azimuth, rate_hz=rate_hz)
        last = p == passes
        res = render(plan, ink and last)
        w_sim, resid, per = measure_widths(plan, res.contours, res.in_contact, strokes)
        err = np.abs(per["width"] - per["target"])
        history.append(float(err.mean()) if len(err) else math.nan)
        if last:
            break
        for k, st in enumerate(strokes):
            if not np.all(np.isfinite(w_sim[k])):
                continue
            step = gain * (st.width - w_sim[k]) / calib.slope(depths[k])
            # Rounded to 1 nm so that last-bit differences between processes cannot carry over.
            depths[k] = np.round(np.clip(depths[k] + step, 0.15, MAX_DEPTH_MM), 6)
            corr[k] = np.round(np.clip(corr[k] + gain * resid[k], -3.0, 3.0), 6)
    assert plan is not None and res is not None
    draw = plan.stroke >= 0
    dev = []
    for k, st in enumerate(strokes):
        sel = plan.stroke == k
        if np.any(sel):
            tip = plan.trajectory.pos[sel, :2]
            dev.append(distance_to_polyline(tip, st.xy))
    dev_all = np.concatenate(dev) if dev else np.zeros(0)
    stats = {
        "width_mae_mm": history[-1],
        "width_rel_err": float(np.mean(err / np.maximum(per["target"], 1e-6))) if len(err) else math.nan,
        "passes_width_mae_mm": history,
        "tip_median_mm": float(dev_all.mean()) if len(dev_all) else 0.0,
        "tip_median_max_mm": float(dev_all.max()) if len(dev_all) else 0.0,
        "draw_frames": int(draw.sum()),
    }
    return plan, res, stats


@dataclass
class WorldSim:
    """What the builder needs from running one character through the world brush:
    (T, 128, 2) footprint contours (NaN off contact), (T,) contact flags, the deposited ink
    (H, W) on the supersampled canvas (None when not inked) and the per-frame ink load
    fraction (T,) (ones where the ink never runs dry)."""

    contours: np.ndarray
    in_contact: np.ndarray
    ink: np.ndarray | None
    load: np.ndarray | None = None


@dataclass
class WorldRender:
    """The world that writes one character: brush (the footprint brush, or the particle
    control's BrushParams), ink, and the supersampled canvas. Calling it runs a plan.

    Attributes:
        setup: the world-gap setting.
        brush: FootprintBrush (world) or BrushParams (control).
        ink_params: the calligrapher's ink load and stripes.
        canvas: the supersampled canvas the ink is deposited on.
        brush_seed: seed of the particle brush's geometry (control only).
    """

    setup: WorldSetup
    brush: FootprintBrush | BrushParams
    ink_params: InkParams
    canvas: Canvas
    brush_seed: int = 0

    def __call__(self, plan: CharacterPlan, ink: bool) -> WorldSim:
        tr = plan.trajectory
        if isinstance(self.brush, FootprintBrush):
            fp = footprints(tr, self.brush)
            contours, contact, tip_dir, centre = fp.contours, fp.in_contact, fp.tip_dir, fp.centre
            sim_ink = None
        else:
            from .world.particle import particle_windows

            contours, contact, sim_ink = particle_windows(
                tr, plan.phase != PHASE_AIR, self.brush, self.canvas, self.brush_seed, ink and not self.setup.world_ink)
            # Stripes of the world ink on particle footprints run along the planned motion.
            tip_dir, centre = plan.heading + np.pi, None
        if not ink:
            return WorldSim(contours, contact, None)
        if sim_ink is not None:
            return WorldSim(contours, contact, sim_ink)
        img, load = deposit(contours, contact, tip_dir, self.canvas, self.ink_params, load=self.setup.world_ink, centre=centre)
        return WorldSim(contours, contact, img, load)


def _stroke_jitter(style: CalligrapherStyle, habits: Habits, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Per-stroke tilt and lean azimuth (rad): the character's habit plus a third of the
    style's spread, so strokes of one character differ a little."""
    tilt = habits.tilt + math.radians(style.tilt_deg.sd / 3.0) * rng.standard_normal(n)
    az = habits.tilt_azimuth + math.radians(style.tilt_azimuth_deg.sd / 3.0) * rng.standard_normal(n)
    return np.clip(tilt, 0.0, math.radians(40.0)), az


def _calibration_for(style: CalligrapherStyle, brush: FootprintBrush | BrushParams, cfg: SynthConfig) -> Calibration:
    # One calibration per writer and brush at the writer's mean tilt; the lean offset is
    # rescaled per frame by tan(tilt) (Calibration.offset), so it need not be re-measured.
    return calibrate(brush, math.radians(style.tilt_deg.mean), 0, cfg.rate_hz)


@dataclass
class SynthLog:
    """One generated log: the Sample as written (recorded trajectory, scan, metadata), the
    true world trajectory (written on TRUE_POSE_TOPIC), and the build statistics."""

    sample: Sample
    true: Trajectory
    stats: dict[str, Any]

    def write(self, path: str | os.PathLike[str]) -> Path:
        """Write the log atomically (the true motion on TRUE_POSE_TOPIC)."""
        return write_v2_log(path, self.sample, self.true)


def world_for(style: CalligrapherStyle, cfg: SynthConfig) -> WorldRender:
    """The world brush, ink and supersampled canvas that write ``style``'s characters."""
    setup = world_setup(cfg.world_gap)
    hi = Canvas(cfg.canvas.size_mm, cfg.canvas.px * SUPERSAMPLE)
    ink_p = draw_ink_params(style.name, cfg.seed)
    if setup.footprint_brush:
        return WorldRender(setup, draw_footprint_brush(style.name, cfg.seed), ink_p, hi)
    from .world.particle import control_brush

    brush_seed = int(zlib.crc32(f"{cfg.seed}/{style.name}".encode()))
    return WorldRender(setup, control_brush(cfg.world_bristles, cfg.world_particles), ink_p, hi, brush_seed)


def synth_log(spec: SampleSpec, cfg: SynthConfig = SynthConfig(), data: str | os.PathLike[str] | None = None,
              *, font_char: Any = None) -> SynthLog:
    """Generate sample ``spec``: the true trajectory, the world scan, the recorded trajectory
    and the metadata.

    ``font_char`` may pass a preloaded FontCharacter (else it is loaded from the stroke data).
    Random draws: habits, stroke jitter and scan from rng [seed, index, 0x57] (as v1); the
    paper's fibre spread from [seed, index, 0x58]; the measurement from [seed, index, 0x59];
    so a sheet keeps its scan and paper whatever the world-gap setting.
    """
    from ..fontdata import load_character

    style = calligrapher(spec.calligrapher)
    fc = font_char if font_char is not None else load_character(spec.char, cfg.canvas, data)
    rng = np.random.default_rng([cfg.seed, spec.index, 0x57])
    habits = draw_habits(style, rng)
    strokes = centerline_strokes(fc.centerline, habits)
    tilt, az = _stroke_jitter(style, habits, len(strokes), rng)
    world = world_for(style, cfg)
    calib = _calibration_for(style, world.brush, cfg)
    plan, res, stats = write_character(
        strokes, habits, world, calib, rate_hz=cfg.rate_hz, passes=cfg.passes, gain=cfg.gain,
        stroke_tilt=tilt, stroke_azimuth=az,
    )
    assert res.ink is not None
    scan_p = draw_scan_params(rng)
    paper_p = draw_paper_params(np.random.default_rng([cfg.seed, spec.index, 0x58]), scan_p.fibre_angle)
    ink_hi = res.ink
    if world.setup.world_ink:
        ink_hi = diffuse_along_fibres(ink_hi, paper_p, world.canvas.mm_per_px)
    scan = render_scan(ink_hi, cfg.canvas, scan_p, rng)
    stats["iou"] = iou(np.asarray(scan, np.float32), np.asarray(fc.ink, np.float32))
    true = plan.trajectory
    true.contact = res.in_contact.copy()  # the world brush's own contact, as a sensor would see it
    if world.setup.measured:
        meas = draw_measurement_params(np.random.default_rng([cfg.seed, spec.index, 0x59]), cfg.canvas.size_mm)
    else:
        meas = exact_measurement(cfg.canvas.size_mm)
    recorded = record(true, meas, np.random.default_rng([cfg.seed, spec.index, 0x5A]))
    stats["recorded_true_mm"] = float(np.mean(np.linalg.norm(recorded.pos - true.pos, axis=1)))
    if res.load is not None:
        draw = true.contact
        stats["dry_frames"] = float(np.mean(res.load[draw] < 0.3)) if np.any(draw) else 0.0
    extra = {
        "dataset": DATASET_LABEL,
        "generator_version": GENERATOR_VERSION,
        "world_gap": world.setup.name,
        "seed": cfg.seed,
        "sample_index": spec.index,
        "rate_hz": cfg.rate_hz,
        "habits": habits.to_dict(),
        "segments": plan.segments,
        "air_peaks_mm": [round(float(x), 4) for x in plan.air_peaks_mm],
        "scan": scan_p.to_dict(),
        "ink": world.ink_params.to_dict() if world.setup.world_ink else None,
        "paper": paper_p.to_dict() if world.setup.world_ink else None,
        "measurement": meas.to_dict(),
        "true_pose_topic": TRUE_POSE_TOPIC,
        "world_brush_seed": world.brush_seed,
        "stats": {k: (round(v, 5) if isinstance(v, float) else v) for k, v in stats.items() if k != "passes_width_mae_mm"},
        "passes_width_mae_mm": [round(v, 5) for v in stats["passes_width_mae_mm"]],
    }
    meta = SampleMeta(
        sample_id=spec.sample_id,
        character=spec.char,
        script=style.script,
        calligrapher=style.name,
        synthetic=True,
        brush=world.brush.to_dict(),
        canvas=cfg.canvas,
        n_segments=plan.n_segments,
        generator=GENERATOR,
        extra=extra,
    )
    return SynthLog(Sample(trajectory=recorded, meta=meta, image=scan), true, stats)


def synth_sample(spec: SampleSpec, cfg: SynthConfig = SynthConfig(), data: str | os.PathLike[str] | None = None,
                 *, font_char: Any = None) -> tuple[Sample, dict[str, Any]]:
    """Generate sample ``spec`` (see :func:`synth_log`) -> (Sample with the recorded
    trajectory, stats); the true trajectory is in ``synth_log(...).true``."""
    log = synth_log(spec, cfg, data, font_char=font_char)
    return log.sample, log.stats


MANIFEST_NAME = "synth.json"
_GROWS = ("n", "dataset_version")


def _check_manifest(root: Path, manifest: dict[str, Any]) -> None:
    """Write root/synth.json, or check that an existing one describes the same build."""
    import json

    from ...atomic import atomic_write_text

    path = root / MANIFEST_NAME
    if path.is_file():
        old = json.loads(path.read_text("utf-8"))
        # n (and the version name that quotes it) may grow: a plan is a prefix of a larger one.
        diff = sorted(k for k in set(old) | set(manifest) if k not in _GROWS and old.get(k) != manifest.get(k))
        if diff:
            raise ValueError(
                f"{path}: this root was built with a different CalliTraj-synth configuration "
                f"(differs in {diff}); use a new --out, or the same settings to resume"
            )
        if int(manifest.get("n", 0)) <= int(old.get("n", 0)):
            return
    atomic_write_text(path, json.dumps(manifest, indent=1, sort_keys=True) + "\n")


def _is_done(path: Path) -> bool:
    """A log counts as written when it exists and its metadata reads as CalliTraj-synth
    (writes are atomic, so a file under the final name is complete)."""
    if not path.is_file():
        return False
    try:
        meta = read_meta(path)
    except (ValueError, OSError):
        return False
    return meta.synthetic and meta.generator == GENERATOR


def _work(args: tuple[SampleSpec, SynthConfig, str, str | None]) -> tuple[str, dict[str, Any]]:
    spec, cfg, root, data = args
    log = synth_log(spec, cfg, data)
    log.write(spec.path(Path(root)))
    return spec.sample_id, log.stats


def build_dataset(
    root: str | os.PathLike[str],
    n: int,
    cfg: SynthConfig = SynthConfig(),
    *,
    workers: int = 1,
    data: str | os.PathLike[str] | None = None,
    progress: bool = True,
    specs: Iterable[SampleSpec] | None = None,
    exclude_test: bool = True,
) -> dict[str, Any]:
    """Write the first ``n`` CalliTraj-synth samples under ``root/logs`` (skipping those
    already written), then index.csv and splits.json (seeded by ``cfg.seed``).

    ``root/synth.json`` records the configuration and the character pool (size and crc32);
    resuming into a root made with another configuration or pool raises ValueError rather
    than mixing two datasets. ``exclude_test`` keeps the script test sets' characters out
    (see :func:`candidate_characters`).

    Returns {"written": ids written now, "skipped": count, "stats": {id: stats}}.
    """
    from ..dataset import write_dataset_tables

    root = Path(root)
    manifest: dict[str, Any] = {
        "dataset": DATASET_LABEL,
        "generator": GENERATOR,
        "seed": cfg.seed,
        "rate_hz": cfg.rate_hz,
        "passes": cfg.passes,
        "gain": cfg.gain,
        "world_gap": cfg.world_gap,
        "world_brush": [cfg.world_bristles, cfg.world_particles],
        "max_strokes": cfg.max_strokes,
        "canvas": cfg.canvas.to_dict(),
    }
    if specs is None:
        pool = candidate_characters(data, exclude_test=exclude_test)
        manifest["pool"] = {"n": len(pool), "crc32": f"{zlib.crc32(''.join(pool).encode()):08x}", "exclude_test": exclude_test}
        specs = plan_dataset(n, cfg.seed, pool, max_strokes=cfg.max_strokes, strokes_of=lambda c: stroke_count(c, data))
    specs = list(specs)
    manifest["n"] = len(specs)
    manifest["dataset_version"] = dataset_version(len(specs), cfg.seed, cfg.world_gap)
    _check_manifest(root, manifest)
    todo = [s for s in specs if not _is_done(s.path(root))]
    stats: dict[str, Any] = {}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(specs), initial=len(specs) - len(todo), unit="char", desc=DATASET_LABEL)
    jobs = [(s, cfg, str(root), None if data is None else str(data)) for s in todo]
    if workers <= 1 or len(jobs) <= 1:
        for j in jobs:
            sid, st = _work(j)
            stats[sid] = st
            if bar:
                bar.update(1)
    else:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(workers) as pool:
            for sid, st in pool.imap_unordered(_work, jobs):
                stats[sid] = st
                if bar:
                    bar.update(1)
    if bar:
        bar.close()
    if specs:
        write_dataset_tables(root, seed=cfg.seed)
    return {"written": sorted(stats), "skipped": len(specs) - len(todo), "stats": stats}
