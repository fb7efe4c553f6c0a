"""Per-stroke training data for g_phi: CalliTraj-synth strokes (Stage II) and font strokes (Stage III).

Synth strokes. Each log of a split is cut into pen-down strokes
(:func:`callibench.trajectory.segment_strokes`), each widened by ``pad_frames`` frames on
both sides so the brush's descent and lift belong to the stroke. The stroke's input image is
the ink the particle simulator (:func:`callibench.sim.simulate_batch`, default brush, seed 0)
deposits for that stroke alone, on the 80 mm cell, area-resized to ``image_px``. Targets are
its M control poses and duration (:func:`.stroke.control_poses`). Results are cached per log
(``<cache>/synth/<sample_id>-<key>.npz``, key = hash of the log bytes, brush, simulator
version and these settings), so a rerun or a resumed run renders nothing twice.

Font strokes. hanzi-writer strokes of characters outside every script test set
(:func:`callibench.data.fontdata.test_characters`), split by character into a training pool
and a held-out pool (seeded, disjoint). The input image is the stroke's mask with the
appearance treatment (:func:`callibench.data.fontdata.apply_appearance`) minus its affine
jitter (which would move the ink off the centreline the loss matches); the Stage III targets
are the clean mask at the render resolution and the stroke median resampled by arc length.

Bad samples (no ink, fewer than 2 frames, non-finite poses, unreadable logs) are skipped and
counted by reason in :attr:`StrokeSet.skipped`; building never stops at one.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import cv2
import numpy as np

from callibench.canvas import DEFAULT_CANVAS, Canvas
from callibench.trajectory import SegmentationParams, Trajectory, resample_polyline, segment_strokes

from .stroke import M_CONTROL, StrokeDataError, control_poses

__all__ = [
    "MIN_INK_PX",
    "StrokeSet",
    "FontStrokeSet",
    "default_cache",
    "check_stroke_image",
    "resize_area",
    "stroke_trajectories",
    "build_synth_strokes",
    "planned_split_rows",
    "font_character_pools",
    "build_font_strokes",
    "no_jitter_appearance",
]

#: A stroke image with fewer pixels of coverage >= 0.5 than this counts as "no ink".
MIN_INK_PX = 4
CACHE_VERSION = 1


def default_cache() -> Path:
    """``$CALLIBENCH_CACHE`` or ``~/.cache/callibench`` / callimaster."""
    base = os.environ.get("CALLIBENCH_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "callibench")
    return Path(base) / "callimaster"


def resize_area(img: np.ndarray, px: int) -> np.ndarray:
    """Area-resize a coverage image (H, W) to (px, px), float32."""
    img = np.asarray(img, np.float32)
    if img.shape == (px, px):
        return img
    return cv2.resize(img, (px, px), interpolation=cv2.INTER_AREA)


def check_stroke_image(img: np.ndarray, where: str) -> np.ndarray:
    """Return a finite coverage image in [0, 1] or raise StrokeDataError ("no_ink", "bad_image")."""
    a = np.asarray(img, np.float32)
    if a.ndim != 2 or not np.all(np.isfinite(a)):
        raise StrokeDataError(where, "bad_image", f"stroke image must be a finite (H, W) array, got shape {a.shape}")
    if int((a >= 0.5).sum()) < MIN_INK_PX:
        raise StrokeDataError(where, "no_ink", f"stroke image has no ink (fewer than {MIN_INK_PX} px of coverage >= 0.5)")
    return np.clip(a, 0.0, 1.0)


@dataclass
class StrokeSet:
    """Stroke samples in memory.

    Attributes:
        keys: "sample_id/stroke_index" per stroke.
        images: (N, px, px) uint8 input images (coverage x 255).
        controls: (N, M, 7) control poses (mm, xyzw). durations: (N,) s.
        trajectories: the stroke trajectories (kept only when asked; for evaluation).
        skipped: reason -> count of strokes or logs left out.
        sources: data description (root, split, logs, hash) for checkpoints.
    """

    keys: list[str]
    images: np.ndarray
    controls: np.ndarray
    durations: np.ndarray
    trajectories: list[Trajectory] | None = None
    skipped: Counter = field(default_factory=Counter)
    sources: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.keys)


def stroke_trajectories(traj: Trajectory, pad_frames: int = 6, params: SegmentationParams = SegmentationParams()) -> list[tuple[int, int]]:
    """Pen-down segments of a character trajectory, each widened by ``pad_frames`` (clipped)."""
    out = []
    for a, b in segment_strokes(traj, params):
        out.append((max(0, a - pad_frames), min(len(traj), b + pad_frames)))
    return out


def _log_key(path: Path, settings: dict[str, Any]) -> str:
    h = hashlib.sha256(path.read_bytes())
    h.update(json.dumps(settings, sort_keys=True).encode())
    return h.hexdigest()[:16]


def _render_strokes(trajs: Sequence[Trajectory], canvas: Canvas, seed: int) -> list[np.ndarray]:
    from callibench.sim import BrushParams, simulate_batch

    return [r.ink for r in simulate_batch(list(trajs), BrushParams(), canvas, seed)]


def _plan_index(sample_id: str) -> int:
    """The plan index in a CalliTraj-synth id ``<calligrapher>-<index>-<char hex>`` (else a large number)."""
    parts = sample_id.rsplit("-", 2)
    return int(parts[1]) if len(parts) == 3 and parts[1].isdigit() else 10**9


def planned_split_rows(root: str | os.PathLike, split: str, n: int | None = None):
    """Rows (sample_id, path) of ``split`` of a CalliTraj-synth root, in plan order, for logs already written.

    With ``splits.json`` present these are its rows. While the root is still being built
    (``synth.json`` there, no tables yet), the split is computed exactly as the builder will:
    the seed's plan (:func:`callibench.data.synth.build.plan_dataset`) gives every sample's
    calligrapher, and :func:`callibench.data.dataset.make_splits` with the root's seed splits
    them; the character pool's crc32 is checked against ``synth.json`` first. ``n`` is the
    number of samples the build was asked for (read from ``synth.json`` when it records it).
    """
    import pandas as pd
    import zlib

    from callibench.data.dataset import SPLITS_NAME, load_splits, make_splits

    root = Path(root)
    if (root / SPLITS_NAME).exists():
        from callibench.data.dataset import load_index

        idx = load_index(root)
        ids = set(load_splits(root)["splits"].get(split, []))
        if not ids:
            raise ValueError(f"{root / SPLITS_NAME}: split {split!r} is empty or missing")
        rows = idx[idx["sample_id"].isin(ids)][["sample_id", "path"]]
    else:
        from callibench.data.synth.build import candidate_characters, plan_dataset, stroke_count

        man_file = root / "synth.json"
        if not man_file.is_file():
            raise FileNotFoundError(f"{root}: neither splits.json nor synth.json; build the root's tables with `callibench data index {root}`")
        man = json.loads(man_file.read_text("utf-8"))
        pool = candidate_characters()
        crc = f"{zlib.crc32(''.join(pool).encode()):08x}"
        if man.get("pool", {}).get("crc32") != crc:
            raise ValueError(f"{man_file}: field 'pool.crc32' is {man.get('pool', {}).get('crc32')!r}, this machine's pool gives {crc}; wait for the build to write splits.json")
        n_plan = man.get("n", n)
        if n_plan is None:
            raise ValueError(f"{man_file}: no field 'n' (samples planned); pass the build's --n")
        specs = plan_dataset(int(n_plan), int(man["seed"]), pool, max_strokes=man.get("max_strokes"), strokes_of=stroke_count)
        index = pd.DataFrame({"sample_id": [sp.sample_id for sp in specs], "calligrapher": [sp.calligrapher for sp in specs]})
        ids = set(make_splits(index, seed=int(man["seed"]))["splits"][split])
        rows = pd.DataFrame([(sp.sample_id, f"logs/{sp.calligrapher}/{sp.sample_id}.mcap") for sp in specs if sp.sample_id in ids],
                            columns=["sample_id", "path"])
        rows = rows[[(root / p).is_file() for p in rows["path"]]]
    order = sorted(range(len(rows)), key=lambda i: (_plan_index(rows.iloc[i]["sample_id"]), rows.iloc[i]["sample_id"]))
    return rows.iloc[order].reset_index(drop=True)


def build_synth_strokes(
    root: str | os.PathLike,
    split: str,
    *,
    image_px: int = 96,
    pad_frames: int = 6,
    max_logs: int | None = None,
    max_strokes: int | None = None,
    keep_trajectories: bool = False,
    planned_n: int | None = None,
    cache: str | os.PathLike | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> StrokeSet:
    """Every stroke of the first ``max_logs`` logs of ``split`` (plan order, :func:`planned_split_rows`),
    rendered and cached.

    Args:
        root: a CalliTraj dataset root; split: its split name ("train", "collected", ...).
        image_px: side of the stored input images, px.
        pad_frames: frames added before and after each pen-down segment.
        max_logs, max_strokes: caps (None = all).
        keep_trajectories: also keep each stroke's Trajectory (for evaluation).
        planned_n: the build's sample count, for a root still being built (see :func:`planned_split_rows`).
        cache: cache folder (default :func:`default_cache`).
    """
    from callibench.data.mcap_io import read_sample
    from callibench.sim import SIM_VERSION

    all_rows = planned_split_rows(root, split, planned_n)
    cache_dir = Path(cache or default_cache()) / "synth"
    cache_dir.mkdir(parents=True, exist_ok=True)
    settings = {"v": CACHE_VERSION, "px": image_px, "pad": pad_frames, "m": M_CONTROL, "sim": SIM_VERSION, "brush": "default", "seed": 0}
    rows = all_rows if max_logs is None else all_rows.iloc[:max_logs]
    keys: list[str] = []
    images, controls, durs, trajs = [], [], [], []
    skipped: Counter = Counter()
    digests = []
    it: Iterable = rows.itertuples()
    if progress:
        from tqdm import tqdm

        it = tqdm(list(it), desc=f"strokes {split}", unit="log")
    for row in it:
        path = Path(root) / row.path
        where = f"{path}"
        try:
            key = _log_key(path, settings)
            digests.append(key)
            cf = cache_dir / f"{row.sample_id}-{key}.npz"
            sample = read_sample(path) if (keep_trajectories or not cf.exists()) else None
        except (OSError, ValueError) as e:  # unreadable log / NaN pose: a named skip, never a crash
            skipped["unreadable_log"] += 1
            if log:
                log(f"skip {where}: {e}")
            continue
        segs = stroke_trajectories(sample.trajectory, pad_frames) if sample is not None else None
        if cf.exists():
            z = np.load(cf, allow_pickle=False)
            imgs, ctr, dd, idx = z["images"], z["controls"], z["durations"], z["stroke_index"].tolist()
            for reason, n in json.loads(str(z["skipped"])).items():
                skipped[reason] += n
        else:
            ok_tr, ok_idx, ctr_l, dd_l = [], [], [], []
            local: Counter = Counter()
            for k, (a, b) in enumerate(segs):
                tr = sample.trajectory.slice(a, b)
                try:
                    c, d = control_poses(tr, where=f"{where} stroke {k}")
                except StrokeDataError as e:
                    local[e.reason] += 1
                    continue
                ok_tr.append(tr)
                ok_idx.append(k)
                ctr_l.append(c)
                dd_l.append(d)
            inks = _render_strokes(ok_tr, DEFAULT_CANVAS, 0) if ok_tr else []
            keep, imgs_l = [], []
            for j, ink in enumerate(inks):
                try:
                    im = check_stroke_image(ink, f"{where} stroke {ok_idx[j]}")
                except StrokeDataError as e:
                    local[e.reason] += 1
                    continue
                keep.append(j)
                imgs_l.append(np.round(resize_area(im, image_px) * 255).astype(np.uint8))
            imgs = np.stack(imgs_l) if imgs_l else np.zeros((0, image_px, image_px), np.uint8)
            ctr = np.stack([ctr_l[j] for j in keep]) if keep else np.zeros((0, M_CONTROL, 7))
            dd = np.array([dd_l[j] for j in keep], np.float64)
            idx = [ok_idx[j] for j in keep]
            tmp = cf.with_suffix(".tmp.npz")
            np.savez_compressed(tmp, images=imgs, controls=ctr, durations=dd, stroke_index=np.array(idx, np.int64),
                                skipped=json.dumps(dict(local)))
            tmp.replace(cf)
            skipped.update(local)
        for j, k in enumerate(idx):
            keys.append(f"{row.sample_id}/{k}")
            images.append(imgs[j])
            controls.append(ctr[j])
            durs.append(dd[j])
            if keep_trajectories:
                a, b = segs[k]
                trajs.append(sample.trajectory.slice(a, b))
        if max_strokes is not None and len(keys) >= max_strokes:
            break
    if max_strokes is not None:
        keys, images, controls, durs = keys[:max_strokes], images[:max_strokes], controls[:max_strokes], durs[:max_strokes]
        trajs = trajs[:max_strokes]
    sources = {
        "dataset": "CalliTraj-synth (synthetic)",
        "root": str(root),
        "split": split,
        "tables": "splits.json" if (Path(root) / "splits.json").exists() else "planned (synth.json + make_splits)",
        "n_logs": len(digests),
        "first_ids": [r for r in rows["sample_id"].iloc[:3]],
        "n_strokes": len(keys),
        "logs_hash": hashlib.sha256("".join(digests).encode()).hexdigest()[:16],
        "settings": settings,
    }
    return StrokeSet(
        keys,
        np.stack(images) if images else np.zeros((0, image_px, image_px), np.uint8),
        np.stack(controls) if controls else np.zeros((0, M_CONTROL, 7)),
        np.asarray(durs, np.float64),
        trajs if keep_trajectories else None,
        skipped,
        sources,
    )


# --------------------------------------------------------------------------- font strokes

def no_jitter_appearance():
    """The appearance treatment's config without its affine jitter (see the module docstring)."""
    from callibench.data.fontdata import AppearanceConfig

    return AppearanceConfig(rotate_deg=0.0, scale_frac=0.0, shift_frac=0.0)


