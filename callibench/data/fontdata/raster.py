"""Outlines -> pixels: SVG path parsing, curve flattening, the 1024 box / em box mapping onto
the Canvas, and supersampled nonzero-winding polygon filling.

Coordinates:

* Make Me a Hanzi / hanzi-writer-data ("box units"): a 1024 x 1024 box, x right from 0 to
  1024, y up from -124 to 900 (the em box of Arphic KaitiM GB: 1024 units per em, ascent 900,
  descent 124).
* The box fills the character cell: x_mm = X * size_mm / 1024, y_mm = (Y + 124) * size_mm / 1024,
  so the box's lower-left corner (0, -124) is the paper-frame origin and its upper-right
  corner (1024, 900) is (size_mm, size_mm). A font's em box maps the same way with its own
  units per em and descent (:func:`em_box_to_mm`).
"""

from __future__ import annotations

import cv2
import numpy as np

from ...canvas import Canvas

__all__ = [
    "BOX_SIZE",
    "BOX_Y_MIN",
    "parse_svg_path",
    "box_to_mm",
    "em_box_to_mm",
    "fill_contours_px",
    "fill_contours_mm",
    "circle_contour",
]

BOX_SIZE = 1024.0  # units per edge of the Make Me a Hanzi box
BOX_Y_MIN = -124.0  # y of the box's bottom edge (the font's descent)

def _segments_for(length: float, tol: float) -> int:
    """Number of line segments for a curve whose control polygon is ``length`` long, so that
    the chord error stays below about ``tol`` (same units)."""
    return int(np.clip(np.ceil(np.sqrt(max(length, 0.0) / max(tol, 1e-9))), 2, 64))


def _quad(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, tol: float) -> np.ndarray:
    n = _segments_for(np.linalg.norm(p1 - p0) + np.linalg.norm(p2 - p1), tol)
    t = np.linspace(0.0, 1.0, n + 1)[1:, None]
    mt = 1 - t
    # Bernstein weights as plain products, not ``**``: numpy's float64 power with an exponent other
    # than 2 is SIMD (SVML) on AVX-512 CPUs and libm elsewhere, which differ in the last bit.
    return (mt * mt) * p0 + (2 * mt * t) * p1 + (t * t) * p2


def _cubic(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, p3: np.ndarray, tol: float) -> np.ndarray:
    n = _segments_for(np.linalg.norm(p1 - p0) + np.linalg.norm(p2 - p1) + np.linalg.norm(p3 - p2), tol)
    t = np.linspace(0.0, 1.0, n + 1)[1:, None]
    mt = 1 - t  # plain products, the same bits on every CPU (see _quad)
    return (mt * mt * mt) * p0 + (3 * mt * mt * t) * p1 + (3 * mt * t * t) * p2 + (t * t * t) * p3


class _FlatteningPen:
    """A fontTools pen collecting flattened closed contours (the drawing side of
    ``fontTools.svgLib.path.parse_path``, which does the SVG parsing)."""

    def __init__(self, tol: float) -> None:
        self.tol = tol
        self.contours: list[np.ndarray] = []
        self._pieces: list[np.ndarray] = []
        self._pos = np.zeros(2)
        self._start = np.zeros(2)

    def _end(self) -> None:
        # A subpath with fewer than three pieces (the move plus two drawing commands) has no
        # area to fill.
        if len(self._pieces) >= 3:
            self.contours.append(np.vstack(self._pieces))
        self._pieces = []

    def moveTo(self, pt) -> None:  # noqa: N802 - the fontTools pen protocol
        self._end()
        self._pos = np.array(pt, dtype=np.float64)
        self._start = self._pos.copy()
        self._pieces.append(self._pos[None, :])

    def lineTo(self, pt) -> None:  # noqa: N802
        self._pos = np.array(pt, dtype=np.float64)
        self._pieces.append(self._pos[None, :])

    def qCurveTo(self, *pts) -> None:  # noqa: N802
        *offs, end = (np.array(p, dtype=np.float64) for p in pts)
        # TrueType-style implied on-curve points between consecutive off-curve points.
        for i, c in enumerate(offs):
            e = end if i == len(offs) - 1 else (c + offs[i + 1]) / 2
            self._pieces.append(_quad(self._pos, c, e, self.tol))
            self._pos = e

    def curveTo(self, c1, c2, end) -> None:  # noqa: N802
        c1, c2, end = (np.array(p, dtype=np.float64) for p in (c1, c2, end))
        self._pieces.append(_cubic(self._pos, c1, c2, end, self.tol))
        self._pos = end

    def closePath(self) -> None:  # noqa: N802
        # parse_path draws a line back to the start where the path does not end there; the
        # vertex is kept (a fill closes the polygon either way).
        self._end()
        self._pos = self._start.copy()

    def endPath(self) -> None:  # noqa: N802
        self._end()


