"""Calligraphy fonts: glyph lookup across woff2 chunks, vector rendering on the Canvas by the
fitting rule, and the blank / tofu detector.

The ``@fontsource/*`` packages split each font into woff2 chunks by unicode range; the chunk
named after the language holds only part of the glyphs, so every chunk's character map is
indexed and a character is drawn from the chunk that maps it. fontTools reads woff2 (with
brotli installed) for the cmaps and, for vector use, draws outlines into a pen that
flattens curves; test-set images are rasterised by FreeType through Pillow (which decodes
woff2 natively, ~100x faster than rebuilding each chunk's glyf table in Python) and then
fitted by the one rule of :mod:`.fit`.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
from fontTools.pens.basePen import BasePen
from fontTools.ttLib import TTFont
from PIL import Image, ImageDraw, ImageFont

from ...canvas import DEFAULT_CANVAS, Canvas
from .fit import FILL, fit_image
from .raster import _cubic, _quad

__all__ = [
    "FontSource",
    "GlyphStatus",
    "render_glyph",
    "render_notdef",
    "is_blank",
    "looks_like_box",
    "check_glyph",
    "BLANK_MAX_INK",
]

FONT_SUFFIXES = (".ttf", ".otf", ".woff", ".woff2", ".ttc")
# A glyph image with less ink than this (in pixels of full coverage) counts as blank: a
# space-like or empty glyph; a real character has hundreds of ink pixels on a 256 px cell.
BLANK_MAX_INK = 4.0


@lru_cache(maxsize=512)
def _open_font(path: str) -> TTFont:
    # gkai00mp.ttf's glyf table is 4 bytes longer than its loca says; fontTools reads it
    # correctly but logs a warning per open, which would only be noise here.
    logging.getLogger("fontTools.ttLib.tables._g_l_y_f").setLevel(logging.ERROR)
    # Font numbers matter only for collections; the first face is the regular one.
    return TTFont(path, fontNumber=0, lazy=True) if path.lower().endswith(".ttc") else TTFont(path, lazy=True)


class _FlattenPen(BasePen):
    """A fontTools pen collecting closed contours as (N, 2) float arrays in font units, curves
    flattened to chord error about ``tol`` font units."""

    def __init__(self, glyphset, tol: float) -> None:
        super().__init__(glyphset)
        self.tol = tol
        self.contours: list[np.ndarray] = []
        self._cur: list[np.ndarray] = []

    def _moveTo(self, p) -> None:
        self._flush()
        self._cur = [np.array([p], float)]

    def _lineTo(self, p) -> None:
        self._cur.append(np.array([p], float))

    def _qCurveToOne(self, p1, p2) -> None:
        p0 = np.asarray(self._getCurrentPoint(), float)
        self._cur.append(_quad(p0, np.asarray(p1, float), np.asarray(p2, float), self.tol))

    def _curveToOne(self, p1, p2, p3) -> None:
        p0 = np.asarray(self._getCurrentPoint(), float)
        self._cur.append(_cubic(p0, *(np.asarray(q, float) for q in (p1, p2, p3)), self.tol))

    def _closePath(self) -> None:
        self._flush()

    def _endPath(self) -> None:
        self._flush()

    def _flush(self) -> None:
        if self._cur:
            c = np.vstack(self._cur)
            if len(c) >= 3:
                self.contours.append(c)
        self._cur = []


@dataclass(frozen=True)
class GlyphStatus:
    """Outcome of checking one rendered glyph: ``status`` is 'ok', 'missing' (not in any
    cmap), 'blank' (no ink) or 'tofu' (the font's .notdef or a box-like shape)."""

    status: str
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"


class FontSource:
    """One font, possibly split into several files (woff2 chunks) that share its metrics.

    Attributes:
        name: a short display name (family or file stem).
        files: the font files, in the order they are searched.
        index: {character: position in ``files``} over every file's cmap.
    """

    def __init__(self, files: list[Path], name: str, index: dict[str, int] | None = None) -> None:
        if not files:
            raise ValueError(f"font {name!r} has no font files")
        self.files = [Path(f) for f in files]
        self.name = name
        self.index = index if index is not None else self._build_index()

    @classmethod
    def from_path(cls, path: str | os.PathLike[str]) -> "FontSource":
        """A font from one file (.ttf/.otf/.woff/.woff2/.ttc) or a folder of chunk files."""
        p = Path(path).expanduser()
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.suffix.lower() in FONT_SUFFIXES)
            return cls(files, p.name)
        if not p.is_file():
            raise FileNotFoundError(f"font file {p} does not exist")
        if p.suffix.lower() not in FONT_SUFFIXES:
            raise ValueError(f"{p} is not a font file (expected one of {', '.join(FONT_SUFFIXES)})")
        return cls([p], p.stem)

    @classmethod
    def from_fontsource(cls, pkg_dir: Path, weight: int = 400, style: str = "normal") -> "FontSource":
        """A ``@fontsource/*`` package's chunks of one weight and style; the cmap index is
        cached next to the package (written atomically)."""
        files = sorted((pkg_dir / "files").glob(f"*-{weight}-{style}.woff2"))
        if not files:
            raise FileNotFoundError(f"no *-{weight}-{style}.woff2 files under {pkg_dir / 'files'}")
        name = pkg_dir.name
        meta = pkg_dir / "metadata.json"
        if meta.is_file():
            name = json.loads(meta.read_text("utf-8")).get("family", name)
        cache = pkg_dir / f".callibench-cmap-{weight}-{style}.json"
        index = None
        if cache.is_file():
            try:
                saved = json.loads(cache.read_text("utf-8"))
                if saved.get("files") == [f.name for f in files]:
                    index = {k: int(v) for k, v in saved["index"].items()}
            except (OSError, ValueError, KeyError):
                index = None
        src = cls(files, name, index)
        if index is None:
            tmp = cache.with_name(cache.name + f".tmp-{os.getpid()}")
            tmp.write_text(json.dumps({"files": [f.name for f in files], "index": src.index}, ensure_ascii=False), "utf-8")
            os.replace(tmp, cache)
        return src

    def _build_index(self) -> dict[str, int]:
        index: dict[str, int] = {}
        for i, f in enumerate(self.files):
            cmap = _open_font(str(f)).getBestCmap() or {}
            for cp in cmap:
                # A later chunk never overrides an earlier one: the first file that maps a
                # character is the one it is drawn from.
                index.setdefault(chr(cp), i)
        return index

    def has(self, char: str) -> bool:
        """Whether some file's cmap maps ``char``."""
        return char in self.index

    @property
    def units_per_em(self) -> int:
        return int(_open_font(str(self.files[0]))["head"].unitsPerEm)

    def _contours(self, font_file: Path, glyph_name: str, tol: float) -> list[np.ndarray]:
        font = _open_font(str(font_file))
        gs = font.getGlyphSet()
        pen = _FlattenPen(gs, tol)
        gs[glyph_name].draw(pen)
        return pen.contours

    def contours(self, char: str, tol: float | None = None) -> list[np.ndarray] | None:
        """Outline contours of ``char`` in font units (y up), or None if no cmap maps it."""
        i = self.index.get(char)
        if i is None:
            return None
        font = _open_font(str(self.files[i]))
        tol = tol if tol is not None else self.units_per_em / 2000.0
        name = font.getBestCmap()[ord(char)]
        return self._contours(self.files[i], name, tol)

    def notdef_contours(self, tol: float | None = None) -> list[np.ndarray]:
        """Outline of the font's .notdef glyph (glyph 0), in font units; may be empty."""
        font = _open_font(str(self.files[0]))
        tol = tol if tol is not None else self.units_per_em / 2000.0
        return self._contours(self.files[0], font.getGlyphOrder()[0], tol)


