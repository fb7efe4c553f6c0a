"""The reference particle loop: the simulator's per-frame loop exactly as it rendered the
committed /s rows (SIM_VERSION 2), before issue 15 (cheap air, level-major layout).

Kept, unchanged, so that the fast loop of :mod:`callibench.sim.simulator` can be checked
against it in one process (``simulate(..., engine="reference")``: tests,
``scripts/check_sim_tolerance.py`` and the benchmarks time and compare both). It integrates
every particle in every frame, air included. Layout (B, 3, N_h * N_p), bristle-major.
"""

from __future__ import annotations

import numpy as np

from .brush import BrushGeometry

__all__ = ["W_SATURATION", "run_particles_reference", "unit2"]

# eq. (2): w_t = clip(chi_t / W_SATURATION, 0, 1).
W_SATURATION = 0.7


def unit2(vx: np.ndarray, vy: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalise 2D vectors (vx, vy); where they vanish use the fallback (fx, fy) (already unit)."""
    n = np.sqrt(vx * vx + vy * vy)
    ok = n > 1e-6
    inv = np.where(ok, 1.0 / np.where(ok, n, 1.0), 0.0).astype(vx.dtype)
    return np.where(ok, vx * inv, fx), np.where(ok, vy * inv, fy)


def run_particles_reference(
    geo: BrushGeometry,
    pos: np.ndarray,
    R: np.ndarray,
    vhat: np.ndarray,
    last: np.ndarray,
    record: bool,
) -> tuple[np.ndarray, list[list[np.ndarray]], np.ndarray, np.ndarray | None]:
    """The particle loop for B trajectories of T frames, every frame integrated (the loop of
    SIM_VERSION 2 as first written, before cheap air and the level-major layout).

    pos (B, T, 3), R (B, T, 3, 3), vhat (B, T, 2), last (B,) index of each trajectory's own
    last frame. Returns chi (B, T), contact particle xy per trajectory and frame (lists of
    (n, 2) float32), each trajectory's positions at its last frame (B, 3, M), and the
    recorded positions (B, T, 3, M) or None.
    """
    prm = geo.params
    B, T = pos.shape[:2]
    Nh, P, nk = int(prm.n_bristles), int(prm.n_particles), int(prm.n_kinematic)
    M = Nh * P
    f32 = np.float32
    eps = f32(prm.contact_eps_mm)
    L = float(prm.length_mm)
    rest = geo.rest  # (3, M)
    gain = np.tile(geo.gain.astype(f32), Nh)  # (M,), s_k per particle
    beta = geo.beta.astype(f32)
    one_minus_kappa_L = ((1.0 - geo.kappa) * L).astype(f32)  # (P,)
    roots = geo.root_offset.T.astype(f32)  # (3, Nh)
    sin_par = np.sin(prm.parallel_angle)

    Rf = R.astype(f32)
    pf = pos.astype(f32)
    x = np.empty((B, 3, M), dtype=f32)
    x_prev = np.empty_like(x)
    tmp = np.empty_like(x)
    tgt = np.empty_like(x)
    rec = np.empty((B, T, 3, M), dtype=f32) if record else None
    chi = np.zeros((B, T), dtype=np.float64)
    contact_xy: list[list[np.ndarray]] = [[] for _ in range(B)]
    final = np.empty((B, 3, M), dtype=f32)
    was = np.zeros((B, Nh, P), dtype=bool)  # contact in the previous frame
    damping = f32(prm.damping)
    keep = f32(1.0 - prm.friction)

    for t in range(T):
        Rt = Rf[:, t]  # (B, 3, 3)
        pt = pf[:, t]  # (B, 3)
        # Targets of eq. (1): p_s + kappa_k (p_e - p_s) + beta_k R_t r_h = p + R_t rest_k.
        np.matmul(Rt, rest, out=tgt)
        tgt += pt[:, :, None]
        if t == 0:
            x[...] = tgt
            x_prev[...] = tgt
        else:
            # 1. Explicit integration: inertial prediction x_hat = x + damping (x - x_prev).
            np.subtract(x, x_prev, out=tmp)
            x, x_prev = x_prev, x
            np.multiply(tmp, damping, out=x)
            x += x_prev
            # 3. Alignment projection, eq. (3): x_hat + s_k (p_tgt - x_hat).
            np.subtract(tgt, x, out=tmp)
            tmp *= gain
            x += tmp
        x4 = x.reshape(B, 3, Nh, P)
        # 2. Root placement: kinematic particles follow the handle rigidly.
        x4[:, :, :, :nk] = tgt.reshape(B, 3, Nh, P)[:, :, :, :nk]

        # chi_t before contact handling drives w_t and the spreading (eq. 2).
        chi_pred = np.count_nonzero(x[:, 2] <= eps, axis=-1) / M  # (B,)

        # 4. Contact folding: the axial reference a_k = p + (1 - kappa_k) L u penetrates
        # where its height p_z + (1 - kappa_k) L u_z is below the paper.
        u = Rt[:, :, 2]  # handle axis (B, 3), +z up the handle
        a_z = pt[:, 2:3] + one_minus_kappa_L[None, :] * u[:, 2:3]  # (B, P)
        pen = a_z < 0.0
        pen[:, :nk] = False
        if np.any(pen):
            k0 = int(np.argmax(np.any(pen, axis=0)))
            az = a_z[:, k0:]  # (B, K)
            # Penetration length ell_k = |a_k - c_k| = depth / u_z along the axis. Near a
            # parallel axis c_k runs away, so u_z is floored at sin(parallel_angle).
            uz_safe = np.maximum(u[:, 2], f32(sin_par))
            ell = np.maximum(-az, 0.0) / uz_safe[:, None]  # (B, K)
            w = np.clip(chi_pred / W_SATURATION, 0.0, 1.0).astype(f32)  # (B,)
            # In-plane radial offsets of the bristles, P_par R_t r_h, (B, Nh) each.
            rr = np.matmul(Rt, roots)  # (B, 3, Nh)
            rx, ry = rr[:, 0], rr[:, 1]
            rn = np.sqrt(rx * rx + ry * ry)
            ok = rn > 1e-9
            rhx = np.where(ok, rx / np.where(ok, rn, 1.0), 1.0)
            rhy = np.where(ok, ry / np.where(ok, rn, 1.0), 0.0)
            # d_k^axis: P_par(a_k - c_k) / |.| is the horizontal direction of -u; the bristle's
            # own radial direction (weight fold_fan) keeps it defined for a vertical handle.
            dax, day = unit2(
                -u[:, 0:1] + f32(prm.fold_fan) * rhx, -u[:, 1:2] + f32(prm.fold_fan) * rhy, rhx, rhy
            )
            # eq. (2): d_k = (w_t d_k^axis - (1 - w_t) v_hat) / |...|.
            vx, vy = vhat[:, t, 0:1].astype(f32), vhat[:, t, 1:2].astype(f32)
            dx, dy = unit2(w[:, None] * dax - (1 - w[:, None]) * vx, w[:, None] * day - (1 - w[:, None]) * vy, dax, day)
            # Folded reference a_fold = c_k + ell_k d_k. Relative to the unfolded target's xy,
            # the offset is ell_k (u_xy + d_k) since a_k = c_k - ell_k u. Orthogonal projection
            # (axis within parallel_angle of the paper) keeps a_k's xy (offset 0); between
            # one and two times that angle the two blend linearly so the footprint is continuous.
            axial = np.clip((u[:, 2:3] - f32(sin_par)) / f32(sin_par), 0.0, 1.0).astype(f32)  # (B, 1)
            ux = (axial * u[:, 0:1])[:, :, None]  # (B, 1, 1)
            uy = (axial * u[:, 1:2])[:, :, None]
            ellk = ell[:, None, :]  # (B, 1, K)
            # Radial spreading grows with chi_t, ramped in over spread_ramp_mm of fold length.
            spread = (f32(prm.spreading) * chi_pred.astype(f32))[:, None] * np.clip(ell / f32(prm.spread_ramp_mm), 0.0, 1.0)
            sb = (spread * beta[None, k0:])[:, None, :]  # (B, 1, K): (g_k - 1) beta_k
            adx = (axial * dx)[:, :, None]  # (B, Nh, 1)
            ady = (axial * dy)[:, :, None]
            # Pi_cf replaces the target by the folded one inside eq. (3): x_hat + s_k (q_k - x_hat)
            # = [x_hat + s_k (p_tgt - x_hat)] + s_k (q_k - p_tgt), so the fold settles at q_k.
            sk = geo.gain[None, None, k0:].astype(f32)
            offx = (ellk * (ux + adx) + sb * rx[:, :, None]) * sk
            offy = (ellk * (uy + ady) + sb * ry[:, :, None]) * sk
            x4[:, 0, :, k0:] += offx
            x4[:, 1, :, k0:] += offy
            z = x4[:, 2, :, k0:]
            z[np.broadcast_to(pen[:, None, k0:], z.shape)] = 0.0
        # Unilateral paper constraint for every particle (Pi_cf's projection onto z >= 0).
        np.maximum(x[:, 2], 0.0, out=x[:, 2])

        # Contact bookkeeping only over the particle levels that reach the paper (usually
        # the few nearest the tip), found from each level's lowest particle.
        z4 = x4[:, 2]  # (B, Nh, P)
        levels = np.flatnonzero(z4.min(axis=(0, 1)) <= eps)
        if levels.size:
            kc = int(levels[0])
            now = z4[:, :, kc:] <= eps  # (B, Nh, P - kc)
            # Friction: particles in contact now and in the previous frame keep only
            # (1 - friction) of their tangential displacement.
            if t > 0:
                both = now & was[:, :, kc:]
                if both.any():
                    xp4 = x_prev.reshape(B, 3, Nh, P)
                    for c in (0, 1):
                        xs, ps = x4[:, c, :, kc:], xp4[:, c, :, kc:]
                        np.copyto(xs, ps + keep * (xs - ps), where=both)
            was[...] = False
            was[:, :, kc:] = now
            counts = np.count_nonzero(now, axis=(1, 2))
            chi[:, t] = counts / M
            for b in range(B):
                if counts[b]:
                    nb = now[b]
                    contact_xy[b].append(np.stack([x4[b, 0, :, kc:][nb], x4[b, 1, :, kc:][nb]], axis=-1))
                else:
                    contact_xy[b].append(np.zeros((0, 2), dtype=f32))
        else:
            was[...] = False
            for b in range(B):
                contact_xy[b].append(np.zeros((0, 2), dtype=f32))
        if rec is not None:
            rec[:, t] = x
        for b in np.flatnonzero(last == t):
            final[b] = x[b]
    if not np.all(np.isfinite(final)):
        raise FloatingPointError("bristle particles became non-finite; check BrushParams gains")
    return chi, contact_xy, final, rec
