"""Run a method on a split under a protocol -> one result row per sample, in a JSONL file.

Splits (:func:`load_split`):

* the CalliTraj splits of a dataset root (``train``, ``val``, ``test``, ``collected``);
  without a root, the built-in data (:func:`default_data_root`): a small CalliTraj-synth
  configuration (24 synthetic samples, seed 0) built on first use under the data dir
  (``$CALLIBENCH_DATA`` or ``~/.cache/callibench``), or the demo root where the synth
  generator is not installed;
* the font test sets ``regular``, ``running``, ``cursive``, ``clerical``
  (:mod:`callibench.data.fontdata.sets`, built by ``callibench data prepare``);
* a folder of the user's own PNG/JPEG images: any size, dark ink on light paper or the
  reverse (detected from the border and the majority class, recorded per row), cropped to
  the ink and fitted to the Canvas by the font sets' rule
  (:func:`callibench.data.fontdata.fit.fit_image`), scored against themselves.

Rows (:func:`evaluate`): sample id, method and its version, whether it is a reference,
split, dataset and its content hash, the synthetic flag, protocol name, version, settings
and hash, seed, every image metric of the registry, trajectory metrics where the sample
has a recorded trajectory (all four for 6-DoF predictions; the three position metrics of
the converted trajectory for a Centerline under /s; orientation needs a predicted
orientation), metric versions, timings (s), a failure field and the path of the saved
prediction. Rows are appended one complete line at a time with flush + fsync; a rerun
skips the sample ids already present for the same (method, dataset, split, protocol,
calibration), and a half-written last line left by a crash is dropped with a warning and
redone.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import shutil
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from . import __version__
from .atomic import atomic_write, atomic_write_text
from .canvas import DEFAULT_CANVAS, Canvas
from .methods import check_prediction
from .protocols import Protocol, ProtocolS, brush_hash, calibration_hash, centerline_to_trajectory, load_calibration, render
from .trajectory import Centerline, Trajectory
from .hashing import files_hash, json_hash

__all__ = [
    "ROW_SCHEMA",
    "FONT_SCRIPTS",
    "IMAGE_SUFFIXES",
    "EvalSample",
    "SplitSource",
    "default_data_root",
    "demo_data_root",
    "synth_data_root",
    "check_results",
    "CONSISTENT_FIELDS",
    "refuse_other_settings",
    "load_split",
    "load_image_folder",
    "image_to_coverage",
    "parse_shard",
    "result_filename",
    "read_rows",
    "append_row",
    "save_prediction",
    "load_prediction",
    "PredictionDirMethod",
    "evaluate",
]

ROW_SCHEMA = 2
# Fields that every row of one run (all its shards) must share; check-results and the
# leaderboard refuse to mix rows that differ in any of them.
CONSISTENT_FIELDS: tuple[str, ...] = (
    "schema", "method_version", "output_kind", "is_reference", "dataset_hash", "synthetic", "protocol_version",
    "protocol_hash", "calibration_hash", "seed", "callibench_version", "metric_versions", "metric_suite_hash",
    "encoder_version", "brush_hash", "split_n", "split_ids_hash",
)
REQUIRED_FIELDS: dict[str, tuple[type, ...]] = {
    "schema": (int,), "sample_id": (str,), "method": (str,), "method_version": (str,), "output_kind": (str,),
    "is_reference": (bool,), "dataset": (str,), "dataset_hash": (str,), "synthetic": (bool,), "split": (str,),
    "protocol": (str,), "protocol_version": (str,), "protocol_settings": (dict,), "protocol_hash": (str,),
    "calibration": (str, type(None)), "calibration_hash": (str, type(None)), "seed": (int,),
    "callibench_version": (str,), "metric_versions": (dict,), "metric_suite_hash": (str,),
    "encoder_version": (str, type(None)), "brush_hash": (str, type(None)), "shard": (list,),
    "limit": (int, type(None)), "split_n": (int,), "split_ids_hash": (str,), "metrics": (dict,),
    "metric_errors": (dict,), "timings": (dict,), "failure": (dict, type(None)), "prediction": (str, type(None)),
    "sample_meta": (dict,),
}
SYNTH_DEFAULT_N = 24  # samples of the built-in CalliTraj-synth configuration
SYNTH_DEFAULT_SEED = 0
FONT_SCRIPTS: tuple[str, ...] = ("regular", "running", "cursive", "clerical")
IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg")
RUN_KEY = ("method", "dataset", "split", "protocol", "calibration")


@dataclass
class EvalSample:
    """One sample a method is evaluated on.

    Attributes:
        sample_id: unique within the split.
        image: float32 (H, W) coverage in [0, 1], 1 = ink: the method's input and the reference
            ink; None when the log has no scan (recorded as a failure).
        canvas: the Canvas of ``image``.
        trajectory: the recorded Trajectory (mm, s, xyzw) or None.
        meta: JSON-ready facts recorded with the row (character, script, polarity, ...).
    """

    sample_id: str
    image: np.ndarray | None
    canvas: Canvas
    trajectory: Trajectory | None = None
    meta: dict[str, Any] = field(default_factory=dict)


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
    """

    split: str
    dataset: str
    synthetic: bool
    content_hash: str
    ids: list[str]
    loader: Callable[[str], EvalSample]

    def __len__(self) -> int:
        return len(self.ids)

    def load(self, sample_id: str) -> EvalSample:
        return self.loader(sample_id)