@dataclass
class FontStrokeSet:
    """Font stroke samples.

    Attributes:
        keys: "char/stroke_index" per stroke.
        images: (N, px, px) uint8 input images (appearance-treated mask).
        targets: (N, rpx, rpx) uint8 clean masks at the render resolution.
        targets_full: (N, 256, 256) uint8 clean masks on the default canvas, or None.
        medians: (N, n_mid, 2) median points resampled by arc length, mm.
        skipped, sources: as in :class:`StrokeSet`.
    """

    keys: list[str]
    images: np.ndarray
    targets: np.ndarray
    targets_full: np.ndarray | None
    medians: np.ndarray
    skipped: Counter = field(default_factory=Counter)
    sources: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.keys)


def font_character_pools(n_train: int, n_held: int, seed: int = 0, data: str | os.PathLike | None = None,
                         exclude: Iterable[str] = ()) -> tuple[list[str], list[str]]:
    """Disjoint (train, held-out) character lists from the stroke data minus every test character.

    Raises FileNotFoundError when no script test set is built (the test characters would be
    unknown, so they could leak into training)."""
    from callibench.data.fontdata import stroke_data_chars, test_characters

    test = test_characters(data)
    if not test:
        raise FileNotFoundError("no script test sets are built, so test characters cannot be kept out; run `callibench data prepare`")
    ex = set(exclude) | test
    pool = [c for c in stroke_data_chars(data) if c not in ex]
    order = np.random.default_rng(seed).permutation(len(pool))
    if n_train + n_held > len(pool):
        raise ValueError(f"asked for {n_train} + {n_held} characters, the non-test pool holds {len(pool)}")
    held = [pool[i] for i in order[:n_held]]
    train = [pool[i] for i in order[n_held : n_held + n_train]]
    return train, held


