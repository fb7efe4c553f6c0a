"""Rest geometry of the bristle bundle, in the brush frame.

Brush frame (DESIGN.md): origin at the tip of the undeformed brush, +z up the handle.
Bristle n has its root at (r_h, L) with r_h = (r cos theta, r sin theta, 0) its radial
offset; particle k sits at axial fraction kappa_k = k / (N_p - 1) from the root
(kappa = 0) to the tip (kappa = 1). The rest (target) offset of particle k is

    rest_k = (1 - kappa_k) L e_z + beta_k r_h,

which is eq. (1) written in the brush frame: p_s = p + R (0, 0, L) is the root centre,
p_e = p the undeformed tip, so p_s + kappa_k (p_e - p_s) = p + R (1 - kappa_k) L e_z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .params import BrushParams

__all__ = ["BrushGeometry", "make_brush"]


@dataclass(frozen=True)
class BrushGeometry:
    """Per-brush constant arrays (float32 where used in the inner loop).

    Attributes:
        params: the BrushParams used.
        root_offset: (N_h, 3) radial offsets r_h of the roots in the brush frame, mm (z = 0).
        kappa: (N_p,) axial fraction of each particle, 0 at the root, 1 at the tip.
        beta: (N_p,) radial taper factor beta_k (1 at the root).
        gain: (N_p,) projection gain s_k of eq. (3); 1 for kinematic particles.
        rest: (3, N_h * N_p) rest offsets in the brush frame, mm, bristle-major
            (column n * N_p + k is particle k of bristle n).
    """

    params: BrushParams
    root_offset: np.ndarray
    kappa: np.ndarray
    beta: np.ndarray
    gain: np.ndarray
    rest: np.ndarray


def sample_roots(params: BrushParams, seed: int) -> np.ndarray:
    """Seeded root offsets (N_h, 3) in mm from the radial distribution r = R u**radial_power."""
    rng = np.random.default_rng(seed)
    u = rng.random(params.n_bristles)
    theta = rng.random(params.n_bristles) * (2.0 * np.pi)
    r = params.root_radius_mm * u**params.radial_power
    return np.stack([r * np.cos(theta), r * np.sin(theta), np.zeros_like(r)], axis=-1)


def make_brush(params: BrushParams, seed: int = 0) -> BrushGeometry:
    """Build the rest geometry of ``params`` with roots sampled from ``seed``."""
    P = int(params.n_particles)
    roots = sample_roots(params, seed)
    kappa = np.arange(P, dtype=np.float64) / (P - 1)
    beta = params.tip_fraction + (1.0 - params.tip_fraction) * (1.0 - kappa) ** params.taper_power
    # Compliance grows linearly from the first free particle to the tip (the tip bends most).
    nk = int(params.n_kinematic)
    kf = (kappa - kappa[nk]) / max(1.0 - kappa[nk], 1e-12)
    gain = params.compliance_root + (params.compliance_tip - params.compliance_root) * np.clip(kf, 0.0, 1.0)
    gain[:nk] = 1.0
    rest = np.empty((3, params.n_bristles, P), dtype=np.float64)
    rest[0] = roots[:, None, 0] * beta[None, :]
    rest[1] = roots[:, None, 1] * beta[None, :]
    rest[2] = ((1.0 - kappa) * params.length_mm)[None, :]
    return BrushGeometry(
        params=params,
        root_offset=roots,
        kappa=kappa,
        beta=beta,
        gain=gain,
        rest=rest.reshape(3, -1).astype(np.float32),
    )
