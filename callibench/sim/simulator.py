"""The particle bristle-bundle simulator (paper Sec. III-C), vectorised over bristles,
particles and a batch of trajectories.

Each frame runs the paper's fixed sequence on every particle at once:

1. explicit integration: the inertial prediction x_hat = x + damping (x - x_prev);
2. root placement: the kinematic particles are set from the handle pose (p_t, R_t);
3. alignment projection, eq. (3) without contact: x = x_hat + s_k (p_tgt - x_hat), with the
   targets of eq. (1) p_tgt = p_s + kappa_k (p_e - p_s) + beta_k R_t r_h;
4. contact handling Pi_cf: folding of the penetrating axial reference along eq. (2)'s
   direction (orthogonal projection when the axis is nearly parallel to the paper), radial
   spreading growing with chi_t, the unilateral paper constraint z >= 0, and friction.

Afterwards, contact frames give a footprint contour (``section``), a contact state
(``callibench.contact``) and ink (``ink``, eq. 5).

State layout: positions are float32 arrays (B, 3, N_h * N_p), component-major so that
each coordinate of all particles is one contiguous row; particle k of bristle n is
column n * N_p + k.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..canvas import DEFAULT_CANVAS, Canvas
from ..contact import N_POINTS, ContactStates, encode_canonical
from ..geometry import quat_to_matrix
from ..trajectory import UNIT_QUAT_TOL, Trajectory
from .brush import BrushGeometry, make_brush
from .ink import InkAccumulator, frame_exposure
from .params import BrushParams
from .section import footprint_contour

__all__ = ["SimResult", "simulate", "simulate_batch", "prepare_poses"]

# eq. (2): w_t = clip(chi_t / W_SATURATION, 0, 1).
W_SATURATION = 0.7


@dataclass
class SimResult:
    """Output of simulating one trajectory of T frames.

    Attributes:
        contact: contact states C_t (T frames): c (T,) in {0, 1}, mu (T, 2) mm, sigma (T,) mm,
            F (T, 64).
        chi: (T,) contact fraction chi_t = fraction of all N_h * N_p particles with z <= epsilon.
        n_contact: (T,) number of particles within epsilon of the paper.
        contours: (T, 128, 2) footprint contours in mm in the fixed layout; NaN where c = 0.
        ink: float32 (H, W) ink coverage in [0, 1] on ``canvas``, 1 = ink.
        clamped: (T,) bool, frames whose pose was raised to keep the brush from being pushed
            through the paper (tip deeper than max_press_mm or the ferrule reaching the paper).
        pos: (T, 3) tip positions actually simulated (after clamping), mm.
        final_particles: float32 (N_h, N_p, 3) particle positions after the last frame, mm.
        particles: float32 (T, N_h, N_p, 3) every frame's particles, or None unless recorded.
        params: the brush parameters; canvas: the canvas of ``ink``; seed: the root-sampling seed.
    """

    contact: ContactStates
    chi: np.ndarray
    n_contact: np.ndarray
    contours: np.ndarray
    ink: np.ndarray
    clamped: np.ndarray
    pos: np.ndarray
    final_particles: np.ndarray
    particles: np.ndarray | None
    params: BrushParams
    canvas: Canvas
    seed: int
    #: wall-clock seconds of the particle loop (a batch's share), the cross-sections and the ink
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def n_clamped(self) -> int:
        """Number of frames whose pose was clamped."""
        return int(np.count_nonzero(self.clamped))

    @property
    def in_contact(self) -> np.ndarray:
        """(T,) bool, frames with a footprint (c_t = 1)."""
        return self.contact.c > 0.5


def _validate(traj: Trajectory, k: int | None = None) -> None:
    where = "" if k is None else f" (trajectory {k})"
    if not isinstance(traj, Trajectory):
        raise ValueError(f"simulate needs a callibench.Trajectory{where}, got {type(traj).__name__}")
    if len(traj) < 2:
        raise ValueError(
            f"simulate needs a trajectory of at least 2 frames{where}, got {len(traj)}; "
            "the motion direction and the inertial prediction are defined between frames"
        )
    # Trajectory checks on construction; arrays may have been edited in place since.
    bad = ~np.all(np.isfinite(traj.pos), axis=-1) | ~np.all(np.isfinite(traj.quat), axis=-1)
    if np.any(bad):
        raise ValueError(f"trajectory{where} has a non-finite pose at frame {int(np.argmax(bad))}")
    norm = np.linalg.norm(traj.quat, axis=-1)
    off = np.abs(norm - 1.0) > UNIT_QUAT_TOL
    if np.any(off):
        i = int(np.argmax(off))
        raise ValueError(
            f"trajectory{where} has a non-unit quaternion at frame {i} (norm {norm[i]:.6g}); "
            "quaternions must be unit, in (x, y, z, w) order"
        )


def prepare_poses(traj: Trajectory, params: BrushParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame pose quantities of one trajectory.

    Returns (pos (T, 3) mm after clamping, R (T, 3, 3), clamped (T,) bool, vhat (T, 2) the
    unit direction of local tip motion in the paper plane, zero until the tip first moves).

    Clamping raises the tip so that it is at most ``max_press_mm`` below the paper and the
    kinematic (ferrule) segment with its full root radius stays above the paper.
    """
    R = quat_to_matrix(traj.quat)
    pos = traj.pos.astype(np.float64).copy()
    uz = R[:, 2, 2]
    lateral = params.root_radius_mm * np.sqrt(np.clip(1.0 - uz * uz, 0.0, 1.0))
    k_kin = (params.n_kinematic - 1) / (params.n_particles - 1)
    # Heights of the two ends of the kinematic segment above the tip: (1 - kappa) L u_z.
    low_end = np.minimum((1.0 - k_kin) * params.length_mm * uz, params.length_mm * uz)
    z_min = np.maximum(-params.max_press_mm, lateral - low_end)
    clamped = pos[:, 2] < z_min - 1e-9
    pos[:, 2] = np.maximum(pos[:, 2], z_min)
    # Motion direction with history: hold the last defined direction while the tip rests.
    step = np.diff(pos[:, :2], axis=0, prepend=pos[:1, :2])
    n = np.linalg.norm(step, axis=-1)
    moving = n > max(params.min_motion_mm, 1e-12)
    unit = np.where(moving[:, None], step / np.where(moving, n, 1.0)[:, None], 0.0)
    last = np.maximum.accumulate(np.where(moving, np.arange(len(pos)), -1))
    vhat = np.where((last >= 0)[:, None], unit[np.maximum(last, 0)], 0.0)
    return pos, R, clamped, vhat


