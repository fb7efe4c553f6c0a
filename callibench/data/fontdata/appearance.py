"""A seeded appearance treatment for coverage images: how a clean render would look as ink on paper.

The treatment turns a clean coverage image (float (H, W) in [0, 1], 1 = ink) into one that
looks written and scanned, without changing which character it is or where it sits in the
cell beyond a small jitter. Every random choice comes from ``numpy.random.default_rng(seed)``,
so the same (image, seed, config) always gives the same output, bit for bit. The values drawn
for a seed are an :class:`AppearanceSample`; its ``to_dict()`` is what metadata records.

Steps, in order (pixel lengths are given for a 256 px cell and scale with the image's height,
so the treatment looks the same at any resolution):

1. **Affine jitter**: rotation up to ``rotate_deg`` (2 deg), isotropic scale up to
   ``scale_frac`` (3%) and translation up to ``shift_frac`` (1% of the cell edge, 2.6 px) per
   axis, about the cell centre; bilinear resampling, paper outside.
2. **Stroke width jitter**: grey-level erosion or dilation (min / max filter) with a disc of
   radius up to ``width_px`` (1 px), or neither, each a third of the time.
3. **Ink bleed**: Gaussian blur of sigma in ``bleed_sigma_px`` (0.3-1.5 px), then a sigmoid
   tone curve of gain ``gain`` (6-14) centred at coverage ``midpoint`` (0.4-0.6), rescaled so
   paper stays 0 and solid ink stays 1. Blur spreads ink past the outline; the curve sharpens
   the spread edge again, so the stroke edge looks soaked rather than smeared.
4. **Dry brush**: with probability ``dry_prob`` (0.5), streaks along one random direction
   (white noise blurred with sigma 8 px along the streaks and 0.7 px across them), the
   brightest ``dry_fraction`` (10-30%) of them lift ``dry_depth`` (30-80%) of the ink.
5. **Ink density texture**: the ink is multiplied by a smooth field in [1 - ``density``, 1]
   (``density`` up to 0.15, sigma 12 px).
6. **Paper**: a paper tone (coverage up to ``paper_tone``, 0.05) plus fibre texture
   (white noise blurred with sigma 1.5 px, amplitude up to ``paper_texture``, 0.04) is laid
   under the ink: ``out = ink + (1 - ink) * paper``.
7. **Scan noise**: Gaussian pixel noise of sigma up to ``scan_noise`` (0.02), clipped to
   [0, 1] and quantised to 8-bit levels (multiples of 1/255), as a scan would be.

The test sets are built without it (it is off by default everywhere); the Enc encoder's
training images and its ranking check use it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

__all__ = ["AppearanceConfig", "AppearanceSample", "DEFAULT_APPEARANCE", "sample_appearance", "apply_appearance"]

REF_PX = 256  # pixel lengths in the config are for a cell of this many pixels


@dataclass(frozen=True)
class AppearanceConfig:
    """Strength limits of each step of the treatment (pixel lengths for a 256 px cell).

    Attributes:
        rotate_deg: largest rotation, degrees.
        scale_frac: largest relative scale change (0.03 = +-3%).
        shift_frac: largest translation per axis, as a fraction of the cell edge.
        width_px: largest erosion / dilation radius, px.
        bleed_sigma_px: (low, high) Gaussian sigma of the ink bleed, px.
        gain: (low, high) slope of the sigmoid tone curve.
        midpoint: (low, high) coverage at the centre of the tone curve.
        dry_prob: probability of dry-brush streaks.
        dry_fraction: (low, high) fraction of the streak field that lifts ink.
        dry_depth: (low, high) fraction of the ink lifted inside a streak.
        density: largest ink density variation (fraction of full coverage).
        paper_tone: largest uniform paper coverage.
        paper_texture: largest amplitude of the paper fibre texture (coverage).
        scan_noise: largest standard deviation of the scan noise (coverage).
    """

    rotate_deg: float = 2.0
    scale_frac: float = 0.03
    shift_frac: float = 0.01
    width_px: int = 1
    bleed_sigma_px: tuple[float, float] = (0.3, 1.5)
    gain: tuple[float, float] = (6.0, 14.0)
    midpoint: tuple[float, float] = (0.4, 0.6)
    dry_prob: float = 0.5
    dry_fraction: tuple[float, float] = (0.1, 0.3)
    dry_depth: tuple[float, float] = (0.3, 0.8)
    density: float = 0.15
    paper_tone: float = 0.05
    paper_texture: float = 0.04
    scan_noise: float = 0.02

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready field values."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


DEFAULT_APPEARANCE = AppearanceConfig()


@dataclass(frozen=True)
class AppearanceSample:
    """The values one seed draws from an :class:`AppearanceConfig` (pixel lengths for 256 px).

    ``width_op`` is -1 (erode), 0 (none) or +1 (dilate) with radius ``width_px``;
    ``dry_angle_deg`` is meaningful only when ``dry`` is True. The noise fields themselves
    are drawn from the same generator after these values, so the seed fixes them too.
    """

    seed: int
    rotate_deg: float
    scale: float
    shift_frac: tuple[float, float]
    width_op: int
    width_px: int
    bleed_sigma_px: float
    gain: float
    midpoint: float
    dry: bool
    dry_angle_deg: float
    dry_fraction: float
    dry_depth: float
    density: float
    paper_tone: float
    paper_texture: float
    scan_noise: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values, for an image's metadata."""
        d = asdict(self)
        d["shift_frac"] = list(self.shift_frac)
        return d


