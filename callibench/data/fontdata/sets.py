"""The script test sets: Regular, Running, Cursive (calligraphy fonts) and Clerical (synthetic).

Selection (deterministic, documented): candidates are the characters of the stroke data that
are in GB2312 level 1 (the 3,755 most used simplified characters), sorted by code point;
they are shuffled by ``numpy.random.default_rng([seed, crc32(script)])`` and walked in that
order. Each font of a script takes its share of the set (Running: half Long Cang, half Zhi
Mang Xing) from the walk; a character the font lacks, or that renders blank or as a tofu
box, is skipped and counted against that font, and the walk goes on.

Storage under ``<data>/sets/<script>/``: ``<id>.png`` (8-bit grey, dark ink on light paper),
``index.csv`` and ``index.json`` (one row per image), ``meta.json`` (configuration, skipped
counts per font), ``scan/`` (the scans of the images, :mod:`.scans`: what ``--split <script>``
evaluates; the clean renders are the ``<script>-clean`` splits). ``<data>/sets/index.csv`` / ``index.json`` join every script's index. A
set is written to a temporary folder and renamed into place.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...canvas import DEFAULT_CANVAS, Canvas, from_coverage, to_coverage
from .fetch import (
    HANZI_WRITER_DATA,
    LIU_JIAN_MAO_CAO,
    LONG_CANG,
    MA_SHAN_ZHENG,
    ZHI_MANG_XING,
    PackagePin,
    data_dir,
    ensure_package,
)
from .fit import FILL

__all__ = [
    "SetSource",
    "DEFAULT_SCRIPTS",
    "DEFAULT_SET_SIZE",
    "SET_FORMAT",
    "candidate_chars",
    "build_script_set",
    "build_default_sets",
    "load_script_set",
    "load_index",
    "test_characters",
]

DEFAULT_SET_SIZE = 200
SET_FORMAT = 1  # bump when rendering or selection changes, so existing sets are rebuilt


@dataclass(frozen=True)
class SetSource:
    """Where one share of a script set comes from.

    Attributes:
        kind: 'fontsource' (a pinned @fontsource package), 'file' (a user font file) or
            'clerical' (the synthetic clerical treatment of the stroke data).
        share: fraction of the set's characters taken from this source.
        pin: the package, for 'fontsource' (and the stroke data for 'clerical').
        path: the font file, for 'file'.
        licence: licence recorded in the index.
    """

    kind: str
    share: float
    pin: PackagePin | None = None
    path: str | None = None
    licence: str = ""

    @property
    def synthetic(self) -> bool:
        return self.kind == "clerical"


DEFAULT_SCRIPTS: dict[str, list[SetSource]] = {
    "Regular": [SetSource("fontsource", 1.0, MA_SHAN_ZHENG, licence=MA_SHAN_ZHENG.licence)],
    "Running": [
        SetSource("fontsource", 0.5, LONG_CANG, licence=LONG_CANG.licence),
        SetSource("fontsource", 0.5, ZHI_MANG_XING, licence=ZHI_MANG_XING.licence),
    ],
    "Cursive": [SetSource("fontsource", 1.0, LIU_JIAN_MAO_CAO, licence=LIU_JIAN_MAO_CAO.licence)],
    "Clerical": [SetSource("clerical", 1.0, HANZI_WRITER_DATA, licence=HANZI_WRITER_DATA.licence)],
}


def _is_gb2312_level1(ch: str) -> bool:
    try:
        b = ch.encode("gb2312")
    except UnicodeEncodeError:
        return False
    return len(b) == 2 and 0xB0 <= b[0] <= 0xD7


def candidate_chars(data: str | os.PathLike[str] | None = None) -> list[str]:
    """Stroke-data characters in GB2312 level 1, sorted by code point."""
    from .strokes import stroke_data_chars

    return [c for c in stroke_data_chars(data) if _is_gb2312_level1(c)]


def _script_dir(root: Path, script: str) -> Path:
    return root / "sets" / script.lower()


def _quotas(n: int, sources: list[SetSource]) -> list[int]:
    """Split n over sources by share; rounding remainders go to the first sources."""
    shares = np.array([s.share for s in sources], dtype=float)
    raw = n * shares / shares.sum()
    q = np.floor(raw).astype(int)
    for i in np.argsort(-(raw - q), kind="stable")[: n - int(q.sum())]:
        q[i] += 1
    return q.tolist()


def _source_key(src: SetSource) -> dict:
    return {"kind": src.kind, "share": src.share, "spec": src.pin.spec if src.pin else None,
            "path": str(Path(src.path).resolve()) if src.path else None,
            "size": os.path.getsize(src.path) if src.path else None}


def build_script_set(
    script: str,
    sources: list[SetSource] | None = None,
    *,
    n: int = DEFAULT_SET_SIZE,
    seed: int = 0,
    data: str | os.PathLike[str] | None = None,
    canvas: Canvas = DEFAULT_CANVAS,
    force: bool = False,
    progress: bool = True,
) -> dict:
    """Build (or keep, if already built with the same configuration) one script's test set.

    Returns its metadata: script, n, seed, sources, and ``skipped`` {font: {missing, blank,
    tofu}}, plus ``rebuilt`` (whether anything was written). Raises ValueError when the
    candidates run out before the set is full.
    """
    from PIL import Image
    from tqdm import tqdm
    import pandas as pd

    from .clerical import render_clerical
    from .glyphs import FontSource, check_glyph, render_glyph, render_notdef

    if sources is None:
        if script not in DEFAULT_SCRIPTS:
            raise ValueError(f"no default sources for script {script!r}; give a font with --font PATH --script {script}")
        sources = DEFAULT_SCRIPTS[script]
    root = data_dir(data)
    out_dir = _script_dir(root, script)
    config = {"format": SET_FORMAT, "script": script, "n": int(n), "seed": int(seed), "fill": FILL,
              "canvas": canvas.to_dict(), "sources": [_source_key(s) for s in sources]}
    meta_path = out_dir / "meta.json"
    if not force and meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text("utf-8"))
        except ValueError:
            meta = {}
        if meta.get("config") == config and all((out_dir / f).is_file() for f in meta.get("files", [])):
            from .scans import ensure_scan_set

            ensure_scan_set(out_dir)  # sets built before the scans existed get them here
            return {**meta, "rebuilt": False}

    cands = candidate_chars(data)
    rng = np.random.default_rng([int(seed), zlib.crc32(script.encode("utf-8"))])
    order = [cands[i] for i in rng.permutation(len(cands))]
    quotas = _quotas(n, sources)
    used: set[str] = set()
    rows: list[dict] = []
    images: list[np.ndarray] = []
    skipped: dict[str, dict[str, int]] = {}
    walk = iter(order)
    bar = tqdm(total=n, desc=f"set {script}", unit="char", disable=not progress)
    for src, quota in zip(sources, quotas):
        if src.kind == "fontsource":
            assert src.pin is not None
            pkg, _ = ensure_package(src.pin, data, verify=False)
            font = FontSource.from_fontsource(pkg)
            font_name, package = font.name, src.pin.spec
        elif src.kind == "file":
            assert src.path is not None
            font = FontSource.from_path(src.path)
            font_name, package = font.name, str(Path(src.path).name)
        elif src.kind == "clerical":
            font, font_name, package = None, "Make Me a Hanzi (synthetic clerical)", HANZI_WRITER_DATA.spec
        else:
            raise ValueError(f"unknown set source kind {src.kind!r}")
        notdef = render_notdef(font, canvas) if font is not None else None
        counts = skipped.setdefault(font_name, {"missing": 0, "blank": 0, "tofu": 0})
        got = 0
        while got < quota:
            ch = next(walk, None)
            if ch is None:
                raise ValueError(
                    f"{script}: ran out of candidate characters after {len(rows)} of {n}; "
                    f"{font_name} skipped {counts}; ask for fewer characters"
                )
            if ch in used:
                continue
            if font is None:
                image, in_cmap = render_clerical(ch, canvas, data=data), True
            else:
                in_cmap = font.has(ch)
                image = render_glyph(font, ch, canvas) if in_cmap else None
            status = check_glyph(image, notdef, in_cmap=in_cmap)
            if not status.ok:
                counts[status.status] += 1
                continue
            used.add(ch)
            k = len(rows)
            rows.append({
                "id": f"{script.lower()}-{k:04d}", "char": ch, "codepoint": f"U+{ord(ch):04X}",
                "script": script, "font": font_name, "package": package, "licence": src.licence,
                "synthetic": src.synthetic, "size_px": canvas.px, "size_mm": canvas.size_mm,
                "fill": FILL, "seed": int(seed), "file": f"{script.lower()}-{k:04d}.png",
            })
            images.append(image)
            got += 1
            bar.update(1)
    bar.close()

    root.joinpath("sets").mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=root / "sets", prefix=f".{script.lower()}.tmp-"))
    try:
        for row, image in zip(rows, images):
            Image.fromarray(from_coverage(image), mode="L").save(tmp / row["file"], optimize=True)
        df = pd.DataFrame(rows)
        df.to_csv(tmp / "index.csv", index=False)
        df.to_json(tmp / "index.json", orient="records", force_ascii=False, indent=1)
        meta = {"config": config, "script": script, "n": len(rows), "seed": int(seed),
                "synthetic": any(s.synthetic for s in sources), "skipped": skipped,
                "files": [r["file"] for r in rows] + ["index.csv", "index.json"]}
        (tmp / "meta.json").write_text(json.dumps(meta, ensure_ascii=False, indent=1), "utf-8")
        if out_dir.exists():
            stale = Path(tempfile.mkdtemp(dir=root / "sets", prefix=f".{script.lower()}.old-"))
            os.replace(out_dir, stale / "s")
            shutil.rmtree(stale, ignore_errors=True)
        os.replace(tmp, out_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    _write_joint_index(root)
    from .scans import ensure_scan_set

    ensure_scan_set(out_dir)  # the scans the evaluated split uses (derived, remade when stale)
    return {**meta, "rebuilt": True}


def _write_joint_index(root: Path) -> None:
    import pandas as pd

    frames = [pd.read_csv(p / "index.csv", dtype={"char": str})
              for p in sorted((root / "sets").iterdir()) if p.is_dir() and not p.name.startswith(".")
              and (p / "index.csv").is_file()]
    if not frames:
        return
    df = pd.concat(frames, ignore_index=True)
    for name, write in (("index.csv", lambda p: df.to_csv(p, index=False)),
                        ("index.json", lambda p: df.to_json(p, orient="records", force_ascii=False, indent=1))):
        tmp = root / "sets" / f".{name}.tmp-{os.getpid()}"
        write(tmp)
        os.replace(tmp, root / "sets" / name)


def build_default_sets(
    *, n: int = DEFAULT_SET_SIZE, seed: int = 0, data: str | os.PathLike[str] | None = None,
    canvas: Canvas = DEFAULT_CANVAS, progress: bool = True,
) -> dict[str, dict]:
    """Build the four default script sets; returns {script: metadata}."""
    return {s: build_script_set(s, n=n, seed=seed, data=data, canvas=canvas, progress=progress)
            for s in DEFAULT_SCRIPTS}


def load_index(script: str | None = None, data: str | os.PathLike[str] | None = None):  # -> pandas.DataFrame
    """The index (pandas DataFrame) of one script's set, or of all sets when ``script`` is None."""
    import pandas as pd

    root = data_dir(data)
    path = (_script_dir(root, script) if script else root / "sets") / "index.csv"
    if not path.is_file():
        raise FileNotFoundError(f"no test-set index at {path}; run `callibench data prepare`")
    return pd.read_csv(path, dtype={"char": str})


def load_script_set(script: str, data: str | os.PathLike[str] | None = None, *,
                    scan: bool = False) -> list[tuple[str, str, np.ndarray]]:
    """One script's test set as (id, char, image) with image float32 (H, W) coverage, 1 = ink.

    ``scan=False``: the clean renders; ``scan=True``: their scans (:mod:`.scans`, written on
    first use), the images the evaluated ``--split <script>`` uses.
    """
    from PIL import Image

    df = load_index(script, data)
    d = _script_dir(data_dir(data), script)
    if scan:
        from .scans import load_scan_set

        chars = {str(r.id): r.char for r in df.itertuples(index=False)}
        return [(sid, chars[sid], img) for sid, img in load_scan_set(d)]
    return [(r.id, r.char, to_coverage(np.asarray(Image.open(d / r.file).convert("L"))))
            for r in df.itertuples(index=False)]


def test_characters(data: str | os.PathLike[str] | None = None) -> set[str]:
    """Every character in any built test set: to be excluded from every training pool."""
    try:
        return set(load_index(None, data)["char"])
    except FileNotFoundError:
        return set()