def demo_data_root() -> Path:
    """The 15-log demo root (:mod:`callibench.data.demo`, synthetic): ``<data dir>/demo``, written on first use.

    Written to a temporary folder beside it and renamed into place, so that two processes
    starting at once never see a half-written root.
    """
    from .data.demo import write_demo_root
    from .data.fontdata.fetch import data_dir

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
        from .data.synth import SynthConfig, build_dataset
    except ImportError:
        return None

    def build(root: Path, n: int, seed: int) -> Any:
        return build_dataset(root, n, SynthConfig(seed=seed), workers=max(1, min(2, os.cpu_count() or 1)), progress=True)

    return build


def _synth_version() -> str:
    try:
        from .data.synth import GENERATOR_VERSION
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

    from .data.fontdata.fetch import data_dir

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
    from .data.dataset import CalliTrajDataset, load_splits

    splits = load_splits(root)["splits"]
    if split not in splits:
        import difflib

        names = sorted(splits) + list(FONT_SCRIPTS)
        close = difflib.get_close_matches(split, names, n=2, cutoff=0.5)
        hint = f"; did you mean {' or '.join(map(repr, close))}?" if close else ""
        raise ValueError(
            f"unknown split {split!r}{hint} (splits of {root}: {', '.join(sorted(splits))}; font sets: "
            f"{', '.join(FONT_SCRIPTS)}; or a folder of PNG/JPEG images)"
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

    return SplitSource(split, dataset, synthetic, files_hash(paths.values(), root), ids, load)


def _font_split(script: str, data: str | os.PathLike | None, canvas: Canvas) -> SplitSource:
    from .data.fontdata.fetch import data_dir
    from .data.fontdata.sets import load_script_set

    items = load_script_set(script, data)  # raises FileNotFoundError naming `callibench data prepare`
    d = data_dir(data) / "sets" / script
    by_id = {str(i): (ch, img) for i, ch, img in items}

    def load(sid: str) -> EvalSample:
        ch, img = by_id[sid]
        return EvalSample(sid, img.astype(np.float32), canvas, None, {"character": ch, "script": script})

    # Clerical characters are synthesised from stroke outlines, not drawn by a font.
    return SplitSource(script, "fonts", script == "clerical", files_hash(d.glob("*.png"), d), sorted(by_id), load)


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

    from .data.fontdata.fit import fit_image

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

    ``split`` is an existing folder -> own images; a font script -> that font set (``data``
    is then the font data directory, default the callibench data dir); else a split of the
    CalliTraj root ``data`` (default: the built-in data).
    """
    p = Path(split)
    if p.is_dir():
        return load_image_folder(p, canvas)
    if split in FONT_SCRIPTS:
        return _font_split(split, data, canvas)
    root = Path(data) if data is not None else default_data_root()
    return _callitraj_split(root, split)


# --------------------------------------------------------------------------- rows


def parse_shard(text: str) -> tuple[int, int]:
    """``"i/n"`` -> (i, n) with 0 <= i < n."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if not m or not 0 <= int(m.group(1)) < int(m.group(2)):
        raise ValueError(f"--shard must be i/n with 0 <= i < n (e.g. 0/4), got {text!r}")
    return int(m.group(1)), int(m.group(2))


def safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "x"


def result_filename(method: str, dataset: str, split: str, protocol: Protocol,
                    calibration: str | None, shard: tuple[int, int] = (0, 1)) -> str:
    """``<method>__<dataset>__<split>__<protocol>[__<calibration>][__shard-i-of-n].jsonl``."""
    parts = [method, dataset, split, protocol.name] + ([calibration] if calibration else [])
    if shard[1] > 1:
        parts.append(f"shard-{shard[0]}-of-{shard[1]}")
    return "__".join(safe_name(p) for p in parts) + ".jsonl"


def read_rows(path: str | os.PathLike, *, repair: bool = False) -> list[dict[str, Any]]:
    """The rows of a JSONL result file ([] when it does not exist).

    A last line without its newline (or not valid JSON) is a write cut short by a crash:
    it is dropped with a warning, and with ``repair`` the file is rewritten atomically
    without it. An invalid line elsewhere raises ValueError (the file was edited or corrupted).
    """
    p = Path(path)
    if not p.exists():
        return []
    data = p.read_bytes()
    lines = data.split(b"\n")
    tail = lines.pop()  # b"" when the file ends with a newline
    rows, good = [], []
    for k, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
            good.append(line)
        except json.JSONDecodeError:
            if k == len(lines) - 1 and not tail:
                tail = line  # a complete-looking last line that does not parse: same as cut short
                break
            raise ValueError(f"{p}: line {k + 1} is not valid JSON; the file is corrupted") from None
    if tail.strip():
        warnings.warn(f"{p}: dropping a truncated last line ({len(tail)} bytes) left by an interrupted run", stacklevel=2)
        if repair:
            atomic_write_text(p, "".join(g.decode() + "\n" for g in good))
    return rows


def append_row(path: str | os.PathLike, row: dict[str, Any]) -> None:
    """Append ``row`` as one complete JSON line, flushed and fsynced before returning."""
    line = (json.dumps(row, ensure_ascii=False, sort_keys=True, allow_nan=False) + "\n").encode()
    with open(path, "ab") as f:
        f.write(line)
        f.flush()
        os.fsync(f.fileno())


def save_prediction(path: str | os.PathLike, pred: Trajectory | Centerline, rendered: np.ndarray | None = None,
                    input_image: np.ndarray | None = None) -> None:
    """Save a prediction (and its render) as a compressed ``.npz``, atomically.

    Format (also the ``--predictions DIR`` input format): ``kind`` = "6dof" with ``t`` (T,) s,
    ``pos`` (T, 3) mm, ``quat`` (T, 4) xyzw and optionally ``contact`` (T,) bool; or
    ``kind`` = "centerline" with ``points`` (sum N_i, 2) mm, ``widths`` (sum N_i,) mm and
    ``offsets`` (K + 1,) int (stroke k is rows offsets[k]:offsets[k + 1]). ``render``:
    uint8 (H, W) coverage x 255 under the row's protocol, when given; ``input``: the method's
    input ink, uint8 (H, W) coverage x 255, when given (figures need no dataset).
    """
    arrays: dict[str, np.ndarray] = {}
    if isinstance(pred, Trajectory):
        arrays.update(kind=np.array("6dof"), t=pred.t, pos=pred.pos, quat=pred.quat)
        if pred.contact is not None:
            arrays["contact"] = pred.contact
    else:
        n = [len(s) for s in pred.strokes]
        arrays.update(
            kind=np.array("centerline"),
            points=np.vstack(pred.strokes) if n else np.zeros((0, 2)),
            widths=np.concatenate(pred.widths) if n else np.zeros(0),
            offsets=np.concatenate([[0], np.cumsum(n)]).astype(np.int64),
        )
    if rendered is not None:
        arrays["render"] = np.round(np.clip(rendered, 0.0, 1.0) * 255.0).astype(np.uint8)
    if input_image is not None:
        arrays["input"] = np.round(np.clip(input_image, 0.0, 1.0) * 255.0).astype(np.uint8)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    with atomic_write(path, "wb") as f:
        f.write(buf.getvalue())


def load_prediction(path: str | os.PathLike) -> Trajectory | Centerline:
    """Read a prediction saved by :func:`save_prediction` (ValueError when malformed)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            kind = str(z["kind"])
            if kind == "6dof":
                return Trajectory(z["t"], z["pos"], z["quat"], z["contact"] if "contact" in z else None)
            if kind == "centerline":
                pts, w, off = z["points"], z["widths"], z["offsets"]
                return Centerline([pts[a:b] for a, b in zip(off[:-1], off[1:])], [w[a:b] for a, b in zip(off[:-1], off[1:])])
    except (KeyError, OSError, EOFError) as e:
        raise ValueError(f"{path}: not a callibench prediction file ({type(e).__name__}: {e})") from None
    except Exception as e:  # zipfile / array shape errors of a damaged file
        if isinstance(e, ValueError):
            raise ValueError(f"{path}: malformed prediction: {e}") from None
        raise ValueError(f"{path}: not a callibench prediction file ({type(e).__name__}: {e})") from None
    raise ValueError(f"{path}: prediction kind {kind!r} is neither '6dof' nor 'centerline'")


class PredictionDirMethod:
    """Scores predictions made elsewhere: ``DIR/<sample id>.npz`` in the :func:`save_prediction`
    format (sample ids with characters outside ``[A-Za-z0-9._-]`` use ``_`` in file names).

    The output kind is read from the first file; a missing or malformed file fails that sample.
    """

    version = "1"
    uses_reference = False

    def __init__(self, folder: str | os.PathLike, name: str | None = None) -> None:
        self.folder = Path(folder)
        files = sorted(self.folder.glob("*.npz"))
        if not files:
            raise FileNotFoundError(f"{self.folder}: no .npz prediction files")
        self.name = name or f"predictions:{self.folder.name}"
        first = load_prediction(files[0])
        self.output = "6dof" if isinstance(first, Trajectory) else "centerline"

    def setup(self, device: str = "cpu") -> None:
        """Nothing to load."""

    def predict(self, image: np.ndarray, canvas: Canvas, *, sample_id: str) -> Trajectory | Centerline:
        """The stored prediction of ``sample_id``."""
        p = self.folder / f"{safe_name(sample_id)}.npz"
        if not p.exists():
            raise FileNotFoundError(f"{p}: no prediction for sample {sample_id!r}")
        return load_prediction(p)


# --------------------------------------------------------------------------- evaluation


def _finite_or_none(v: Any) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _metric_suite() -> tuple[list[Any], list[Any]]:
    from .metrics import metrics_of_kind

    return metrics_of_kind("image"), metrics_of_kind("trajectory")


def score_prediction(sample: EvalSample, pred: Any, rendered: np.ndarray | None, output: str, protocol: Protocol,
           traj_for_metrics: Trajectory | None) -> tuple[dict[str, float | None], dict[str, str]]:
    image_specs, traj_specs = _metric_suite()
    values: dict[str, float | None] = {s.name: None for s in image_specs + traj_specs}
    errors: dict[str, str] = {}
    if rendered is not None and sample.image is not None:
        for s in image_specs:
            try:
                values[s.name] = _finite_or_none(s(rendered, sample.image))
            except Exception as e:  # one metric failing must not lose the others
                errors[s.name] = f"{type(e).__name__}: {e}"
    if sample.trajectory is not None and traj_for_metrics is not None:
        # A Centerline's converted trajectory has the protocol's fixed vertical brush: score
        # its positions only, so orientation MAE stays null instead of scoring the protocol.
        p = traj_for_metrics if output == "6dof" else traj_for_metrics.pos
        for s in traj_specs:
            try:
                values[s.name] = _finite_or_none(s(p, sample.trajectory))
            except Exception as e:
                errors[s.name] = f"{type(e).__name__}: {e}"
    return values, errors


def ids_hash(ids: Iterable[str]) -> str:
    """16-hex-digit hash of a set of sample ids (sorted, order-free): a run's coverage check."""
    return json_hash(sorted(ids))


def _encoder_version() -> str | None:
    """Version of the Enc metric's encoder where the metric registry has one, else None."""
    from .metrics import METRICS

    spec = METRICS.get("enc")
    if spec is None:
        return None
    return str(getattr(spec, "encoder_version", None) or spec.version)


def _run_key(row: dict[str, Any]) -> tuple:
    return tuple(row.get(k) for k in RUN_KEY)


def evaluate(
    method: Any,
    source: SplitSource,
    protocol: Protocol,
    out: str | os.PathLike,
    *,
    predictions_dir: str | os.PathLike | None = None,
    seed: int = 0,
    limit: int | None = None,
    shard: tuple[int, int] = (0, 1),
    device: str = "cpu",
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Evaluate ``method`` on ``source`` under ``protocol``, appending rows to the JSONL ``out``.

    Args:
        method: a registered method instance (see :mod:`callibench.methods`).
        source: the split (:func:`load_split`).
        protocol: :class:`~callibench.protocols.ProtocolM` or :class:`~callibench.protocols.ProtocolS`.
        out: JSONL results file (created with its folder); rows already present for the same
            run key are kept and their samples skipped.
        predictions_dir: folder of per-sample ``.npz`` predictions (default ``<out>.predictions``
            beside ``out``).
        seed: simulator seed (the brush's root sampling) of /s renders.
        limit: evaluate only the first ``limit`` sample ids of the split (before sharding).
        shard: (i, n): evaluate the ids at positions i, i + n, ... of the (limited) list.
        device: passed to ``method.setup``.
        progress: show a tqdm bar.

    Returns:
        Every row of this run key in ``out`` after the run (old and new), in file order.

    Raises:
        ValueError: a 6-DoF method under /m (scored under /s only), or a bad shard.
        ResultsBusyError: another process is writing ``out`` (:func:`callibench.atomic.run_lock`).
    """
    from tqdm import tqdm

    from .atomic import run_lock

    if not protocol.accepts(method.output):
        raise ValueError(f"method {method.name!r} outputs {method.output!r}: it is scored under protocol /s only")
    i, n = shard
    if not 0 <= i < n:
        raise ValueError(f"shard must satisfy 0 <= i < n, got {i}/{n}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    pred_dir = Path(predictions_dir) if predictions_dir is not None else out.with_suffix(".predictions")
    ids = (source.ids[:limit] if limit is not None else list(source.ids))[i::n]
    uses_ref = bool(getattr(method, "uses_reference", False))
    calibration_name = protocol.calibration if isinstance(protocol, ProtocolS) and method.output == "centerline" else None
    calibration = load_calibration(protocol.calibration, protocol.brush) if calibration_name else None
    base = row_base(method, source, protocol, calibration_name=calibration_name, calibration=calibration,
                    seed=seed, shard=(i, n), limit=limit)
    key = _run_key(base)
    with run_lock(pred_dir, out):
        existing = read_rows(out, repair=True)
        refuse_other_settings(out, existing, base)
        done = {r["sample_id"] for r in existing if _run_key(r) == key}
        todo = [s for s in ids if s not in done]
        if hasattr(method, "setup") and todo:
            method.setup(device)
        for sid in tqdm(todo, desc=f"{method.name} /{protocol.name} {source.split}", disable=not progress, unit="sample"):
            row = dict(base, sample_id=sid)
            row.update(_evaluate_one(method, source, sid, protocol, calibration, uses_ref, seed, pred_dir, out.parent))
            append_row(out, row)
    return [r for r in read_rows(out) if _run_key(r) == key]


def refuse_other_settings(out: Path, existing: Sequence[dict[str, Any]], base: dict[str, Any]) -> None:
    """A results file holds one run: rows of other settings (e.g. made by an older simulator
    or protocol version) would make the file unreadable as one leaderboard line, so resuming
    into it is refused with the fields that differ."""
    fields = RUN_KEY + CONSISTENT_FIELDS
    stale = next((r for r in existing if any(r.get(k) != base.get(k) for k in fields)), None)
    if stale is None:
        return
    diff = [f"{k} {stale.get(k)!r} -> {base.get(k)!r}" for k in fields if stale.get(k) != base.get(k)]
    raise ValueError(
        f"{out} holds rows of another run ({'; '.join(diff)}): they cannot be resumed or mixed with this one. "
        f"Write to another --out, or remove {out.name} and its .predictions folder to redo the run"
    )


def row_base(method: Any, source: "SplitSource", protocol: Any, *, calibration_name: str | None, calibration: Any,
             seed: int, shard: tuple[int, int] = (0, 1), limit: int | None = None,
             covered_ids: Sequence[str] | None = None) -> dict[str, Any]:
    """The fields every row of one run shares: identity, versions and hashes.

    ``protocol`` is a /m or /s protocol, or any object with ``name``, ``version``, ``to_dict()``,
    ``settings_hash()`` and (where a brush renders) ``brush``; the robot replay passes its own.
    ``covered_ids`` are the ids the run is meant to cover (default: the whole split), recorded as
    ``split_n`` and ``split_ids_hash`` for the coverage check.
    """
    from .metrics import METRICS

    ids = list(source.ids) if covered_ids is None else list(covered_ids)
    metric_versions = {k: s.version for k, s in METRICS.items()}
    brush = getattr(protocol, "brush", None)
    return {
        "schema": ROW_SCHEMA,
        "method": method.name,
        "method_version": str(method.version),
        "output_kind": method.output,
        "is_reference": bool(getattr(method, "uses_reference", False)),
        "dataset": source.dataset,
        "dataset_hash": source.content_hash,
        "synthetic": source.synthetic,
        "split": source.split,
        "protocol": protocol.name,
        "protocol_version": protocol.version,
        "protocol_settings": protocol.to_dict(),
        "protocol_hash": protocol.settings_hash(),
        "calibration": calibration_name,
        "calibration_hash": calibration_hash(calibration) if calibration is not None else None,
        "seed": int(seed),
        "callibench_version": __version__,
        "metric_versions": metric_versions,
        "metric_suite_hash": json_hash(metric_versions),
        "encoder_version": _encoder_version(),
        "brush_hash": brush_hash(brush) if brush is not None else None,
        "shard": [int(shard[0]), int(shard[1])],
        "limit": None if limit is None else int(limit),
        "split_n": len(ids),
        "split_ids_hash": ids_hash(ids),
    }


class StageFailure(Exception):
    """A sample failed at ``stage`` ("load" or "predict") with ``error``; ``sample_meta`` is what
    was known of the sample by then (empty if it could not be loaded)."""

    def __init__(self, stage: str, error: BaseException, sample_meta: dict[str, Any]) -> None:
        super().__init__(f"{stage}: {type(error).__name__}: {error}")
        self.stage, self.error, self.sample_meta = stage, error, sample_meta


def load_and_predict(method: Any, source: "SplitSource", sid: str, uses_ref: bool,
                     timings: dict[str, Any]) -> tuple["EvalSample", Any]:
    """Load sample ``sid`` and run the method on its ink; the shared first half of every row.

    Sets ``timings["predict_s"]`` (s). A reference method gets ``reference=sample``. Raises
    :class:`StageFailure` for a sample without ink, a method that raises, or a prediction
    that :func:`~callibench.methods.check_prediction` rejects.
    """
    try:
        sample = source.load(sid)
        if sample.image is None:
            raise ValueError("the sample has no ink image to predict from")
    except Exception as e:
        raise StageFailure("load", e, {}) from e
    try:
        t0 = time.perf_counter()
        kw = {"reference": sample} if uses_ref else {}
        pred = method.predict(sample.image, sample.canvas, sample_id=sid, **kw)
        timings["predict_s"] = time.perf_counter() - t0
        check_prediction(pred, method.output)
    except Exception as e:
        raise StageFailure("predict", e, sample.meta) from e
    return sample, pred


def _evaluate_one(method: Any, source: SplitSource, sid: str, protocol: Protocol, calibration: Any,
                  uses_ref: bool, seed: int, pred_dir: Path, base_dir: Path) -> dict[str, Any]:
    timings = {"predict_s": None, "render_s": None, "metrics_s": None}
    failure = None
    pred = rendered = traj_for_metrics = None
    sample_meta: dict[str, Any] = {}
    prediction_file = None
    try:
        sample, pred = load_and_predict(method, source, sid, uses_ref, timings)
    except StageFailure as f:
        return failed_result(timings, f.stage, f.error, f.sample_meta)
    sample_meta = sample.meta
    try:
        t0 = time.perf_counter()
        rendered = render(pred, protocol, sample.canvas, seed=seed, calibration=calibration)
        if isinstance(protocol, ProtocolS):
            traj_for_metrics = pred if isinstance(pred, Trajectory) else centerline_to_trajectory(pred, protocol, calibration)
        timings["render_s"] = time.perf_counter() - t0
    except Exception as e:
        failure = {"stage": "render", "error": f"{type(e).__name__}: {e}"}
    try:
        pred_dir.mkdir(parents=True, exist_ok=True)
        pf = pred_dir / f"{safe_name(sid)}.npz"
        save_prediction(pf, pred, rendered, sample.image)
        prediction_file = os.path.relpath(pf, base_dir)
    except Exception as e:  # a prediction that cannot be saved is still scored
        failure = failure or {"stage": "save", "error": f"{type(e).__name__}: {e}"}
    t0 = time.perf_counter()
    metrics, metric_errors = score_prediction(sample, pred, rendered, method.output, protocol, traj_for_metrics)
    timings["metrics_s"] = time.perf_counter() - t0
    return {"metrics": metrics, "metric_errors": metric_errors, "timings": timings, "failure": failure,
            "prediction": prediction_file, "sample_meta": sample_meta}


def failed_result(timings: dict[str, Any], stage: str, e: BaseException, sample_meta: dict[str, Any]) -> dict[str, Any]:
    image_specs, traj_specs = _metric_suite()
    return {"metrics": {s.name: None for s in image_specs + traj_specs}, "metric_errors": {}, "timings": timings,
            "failure": {"stage": stage, "error": f"{type(e).__name__}: {e}"}, "prediction": None,
            "sample_meta": sample_meta}


def summarize_rows(rows: Sequence[dict[str, Any]]) -> str:
    """A short plain-text summary of rows: count, failures and each metric's mean."""
    from .metrics import METRICS

    n_fail = sum(1 for r in rows if r.get("failure"))
    lines = [f"{len(rows)} samples, {n_fail} failed"]
    for name, spec in METRICS.items():
        vals = [r["metrics"][name] for r in rows if r.get("metrics", {}).get(name) is not None]
        if vals:
            arrow = "↑" if spec.higher_is_better else "↓"
            unit = f" {spec.unit}" if spec.unit else ""
            lines.append(f"  {name:16s}{arrow} {np.mean(vals):10.4f}{unit}  (n={len(vals)})")
    return "\n".join(lines)


def load_saved_prediction(path: str | os.PathLike) -> tuple[Trajectory | Centerline, np.ndarray | None, np.ndarray | None]:
    """A saved prediction with its images: (prediction, render, input), the images float32
    (H, W) coverage in [0, 1] or None where the file has none. ValueError when malformed."""
    pred = load_prediction(path)
    with np.load(path, allow_pickle=False) as z:
        imgs = [z[k].astype(np.float32) / 255.0 if k in z else None for k in ("render", "input")]
    return pred, imgs[0], imgs[1]


def check_results(paths: Sequence[str | os.PathLike]) -> tuple[list[str], dict[str, Any]]:
    """Check result files (one run, or several runs, or the shards of a run).

    Checks: every line parses (a truncated last line is a problem too); every row has the
    fields of :data:`REQUIRED_FIELDS` with their types and ``schema == ROW_SCHEMA``; metric
    values are finite numbers or null and named in ``metric_versions``; a failure is
    ``{stage, error}``; the saved prediction exists where a row names one; per run
    (method, dataset, split, protocol, calibration), merged over all files given: no sample
    twice, the fields of :data:`CONSISTENT_FIELDS` identical in every row, and the sample ids
    exactly those of the run (their count is ``split_n`` and their :func:`ids_hash` is
    ``split_ids_hash``), i.e. every shard present.

    Returns (problems, {"rows": int, "runs": {run label: {"n": int, "expected": int, "failed": int}}}).
    """
    problems: list[str] = []
    rows: list[tuple[Path, int, dict[str, Any]]] = []
    for p in map(Path, paths):
        if not p.exists():
            problems.append(f"{p}: no such file")
            continue
        lines = p.read_bytes().split(b"\n")
        if lines and lines[-1].strip():
            problems.append(f"{p}: the last line has no newline (a write cut short); rerun the evaluation to redo it")
        for k, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                r = json.loads(line)
            except json.JSONDecodeError as e:
                problems.append(f"{p}:{k + 1}: not valid JSON ({e.msg})")
                continue
            if not isinstance(r, dict):
                problems.append(f"{p}:{k + 1}: a row must be a JSON object, got {type(r).__name__}")
                continue
            rows.append((p, k + 1, r))
    runs: dict[tuple, list[tuple[Path, int, dict[str, Any]]]] = {}
    for p, ln, r in rows:
        where = f"{p}:{ln}"
        bad = False
        for f, types in REQUIRED_FIELDS.items():
            if f not in r:
                problems.append(f"{where}: missing field {f!r}")
                bad = True
            elif not isinstance(r[f], types) or (isinstance(r[f], bool) and bool not in types):
                problems.append(f"{where}: field {f!r} is {type(r[f]).__name__}, expected {'/'.join(t.__name__ for t in types)}")
                bad = True
        if bad:
            continue
        if r["schema"] != ROW_SCHEMA:
            problems.append(f"{where}: schema {r['schema']}, this callibench writes {ROW_SCHEMA}")
        for name, v in r["metrics"].items():
            if name not in r["metric_versions"]:
                problems.append(f"{where}: metric {name!r} has no entry in metric_versions")
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
                problems.append(f"{where}: metric {name!r} = {v!r} is neither a finite number nor null")
        fl = r["failure"]
        if fl is not None and not (isinstance(fl.get("stage"), str) and isinstance(fl.get("error"), str)):
            problems.append(f"{where}: failure must be null or {{'stage': str, 'error': str}}, got {fl!r}")
        if r["prediction"] is not None and not (p.parent / r["prediction"]).exists():
            problems.append(f"{where}: saved prediction {r['prediction']} is missing")
        runs.setdefault(_run_key(r), []).append((p, ln, r))
    summary: dict[str, Any] = {"rows": len(rows), "runs": {}}
    for key, items in sorted(runs.items(), key=lambda kv: tuple(str(x) for x in kv[0])):
        label = "/".join(str(x) for x in key if x is not None)
        seen: dict[str, str] = {}
        for p, ln, r in items:
            if r["sample_id"] in seen:
                problems.append(f"{label}: sample {r['sample_id']!r} twice ({seen[r['sample_id']]} and {p}:{ln})")
            else:
                seen[r["sample_id"]] = f"{p}:{ln}"
        for f in CONSISTENT_FIELDS:
            vals = {json.dumps(r[f], sort_keys=True) for _, _, r in items}
            if len(vals) > 1:
                problems.append(f"{label}: rows disagree on {f!r} ({', '.join(sorted(vals))}); they are not one run")
        first = items[0][2]
        expected = first["split_n"]
        if len(seen) != expected:
            shards = sorted({tuple(r["shard"]) for _, _, r in items})
            problems.append(f"{label}: {len(seen)} of {expected} samples present (shards given: "
                            f"{', '.join(f'{a}/{b}' for a, b in shards)}); the split is not fully covered")
        elif ids_hash(seen) != first["split_ids_hash"]:
            problems.append(f"{label}: the sample ids differ from those of the split (split_ids_hash mismatch)")
        summary["runs"][label] = {"n": len(seen), "expected": expected,
                                  "failed": sum(1 for _, _, r in items if r["failure"])}
    if not rows and not problems:
        problems.append("no result rows in " + ", ".join(map(str, paths)))
    return problems, summary