# Pixels per em at which glyphs are rasterised before fitting: 4x the cell's pixel count, so
# the fit shrinks by about 4 and the result is anti-aliased like 4x4 supersampling.
RENDER_SUPERSAMPLE = 4
# A code point no font maps (the last private-use plane point): asking FreeType for it draws
# the font's .notdef glyph, exactly what a missing character would turn into.
_UNMAPPED = "\U0010fffd"


@lru_cache(maxsize=512)
def _pil_font(path: str, size: int) -> ImageFont.FreeTypeFont:
    return ImageFont.truetype(path, size)


def _raster(font_file: Path, char: str, size: int) -> np.ndarray:
    """``char`` drawn by FreeType at ``size`` px per em: coverage float32 (h, w) with a margin."""
    f = _pil_font(str(font_file), size)
    left, top, right, bottom = f.getbbox(char)
    pad = 4
    w, h = max(right - left, 1) + 2 * pad, max(bottom - top, 1) + 2 * pad
    im = Image.new("L", (w, h), 0)
    ImageDraw.Draw(im).text((pad - left, pad - top), char, font=f, fill=255)
    return np.asarray(im, dtype=np.float32) / 255.0


def _fit_or_blank(raw: np.ndarray, canvas: Canvas, fill: float) -> np.ndarray:
    if is_blank(raw):
        return canvas.blank()
    return fit_image(raw, canvas, fill)


