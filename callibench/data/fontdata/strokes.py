"""Font characters with per-stroke masks, centerlines and stroke order, from hanzi-writer-data.

hanzi-writer-data (npm, derived from Make Me a Hanzi, Arphic Public License) ships one JSON
file per character: ``strokes`` (one SVG outline per stroke, in writing order) and
``medians`` (one polyline per stroke), both in the 1024 box with y up from -124 to 900
(see :mod:`.raster` for the box -> cell mapping).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from ...canvas import DEFAULT_CANVAS, Canvas
from ...trajectory import Centerline, resample_polyline, arc_length
from .fetch import HANZI_WRITER_DATA, FetchError, ensure_package
from .raster import box_to_mm, fill_contours_px, parse_svg_path

__all__ = [
    "FontCharacter",
    "load_character",
    "stroke_data_chars",
    "stroke_outlines_mm",
    "median_inside_fraction",
    "MEDIAN_SPACING_MM",
]

# Spacing of the Centerline points along each median: dense enough that the local width
# follows the stroke's swelling and tapering (a stroke is 3-10 mm wide on an 80 mm cell).
MEDIAN_SPACING_MM = 0.5
_SS = 4  # supersampling per pixel edge for masks and widths


@dataclass
class FontCharacter:
    """One character of the stroke data on a Canvas.

    Attributes:
        char: the character.
        masks: (S, H, W) float32 per-stroke ink coverage in [0, 1], in writing order.
        centerline: Centerline with S strokes (mm, paper frame), points every ~0.5 mm along
            each median, widths = local full stroke width in mm from the stroke's own mask.
        order: (S,) int stroke order (0 = first written); masks and centerline are already in
            this order, so it is ``arange(S)``; kept so callers can permute consistently.
        outlines_mm: per stroke, the list of closed outline contours (N, 2) in mm.
        canvas: the Canvas the masks are drawn on.
    """

    char: str
    masks: np.ndarray
    centerline: Centerline
    order: np.ndarray
    outlines_mm: list[list[np.ndarray]]
    canvas: Canvas

    @property
    def ink(self) -> np.ndarray:
        """Union of the stroke masks: float32 (H, W) coverage (per-pixel max)."""
        return self.masks.max(axis=0) if len(self.masks) else self.canvas.blank()


def _stroke_root(data: str | os.PathLike[str] | None) -> Path:
    from .fetch import package_dir

    pkg = package_dir(HANZI_WRITER_DATA, data)
    try:
        path, _ = ensure_package(HANZI_WRITER_DATA, data, verify=False)
    except FetchError as e:
        raise FetchError(f"{e} (stroke data missing from {pkg}; run `callibench data prepare`)") from e
    return path


@lru_cache(maxsize=4)
def _chars_in(root: str) -> tuple[str, ...]:
    out = []
    for name in os.listdir(root):
        stem, ext = os.path.splitext(name)
        if ext == ".json" and len(stem) == 1:  # one file per character; skip package.json etc.
            out.append(stem)
    return tuple(sorted(out))


def stroke_data_chars(data: str | os.PathLike[str] | None = None) -> tuple[str, ...]:
    """All characters the stroke data covers, sorted by code point."""
    return _chars_in(str(_stroke_root(data)))


def _read_char(char: str, data: str | os.PathLike[str] | None) -> dict:
    if len(char) != 1:
        raise ValueError(f"expected a single character, got {char!r}")
    path = _stroke_root(data) / f"{char}.json"
    if not path.is_file():
        raise KeyError(f"character {char!r} (U+{ord(char):04X}) is not in hanzi-writer-data {HANZI_WRITER_DATA.version}")
    return json.loads(path.read_text("utf-8"))


def stroke_outlines_mm(
    char: str, canvas: Canvas = DEFAULT_CANVAS, data: str | os.PathLike[str] | None = None
) -> tuple[list[list[np.ndarray]], list[np.ndarray]]:
    """Per-stroke outline contours and medians of ``char`` in paper-frame mm.

    Returns (outlines, medians): outlines[k] is a list of closed (N, 2) contours in mm,
    medians[k] an (M, 2) polyline in mm, in writing order.
    """
    raw = _read_char(char, data)
    outlines = [[box_to_mm(c, canvas) for c in parse_svg_path(d)] for d in raw["strokes"]]
    medians = [box_to_mm(np.asarray(m, dtype=np.float64), canvas) for m in raw["medians"]]
    return outlines, medians


def _sample_bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples of an (H, W) image at continuous pixel coordinates (N, 2) = (u, v)."""
    H, W = img.shape
    x = np.clip(uv[:, 0] - 0.5, 0, W - 1)
    y = np.clip(uv[:, 1] - 0.5, 0, H - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    fx, fy = x - x0, y - y0
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bot = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bot * fy


def _exact_distance(binary: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance (H, W) float32, in samples, from each nonzero sample of the
    uint8 ``binary`` to the nearest zero one.

    OpenCV's IPP build of the precise transform returns results that differ in the last bit
    with the buffers' memory alignment, so the same character got different widths in
    different processes (and CalliTraj-synth different bytes); its own code path is exact
    (equal to scipy.ndimage.distance_transform_edt) and the same bits on every machine.
    ``setUseIPP`` is per thread in OpenCV >= 4, so this changes nothing for other threads.
    """
    had_ipp = cv2.ipp.useIPP()
    cv2.ipp.setUseIPP(False)
    try:
        return cv2.distanceTransform(binary, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    finally:
        cv2.ipp.setUseIPP(had_ipp)


def _stroke_mask_and_width(
    contours_mm: list[np.ndarray], median_mm: np.ndarray, canvas: Canvas
) -> tuple[np.ndarray, np.ndarray]:
    """Coverage mask (H, W) of one stroke and the full local width (M,) in mm at the median
    points: twice the Euclidean distance from each point to the nearest non-ink sample of
    the stroke's own supersampled mask."""
    H, W = canvas.shape
    contours_px = [canvas.mm_to_px(c) for c in contours_mm]
    fine = fill_contours_px([c * _SS for c in contours_px], (H * _SS, W * _SS), ss=1)
    mask = cv2.resize(fine, (W, H), interpolation=cv2.INTER_AREA)  # exact box average of the samples
    binary = (fine > 0.5).astype(np.uint8)
    uv = canvas.mm_to_px(median_mm) * _SS
    rows, cols = np.flatnonzero(binary.any(axis=1)), np.flatnonzero(binary.any(axis=0))
    if len(rows) == 0:
        return mask, np.zeros(len(median_mm))
    # The transform runs on the stroke's bounding box plus a paper margin (same distances,
    # a fraction of the cost of the whole supersampled cell).
    r0, c0 = max(rows[0] - 2, 0), max(cols[0] - 2, 0)
    crop = np.pad(binary[r0 : rows[-1] + 3, c0 : cols[-1] + 3], 1)
    dist = _exact_distance(crop)  # fine samples
    d = _sample_bilinear(dist, uv - np.array([c0 - 1, r0 - 1]))
    outside = (uv[:, 0] < c0) | (uv[:, 1] < r0) | (uv[:, 0] > cols[-1] + 3) | (uv[:, 1] > rows[-1] + 3)
    d[outside] = 0.0
    width_mm = 2.0 * d / _SS * canvas.mm_per_px
    return mask, width_mm


def load_character(
    char: str, canvas: Canvas = DEFAULT_CANVAS, data: str | os.PathLike[str] | None = None
) -> FontCharacter:
    """Load ``char`` from the stroke data: per-stroke masks on ``canvas``, the medians as a
    Centerline in mm (resampled to ~0.5 mm spacing, with local widths from each stroke's own
    mask), and the stroke order. Needs `callibench data prepare` to have run."""
    outlines, medians = stroke_outlines_mm(char, canvas, data)
    masks, strokes, widths = [], [], []
    for contours, med in zip(outlines, medians):
        n = max(2, int(np.ceil(arc_length(med)[-1] / MEDIAN_SPACING_MM)) + 1)
        (dense,) = resample_polyline(med, n)
        m, w = _stroke_mask_and_width(contours, dense, canvas)
        masks.append(m)
        strokes.append(dense)
        widths.append(w)
    arr = np.stack(masks).astype(np.float32) if masks else np.zeros((0,) + canvas.shape, np.float32)
    return FontCharacter(
        char=char,
        masks=arr,
        centerline=Centerline(strokes, widths),
        order=np.arange(len(masks)),
        outlines_mm=outlines,
        canvas=canvas,
    )


def median_inside_fraction(fc: FontCharacter, spacing_mm: float = 0.1, threshold: float = 0.5) -> np.ndarray:
    """For each stroke, the fraction of its median's length lying inside its own mask
    (coverage >= ``threshold``), measured at points ``spacing_mm`` apart. Returns (S,)."""
    out = []
    for k, (s, _) in enumerate(fc.centerline):
        n = max(2, int(np.ceil(arc_length(s)[-1] / spacing_mm)) + 1)
        (p,) = resample_polyline(s, n)
        cov = _sample_bilinear(fc.masks[k], fc.canvas.mm_to_px(p))
        out.append(float(np.mean(cov >= threshold)))
    return np.asarray(out)
