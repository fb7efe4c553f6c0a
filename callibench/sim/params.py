"""Brush parameters of the particle bristle simulator (paper Sec. III-C).

All lengths in mm, angles in radians, gains and fractions dimensionless. The simulator is
frame-based: velocities are displacements per frame, so gains do not depend on the frame
rate of the trajectory (the /s protocol fixes the rate).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

__all__ = ["BrushParams"]


@dataclass(frozen=True)
class BrushParams:
    """Geometry, compliance and contact parameters of one brush.

    Geometry:
        n_bristles: number of bristles N_h (paper: 500).
        n_particles: particles per bristle N_p, root to tip (paper: 50).
        n_kinematic: particles nearest the root attached rigidly to the handle (paper: 5).
        length_mm: bristle length L, mm: the root centre sits at p + R (0, 0, L).
        root_radius_mm: radius of the root cross-section (the ferrule), mm.
        radial_power: roots are sampled at radius r = root_radius_mm * u**radial_power with
            u ~ U(0, 1); 0.5 is uniform by area, larger values crowd the centre.
        tip_fraction: radial offset at the tip as a fraction of the root offset (beta at kappa = 1).
        taper_power: beta_k = tip_fraction + (1 - tip_fraction) (1 - kappa_k)**taper_power;
            1 is a straight cone, < 1 a full belly that narrows quickly near the tip.

    Dynamics (eq. 3):
        compliance_root: projection gain s_k of the first free particle, in (0, 1].
        compliance_tip: projection gain s_k at the tip, in (0, 1]; s_k varies linearly in
            kappa between the two (the tip is the most compliant).
        damping: fraction of last frame's displacement carried into the inertial prediction
            x_hat = x + damping (x - x_prev), in [0, 1).

    Contact (eq. 2, Pi_cf):
        friction: fraction of the tangential displacement of a particle in contact in two
            consecutive frames that is cancelled, in [0, 1).
        spreading: radial spreading gain; folded particles' radial offsets are scaled by
            1 + spreading * chi_t.
        spread_ramp_mm: fold length over which the spreading reaches its full value, mm
            (keeps the footprint continuous where bristles cross the paper).
        fold_fan: weight of each bristle's own outward radial direction added to the projected
            handle axis in d_k^axis; it keeps d_k^axis defined for a vertical handle and fans a
            pressed tilted brush into a teardrop.
        contact_eps_mm: contact tolerance epsilon, mm: a particle with z <= epsilon is in contact.
        parallel_angle: below this angle between the handle axis and the paper (rad) folding
            uses orthogonal projection onto the paper instead of the axis-paper intersection;
            between one and two times this angle the two are blended linearly.
        min_motion_mm: tip displacements per frame below this (mm) keep the previous motion
            direction v_hat instead of defining a new one.
        max_press_mm: deepest tip position below the paper, mm; deeper poses are raised to it
            and counted as clamped.
        min_contact_particles: a frame counts as in contact (c_t = 1) when at least this many
            particles are within epsilon of the paper.

    Cross-section and ink:
        splat_radius_mm: radius of the paper area one contact particle marks, mm.
        close_radius_mm: morphological closing radius that joins neighbouring bristles into one
            footprint, mm; raised automatically to 0.6 x the particle spacing along a bristle.
        grid_mm: cell of the local occupancy grid used to trace the footprint, mm.
    """

    n_bristles: int = 500
    n_particles: int = 50
    n_kinematic: int = 5
    length_mm: float = 25.0
    root_radius_mm: float = 3.5
    radial_power: float = 0.5
    tip_fraction: float = 0.03
    taper_power: float = 0.6
    compliance_root: float = 0.95
    compliance_tip: float = 0.55
    damping: float = 0.3
    friction: float = 0.3
    spreading: float = 5.0
    spread_ramp_mm: float = 1.0
    fold_fan: float = 0.25
    contact_eps_mm: float = 0.05
    parallel_angle: float = math.radians(12.0)
    min_motion_mm: float = 1e-3
    max_press_mm: float = 15.0
    min_contact_particles: int = 3
    splat_radius_mm: float = 0.12
    close_radius_mm: float = 0.35
    grid_mm: float = 0.08

    def __post_init__(self) -> None:
        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise ValueError(f"BrushParams: {msg}")

        for f in fields(self):
            v = getattr(self, f.name)
            need(isinstance(v, (int, float)) and math.isfinite(v), f"{f.name} must be a finite number, got {v!r}")
        need(int(self.n_bristles) == self.n_bristles and self.n_bristles >= 1, "n_bristles must be an integer >= 1")
        need(int(self.n_particles) == self.n_particles and self.n_particles >= 2, "n_particles must be an integer >= 2")
        need(
            int(self.n_kinematic) == self.n_kinematic and 1 <= self.n_kinematic < self.n_particles,
            f"n_kinematic must be an integer in [1, n_particles - 1 = {self.n_particles - 1}]",
        )
        need(self.length_mm > 0 and self.root_radius_mm > 0, "length_mm and root_radius_mm must be > 0 mm")
        need(self.radial_power > 0, "radial_power must be > 0")
        need(0.0 <= self.tip_fraction <= 1.0, "tip_fraction must be in [0, 1]")
        need(self.taper_power > 0, "taper_power must be > 0")
        need(0.0 < self.compliance_root <= 1.0 and 0.0 < self.compliance_tip <= 1.0, "compliance gains s_k must be in (0, 1]")
        need(0.0 <= self.damping < 1.0, "damping must be in [0, 1)")
        need(0.0 <= self.friction < 1.0, "friction must be in [0, 1)")
        need(self.spreading >= 0 and self.spread_ramp_mm > 0 and self.fold_fan >= 0, "spreading, fold_fan >= 0, spread_ramp_mm > 0")
        need(self.contact_eps_mm >= 0, "contact_eps_mm must be >= 0 mm")
        need(0.0 < self.parallel_angle < math.pi / 2, "parallel_angle must be in (0, pi/2) rad")
        need(self.min_motion_mm >= 0, "min_motion_mm must be >= 0 mm")
        need(0.0 < self.max_press_mm, "max_press_mm must be > 0 mm")
        need(int(self.min_contact_particles) == self.min_contact_particles and self.min_contact_particles >= 1,
             "min_contact_particles must be an integer >= 1")
        need(self.splat_radius_mm > 0 and self.close_radius_mm >= 0 and self.grid_mm > 0,
             "splat_radius_mm > 0, close_radius_mm >= 0, grid_mm > 0 mm")

    @property
    def n_total(self) -> int:
        """Total particle count N = n_bristles * n_particles."""
        return int(self.n_bristles) * int(self.n_particles)

    @property
    def segment_mm(self) -> float:
        """Rest spacing of particles along a bristle, mm."""
        return self.length_mm / (self.n_particles - 1)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for metadata (JSON-serialisable)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "BrushParams":
        """Inverse of :meth:`to_dict`; unknown keys raise, missing keys take defaults."""
        names = {f.name: f for f in fields(cls)}
        unknown = sorted(set(d) - set(names))
        if unknown:
            raise ValueError(f"BrushParams.from_dict: unknown keys {unknown}")
        kw: dict[str, Any] = {}
        for k, v in d.items():
            kw[k] = int(v) if names[k].type in ("int", int) else float(v)
        return cls(**kw)
