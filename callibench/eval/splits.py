"""Loading a split: the samples a method is evaluated on (:func:`load_split`).

* the CalliTraj splits of a dataset root (``train``, ``val``, ``test``, ``collected``);
  without a root, the built-in data (:func:`default_data_root`): a small CalliTraj-synth
  configuration (24 synthetic samples, seed 0) built on first use under the data dir
  (:func:`callibench.config.data_dir`), or the demo root where the synth generator is not
  installed;
* the font test sets ``regular``, ``running``, ``cursive``, ``clerical``: *scans* of the
  script sets (:mod:`callibench.data.fontdata.scans`: each clean render through the seeded
  appearance treatment; that scan is both the input and the reference ink; synthetic images,
  labelled so), and ``regular-clean`` etc.: the clean renders themselves
  (:mod:`callibench.data.fontdata.sets`, built by ``callibench data prepare``);
* a folder of the user's own PNG/JPEG images: any size, dark ink on light paper or the
  reverse (detected from the border and the majority class, recorded per row), cropped to
  the ink and fitted to the Canvas by the font sets' rule
  (:func:`callibench.data.fontdata.fit.fit_image`), scored against themselves.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..canvas import DEFAULT_CANVAS, Canvas
from ..config import data_dir
from ..errors import suggest
from ..hashing import files_hash
from ..methods import EvalSample

__all__ = [
    "FONT_CLEAN_SPLITS",
    "FONT_SCRIPTS",
    "FONT_SPLITS",
    "IMAGE_SUFFIXES",
    "SYNTH_DEFAULT_N",
    "SYNTH_DEFAULT_SEED",
    "SplitSource",
    "UnknownSplitError",
    "default_data_root",
    "demo_data_root",
    "synth_data_root",
    "load_split",
    "load_image_folder",
    "image_to_coverage",
]

SYNTH_DEFAULT_N = 24  # samples of the built-in CalliTraj-synth configuration
SYNTH_DEFAULT_SEED = 0
FONT_SCRIPTS: tuple[str, ...] = ("regular", "running", "cursive", "clerical")  # the scan sets
CLEAN_SUFFIX = "-clean"
FONT_CLEAN_SPLITS: tuple[str, ...] = tuple(s + CLEAN_SUFFIX for s in FONT_SCRIPTS)  # the clean renders
FONT_SPLITS: tuple[str, ...] = FONT_SCRIPTS + FONT_CLEAN_SPLITS
IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg")


class UnknownSplitError(ValueError):
    """No split of that name in the root, no font set and no folder (the message names the closest)."""

@dataclass
class SplitSource:
    """A split ready to evaluate: its ids and a loader (samples are read one at a time).

    Attributes:
        split: split name as given (a folder is recorded by its name, ``images:<name>``).
        dataset: dataset name ("callibench-demo", a root's folder name, "fonts", "images").
        synthetic: True for synthetic data (labelled CalliTraj-synth in tables).
        content_hash: 16-hex-digit hash of the split's files, recorded with every row.
        ids: sample ids in evaluation order.
        loader: sample id -> :class:`EvalSample`.
        root: the CalliTraj dataset root of a CalliTraj split (None for font sets and folders).
    """

    split: str
    dataset: str
    synthetic: bool
    content_hash: str
    ids: list[str]
    loader: Callable[[str], EvalSample]
    root: Path | None = None

    def __len__(self) -> int:
        return len(self.ids)

    def load(self, sample_id: str) -> EvalSample:
        return self.loader(sample_id)

    def __reduce__(self) -> tuple:
        # Worker processes (--workers) get how the split was loaded, not its loader closure, and
        # load it again (checked against the content hash) instead of receiving every sample.
        recipe = getattr(self, "recipe", None)
        if recipe is None:
            return (SplitSource, (self.split, self.dataset, self.synthetic, self.content_hash, self.ids, self.loader,
                                  self.root))
        return (_reload_split, (recipe, self.content_hash))


def _reload_split(recipe: tuple[str, str | None, Canvas], content_hash: str) -> SplitSource:
    src = load_split(*recipe)
    if src.content_hash != content_hash:
        raise ValueError(f"split {recipe[0]!r} changed on disk while it was being evaluated "
                         f"(content hash {content_hash}, now {src.content_hash}); rerun the evaluation")
    return src


def demo_data_root() -> Path:
    """The 15-log demo root (:mod:`callibench.data.demo`, synthetic): ``<data dir>/demo``, written on first use.

    Written to a temporary folder beside it and renamed into place, so that two processes
    starting at once never see a half-written root.
    """
    from ..data.demo import write_demo_root

    root = data_dir() / "demo"
    if (root / "splits.json").exists():
        return root
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".demo.", dir=root.parent))
    try:
        write_demo_root(tmp)
        try:
            os.rename(tmp, root)
        except OSError:  # another process won the race
            pass
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return root


def _synth_builder() -> Callable[[Path, int, int], Any] | None:
    """``build(root, n, seed)`` writing CalliTraj-synth samples, or None without :mod:`callibench.data.synth`."""
    try:
        from ..data.synth import SynthConfig, build_dataset
    except ImportError:
        return None

    def build(root: Path, n: int, seed: int) -> Any:
        return build_dataset(root, n, SynthConfig(seed=seed), workers=max(1, min(2, os.cpu_count() or 1)), progress=True)

    return build


def _synth_version() -> str:
    try:
        from ..data.synth import GENERATOR_VERSION
    except ImportError:
        return "0"
    return str(GENERATOR_VERSION)


def synth_data_root(n: int = SYNTH_DEFAULT_N, seed: int = SYNTH_DEFAULT_SEED,
                    builder: Callable[[Path, int, int], Any] | None = None) -> Path:
    """The small built-in CalliTraj-synth root (``n`` samples, ``seed``), cached under the data dir.

    ``<data dir>/callitraj-synth-n<n>-seed<seed>-v<generator version>``; built on first use into
    ``<name>.partial`` (resumable: an interrupted build continues where it stopped) under a
    file lock, then renamed into place. Every log is labelled synthetic by the generator.
    Raises RuntimeError when no builder is available.
    """
    import fcntl

    builder = builder or _synth_builder()
    if builder is None:
        raise RuntimeError("callibench.data.synth is not available to build the built-in CalliTraj-synth data")
    name = f"callitraj-synth-n{n}-seed{seed}-v{_synth_version()}"
    root = data_dir() / name
    if (root / "splits.json").exists():
        return root
    root.parent.mkdir(parents=True, exist_ok=True)
    with open(root.parent / f".{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # a second process waits, then finds the root built
        if not (root / "splits.json").exists():
            partial = root.parent / f"{name}.partial"
            print(f"building the built-in CalliTraj-synth data ({n} synthetic samples, seed {seed}) in {root}",
                  file=sys.stderr)
            builder(partial, n, seed)
            os.rename(partial, root)
    return root


def default_data_root() -> Path:
    """The built-in dataset root: the small CalliTraj-synth configuration (:func:`synth_data_root`,
    :data:`SYNTH_DEFAULT_N` samples) where :mod:`callibench.data.synth` is installed, else the
    demo root (:func:`demo_data_root`). Both are synthetic and labelled so in every row."""
    return synth_data_root() if _synth_builder() is not None else demo_data_root()


def _callitraj_split(root: Path, split: str) -> SplitSource:
    from ..data.dataset import CalliTrajDataset, load_splits

    splits = load_splits(root)["splits"]
    if split not in splits:
        hint = suggest(split, sorted(splits) + list(FONT_SPLITS))
        raise UnknownSplitError(
            f"unknown split {split!r}{hint} (splits of {root}: {', '.join(sorted(splits))}; font sets (scans): "
            f"{', '.join(FONT_SCRIPTS)}; their clean renders: {', '.join(FONT_CLEAN_SPLITS)}; "
            "or a folder of PNG/JPEG images)"
        )
    ds = CalliTrajDataset(root, split)
    gens = set(ds.index["generator"].astype(str))
    dataset = "callibench-demo" if gens and all(g.startswith("callibench.demo") for g in gens) else root.name
    synthetic = bool(len(ds.index)) and bool(ds.index["synthetic"].astype(bool).all())
    paths = {sid: root / p for sid, p in zip(ds.index["sample_id"], ds.index["path"])}
    ids = sorted(paths)

    def load(sid: str) -> EvalSample:
        s = ds.by_id(sid)
        img = None if s.image is None else np.asarray(s.image, dtype=np.float32)
        return EvalSample(sid, img, s.meta.canvas, s.trajectory,
                          {"character": s.meta.character, "script": s.meta.script, "calligrapher": s.meta.calligrapher})

    return SplitSource(split, dataset, synthetic, files_hash(paths.values(), root), ids, load, root)


def _font_split(split: str, data: str | os.PathLike | None, canvas: Canvas) -> SplitSource:
    """A script set: ``<script>`` = its scans, ``<script>-clean`` = its clean renders."""
    from ..data.fontdata.scans import SCAN_SUBDIR, scan_seed
    from ..data.fontdata.sets import load_script_set

    clean = split.endswith(CLEAN_SUFFIX)
    script = split[: -len(CLEAN_SUFFIX)] if clean else split
    # raises FileNotFoundError naming `callibench data prepare`; the scans are written on first use
    items = load_script_set(script, data, scan=not clean)
    d = data_dir(data) / "sets" / script
    by_id = {str(i): (ch, img) for i, ch, img in items}

    def load(sid: str) -> EvalSample:
        ch, img = by_id[sid]
        meta: dict[str, Any] = {"character": ch, "script": script}
        if not clean:
            meta["scan"] = {"treatment": "appearance", "seed": scan_seed(sid)}
        return EvalSample(sid, img.astype(np.float32), canvas, None, meta)

    if clean:
        # Clerical characters are synthesised from stroke outlines, not drawn by a font.
        return SplitSource(split, "fonts", script == "clerical", files_hash(d.glob("*.png"), d), sorted(by_id), load)
    sd = d / SCAN_SUBDIR  # simulated scans: synthetic images, whatever drew the clean render
    return SplitSource(split, "fonts", True, files_hash(sd.glob("*.png"), sd), sorted(by_id), load)


def image_to_coverage(gray: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
    """A grey image (h, w) of any dtype -> coverage float32 (h, w) in [0, 1] (1 = ink) and its polarity.

    Paper and ink are separated by Otsu's threshold. The paper is the class that fills at
    least 75% of a border frame (3% of the shorter side, at least 1 px); when the border is
    mixed, the majority class of the whole image is the paper. Coverage maps the median
    paper level to 0 and the median ink level to 1, so grey photographed paper reads as blank.

    Returns (coverage, {"polarity": "dark-on-light" | "light-on-dark", "polarity_rule":
    "border" | "majority", "light_border_fraction": float}).
    """
    from skimage.filters import threshold_otsu

    g = np.asarray(gray, dtype=np.float64)
    if g.ndim != 2 or g.size == 0:
        raise ValueError(f"expected a 2D grey image, got shape {g.shape}")
    if float(g.max() - g.min()) <= 0.0:
        raise ValueError("image is uniform: no ink to separate from the paper")
    thr = threshold_otsu(g)
    light = g > thr
    b = max(1, int(round(0.03 * min(g.shape))))
    border = np.concatenate([light[:b].ravel(), light[-b:].ravel(), light[:, :b].ravel(), light[:, -b:].ravel()])
    frac = float(border.mean())
    if frac >= 0.75 or frac <= 0.25:
        dark_ink, rule = frac >= 0.75, "border"
    else:
        dark_ink, rule = float(light.mean()) >= 0.5, "majority"
    paper_mask = light if dark_ink else ~light
    paper, ink = float(np.median(g[paper_mask])), float(np.median(g[~paper_mask]))
    cov = np.clip((g - paper) / (ink - paper), 0.0, 1.0).astype(np.float32)
    return cov, {"polarity": "dark-on-light" if dark_ink else "light-on-dark", "polarity_rule": rule,
                 "light_border_fraction": round(frac, 4)}


def load_image_folder(folder: str | os.PathLike, canvas: Canvas = DEFAULT_CANVAS) -> SplitSource:
    """A split of the PNG/JPEG images under ``folder`` (recursively); ids are relative paths.

    Each image is converted to coverage (:func:`image_to_coverage`, polarity recorded) and
    fitted to ``canvas`` by the font sets' rule (longer side of the ink box 85% of the cell,
    centred).
    """
    from PIL import Image

    from ..data.fontdata.fit import fit_image

    folder = Path(folder)
    files = sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise FileNotFoundError(f"{folder}: no PNG or JPEG images found")
    by_id = {p.relative_to(folder).as_posix(): p for p in files}

    def load(sid: str) -> EvalSample:
        p = by_id[sid]
        with Image.open(p) as im:
            im = im.convert("RGBA") if im.mode in ("LA", "PA", "P") else im
            if im.mode == "RGBA":  # transparent pixels are paper: composite on the image's own background
                arr = np.asarray(im, dtype=np.float64) / 255.0
                grey = arr[..., :3].mean(axis=-1) * arr[..., 3] + (1.0 - arr[..., 3])
            else:
                grey = np.asarray(im.convert("F"), dtype=np.float64)
        cov, info = image_to_coverage(grey)
        info["source_size"] = [int(cov.shape[0]), int(cov.shape[1])]
        return EvalSample(sid, fit_image(cov, canvas), canvas, None, info)

    return SplitSource(f"images:{folder.name}", "images", False, files_hash(files, folder), sorted(by_id), load)


def load_split(split: str, data: str | os.PathLike | None = None, canvas: Canvas = DEFAULT_CANVAS) -> SplitSource:
    """Resolve a split name (see the module docstring).

    ``split`` is an existing folder -> own images; a font script -> that font set's scans,
    ``<script>-clean`` -> its clean renders (``data`` is then the font data directory, default
    the callibench data dir); else a split of the
    CalliTraj root ``data`` (default: the built-in data).
    """
    p = Path(split)
    if p.is_dir():
        src = load_image_folder(p, canvas)
    elif split in FONT_SPLITS:
        src = _font_split(split, data, canvas)
    else:
        src = _callitraj_split(Path(data) if data is not None else default_data_root(), split)
    src.recipe = (str(p.resolve()) if p.is_dir() else split,  # type: ignore[attr-defined]
                  None if data is None else str(Path(data).resolve()), canvas)
    return src