def _draw(rng: np.random.Generator, seed: int, cfg: AppearanceConfig) -> AppearanceSample:
    u = rng.uniform
    return AppearanceSample(
        seed=int(seed),
        rotate_deg=float(u(-cfg.rotate_deg, cfg.rotate_deg)),
        scale=float(1.0 + u(-cfg.scale_frac, cfg.scale_frac)),
        shift_frac=(float(u(-cfg.shift_frac, cfg.shift_frac)), float(u(-cfg.shift_frac, cfg.shift_frac))),
        width_op=int(rng.integers(-1, 2)) if cfg.width_px > 0 else 0,
        width_px=int(cfg.width_px),
        bleed_sigma_px=float(u(*cfg.bleed_sigma_px)),
        gain=float(u(*cfg.gain)),
        midpoint=float(u(*cfg.midpoint)),
        dry=bool(u() < cfg.dry_prob),
        dry_angle_deg=float(u(0.0, 180.0)),
        dry_fraction=float(u(*cfg.dry_fraction)),
        dry_depth=float(u(*cfg.dry_depth)),
        density=float(u(0.0, cfg.density)),
        paper_tone=float(u(0.0, cfg.paper_tone)),
        paper_texture=float(u(0.0, cfg.paper_texture)),
        scan_noise=float(u(0.0, cfg.scan_noise)),
    )


def sample_appearance(seed: int, config: AppearanceConfig = DEFAULT_APPEARANCE) -> AppearanceSample:
    """The treatment values that ``seed`` selects (what :func:`apply_appearance` uses)."""
    return _draw(np.random.default_rng(int(seed)), int(seed), config)


def _disc(radius_px: float) -> np.ndarray:
    r = max(int(round(radius_px)), 1)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _unit_noise(rng: np.random.Generator, shape: tuple[int, int], sx: float, sy: float) -> np.ndarray:
    """White noise blurred with sigmas (sx, sy) px, standardised to zero mean and unit std."""
    n = rng.standard_normal(shape).astype(np.float32)
    n = cv2.GaussianBlur(n, (0, 0), sigmaX=max(sx, 0.1), sigmaY=max(sy, 0.1), borderType=cv2.BORDER_REFLECT)
    sd = float(n.std())
    return (n - float(n.mean())) / (sd if sd > 0 else 1.0)


def _sigmoid_curve(c: np.ndarray, gain: float, mid: float) -> np.ndarray:
    lo = 1.0 / (1.0 + np.exp(gain * mid))
    hi = 1.0 / (1.0 + np.exp(-gain * (1.0 - mid)))
    return (1.0 / (1.0 + np.exp(-gain * (c - mid))) - lo) / (hi - lo)