def render_glyph(font: FontSource, char: str, canvas: Canvas = DEFAULT_CANVAS, fill: float = FILL) -> np.ndarray | None:
    """``char`` from ``font`` fitted into the cell by the rule (rasterised by FreeType at
    4x the cell resolution, then :func:`fit_image`): coverage float32 (H, W), or None when no
    cmap of the font maps it. A glyph without ink comes back blank (all zeros)."""
    i = font.index.get(char)
    if i is None:
        return None
    return _fit_or_blank(_raster(font.files[i], char, RENDER_SUPERSAMPLE * canvas.px), canvas, fill)


def render_notdef(font: FontSource, canvas: Canvas = DEFAULT_CANVAS, fill: float = FILL) -> np.ndarray:
    """The font's .notdef glyph fitted by the same rule (blank if the font's .notdef is empty)."""
    return _fit_or_blank(_raster(font.files[0], _UNMAPPED, RENDER_SUPERSAMPLE * canvas.px), canvas, fill)


def is_blank(image: np.ndarray) -> bool:
    """True when the image holds (almost) no ink: total coverage < BLANK_MAX_INK pixels."""
    return float(np.asarray(image, dtype=np.float64).sum()) < BLANK_MAX_INK


def looks_like_box(image: np.ndarray, threshold: float = 0.5) -> bool:
    """True for a tofu-like shape: a solid rectangle, or a rectangular frame (optionally with
    marks inside, such as a cross) whose outer boundary is its own axis-aligned bounding box.

    Why these tests: a tofu box is drawn with straight axis-aligned edges, so the ink with its
    holes filled covers >= 97% of its bounding box; even a calligraphic 口 has slanted, rounded
    edges and open corners that leave more of its box empty. A solid rectangle is caught by
    the ink alone covering >= 95% of the box.
    """
    ink = (np.asarray(image) >= threshold).astype(np.uint8)
    if ink.sum() < BLANK_MAX_INK:
        return False
    rows = np.flatnonzero(ink.any(axis=1))
    cols = np.flatnonzero(ink.any(axis=0))
    crop = ink[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]
    h, w = crop.shape
    if min(h, w) < 3:
        return False
    if crop.mean() >= 0.95:
        return True
    # Fill the holes: everything not reachable from outside the box is inside the outline.
    padded = np.pad(crop, 1)
    flood = padded.copy()
    cv2.floodFill(flood, None, (0, 0), 2)
    filled = (flood != 2)[1:-1, 1:-1]
    if filled.mean() < 0.97:
        return False
    # A frame has a real hole; a dense character blob that happens to fill its box does not.
    return float((filled & (crop == 0)).mean()) > 0.3


def check_glyph(image: np.ndarray | None, notdef_image: np.ndarray | None = None, *, in_cmap: bool = True) -> GlyphStatus:
    """Decide whether a rendered glyph may enter a test set.

    Args:
        image: the rendered glyph (H, W) coverage, or None when nothing was rendered.
        notdef_image: the same font's .notdef rendered by the same rule (H, W), if known.
        in_cmap: whether the font's cmap maps the character at all.

    Returns GlyphStatus 'missing' (not in the cmap), 'blank' (no ink), 'tofu' (matches the
    .notdef rendering with IoU >= 0.9, or looks like a box), else 'ok'.
    """
    if not in_cmap or image is None:
        return GlyphStatus("missing", "not in the font's cmap")
    if is_blank(image):
        return GlyphStatus("blank", f"ink {float(np.sum(image)):.1f} px < {BLANK_MAX_INK}")
    if notdef_image is not None and not is_blank(notdef_image):
        from ...metrics.image import iou as mask_iou  # the one IoU (threshold 0.5)

        iou = mask_iou(image, notdef_image)
        if iou >= 0.9:
            return GlyphStatus("tofu", f"matches the font's .notdef (IoU {iou:.2f})")
    if looks_like_box(image):
        return GlyphStatus("tofu", "box-like shape")
    return GlyphStatus("ok")