def _unit2(vx: np.ndarray, vy: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalise 2D vectors (vx, vy); where they vanish use the fallback (fx, fy) (already unit)."""
    n = np.sqrt(vx * vx + vy * vy)
    ok = n > 1e-6
    inv = np.where(ok, 1.0 / np.where(ok, n, 1.0), 0.0).astype(vx.dtype)
    return np.where(ok, vx * inv, fx), np.where(ok, vy * inv, fy)


def _run_particles(
    geo: BrushGeometry,
    pos: np.ndarray,
    R: np.ndarray,
    vhat: np.ndarray,
    last: np.ndarray,
    record: bool,
) -> tuple[np.ndarray, list[list[np.ndarray]], np.ndarray, np.ndarray | None]:
    """The particle loop for B trajectories of T frames.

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
            dax, day = _unit2(
                -u[:, 0:1] + f32(prm.fold_fan) * rhx, -u[:, 1:2] + f32(prm.fold_fan) * rhy, rhx, rhy
            )
            # eq. (2): d_k = (w_t d_k^axis - (1 - w_t) v_hat) / |...|.
            vx, vy = vhat[:, t, 0:1].astype(f32), vhat[:, t, 1:2].astype(f32)
            dx, dy = _unit2(w[:, None] * dax - (1 - w[:, None]) * vx, w[:, None] * day - (1 - w[:, None]) * vy, dax, day)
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


def simulate_batch(
    trajs: Sequence[Trajectory],
    params: BrushParams = BrushParams(),
    canvas: Canvas = DEFAULT_CANVAS,
    seed: int = 0,
    *,
    record_particles: bool = False,
    ink: bool = True,
) -> list[SimResult]:
    """Simulate several trajectories with one brush (roots sampled from ``seed``).

    The particle update runs on all trajectories at once; shorter trajectories are padded
    by holding their last pose and their results cut back to their own length. Each
    result is identical to ``simulate`` of that trajectory alone.

    Args:
        trajs: trajectories (each >= 2 frames, finite, unit quaternions).
        params: brush parameters.
        canvas: canvas on which the ink is deposited.
        seed: seed of the bristle-root sampling (the only random step).
        record_particles: keep every frame's particles (T, N_h, N_p, 3) float32 in the result
            (12 bytes per particle per frame: 115 MB for the default brush over 384 frames).
        ink: deposit ink (False leaves a blank image; contours and states are still computed).
    """
    trajs = list(trajs)
    if not trajs:
        return []
    for k, tr in enumerate(trajs):
        _validate(tr, k if len(trajs) > 1 else None)
    geo = make_brush(params, seed)
    prepared = [prepare_poses(tr, params) for tr in trajs]
    T = max(len(tr) for tr in trajs)

    def pad(a: np.ndarray) -> np.ndarray:
        return np.concatenate([a, np.repeat(a[-1:], T - len(a), axis=0)], axis=0) if len(a) < T else a

    pos = np.stack([pad(p[0]) for p in prepared])
    R = np.stack([pad(p[1]) for p in prepared])
    vhat = np.stack([pad(p[3]) for p in prepared])
    last = np.array([len(tr) - 1 for tr in trajs])
    t0 = time.perf_counter()
    chi, contact_xy, final, rec = _run_particles(geo, pos, R, vhat, last, record_particles)
    t_particles = time.perf_counter() - t0

    results = []
    Nh, P = int(params.n_bristles), int(params.n_particles)
    for b, tr in enumerate(trajs):
        Tb = len(tr)
        n_contact = np.array([len(c) for c in contact_xy[b][:Tb]], dtype=np.int64)
        has = n_contact >= params.min_contact_particles
        contours = np.full((Tb, N_POINTS, 2), np.nan)
        acc = InkAccumulator(canvas)
        exposure = frame_exposure(tr.t)
        t_sec = t_ink = 0.0
        for t in np.flatnonzero(has):
            t0 = time.perf_counter()
            contours[t] = footprint_contour(contact_xy[b][t], params)
            t1 = time.perf_counter()
            if ink:
                acc.add(contours[t], exposure=float(exposure[t]))
            t_sec += t1 - t0
            t_ink += time.perf_counter() - t1
        states = ContactStates.empty(Tb)
        if np.any(has):
            mu, sigma, F = encode_canonical(contours[has])
            states.c[has] = 1.0
            states.mu[has], states.sigma[has], states.F[has] = mu, sigma, F
        final_b = final[b].reshape(3, Nh, P).transpose(1, 2, 0).copy()
        parts = rec[b, :Tb].reshape(Tb, 3, Nh, P).transpose(0, 2, 3, 1).copy() if rec is not None else None
        results.append(
            SimResult(
                contact=states,
                chi=chi[b, :Tb].copy(),
                n_contact=n_contact,
                contours=contours,
                ink=acc.image(),
                clamped=prepared[b][2],
                pos=prepared[b][0],
                final_particles=final_b,
                particles=parts,
                params=params,
                canvas=canvas,
                seed=int(seed),
                timings={"particles_s": t_particles / len(trajs), "sections_s": t_sec, "ink_s": t_ink},
            )
        )
    return results


def simulate(
    traj: Trajectory,
    params: BrushParams = BrushParams(),
    canvas: Canvas = DEFAULT_CANVAS,
    seed: int = 0,
    *,
    record_particles: bool = False,
    ink: bool = True,
) -> SimResult:
    """Simulate one trajectory: contact states, contact fraction, footprints and ink.

    See :func:`simulate_batch` for the arguments. Raises ValueError for a trajectory with
    fewer than 2 frames, non-finite poses or non-unit quaternions. Poses pushed far
    through the paper are clamped (``SimResult.clamped``), never simulated as given.
    """
    return simulate_batch([traj], params, canvas, seed, record_particles=record_particles, ink=ink)[0]
