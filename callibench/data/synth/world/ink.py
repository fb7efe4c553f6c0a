"""CalliTraj-synth v2 world ink: footprints -> deposited coverage, with a finite ink load.

The tuft holds a load, counted in mm^2 of paper it can ink: a full load inks ``range_mm`` of
a 4 mm-wide stroke (``range_mm`` in [150, 400] per calligrapher). Each frame inks the part of
its footprint not yet inked and the load drops by that new area; the brush is refilled
before each character. While the load is at least 30 % of a full one the footprint inks
solid; below, the ink breaks into streaks along the motion: the footprint is cut into
bristle stripes ``stripe_mm`` wide (in [0.2, 0.5] mm) across the tip direction, each
stripe has a fixed dryness in [0, 1) drawn per brush, and only stripes drier than nothing
(dryness < load / 30 %) still ink. The stripes move with the brush, so they leave streaks
along the path, and fewer of them ink as the load runs out.

``load=False`` gives the plain union of the footprints (the ``brush`` world-gap setting: the
world brush with the v1 ink, which never runs dry).
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from ....canvas import Canvas

__all__ = ["InkParams", "draw_ink_params", "deposit", "DRY_FRACTION", "REFERENCE_WIDTH_MM", "N_STRIPES"]

DRY_FRACTION = 0.3  # below this fraction of a full load the ink breaks into streaks
REFERENCE_WIDTH_MM = 4.0  # the load is quoted as a length of a stroke this wide
N_STRIPES = 257  # dryness table length (stripe index modulo this); prime, so no short repeats
_SHIFT = 4  # cv2 fixed-point bits for sub-pixel polygon vertices


@dataclass(frozen=True)
class InkParams:
    """One calligrapher's ink load and bristle stripes.

    Attributes:
        range_mm: how far a full load lasts on a 4 mm-wide stroke, mm, in [150, 400].
        stripe_mm: width of a bristle stripe in dry-brush streaks, mm, in [0.2, 0.5].
        stripe_seed: seed of the stripes' dryness table.
    """

    range_mm: float
    stripe_mm: float
    stripe_seed: int

    @property
    def load_mm2(self) -> float:
        """A full load as paper area, mm^2."""
        return self.range_mm * REFERENCE_WIDTH_MM

    def dryness(self) -> np.ndarray:
        """(N_STRIPES,) per-stripe dryness in [0, 1): a stripe inks while dryness < load / 30 %."""
        return np.random.default_rng([self.stripe_seed, 0xD1]).random(N_STRIPES)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        return {k: (int(v) if k == "stripe_seed" else round(float(v), 6)) for k, v in d.items()}


def draw_ink_params(calligrapher: str, seed: int) -> InkParams:
    """The calligrapher's ink load and stripes, uniform in the fixed ranges."""
    rng = np.random.default_rng([seed, 0x1C, zlib.crc32(calligrapher.encode())])
    return InkParams(range_mm=float(rng.uniform(150.0, 400.0)), stripe_mm=float(rng.uniform(0.2, 0.5)),
                     stripe_seed=int(rng.integers(0, 2**31 - 1)))


def deposit(contours: np.ndarray, in_contact: np.ndarray, tip_dir: np.ndarray, canvas: Canvas,
            ink: InkParams | None, *, load: bool = True, centre: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Rasterise per-frame footprints into coverage on ``canvas``.

    Args:
        contours: (T, P, 2) footprint outlines, paper mm (NaN rows off the paper).
        in_contact: (T,) frames whose footprint inks.
        tip_dir: (T,) direction the tuft's tip points, rad; stripes run along it.
        canvas: the (supersampled) canvas to ink.
        ink: the load and stripes (required when ``load``).
        load: deplete the load and break into streaks; False inks the plain union.
        centre: (T, 2) mm where the stripes are anchored (the belly centre); the contour
            mean when None.

    Returns:
        (coverage (H, W) float32 in [0, 1], load fraction (T,) before each frame's deposit).
    """
    H, W = canvas.shape
    paper = np.zeros((H, W), np.float32)
    frac = np.ones(len(contours))
    if load and ink is None:
        raise ValueError("deposit(load=True) needs InkParams")
    full = ink.load_mm2 if ink is not None else 1.0
    left = full
    px_area = canvas.mm_per_px**2
    table = ink.dryness() if ink is not None else None
    stripe_px = ink.stripe_mm / canvas.mm_per_px if ink is not None else 1.0
    prev: np.ndarray | None = None
    for i in range(len(contours)):
        c = contours[i]
        if not (in_contact[i] and np.all(np.isfinite(c))):
            prev = None
            continue
        f = left / full
        frac[i] = f
        uv_now = canvas.mm_to_px(c) - 0.5  # pixel centres at (u + 0.5, v + 0.5)
        # The area swept since the last frame, not two stamps 1/rate apart: the convex hull of
        # both (convex) footprints, so a tip swinging round inks a wedge, not a comb.
        uv = uv_now if prev is None else cv2.convexHull(np.concatenate([prev, uv_now]).astype(np.float32))[:, 0, :].astype(np.float64)
        prev = uv_now
        lo = np.floor(uv.min(0)).astype(int) - 1
        hi = np.ceil(uv.max(0)).astype(int) + 2
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, [W, H])
        if np.any(hi <= lo):
            continue
        pts = np.round((uv - lo) * (1 << _SHIFT)).astype(np.int32)
        mask = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
        cv2.fillPoly(mask, [pts], 255, lineType=cv2.LINE_AA, shift=_SHIFT)
        new = mask.astype(np.float32) / 255.0
        if load and f < DRY_FRACTION:
            # Bristle stripes across the tip direction, anchored at the belly centre so
            # they travel with the brush and draw streaks along the path.
            cen = canvas.mm_to_px((c.mean(0) if centre is None else centre[i])[None])[0] - 0.5 - lo
            vv, uu = np.mgrid[0 : mask.shape[0], 0 : mask.shape[1]].astype(np.float32)
            # Normal to the tip direction in image coordinates (v down flips y).
            nx, ny = -np.sin(tip_dir[i]), -np.cos(tip_dir[i])
            q = (uu - cen[0]) * nx + (vv - cen[1]) * ny
            j = np.floor(q / stripe_px).astype(np.int64) % N_STRIPES
            new *= (table[j] < f / DRY_FRACTION).astype(np.float32)
        win = paper[lo[1] : hi[1], lo[0] : hi[0]]
        gain = np.maximum(new - win, 0.0)
        np.maximum(win, new, out=win)
        if load:
            # Rounded so the load, and with it every streak decision, is the same bits in
            # every process whatever the summation order.
            left = max(round(left - float(gain.sum(dtype=np.float64)) * px_area, 6), 0.0)
    return paper, frac
