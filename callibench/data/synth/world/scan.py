"""CalliTraj-synth world: paper and scanner (shared by v1 and v2).

Deposited ink coverage, rendered at SUPERSAMPLE x the canvas resolution, goes through:

* v2 only (the ``ink`` world-gap source): a short anisotropic diffusion along the sheet's
  fibre direction (:func:`diffuse_along_fibres`);
* ink bleed: the deposited coverage, rendered at twice the canvas resolution, diffuses
  into the paper (Gaussian blur) and the diffused ink saturates through a logistic
  nonlinearity, so edges feather and thin lines thicken a little;
* paper texture: a fibrous field (anisotropically smoothed noise) that modulates how
  densely ink takes;
* scan: downsampling to the canvas, a slight scanner blur, paper tone, Gaussian noise;
  the result is quantised to 8 bits when written as PNG.

Every step is seeded.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from ....canvas import Canvas

__all__ = ["SUPERSAMPLE", "ScanParams", "draw_scan_params", "render_scan", "PaperParams", "draw_paper_params",
           "diffuse_along_fibres", "filter2d_deterministic"]

SUPERSAMPLE = 2  # world ink is rendered at this multiple of the canvas resolution


@dataclass(frozen=True)
class ScanParams:
    """Ink, paper and scanner of one sheet (lengths in mm, intensities in coverage units).

    Attributes:
        bleed_mm: sd of the Gaussian by which ink diffuses into the paper, mm.
        bleed_gain: how strongly diffused ink darkens paper it reaches, [0, 1].
        bleed_threshold: diffused coverage at which the bleed is half-saturated, [0, 1].
        ink_density: coverage of a fully inked area (ink is not perfectly black), [0, 1].
        texture_amp: depth of the paper-fibre modulation of ink density, [0, 1].
        fibre_mm: (along, across) correlation lengths of the fibre field, mm.
        fibre_angle: fibre direction, rad.
        paper_tone: coverage of bare paper (its greyness in the scan), [0, 1].
        noise_sd: scanner noise sd, coverage units.
        scan_blur_px: scanner blur sd, canvas pixels.
    """

    bleed_mm: float
    bleed_gain: float
    bleed_threshold: float
    ink_density: float
    texture_amp: float
    fibre_mm: tuple[float, float]
    fibre_angle: float
    paper_tone: float
    noise_sd: float
    scan_blur_px: float

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else round(float(v), 6)) for k, v in asdict(self).items()}


def draw_scan_params(rng: np.random.Generator) -> ScanParams:
    """One sheet's ink, paper and scanner, drawn from fixed ranges (docs/synth.md)."""
    return ScanParams(
        bleed_mm=float(rng.uniform(0.08, 0.3)),
        bleed_gain=float(rng.uniform(0.5, 0.9)),
        bleed_threshold=float(rng.uniform(0.35, 0.55)),
        ink_density=float(rng.uniform(0.88, 0.98)),
        texture_amp=float(rng.uniform(0.03, 0.12)),
        fibre_mm=(float(rng.uniform(0.8, 2.0)), float(rng.uniform(0.1, 0.3))),
        fibre_angle=float(rng.uniform(0.0, np.pi)),
        paper_tone=float(rng.uniform(0.0, 0.06)),
        noise_sd=float(rng.uniform(0.005, 0.025)),
        scan_blur_px=float(rng.uniform(0.3, 0.6)),
    )


def _fibre_field(shape: tuple[int, int], mm_per_px: float, p: ScanParams, rng: np.random.Generator) -> np.ndarray:
    """Paper fibres: white noise smoothed along and across a fibre direction, scaled to [0, 1]."""
    H, W = shape
    noise = rng.standard_normal((H, W)).astype(np.float32)
    # Smooth along x and y with different sigmas, then rotate to the fibre angle.
    sx = max(p.fibre_mm[0] / mm_per_px, 0.5)
    sy = max(p.fibre_mm[1] / mm_per_px, 0.5)
    f = cv2.GaussianBlur(noise, (0, 0), sigmaX=sx, sigmaY=sy, borderType=cv2.BORDER_REFLECT)
    m = cv2.getRotationMatrix2D((W / 2.0, H / 2.0), float(np.degrees(p.fibre_angle)), 1.0)
    f = cv2.warpAffine(f, m, (W, H), borderMode=cv2.BORDER_REFLECT)
    f -= f.min()
    return f / max(float(f.max()), 1e-6)