def parse_svg_path(d: str, tol: float = 0.5) -> list[np.ndarray]:
    """Parse an SVG path string into closed polygons, curves flattened to chord error about
    ``tol`` path units. Parsing is fontTools' (``fontTools.svgLib.path.parse_path``: every
    SVG path command, absolute and relative, arcs as cubic curves).

    Returns a list of (N, 2) float64 contours in the path's own units; each subpath is one
    contour (implicitly closed, as a fill).
    """
    from fontTools.svgLib.path import parse_path

    pen = _FlatteningPen(tol)
    try:
        parse_path(d, pen)
    except (ValueError, IndexError) as e:
        raise ValueError(f"SVG path {d[:60]!r}: {e}") from None
    pen.endPath()
    return pen.contours


def box_to_mm(xy_box: np.ndarray, canvas: Canvas) -> np.ndarray:
    """Make Me a Hanzi box coordinates (..., 2) -> paper-frame mm (..., 2): the 1024 box
    (x 0..1024, y -124..900) fills the cell."""
    return em_box_to_mm(xy_box, canvas, units_per_em=BOX_SIZE, descent=-BOX_Y_MIN)


def em_box_to_mm(xy: np.ndarray, canvas: Canvas, *, units_per_em: float, descent: float) -> np.ndarray:
    """Font units (..., 2) -> paper-frame mm (..., 2): the em square from x = 0 and
    y = -descent (descent > 0, below the baseline) fills the cell."""
    p = np.asarray(xy, dtype=np.float64)
    s = canvas.size_mm / units_per_em
    return np.stack([p[..., 0] * s, (p[..., 1] + descent) * s], axis=-1)


def fill_contours_px(contours: list[np.ndarray], shape: tuple[int, int], ss: int = 4) -> np.ndarray:
    """Fill closed contours given in continuous pixel coordinates (u right, v down; pixel
    (j, i) covers [i, i+1) x [j, j+1)) with the nonzero winding rule, supersampled ``ss`` x
    ``ss`` per pixel.

    Winding: each simple contour adds +1 or -1 (by its orientation) inside itself; a pixel
    sample is ink where the sum is nonzero. This matches TrueType/CFF and SVG "nonzero" fills
    for the simple contours fonts use, where even-odd filling would punch holes where two
    contours overlap.

    Returns coverage float32 (H, W) in [0, 1].
    """
    H, W = shape
    acc = np.zeros((H * ss, W * ss), dtype=np.int16)
    shift = 4  # fixed-point sub-sample precision for cv2.fillPoly
    for c in contours:
        c = np.asarray(c, dtype=np.float64)
        if len(c) < 3:
            continue
        x, y = c[:, 0], c[:, 1]
        area2 = float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
        if area2 == 0.0:
            continue
        # Continuous coordinate U lands on sample index U*ss - 0.5 (cv2 samples at integer centres).
        q = c * ss - 0.5
        # Fill only inside the contour's bounding box of samples: most strokes cover a small
        # part of the cell, and a full-size buffer per contour dominated the cost.
        x0 = int(np.clip(np.floor(q[:, 0].min()) - 1, 0, acc.shape[1]))
        y0 = int(np.clip(np.floor(q[:, 1].min()) - 1, 0, acc.shape[0]))
        x1 = int(np.clip(np.ceil(q[:, 0].max()) + 2, 0, acc.shape[1]))
        y1 = int(np.clip(np.ceil(q[:, 1].max()) + 2, 0, acc.shape[0]))
        if x1 <= x0 or y1 <= y0:
            continue
        pts = np.round((q - [x0, y0]) * (1 << shift)).astype(np.int32)
        one = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
        cv2.fillPoly(one, [pts.reshape(-1, 1, 2)], 1, lineType=cv2.LINE_8, shift=shift)
        sub = acc[y0:y1, x0:x1]
        if area2 > 0:
            sub += one
        else:
            sub -= one
    ink = (acc != 0).astype(np.float32)
    if ss == 1:
        return ink
    # INTER_AREA with an integer factor is the exact box average of each pixel's samples.
    return cv2.resize(ink, (W, H), interpolation=cv2.INTER_AREA)


def fill_contours_mm(contours_mm: list[np.ndarray], canvas: Canvas, ss: int = 4) -> np.ndarray:
    """Fill closed contours in paper-frame mm on ``canvas``; coverage float32 (H, W)."""
    return fill_contours_px([canvas.mm_to_px(c) for c in contours_mm], canvas.shape, ss)


def circle_contour(center: np.ndarray, radius: float, n: int = 24) -> np.ndarray:
    """A counter-clockwise circle polygon (n, 2) around ``center`` with ``radius`` (same units)."""
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.asarray(center, dtype=np.float64) + radius * np.stack([np.cos(a), np.sin(a)], axis=-1)
