"""A CalliTraj dataset root: logs, index table, calligrapher-disjoint splits.

Layout::

    ROOT/
      logs/<calligrapher>/<sample_id>.mcap
      index.csv        one row per log (built from the logs' metadata)
      splits.json      split name -> sample ids, and the calligraphers of each split

Splits are calligrapher-disjoint and seeded: the held-out ``collected`` split takes
min(100, 10% of the characters) image–trajectory pairs from calligraphers no other
split sees (as in the paper); ``train``/``val``/``test`` divide the remaining
calligraphers. Samples of the collected calligraphers beyond the collected count are
listed as ``unused`` so that no split leaks their style.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
import pandas as pd

from ..atomic import atomic_write_text
from ..trajectory import SegmentationParams, Trajectory, segment_strokes
from .bounds import DEFAULT_LIMITS, Limits
from .mcap_io import CallitrajFormatError, Sample, read_meta, read_sample

__all__ = [
    "INDEX_NAME",
    "SPLITS_NAME",
    "SPLIT_NAMES",
    "build_index",
    "make_splits",
    "write_dataset_tables",
    "load_index",
    "load_splits",
    "CalliTrajDataset",
    "StrokeView",
    "TorchTrajectoryDataset",
]

INDEX_NAME = "index.csv"
SPLITS_NAME = "splits.json"
SPLIT_NAMES = ("train", "val", "test", "collected")
SPLITS_VERSION = 1
INDEX_COLUMNS = [
    "sample_id", "path", "character", "script", "calligrapher", "synthetic",
    "n_segments", "generator", "profile_version",
]


def _log_paths(root: Path) -> list[Path]:
    logs = root / "logs"
    if not logs.is_dir():
        raise FileNotFoundError(f"{root}: no 'logs/' folder; a dataset root holds logs/<calligrapher>/<sample>.mcap")
    return sorted(logs.glob("*/*.mcap"))


def build_index(root: str | os.PathLike) -> pd.DataFrame:
    """Read the metadata of every log under ``root/logs`` -> index DataFrame (one row per log).

    Raises CallitrajFormatError on the first unreadable log (use ``validate_root`` to list all)
    and ValueError on duplicate sample ids.
    """
    root = Path(root)
    rows = []
    for p in _log_paths(root):
        m = read_meta(p)
        rows.append({
            "sample_id": m.sample_id,
            "path": p.relative_to(root).as_posix(),
            "character": m.character,
            "script": m.script,
            "calligrapher": m.calligrapher,
            "synthetic": m.synthetic,
            "n_segments": -1 if m.n_segments is None else m.n_segments,
            "generator": m.generator,
            "profile_version": m.profile_version,
        })
    df = pd.DataFrame(rows, columns=INDEX_COLUMNS)
    dup = df["sample_id"][df["sample_id"].duplicated()]
    if len(dup):
        raise ValueError(f"{root}: duplicate sample_id {dup.iloc[0]!r}; every log needs a unique sample id")
    return df


def make_splits(
    index: pd.DataFrame,
    *,
    seed: int = 0,
    collected_max: int = 100,
    collected_frac: float = 0.10,
    val_frac: float = 0.10,
    test_frac: float = 0.10,
) -> dict[str, Any]:
    """Seeded calligrapher-disjoint splits of an index.

    ``collected`` gets n_c = min(collected_max, round(collected_frac * n)) samples, drawn
    from calligraphers taken in seeded order until they hold at least n_c samples. Of the
    other calligraphers, whole writers go to ``test`` and then ``val`` until each holds at
    least its fraction of the samples, always leaving one writer or more for ``train``.

    Returns the splits.json object: {"version", "seed", "splits": {name: [ids]},
    "calligraphers": {name: [ids]}, "unused": [ids]}.
    """
    if len(index) == 0:
        raise ValueError("cannot split an empty index")
    rng = np.random.default_rng(seed)
    counts = index.groupby("calligrapher")["sample_id"].count()
    writers = sorted(counts.index)
    order = [writers[i] for i in rng.permutation(len(writers))]
    n = len(index)
    n_c = min(collected_max, int(round(collected_frac * n)))
    by_writer = {w: sorted(index.loc[index["calligrapher"] == w, "sample_id"]) for w in writers}

    groups: dict[str, list[str]] = {k: [] for k in SPLIT_NAMES}
    pos = 0
    if n_c > 0 and len(writers) >= 2:
        have = 0
        while pos < len(order) - 1 and have < n_c:
            groups["collected"].append(order[pos])
            have += counts[order[pos]]
            pos += 1
    rest = order[pos:]
    for name, frac in (("test", test_frac), ("val", val_frac)):
        have = 0
        while len(rest) > 1 and have < frac * n:  # keep at least one writer for train
            w = rest.pop(0)
            groups[name].append(w)
            have += counts[w]
    groups["train"] = rest

    splits: dict[str, list[str]] = {}
    unused: list[str] = []
    for name in SPLIT_NAMES:
        ids = [sid for w in groups[name] for sid in by_writer[w]]
        if name == "collected" and len(ids) > n_c:
            pick = set(rng.choice(len(ids), size=n_c, replace=False).tolist())
            unused = [s for i, s in enumerate(ids) if i not in pick]
            ids = [s for i, s in enumerate(ids) if i in pick]
        splits[name] = sorted(ids)
    return {
        "version": SPLITS_VERSION,
        "seed": seed,
        "splits": splits,
        "calligraphers": {k: sorted(v) for k, v in groups.items()},
        "unused": sorted(unused),
    }


def write_dataset_tables(root: str | os.PathLike, *, seed: int = 0, **split_kw: Any) -> tuple[pd.DataFrame, dict[str, Any]]:
    """(Re)build ``index.csv`` and ``splits.json`` for a root from its logs, atomically."""
    root = Path(root)
    index = build_index(root)
    splits = make_splits(index, seed=seed, **split_kw)
    atomic_write_text(root / INDEX_NAME, index.to_csv(index=False))
    atomic_write_text(root / SPLITS_NAME, json.dumps(splits, indent=1, ensure_ascii=False) + "\n")
    return index, splits


def load_index(root: str | os.PathLike) -> pd.DataFrame:
    """Read ``ROOT/index.csv`` (sample ids and characters as strings)."""
    p = Path(root) / INDEX_NAME
    if not p.exists():
        raise FileNotFoundError(f"{p}: missing; build it with `callibench data index {root}`")
    df = pd.read_csv(p, dtype={"sample_id": str, "character": str, "script": str, "calligrapher": str, "path": str, "generator": str}, keep_default_na=False)
    missing = [c for c in INDEX_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"{p}: missing columns {missing}; rebuild it with `callibench data index {root}`")
    return df


def load_splits(root: str | os.PathLike) -> dict[str, Any]:
    """Read and check ``ROOT/splits.json``."""
    p = Path(root) / SPLITS_NAME
    if not p.exists():
        raise FileNotFoundError(f"{p}: missing; build it with `callibench data index {root}`")
    try:
        s = json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not valid JSON ({e.msg} at line {e.lineno}); rebuild it with `callibench data index {root}`") from None
    if s.get("version") != SPLITS_VERSION or "splits" not in s:
        raise ValueError(f"{p}: field 'version' must be {SPLITS_VERSION} and 'splits' present; rebuild it with `callibench data index {root}`")
    return s


@dataclass
class StrokeView:
    """One pen-down stroke of a character log.

    Attributes:
        sample_id: the character's sample id.
        stroke_index: 0-based index in writing order.
        frames: [start, stop) frame indices in the character trajectory.
        trajectory: the stroke's frames.
    """

    sample_id: str
    stroke_index: int
    frames: tuple[int, int]
    trajectory: Trajectory


class CalliTrajDataset:
    """The samples of one split of a dataset root, read lazily.

    ``split=None`` or ``"all"`` gives every log in the index. Items are :class:`Sample`.
    """

    def __init__(self, root: str | os.PathLike, split: str | None = "train") -> None:
        self.root = Path(root)
        self.index = load_index(self.root)
        self.split = split or "all"
        if self.split != "all":
            splits = load_splits(self.root)["splits"]
            if self.split not in splits:
                raise ValueError(f"{self.root / SPLITS_NAME}: no split {self.split!r}; have {sorted(splits)} or 'all'")
            ids = set(splits[self.split])
            self.index = self.index[self.index["sample_id"].isin(ids)].reset_index(drop=True)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> Sample:
        if not -len(self) <= i < len(self):
            raise IndexError(f"sample {i} out of range for split {self.split!r} of {len(self)} samples")
        return read_sample(self.root / self.index.iloc[i]["path"])

    def __iter__(self) -> Iterator[Sample]:
        for i in range(len(self)):
            yield self[i]

    def by_id(self, sample_id: str) -> Sample:
        rows = self.index.index[self.index["sample_id"] == sample_id]
        if len(rows) == 0:
            raise KeyError(f"no sample {sample_id!r} in split {self.split!r} of {self.root}")
        return self[int(rows[0])]

    def characters(self) -> dict[str, list[str]]:
        """Per-character view: character -> sample ids (in index order)."""
        out: dict[str, list[str]] = {}
        for ch, sid in zip(self.index["character"], self.index["sample_id"]):
            out.setdefault(ch, []).append(sid)
        return out

    def strokes(self, params: SegmentationParams = SegmentationParams(), *, use_contact: bool = False) -> Iterator[StrokeView]:
        """Per-stroke view: every pen-down segment of every sample, in order."""
        for s in self:
            for k, (a, b) in enumerate(segment_strokes(s.trajectory, params, use_contact=use_contact)):
                yield StrokeView(s.meta.sample_id, k, (a, b), s.trajectory.slice(a, b))


class TorchTrajectoryDataset:
    """A ``torch.utils.data.Dataset``-compatible adapter: each item is a dict of tensors.

    Every trajectory is resampled to ``n_frames`` frames uniformly in time. Items:
    ``pos`` (n_frames, 3) float32 mm, ``quat`` (n_frames, 4) float32 xyzw,
    ``t`` (n_frames,) float32 s, ``image`` (H, W) float32 (zeros where the log has no scan),
    ``has_image`` bool, ``sample_id`` str.
    """

    def __init__(self, dataset: CalliTrajDataset, n_frames: int = 384) -> None:
        self.dataset = dataset
        self.n_frames = n_frames

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> dict[str, Any]:
        import torch

        s = self.dataset[i]
        tr = s.trajectory.resample_time(n=self.n_frames) if len(s.trajectory) >= 2 else s.trajectory
        img = s.image if s.image is not None else s.meta.canvas.blank()
        return {
            "pos": torch.from_numpy(tr.pos.astype(np.float32)),
            "quat": torch.from_numpy(tr.quat.astype(np.float32)),
            "t": torch.from_numpy(tr.t.astype(np.float32)),
            "image": torch.from_numpy(np.ascontiguousarray(img, dtype=np.float32)),
            "has_image": s.image is not None,
            "sample_id": s.meta.sample_id,
        }


def validate_root(
    root: str | os.PathLike, *, limits: Limits = DEFAULT_LIMITS, warnings: list[tuple[str, str]] | None = None
) -> list[tuple[str, str]]:
    """Check every log of a root (full read: CRCs, schema, documented bounds) and its tables;
    returns (file, problem) pairs. Plausible but odd values go to ``warnings`` when given.

    Does not stop at the first bad file, whatever a file holds: an unexpected exception on one
    log is reported as that log's problem (named as a bug) and the next log is read.
    """
    root = Path(root)
    problems: list[tuple[str, str]] = []
    seen: dict[str, str] = {}
    try:
        paths = _log_paths(root)
    except FileNotFoundError as e:
        return [(str(root), str(e))]
    for p in paths:
        try:
            s = read_sample(p, limits=limits)
        except (CallitrajFormatError, ValueError, OSError) as e:
            problems.append((str(p), str(e)))
            continue
        except Exception as e:  # noqa: BLE001 - one log must not hide the others
            problems.append((str(p), f"unexpected {type(e).__name__} while reading ({e}); please report this as a bug"))
            continue
        if warnings is not None:
            warnings += [(str(p), w) for w in s.warnings]
        sid = s.meta.sample_id
        if sid in seen:
            problems.append((str(p), f"duplicate sample_id {sid!r} (also in {seen[sid]})"))
        seen[sid] = str(p)
        if p.parent.name != s.meta.calligrapher:
            problems.append((str(p), f"lies under logs/{p.parent.name}/ but its calligrapher is {s.meta.calligrapher!r}; move it to logs/{s.meta.calligrapher}/"))
    for name, loader in ((INDEX_NAME, load_index), (SPLITS_NAME, load_splits)):
        try:
            loader(root)
        except (FileNotFoundError, ValueError) as e:
            problems.append((str(root / name), str(e)))
    if not problems and (root / SPLITS_NAME).exists():
        problems += _check_splits(root, seen)
    return problems


def _check_splits(root: Path, ids: dict[str, str]) -> list[tuple[str, str]]:
    s = load_splits(root)
    out = []
    where = str(root / SPLITS_NAME)
    index = load_index(root)
    writer = dict(zip(index["sample_id"], index["calligrapher"]))
    owner: dict[str, str] = {}
    for name, members in s["splits"].items():
        for sid in members:
            if sid not in ids:
                out.append((where, f"split {name!r} lists {sid!r}, which no log has"))
                continue
            w = writer.get(sid, "")
            if owner.setdefault(w, name) != name:
                out.append((where, f"calligrapher {w!r} appears in splits {owner[w]!r} and {name!r}; splits must be calligrapher-disjoint"))
    return out
