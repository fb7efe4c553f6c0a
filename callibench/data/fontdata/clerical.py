"""A synthetic Clerical (lishu) rendering of the stroke data.

No clerical-script font is on the package registries, so the default Clerical test set is
made from the Make Me a Hanzi stroke outlines with three treatments that mark clerical
script, applied in the 1024 box (y up) before the fitting rule:

1. Flattened proportions: y is scaled by ``Y_SCALE`` (0.8); clerical characters are wider
   than tall.
2. Blunt stroke starts ("silkworm head"): a disc of the stroke's body half-width r (the
   largest outline distance over the first 60% of the median) is added where the median
   first reaches 80% of r, which rounds off the pointed, angled entry of the Kaiti brush.
3. Flared ends ("swallow tail"): long horizontals (within 15 degrees of +x, longer than 35%
   of the box) and right-falling strokes (down-right, 25-65 degrees below +x, longer than 25%
   of the box) get a wedge at their end that widens and flicks up and to the right.

The result is synthetic: every set built this way is labelled ``synthetic`` in its
metadata and index.
"""

from __future__ import annotations

import os

import cv2
import numpy as np

from ...canvas import DEFAULT_CANVAS, Canvas
from .fit import FILL, fit_contours_mm
from .raster import BOX_SIZE, circle_contour, fill_contours_mm, parse_svg_path
from .strokes import _read_char

__all__ = ["Y_SCALE", "clerical_outlines", "render_clerical"]

Y_SCALE = 0.8


def _signed_area(c: np.ndarray) -> float:
    x, y = c[:, 0], c[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _oriented_like(poly: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``poly`` reversed if needed so it winds like ``ref``; with the nonzero fill, shapes that
    wind alike add up, where opposite winding would cut a hole where they overlap."""
    return poly if np.sign(_signed_area(poly)) == np.sign(_signed_area(ref)) else poly[::-1].copy()


def _half_width(contour: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Distance (box units) from each point (N, 2) to the outline, >0 inside, <0 outside."""
    c = contour.astype(np.float32).reshape(-1, 1, 2)
    return np.array([cv2.pointPolygonTest(c, (float(p[0]), float(p[1])), True) for p in pts])


def _flare_kind(median: np.ndarray) -> str | None:
    """'horizontal', 'right-falling' or None, from the median's chord direction and length."""
    d = median[-1] - median[0]
    length = float(np.linalg.norm(d))
    if length <= 0:
        return None
    ang = np.degrees(np.arctan2(d[1], d[0]))  # y up: negative = going down
    if abs(ang) <= 15.0 and length > 0.35 * BOX_SIZE:
        return "horizontal"
    if -65.0 <= ang <= -25.0 and length > 0.25 * BOX_SIZE:
        return "right-falling"
    return None


def clerical_outlines(
    char: str, data: str | os.PathLike[str] | None = None
) -> tuple[list[list[np.ndarray]], list[str | None]]:
    """Per stroke, the closed contours (box units, y up, not yet flattened) of ``char`` with
    the blunt start and flared end added; and per stroke which flare it got (None for none).
    Strokes stay separate groups because neighbouring strokes may wind in opposite senses."""
    raw = _read_char(char, data)
    groups: list[list[np.ndarray]] = []
    flares: list[str | None] = []
    for d, med in zip(raw["strokes"], raw["medians"]):
        contours = parse_svg_path(d)
        med = np.asarray(med, dtype=np.float64)
        if not contours:
            flares.append(None)
            continue
        main = max(contours, key=lambda c: abs(_signed_area(c)))
        out = list(contours)
        groups.append(out)
        dense = np.linspace(0, 1, 40)[:, None]
        seg = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(med, axis=0), axis=1))])
        if seg[-1] <= 0:
            flares.append(None)
            continue
        s = dense[:, 0] * seg[-1]
        pts = np.stack([np.interp(s, seg, med[:, 0]), np.interp(s, seg, med[:, 1])], axis=-1)
        hw = _half_width(main, pts)
        r = float(max(np.max(hw[: len(hw) * 3 // 5]), 8.0))  # body half-width, box units
        # Blunt start: a disc of the body half-width centred where the median first reaches
        # the full body, so it rounds the entry instead of sticking out of it.
        j = int(np.argmax(hw >= 0.8 * r))
        out.append(_oriented_like(circle_contour(pts[j], r), main))
        kind = _flare_kind(med)
        flares.append(kind)
        if kind is not None:
            e = pts[-1]
            t = pts[-1] - pts[-8]
            t = t / (np.linalg.norm(t) or 1.0)
            n = np.array([-t[1], t[0]])  # left normal: up for a rightward stroke
            wedge = np.array(
                [
                    e - 2.5 * r * t + 0.9 * r * n,
                    e - 2.5 * r * t - 0.9 * r * n,
                    e + 1.0 * r * t - 0.9 * r * n,
                    e + 2.4 * r * t + 1.4 * r * n,
                    e + 0.8 * r * t + 1.2 * r * n,
                ]
            )
            out.append(_oriented_like(wedge, main))
    return groups, flares


def render_clerical(
    char: str, canvas: Canvas = DEFAULT_CANVAS, fill: float = FILL, data: str | os.PathLike[str] | None = None
) -> np.ndarray:
    """The synthetic clerical rendering of ``char``, flattened by ``Y_SCALE`` and fitted into
    the cell by the rule: coverage float32 (H, W)."""
    groups, _ = clerical_outlines(char, data)
    flat = [c for g in groups for c in g]
    fitted, _, _ = fit_contours_mm(flat, canvas, fill, y_scale=Y_SCALE)
    image = canvas.blank()
    k = 0
    for g in groups:  # each stroke filled on its own, then united (per-pixel max)
        image = np.maximum(image, fill_contours_mm(fitted[k : k + len(g)], canvas))
        k += len(g)
    return image