def render_scan(ink_hi: np.ndarray, canvas: Canvas, p: ScanParams, rng: np.random.Generator) -> np.ndarray:
    """World ink coverage at SUPERSAMPLE x the canvas resolution (H*s, W*s) -> the scan as
    coverage float32 (H, W) in [0, 1] on ``canvas``."""
    ink = np.asarray(ink_hi, dtype=np.float32)
    s = ink.shape[0] // canvas.px
    mm_px = canvas.mm_per_px / s
    spread = cv2.GaussianBlur(ink, (0, 0), sigmaX=max(p.bleed_mm / mm_px, 0.3), borderType=cv2.BORDER_CONSTANT)
    # Logistic saturation: faint diffusion stays faint, diffusion beyond the threshold inks.
    bleed = p.bleed_gain / (1.0 + np.exp(-(spread - p.bleed_threshold) / 0.08))
    wet = np.maximum(ink, bleed.astype(np.float32))
    fib = _fibre_field(ink.shape, mm_px, p, rng)
    dense = wet * p.ink_density * (1.0 - p.texture_amp * fib)
    small = cv2.resize(dense, (canvas.px, canvas.px), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigmaX=p.scan_blur_px)
    small = p.paper_tone + (1.0 - p.paper_tone) * small
    small = small + p.noise_sd * rng.standard_normal(small.shape).astype(np.float32)
    return np.clip(small, 0.0, 1.0).astype(np.float32)


@dataclass(frozen=True)
class PaperParams:
    """v2 paper of one sheet: how deposited ink spreads along the fibres before it dries.

    Attributes:
        fibre_angle: fibre direction, rad, counter-clockwise from the image's +u axis as
            displayed (the same angle as ScanParams.fibre_angle, so texture and spread agree).
        length_mm: sd of the spread along the fibres, mm, in [0.1, 0.4].
        anisotropy: along / across ratio of the spread, in [1.5, 3].
    """

    fibre_angle: float
    length_mm: float
    anisotropy: float

    def to_dict(self) -> dict[str, float]:
        return {k: round(float(v), 6) for k, v in asdict(self).items()}


def draw_paper_params(rng: np.random.Generator, fibre_angle: float) -> PaperParams:
    """One sheet's fibre spread, from the ranges fixed in issue 16 (docs/synth.md)."""
    return PaperParams(fibre_angle=float(fibre_angle), length_mm=float(rng.uniform(0.1, 0.4)),
                       anisotropy=float(rng.uniform(1.5, 3.0)))


def fibre_kernel(p: PaperParams, mm_per_px: float) -> np.ndarray:
    """Normalised anisotropic Gaussian kernel (K, K) float32: sd ``length_mm`` along the
    fibre direction, ``length_mm / anisotropy`` across it, in pixels of ``mm_per_px``."""
    sa = max(p.length_mm / mm_per_px, 1e-3)
    sc = max(p.length_mm / p.anisotropy / mm_per_px, 1e-3)
    r = int(np.ceil(3.0 * sa))
    dv, du = np.mgrid[-r : r + 1, -r : r + 1].astype(np.float64)
    c, s = np.cos(p.fibre_angle), np.sin(p.fibre_angle)
    # Image v runs down, so the displayed direction at angle a is (cos a, -sin a) in (u, v).
    along = du * c - dv * s
    across = du * s + dv * c
    k = np.exp(-0.5 * ((along / sa) ** 2 + (across / sc) ** 2))
    return (k / k.sum()).astype(np.float32)


def diffuse_along_fibres(ink: np.ndarray, p: PaperParams, mm_per_px: float) -> np.ndarray:
    """Deposited coverage (H, W) -> the same ink spread along the fibres (H, W) float32.

    A linear diffusion (the kernel sums to 1, so the ink mass is kept away from the border);
    ink spreading past the sheet edge is lost.
    """
    k = fibre_kernel(p, mm_per_px)
    out = filter2d_deterministic(np.asarray(ink, np.float32), k)
    return np.clip(out, 0.0, 1.0)


def filter2d_deterministic(img: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """``cv2.filter2D`` (correlation, zero border) whose result does not depend on OpenCV's thread count.

    With Intel IPP on (OpenCV's wheels) filter2D runs IPP's direct filter, stable across threads
    and buffer alignment. Without IPP OpenCV may take its own threaded path, which session 3
    saw give different last bits on 2 threads; there the call runs on one OpenCV thread (the
    count is restored afterwards). On this build both routes give the same bytes.
    """
    if cv2.ipp.useIPP():
        return cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_CONSTANT)
    n = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        return cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_CONSTANT)
    finally:
        cv2.setNumThreads(n)
