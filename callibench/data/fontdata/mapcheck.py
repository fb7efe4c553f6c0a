"""Independent check of the stroke data's coordinate mapping against Arphic KaitiM GB.

Make Me a Hanzi's outlines were cut from the glyphs of Arphic PL KaitiM GB (Debian package
``fonts-arphic-gkai00mp``, file ``gkai00mp.ttf``). That font has 1024 units per em and an
OS/2 typo descender of -124 (ascender 900), so its em square is exactly the 1024 box with y
from -124 to 900. Rendering the font's glyph with its em square filling the cell
(:func:`.raster.em_box_to_mm` with the font's own units per em and descent) and the stroke
data with its box filling the cell must therefore give the same ink: the union of the
stroke masks should overlap the glyph with IoU near 1.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ...canvas import DEFAULT_CANVAS, Canvas
from .glyphs import FontSource
from .raster import em_box_to_mm, fill_contours_mm
from .strokes import load_character, median_inside_fraction

__all__ = ["GKAI_PATHS", "find_gkai", "font_em_metrics", "render_em_glyph", "check_characters"]

# Where Debian/Ubuntu's fonts-arphic-gkai00mp installs the font.
GKAI_PATHS = (
    "/usr/share/fonts/truetype/arphic-gkai00mp/gkai00mp.ttf",
    "/usr/share/fonts/truetype/arphic/gkai00mp.ttf",
)


def find_gkai() -> Path | None:
    """Path of gkai00mp.ttf if the Debian package is installed, else None."""
    for p in GKAI_PATHS:
        if os.path.isfile(p):
            return Path(p)
    return None


def font_em_metrics(font: FontSource) -> tuple[float, float]:
    """(units per em, descent > 0) of a font: OS/2 typo descender, else hhea descent."""
    from .glyphs import _open_font

    tt = _open_font(str(font.files[0]))
    upem = float(tt["head"].unitsPerEm)
    desc = float(-tt["OS/2"].sTypoDescender) if "OS/2" in tt else float(-tt["hhea"].descent)
    return upem, desc


def render_em_glyph(font: FontSource, char: str, canvas: Canvas = DEFAULT_CANVAS) -> np.ndarray | None:
    """``char`` with the font's em square filling the cell (no fitting): coverage (H, W), or
    None when the font lacks it."""
    contours = font.contours(char)
    if contours is None:
        return None
    upem, desc = font_em_metrics(font)
    return fill_contours_mm([em_box_to_mm(c, canvas, units_per_em=upem, descent=desc) for c in contours], canvas)


def check_characters(
    chars: list[str], font: FontSource, canvas: Canvas = DEFAULT_CANVAS, data: str | os.PathLike[str] | None = None
) -> list[dict]:
    """Per character: IoU of the union of the stroke masks with the font glyph (both
    thresholded at coverage 0.5), and the stroke-length-weighted fraction of the medians lying
    inside their own stroke masks. Characters the font lacks are left out."""
    rows = []
    for ch in chars:
        glyph = render_em_glyph(font, ch, canvas)
        if glyph is None or glyph.sum() == 0:
            continue
        fc = load_character(ch, canvas, data)
        a, b = fc.ink >= 0.5, glyph >= 0.5
        iou = float(np.logical_and(a, b).sum() / max(np.logical_or(a, b).sum(), 1))
        inside = median_inside_fraction(fc)
        lengths = np.array([np.sum(np.linalg.norm(np.diff(s, axis=0), axis=1)) for s in fc.centerline.strokes])
        frac = float(np.sum(inside * lengths) / max(lengths.sum(), 1e-12))
        rows.append({"char": ch, "iou": iou, "median_inside": frac, "min_stroke_inside": float(inside.min()),
                     "strokes": len(fc.masks)})
    return rows
