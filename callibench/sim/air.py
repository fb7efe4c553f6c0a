"""Cheap air: the tuft's motion in closed form while no particle is near the paper.

Away from the paper the per-frame update of :mod:`callibench.sim.simulator` is linear:
no folding, no unilateral clamp, no friction, only

    x_hat = x + d (x - x_prev),   x = x_hat + s_k (p_t + R_t rest_j - x_hat),

for particle j of level k (gain s_k, damping d). A state that is affine in the root offset
within each level, x_j = A0_k + A1_k r_x(j) + A2_k r_y(j) (the rest shape rigidly moved is
one, and so is the lag behind a moving handle), stays affine, and its 9 coefficients per
level follow the same recursion with the rigid target's coefficients

    T0_k = p_t + R_t e_z (1 - kappa_k) L,   T1_k = beta_k R_t e_x,   T2_k = beta_k R_t e_y.

So an air segment costs one IIR filter (``scipy.signal.lfilter``) per level over its frames
instead of 3 N_h N_p updates per frame, and it is the same motion up to rounding: nothing is
snapped to rest. The simulator enters a segment only when the tuft is relaxed, i.e. affine
within ``AIR_RELAX_TOL_MM`` (a brush still bent after leaving the paper is integrated in
full until its bend has decayed), and every frame of a segment is checked, from its
coefficients, to keep all particles more than ``AIR_SAFETY_MM`` above the contact
tolerance; the first frame that is not goes back to the full update. Shapes: coefficient
arrays are float64 (B, 3, 3, P): batch, xyz, (A0, A1, A2), level.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from . import kernels
from .brush import BrushGeometry

__all__ = ["AIR_MARGIN_MM", "AIR_RELAX_TOL_MM", "AIR_SAFETY_MM", "AirModel"]

#: A frame is a candidate for cheap air when the rest-shape tuft at its pose is this far
#: above the paper (mm) and no axial reference penetrates; the lag of the moving tuft is
#: checked exactly on top (``AIR_SAFETY_MM``).
AIR_MARGIN_MM = 1.0
#: Largest deviation (mm) of any particle from the per-level affine fit for the tuft to count
#: as relaxed; the only approximation of cheap air (it is dropped when a segment starts).
AIR_RELAX_TOL_MM = 1e-3
#: Every particle of a cheap-air frame must be this far (mm) above the contact tolerance.
AIR_SAFETY_MM = 0.05


class AirModel:
    """Closed-form air motion of one brush over a batch of posed trajectories.

    Args:
        geo: the brush geometry.
        pos: (B, T, 3) tip positions, mm (after clamping). R: (B, T, 3, 3) handle rotations.
        pen_any: (B, T) bool, frames where an axial reference of a free particle penetrates.
    """

    def __init__(self, geo: BrushGeometry, pos: np.ndarray, R: np.ndarray, pen_any: np.ndarray) -> None:
        prm = geo.params
        self.P, self.Nh, self.nk = int(prm.n_particles), int(prm.n_bristles), int(prm.n_kinematic)
        self.pos, self.R = pos, R
        self.offz = (1.0 - geo.kappa) * float(prm.length_mm)  # (P,)
        self.beta = geo.beta.astype(np.float64)
        self.gain = geo.gain.astype(np.float64)
        self.d = float(prm.damping)
        rx, ry = geo.root_offset[:, 0].astype(np.float64), geo.root_offset[:, 1].astype(np.float64)
        self.rxy = np.stack([rx, ry])  # (2, Nh)
        design = np.stack([np.ones_like(rx), rx, ry], axis=-1)  # (Nh, 3)
        # Affine fits need three non-collinear roots; otherwise cheap air is off.
        self.enabled = self.Nh >= 3 and np.linalg.matrix_rank(design) == 3
        self.design = design
        self.pinv = np.linalg.pinv(design) if self.enabled else None  # (3, Nh)
        self.r_max = float(np.max(np.hypot(rx, ry))) if len(rx) else 0.0
        self.z_safe = float(prm.contact_eps_mm) + AIR_SAFETY_MM
        # Slowest decay per frame of a non-affine deviation (spectral radius of each level's
        # recursion y_t = (1 - s)(1 + d) y_{t-1} - (1 - s) d y_{t-2}).
        s = self.gain[self.nk:]
        rho = [np.max(np.abs(np.roots([1.0, -(1 - sk) * (1 + self.d), (1 - sk) * self.d]))) for sk in s]
        self.rho = float(max(rho)) if rho else 0.0
        # Candidate frames: the rest-shape tuft well above the paper and nothing penetrating.
        uz = R[..., 2, 2]
        lateral = np.sqrt(np.clip(1.0 - uz * uz, 0.0, 1.0)) * self.r_max
        low = (self.offz[None, None, :] * uz[..., None] - self.beta[None, None, :] * lateral[..., None]).min(axis=-1)
        self.candidate = np.all((pos[..., 2] + low > AIR_MARGIN_MM) & ~pen_any, axis=0)  # (T,)

    # ------------------------------------------------------------------ state <-> coefficients

    def fit(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        """Per-level affine fit of a level-major state x (B, 3, P, Nh) -> (coefficients
        (B, 3, 3, P), largest absolute residual in mm)."""
        X = x.astype(np.float64)
        coef = X @ self.pinv.T  # (B, 3, P, 3)
        resid = float(np.max(np.abs(X - coef @ self.design.T)))
        return np.ascontiguousarray(coef.transpose(0, 1, 3, 2)), resid

    def reconstruct(self, A: np.ndarray, out: np.ndarray) -> None:
        """Particle positions of coefficients A (B, 3, 3, P) into ``out`` (B, 3, P, Nh) float32."""
        full = A[:, :, 0, :, None] + A[:, :, 1, :, None] * self.rxy[0] + A[:, :, 2, :, None] * self.rxy[1]
        out[...] = full

    def targets(self, t0: int, t1: int) -> np.ndarray:
        """Rigid-target coefficients of frames t0..t1-1 -> (n, B, 3, 3, P)."""
        p = self.pos[:, t0:t1].transpose(1, 0, 2)  # (n, B, 3)
        Rt = self.R[:, t0:t1].transpose(1, 0, 2, 3)  # (n, B, 3, 3)
        n, B = p.shape[:2]
        T = np.empty((n, B, 3, 3, self.P))
        T[:, :, :, 0] = p[..., None] + Rt[..., 2, None] * self.offz
        T[:, :, :, 1] = Rt[..., 0, None] * self.beta
        T[:, :, :, 2] = Rt[..., 1, None] * self.beta
        return T

    # ------------------------------------------------------------------ segments

    def run(self, t0: int, t1: int, A1: np.ndarray, A2: np.ndarray) -> tuple[int, np.ndarray]:
        """Advance the affine state over frames t0..t1-1 of a candidate run.

        A1, A2: coefficients of frames t0 - 1 and t0 - 2. Returns (n, coefficients (n', B, 3,
        3, P) of frames t0..t0+n'-1) where the first n frames keep every particle safely
        above the paper (n <= n' = t1 - t0).
        """
        T = self.targets(t0, t1)
        A = T.copy()  # kinematic levels follow the handle exactly (s = 1)
        d = self.d
        if kernels.AVAILABLE:  # the same filter compiled, with scipy's arithmetic
            kernels.filter_levels(T, A, np.ascontiguousarray(A1), np.ascontiguousarray(A2), self.gain, d, self.nk)
        else:
            for k in range(self.nk, self.P):
                s = self.gain[k]
                a1, a2 = -(1.0 - s) * (1.0 + d), (1.0 - s) * d
                # Direct form II transposed state that continues y from y_{-1}, y_{-2}.
                zi = np.stack([-a1 * A1[..., k] - a2 * A2[..., k], -a2 * A1[..., k]])
                A[..., k], _ = lfilter([s], [1.0, a1, a2], T[..., k], axis=0, zi=zi)
        low = A[:, :, 2, 0, :] - np.hypot(A[:, :, 2, 1, :], A[:, :, 2, 2, :]) * self.r_max  # (n, B, P)
        ok = np.all(low > self.z_safe, axis=(1, 2))
        n = int(np.argmin(ok)) if not ok.all() else len(ok)
        return n, A

    def frames_to_relax(self, resid: float) -> int:
        """Frames until a deviation of ``resid`` mm decays below the relax tolerance (1..16)."""
        if resid <= AIR_RELAX_TOL_MM or self.rho <= 0.0:
            return 1
        if self.rho >= 1.0:
            return 16
        return int(min(16, max(1, np.ceil(np.log(AIR_RELAX_TOL_MM / resid) / np.log(self.rho)))))

    # ------------------------------------------------------------------ upper levels during contact

    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A level-major state x (B, 3, P, Nh) -> (per-level affine coefficients (B, 3, 3, P),
        the exact remainder x - affine (B, 3, P, Nh) float64)."""
        X = x.astype(np.float64)
        coef = X @ self.pinv.T  # (B, 3, P, 3)
        return np.ascontiguousarray(coef.transpose(0, 1, 3, 2)), X - coef @ self.design.T

    def homogeneous(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Free responses (n, P) of each level's recursion to y_{-1} = 1 (h1) and to
        y_{-2} = 1 (h2), the other start value 0 and no input: a non-affine remainder
        e of frames t0 - 1, t0 - 2 is h1[i] e_{-1} + h2[i] e_{-2} at frame t0 + i."""
        if getattr(self, "_h", None) is None or self._h[0].shape[0] < n:
            m = max(n, 256)
            c1 = (1.0 - self.gain) * (1.0 + self.d)  # y_i = c1 y_{i-1} - c2 y_{i-2}
            c2 = (1.0 - self.gain) * self.d
            h = np.zeros((2, m + 2, self.P))
            h[0, 1], h[1, 0] = 1.0, 1.0  # rows 0, 1 hold y_{-2}, y_{-1}
            for i in range(2, m + 2):
                h[:, i] = c1 * h[:, i - 1] - c2 * h[:, i - 2]
            self._h = (h[0, 2:], h[1, 2:])
        return self._h[0][:n], self._h[1][:n]


class UpperLevels:
    """The levels above the contact, in closed form while the tip works on the paper.

    Every particle's update is linear and independent of the others until it is handled by
    the contact step (folding, the paper, friction), which only ever touches levels within
    the contact tolerance or whose axial reference penetrates. So over a window of frames
    t0..t0+n-1 the levels [0, K) that stay safely above the paper and never penetrate follow
    exactly (up to rounding) their affine part, filtered like :meth:`AirModel.run`, plus
    their non-affine remainder decaying freely (:meth:`AirModel.homogeneous`); nothing is
    approximated (no relax tolerance). The simulator integrates only levels K.. and
    materialises the upper ones when it needs them (the window's end, recorded frames, a
    trajectory's last frame). Safety is checked per level and frame from the coefficients with
    the remainder's largest height bounding the particles: every particle of a level below K
    is more than ``AIR_SAFETY_MM`` above the contact tolerance.

    Args:
        air: the brush's :class:`AirModel`. t0: first frame. x1, x2: level-major states
        (B, 3, P, Nh) of frames t0 - 1 and t0 - 2. n_max: longest window. pen: (B, T, P) the
        penetrating levels of every frame. min_levels: fewest free levels worth a window.
    """

    def __init__(self, air: AirModel, t0: int, x1: np.ndarray, x2: np.ndarray, n_max: int, pen: np.ndarray,
                 min_levels: int = 4) -> None:
        self.t0 = t0
        T = air.pos.shape[1]
        t1 = min(T, t0 + n_max)
        A1, e1 = air.split(x1)
        A2, e2 = air.split(x2)
        _, A = air.run(t0, t1, A1, A2)  # (n, B, 3, 3, P)
        n = t1 - t0
        h1, h2 = air.homogeneous(n)
        bound = np.abs(h1)[:, None, :] * np.abs(e1[:, 2]).max(axis=-1)[None] \
            + np.abs(h2)[:, None, :] * np.abs(e2[:, 2]).max(axis=-1)[None]  # (n, B, P)
        low = A[:, :, 2, 0, :] - np.hypot(A[:, :, 2, 1, :], A[:, :, 2, 2, :]) * air.r_max - bound
        safe = np.all(low > air.z_safe, axis=1) & ~pen[:, t0:t1].any(axis=0)  # (n, P)
        first_bad = np.where(safe.all(axis=1), air.P, np.argmin(safe, axis=1))
        K = np.minimum.accumulate(first_bad)  # levels [0, K[i]) safe over frames t0..t0+i
        gain = np.arange(1, n + 1) * (K - air.nk)
        i = int(np.argmax(gain))
        self.K = int(K[i])
        self.n = i + 1
        self.ok = self.K - air.nk >= min_levels and self.n >= 4
        self.t_end = t0 + self.n
        if self.ok:
            k = self.K
            self.A = A[: self.n, ..., :k]
            self.h1, self.h2 = h1[: self.n, :k], h2[: self.n, :k]
            self.e1, self.e2 = e1[:, :, :k], e2[:, :, :k]
            self.x1, self.x2 = x1[:, :, :k].copy(), x2[:, :, :k].copy()
            self.rxy = air.rxy

    def state(self, i: int, b: slice | int = slice(None)) -> np.ndarray:
        """Levels [0, K) at window frame i (frame t0 + i; -1 and -2 the start states), (B', 3, K, Nh)."""
        if i == -1:
            return self.x1[b]
        if i == -2:
            return self.x2[b]
        A = self.A[i][b]
        e1, e2 = self.e1[b], self.e2[b]
        full = A[..., 0, :, None] + A[..., 1, :, None] * self.rxy[0] + A[..., 2, :, None] * self.rxy[1]
        return full + self.h1[i][:, None] * e1 + self.h2[i][:, None] * e2
