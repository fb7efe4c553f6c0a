"""CalliTraj-synth: the "world" that writes the scans.

The benchmark's default simulator is meant to approximate a real brush, not to be one. So
the scans are rendered by a different brush and an ink/paper/scanner model on top:

* world brush: per-calligrapher BrushParams drawn around the defaults (size from the
  calligrapher's ``brush_scale``, stiffness, damping, friction, spreading, taper and tip
  shape jittered), at a higher particle resolution (600 x 50 = 30,000 particles against
  the default 25,000: more, not ten times more, so it stays affordable on a CPU);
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

from dataclasses import asdict, dataclass, replace
from typing import Any

import cv2
import numpy as np

from ...canvas import Canvas
from ...sim import BrushParams
from .styles import CalligrapherStyle

__all__ = ["WORLD_BRISTLES", "WORLD_PARTICLES", "ScanParams", "world_brush", "draw_scan_params", "render_scan"]

WORLD_BRISTLES = 600
WORLD_PARTICLES = 50
SUPERSAMPLE = 2  # world ink is rendered at this multiple of the canvas resolution


def world_brush(style: CalligrapherStyle, seed: int, *, n_bristles: int = WORLD_BRISTLES,
                n_particles: int = WORLD_PARTICLES) -> BrushParams:
    """The calligrapher's own brush: BrushParams drawn around the defaults from ``seed``.

    Relative spreads (1 sd): size from the style's brush_scale mean, compliance 5 %,
    damping, friction and spreading 10 %, taper and tip fraction 10 %, fold fan 15 %.
    ``n_bristles`` / ``n_particles`` set the resolution (tests pass small values).
    """
    rng = np.random.default_rng([seed, 0x5EED, sum(map(ord, style.name))])
    d = BrushParams()

    def jit(v: float, rel: float, lo: float, hi: float) -> float:
        return float(np.clip(v * (1.0 + rel * rng.standard_normal()), lo, hi))

    scale = float(np.clip(style.brush_scale.mean * (1.0 + 0.02 * rng.standard_normal()), 0.8, 1.2))
    return replace(
        d,
        n_bristles=int(n_bristles),
        n_particles=int(n_particles),
        n_kinematic=max(1, int(round(d.n_kinematic * n_particles / d.n_particles))),
        length_mm=d.length_mm * scale,
        root_radius_mm=d.root_radius_mm * scale,
        compliance_root=jit(d.compliance_root, 0.05, 0.5, 1.0),
        compliance_tip=jit(d.compliance_tip, 0.05, 0.2, 1.0),
        damping=jit(d.damping, 0.1, 0.0, 0.9),
        friction=jit(d.friction, 0.1, 0.0, 0.9),
        spreading=jit(d.spreading, 0.1, 0.0, 20.0),
        taper_power=jit(d.taper_power, 0.1, 0.2, 2.0),
        tip_fraction=jit(d.tip_fraction, 0.1, 0.0, 0.2),
        fold_fan=jit(d.fold_fan, 0.15, 0.0, 1.0),
    )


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
