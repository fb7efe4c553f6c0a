"""Scans of the script test sets: each clean render put through the appearance treatment.

The evaluated script sets (``--split regular`` etc.) are *scans*: every clean image of a set
(``<data>/sets/<script>/<id>.png``, :mod:`.sets`) is passed through
:func:`callibench.data.fontdata.appearance.apply_appearance` with the default configuration
and its own seed (:func:`scan_seed`, from the sample id alone), and the result is stored as
``<data>/sets/<script>/scan/<id>.png`` (8-bit grey, dark ink on light paper). As with a real
scan, that one image is both the method's input and the reference ink: the treatment's affine
jitter moves a glyph by up to 2.6 px, so the clean render no longer lines up with it and is
not the reference. The clean renders stay readable as the ``<script>-clean`` splits.

The scans are synthetic images (a simulated ink-and-scan treatment of font renders) and are
labelled synthetic. They are derived data: :func:`ensure_scan_set` writes them on first use
(and again whenever the clean set, the appearance configuration or :data:`SCAN_FORMAT`
changes; ``scan/meta.json`` records what they were made from), into a temporary folder
renamed into place, so a concurrent reader never sees half a set.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zlib
from pathlib import Path

import numpy as np

from ...canvas import from_coverage, to_coverage
from ...hashing import files_hash
from .appearance import DEFAULT_APPEARANCE, apply_appearance

__all__ = ["SCAN_FORMAT", "SCAN_SUBDIR", "scan_seed", "ensure_scan_set", "load_scan_set"]

SCAN_FORMAT = 1  # bump when the scan recipe changes, so existing scans are remade
SCAN_SUBDIR = "scan"
_SEED_PREFIX = "callibench-scan:"


def scan_seed(sample_id: str) -> int:
    """The appearance seed of one image: CRC-32 of ``"callibench-scan:" + sample_id`` (0 <= seed < 2**32).

    It depends on the id alone, so a scan does not change when other images of the set do.
    """
    return zlib.crc32((_SEED_PREFIX + str(sample_id)).encode("utf-8"))


def _clean_files(set_dir: Path) -> list[tuple[str, Path]]:
    import pandas as pd

    index = set_dir / "index.csv"
    if not index.is_file():
        raise FileNotFoundError(f"no test-set index at {index}; run `callibench data prepare`")
    df = pd.read_csv(index, dtype={"char": str, "id": str, "file": str})
    for col in ("id", "file"):
        if col not in df.columns:
            raise ValueError(f"{index}: no {col!r} column; rebuild the set with `callibench data prepare`")
    return [(str(r.id), set_dir / str(r.file)) for r in df.itertuples(index=False)]


def _config(set_dir: Path, files: list[tuple[str, Path]]) -> dict:
    return {"format": SCAN_FORMAT, "appearance": DEFAULT_APPEARANCE.to_dict(),
            "seed_rule": f"crc32({_SEED_PREFIX!r} + id)",
            "clean_hash": files_hash([set_dir / "index.csv"] + [p for _, p in files], set_dir)}


def _is_current(scan_dir: Path, config: dict) -> bool:
    try:
        meta = json.loads((scan_dir / "meta.json").read_text("utf-8"))
    except (OSError, ValueError):
        return False
    return meta.get("config") == config and all((scan_dir / f).is_file() for f in meta.get("files", []))


def ensure_scan_set(set_dir: str | os.PathLike[str]) -> Path:
    """The scan folder of one clean set folder, written (or remade when stale) if needed.

    Args:
        set_dir: a built set folder, ``<data>/sets/<script>`` (holds ``index.csv`` and the PNGs).

    Returns:
        ``set_dir / "scan"``, holding ``<id>.png`` per image of the set and ``meta.json``.

    Raises:
        FileNotFoundError: the set has no ``index.csv`` or lacks one of its images.
        PermissionError: the scans are missing or stale and ``set_dir`` is not writable.
    """
    from PIL import Image

    set_dir = Path(set_dir)
    files = _clean_files(set_dir)
    missing = [str(p) for _, p in files if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"{set_dir}: {len(missing)} image(s) of index.csv missing, e.g. {missing[0]}; "
                                "rebuild the set with `callibench data prepare`")
    config = _config(set_dir, files)
    scan_dir = set_dir / SCAN_SUBDIR
    if _is_current(scan_dir, config):
        return scan_dir
    if not os.access(set_dir, os.W_OK):
        raise PermissionError(f"{set_dir} is not writable: the scans of this set cannot be written there; "
                              "copy the data directory somewhere writable (--data) or run `callibench data prepare`")
    tmp = Path(tempfile.mkdtemp(dir=set_dir, prefix=f".{SCAN_SUBDIR}.tmp-"))
    try:
        seeds: dict[str, int] = {}
        for sid, path in files:
            clean = to_coverage(np.asarray(Image.open(path).convert("L")))
            seeds[sid] = scan_seed(sid)
            scan = apply_appearance(clean.astype(np.float32), seeds[sid])
            Image.fromarray(from_coverage(scan), mode="L").save(tmp / f"{sid}.png", optimize=True)
        meta = {"config": config, "seeds": seeds, "synthetic": True,
                "note": "simulated scans (appearance treatment) of the clean renders: synthetic images",
                "files": [f"{sid}.png" for sid, _ in files]}
        (tmp / "meta.json").write_text(json.dumps(meta, ensure_ascii=False, indent=1), "utf-8")
        if scan_dir.exists():
            stale = Path(tempfile.mkdtemp(dir=set_dir, prefix=f".{SCAN_SUBDIR}.old-"))
            try:
                os.replace(scan_dir, stale / "s")
            except OSError:
                pass  # another process moved it first
            shutil.rmtree(stale, ignore_errors=True)
        try:
            os.replace(tmp, scan_dir)
        except OSError:  # another process put its (identical) scans in place first
            if not _is_current(scan_dir, config):
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return scan_dir


def load_scan_set(set_dir: str | os.PathLike[str]) -> list[tuple[str, np.ndarray]]:
    """The scans of one set folder as (id, image float32 (H, W) coverage, 1 = ink), in index order."""
    from PIL import Image

    scan_dir = ensure_scan_set(set_dir)
    return [(sid, to_coverage(np.asarray(Image.open(scan_dir / f"{sid}.png").convert("L"))))
            for sid, _ in _clean_files(Path(set_dir))]