def build_font_strokes(
    chars: Sequence[str],
    *,
    image_px: int = 96,
    render_px: int = 128,
    n_mid: int = 32,
    seed: int = 0,
    keep_full: bool = False,
    max_strokes: int | None = None,
    data: str | os.PathLike | None = None,
    pool_name: str = "",
) -> FontStrokeSet:
    """Every stroke of ``chars``: inputs, clean targets and medians (see the module docstring)."""
    from callibench.data.fontdata import apply_appearance, load_character, test_characters

    test = test_characters(data)
    leak = sorted(set(chars) & test)
    if leak:
        raise ValueError(f"font stroke pool contains test characters {leak[:5]}; pick characters outside the script test sets")
    cfg = no_jitter_appearance()
    keys, imgs, tgts, fulls, meds = [], [], [], [], []
    skipped: Counter = Counter()
    for ci, ch in enumerate(chars):
        try:
            fc = load_character(ch, DEFAULT_CANVAS, data)
        except (KeyError, ValueError):
            skipped["unreadable_char"] += 1
            continue
        for k in range(len(fc.masks)):
            where = f"font {ch!r} stroke {k}"
            try:
                m = check_stroke_image(fc.masks[k], where)
                pts = np.asarray(fc.centerline.strokes[k], np.float64)
                if len(pts) < 2 or not np.all(np.isfinite(pts)):
                    raise StrokeDataError(where, "too_short", "median needs at least 2 finite points")
            except StrokeDataError as e:
                skipped[e.reason] += 1
                continue
            (mid,) = resample_polyline(pts, n_mid)
            treated = apply_appearance(m, seed=int(seed * 1_000_003 + ci * 101 + k), config=cfg)
            keys.append(f"{ch}/{k}")
            imgs.append(np.round(resize_area(treated, image_px) * 255).astype(np.uint8))
            tgts.append(np.round(resize_area(m, render_px) * 255).astype(np.uint8))
            if keep_full:
                fulls.append(np.round(m * 255).astype(np.uint8))
            meds.append(mid)
            if max_strokes is not None and len(keys) >= max_strokes:
                break
        if max_strokes is not None and len(keys) >= max_strokes:
            break
    sources = {
        "dataset": "hanzi-writer-data strokes (non-test characters)",
        "pool": pool_name,
        "n_chars": len(chars),
        "n_strokes": len(keys),
        "chars_hash": hashlib.sha256("".join(chars).encode()).hexdigest()[:16],
        "appearance": {"seed": seed, "affine_jitter": False},
    }
    return FontStrokeSet(
        keys,
        np.stack(imgs) if imgs else np.zeros((0, image_px, image_px), np.uint8),
        np.stack(tgts) if tgts else np.zeros((0, render_px, render_px), np.uint8),
        np.stack(fulls) if (keep_full and fulls) else None,
        np.stack(meds) if meds else np.zeros((0, n_mid, 2)),
        skipped,
        sources,
    )