def apply_appearance(
    image: np.ndarray, seed: int, config: AppearanceConfig = DEFAULT_APPEARANCE
) -> np.ndarray:
    """The appearance treatment of one coverage image (see the module docstring for the steps).

    Args:
        image: float (H, W) coverage in [0, 1], 1 = ink, finite; H, W >= 8.
        seed: selects every random value (same seed, image and config -> same output).
        config: strength limits.

    Returns:
        float32 (H, W) coverage in [0, 1], quantised to multiples of 1/255.

    Raises:
        ValueError: ``image`` is not a 2-D floating array of at least 8 x 8 finite values in [0, 1].
    """
    img = np.asarray(image)
    if img.ndim != 2 or min(img.shape) < 8:
        raise ValueError(f"image must be a 2-D coverage array of at least 8 x 8 px, got shape {img.shape}")
    if not np.issubdtype(img.dtype, np.floating):
        raise ValueError(f"image must be floating coverage in [0, 1], got dtype {img.dtype}")
    if not np.all(np.isfinite(img)) or img.min() < 0.0 or img.max() > 1.0:
        raise ValueError("image must hold finite coverage values in [0, 1]")
    rng = np.random.default_rng(int(seed))
    s = _draw(rng, int(seed), config)
    H, W = img.shape
    k = H / REF_PX  # pixel lengths in the config are for a 256 px cell
    out = img.astype(np.float32)

    # 1. affine jitter about the cell centre
    M = cv2.getRotationMatrix2D((W / 2.0, H / 2.0), s.rotate_deg, s.scale)
    M[0, 2] += s.shift_frac[0] * W
    M[1, 2] += s.shift_frac[1] * H
    out = cv2.warpAffine(out, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)

    # 2. stroke width jitter
    if s.width_op != 0 and s.width_px * k >= 0.5:
        kern = _disc(s.width_px * k)
        out = cv2.erode(out, kern) if s.width_op < 0 else cv2.dilate(out, kern)

    # 3. ink bleed: blur, then a sigmoid tone curve
    out = cv2.GaussianBlur(out, (0, 0), sigmaX=s.bleed_sigma_px * k, borderType=cv2.BORDER_CONSTANT)
    out = np.clip(_sigmoid_curve(out, s.gain, s.midpoint), 0.0, 1.0).astype(np.float32)

    # 4. dry brush: directional streaks lift part of the ink
    big = int(np.ceil(np.hypot(H, W))) + 2
    streak = _unit_noise(rng, (big, big), 8.0 * k, 0.7 * k)
    R = cv2.getRotationMatrix2D((big / 2.0, big / 2.0), s.dry_angle_deg, 1.0)
    R[0, 2] -= (big - W) / 2.0
    R[1, 2] -= (big - H) / 2.0
    streak = cv2.warpAffine(streak, R, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    if s.dry:
        thr = float(np.quantile(streak, 1.0 - s.dry_fraction))
        lift = np.clip((streak - thr) / 0.5 + 0.5, 0.0, 1.0)  # soft edge, half a standard deviation wide
        out = out * (1.0 - s.dry_depth * lift)

    # 5. ink density texture
    dens = _unit_noise(rng, (H, W), 12.0 * k, 12.0 * k)
    dens01 = 1.0 / (1.0 + np.exp(-dens))  # (0, 1)
    out = out * (1.0 - s.density * dens01)

    # 6. paper tone and fibre texture under the ink
    fibre = _unit_noise(rng, (H, W), 1.5 * k, 1.5 * k)
    paper = np.clip(s.paper_tone + s.paper_texture * 0.5 * fibre, 0.0, 1.0)
    out = out + (1.0 - out) * paper

    # 7. scan noise, clipping and 8-bit quantisation
    out = out + s.scan_noise * rng.standard_normal((H, W)).astype(np.float32)
    out = np.round(np.clip(out, 0.0, 1.0) * 255.0) / 255.0
    return out.astype(np.float32)
