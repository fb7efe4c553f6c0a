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
from typing import Literal, Sequence

import numpy as np

from ..canvas import DEFAULT_CANVAS, Canvas
from ..contact import N_POINTS, ContactStates, encode_canonical
from ..geometry import quat_to_matrix
from ..trajectory import UNIT_QUAT_TOL, Trajectory
from . import kernels
from .air import AIR_RELAX_TOL_MM, AirModel, UpperLevels
from .brush import BrushGeometry, make_brush
from .ink import InkAccumulator, frame_exposure
from .params import BrushParams
from . import reference_section
from .reference import W_SATURATION, run_particles_reference, unit2
from .section import footprint_contours

__all__ = ["SimResult", "simulate", "simulate_batch", "prepare_poses", "ENGINES", "AIR_MODES"]

#: Longest window of frames whose upper levels run in closed form (:class:`~callibench.sim.air.UpperLevels`).
WINDOW_FRAMES = 192

#: ``engine`` values: the fast loop, or the reference loop that rendered the committed rows.
ENGINES = ("fast", "reference")
#: ``air`` values of the fast engine: closed-form air (:mod:`callibench.sim.air`) or every frame in full.
AIR_MODES = ("cheap", "full")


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
    #: wall-clock seconds of the particle loop (a batch's share), the cross-sections and the ink;
    #: "air_frames": frames of the batch run in closed-form air; "upper_frames": frames whose upper
    #: levels ran in closed form (:class:`~callibench.sim.air.UpperLevels`), "upper_levels_mean" their mean count
    timings: dict[str, float] = field(default_factory=dict)
    #: (T,) bool, frames run in closed-form air (:mod:`callibench.sim.air`); all False for
    #: ``air="full"`` and the reference engine
    air: np.ndarray | None = None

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


def _to_level_major(a: np.ndarray, Nh: int, P: int) -> np.ndarray:
    """(..., 3, N_h * N_p) bristle-major -> (..., 3, N_p * N_h) level-major, contiguous."""
    lead = a.shape[:-1]
    return np.ascontiguousarray(np.swapaxes(a.reshape(*lead, Nh, P), -1, -2)).reshape(*lead, P * Nh)


class _FoldPoses:
    """The pose-only quantities of the contact folding, computed once per distinct handle
    rotation among the frames that fold (one for the /s protocol's vertical brush), in chunks;
    the per-frame loop keeps only what depends on the state (chi_t, w_t, d_k).

    ell (B, T, P): penetration length of each level's axial reference, mm; ramp (B, T, P): its
    spreading ramp; ``at(t)`` gives the frame's in-plane radial offsets rxy (B, 2 N_h: all x,
    then all y), d_k^axis daxy (B, 2 N_h), the axial blend (B, 1) and axial u_xy (B, 2 N_h).
    """

    CHUNK = 256

    def __init__(self, prm: BrushParams, Rf: np.ndarray, a_z_all: np.ndarray, roots: np.ndarray,
                 pen_frames: np.ndarray) -> None:
        f32 = np.float32
        self.prm, self.roots = prm, roots
        self.sin_par = f32(np.sin(prm.parallel_angle))
        # Penetration length ell_k = |a_k - c_k| = depth / u_z along the axis. Near a parallel
        # axis c_k runs away, so u_z is floored at sin(parallel_angle).
        uz_safe = np.maximum(Rf[:, :, 2, 2], f32(np.sin(prm.parallel_angle)))
        self.ell = np.maximum(-a_z_all, 0.0) / uz_safe[:, :, None]
        self.ramp = np.clip(self.ell / f32(prm.spread_ramp_mm), 0.0, 1.0)
        # Distinct rotations (all batch members at once) of the folding frames, in order of use.
        B, T = Rf.shape[:2]
        keys = np.ascontiguousarray(Rf[:, pen_frames].transpose(1, 0, 2, 3).reshape(len(pen_frames), B * 9))
        if len(pen_frames):
            uniq, first, inv = np.unique(keys, axis=0, return_index=True, return_inverse=True)
            order = np.argsort(first)
            rank = np.empty_like(order)
            rank[order] = np.arange(len(order))
            self.rots = Rf[:, pen_frames[first[order]]]  # (B, U, 3, 3)
            self.row = np.full(T, -1, dtype=np.int64)
            self.row[pen_frames] = rank[inv.reshape(-1)]
        else:
            self.rots = Rf[:, :0]
            self.row = np.full(T, -1, dtype=np.int64)
        self._c0 = -1
        self._chunk: dict[str, np.ndarray] = {}

    def at(self, t: int) -> dict[str, np.ndarray]:
        r = int(self.row[t])
        c0 = (r // self.CHUNK) * self.CHUNK
        if c0 != self._c0:
            self._c0, self._chunk = c0, self._compute(c0, min(c0 + self.CHUNK, self.rots.shape[1]))
        i = r - c0
        return {k: v[:, i] for k, v in self._chunk.items()}

    def _compute(self, r0: int, r1: int) -> dict[str, np.ndarray]:
        f32, prm = np.float32, self.prm
        Rt = self.rots[:, r0:r1]  # (B, n, 3, 3)
        u = Rt[..., :, 2]  # handle axis (B, n, 3), +z up the handle
        # In-plane radial offsets of the bristles, P_par R_t r_h, (B, n, Nh) each.
        rr = np.matmul(Rt, self.roots)  # (B, n, 3, Nh)
        rx, ry = rr[:, :, 0], rr[:, :, 1]
        rn = np.sqrt(rx * rx + ry * ry)
        ok = rn > 1e-9
        rhx = np.where(ok, rx / np.where(ok, rn, 1.0), 1.0)
        rhy = np.where(ok, ry / np.where(ok, rn, 1.0), 0.0)
        # d_k^axis: P_par(a_k - c_k) / |.| is the horizontal direction of -u; the bristle's
        # own radial direction (weight fold_fan) keeps it defined for a vertical handle.
        dax, day = unit2(-u[..., 0:1] + f32(prm.fold_fan) * rhx, -u[..., 1:2] + f32(prm.fold_fan) * rhy, rhx, rhy)
        # Orthogonal projection (axis within parallel_angle of the paper) keeps a_k's xy (offset
        # 0); between one and two times that angle the two blend linearly.
        axial = np.clip((u[..., 2:3] - self.sin_par) / self.sin_par, 0.0, 1.0).astype(f32)  # (B, n, 1)
        Nh = rx.shape[-1]
        uxy = np.concatenate([np.repeat(axial * u[..., 0:1], Nh, -1), np.repeat(axial * u[..., 1:2], Nh, -1)], axis=-1)
        return {"rxy": np.concatenate([rx, ry], axis=-1), "daxy": np.concatenate([dax, day], axis=-1),
                "axial": axial, "uxy": uxy}


def _run_particles(
    geo: BrushGeometry,
    pos: np.ndarray,
    R: np.ndarray,
    vhat: np.ndarray,
    last: np.ndarray,
    record: bool,
    cheap_air: bool = True,
) -> tuple[np.ndarray, list[list[np.ndarray]], np.ndarray, np.ndarray | None, np.ndarray]:
    """The particle loop for B trajectories of T frames.

    pos (B, T, 3), R (B, T, 3, 3), vhat (B, T, 2), last (B,) index of each trajectory's own
    last frame. Returns chi (B, T), contact particle xy per trajectory and frame (lists of
    (n, 2) float32), each trajectory's particles at its last frame (B, N_h, N_p, 3), every
    frame's particles (B, T, N_h, N_p, 3) (a view) or None, and the frames run in
    closed-form air (T,) bool (:mod:`callibench.sim.air`).

    Same arithmetic per particle as :func:`~callibench.sim.reference.run_particles_reference`
    (bit-identical with ``cheap_air=False``), on a level-major layout: particle k of bristle
    n is column k * N_h + n, so the levels near the paper, where all contact work happens,
    are contiguous blocks, and the kinematic particles are one block that is copied, not
    integrated.
    """
    prm = geo.params
    B, T = pos.shape[:2]
    Nh, P, nk = int(prm.n_bristles), int(prm.n_particles), int(prm.n_kinematic)
    M = Nh * P
    F = nk * Nh  # first free column
    f32 = np.float32
    eps = f32(prm.contact_eps_mm)
    L = float(prm.length_mm)
    rest = _to_level_major(geo.rest, Nh, P)  # (3, M)
    gain_free = np.repeat(geo.gain.astype(f32), Nh)[F:]  # (M - F,), s_k per free particle
    gain32 = geo.gain.astype(f32)
    beta = geo.beta.astype(f32)
    one_minus_kappa_L = ((1.0 - geo.kappa) * L).astype(f32)  # (P,)
    roots = geo.root_offset.T.astype(f32)  # (3, Nh)
    sin_par = np.sin(prm.parallel_angle)
    damping = f32(prm.damping)
    keep = f32(1.0 - prm.friction)

    Rf = R.astype(f32)
    pf = pos.astype(f32)
    # Axial reference heights a_z = p_z + (1 - kappa_k) L u_z of every frame (B, T, P), as the
    # reference computes them per frame; pen marks the penetrating free levels.
    a_z_all = pf[:, :, 2:3] + one_minus_kappa_L[None, None, :] * Rf[:, :, 2, 2][:, :, None]
    pen_all = a_z_all < 0.0
    pen_all[:, :, :nk] = False
    fold = _FoldPoses(prm, Rf, a_z_all, roots, np.flatnonzero(pen_all.any(axis=(0, 2))))
    # First penetrating level of each frame over the batch (P where none).
    pen_lv = pen_all.any(axis=0)  # (T, P)
    pen_first = np.where(pen_lv.any(axis=-1), pen_lv.argmax(axis=-1), P)
    # Frames where every level from the first penetrating one down penetrates, in every trajectory.
    pen_tail = np.all(pen_all | (np.arange(P)[None, :] < pen_first[:, None])[None], axis=(0, 2))  # (T,)
    vh32 = vhat.astype(f32)
    zeros_B = np.zeros(B)
    last_frames = {int(v) for v in last}
    air = AirModel(geo, pos, R, pen_all.any(axis=-1)) if cheap_air else None
    if air is not None and not air.enabled:
        air = None

    use_kernels = kernels.AVAILABLE
    zmin_k = np.empty((B, P), dtype=f32)  # the compiled integration's lowest height per level
    nlow_k = np.zeros((B, P), dtype=np.int64)  # and its count of particles within eps
    npred_k = np.zeros(B, dtype=np.int64)  # particles within eps from the first such level on
    levels_k = np.zeros(2, dtype=np.int64)  # first level within eps, first below the paper
    x = np.empty((B, 3, M), dtype=f32)
    x_prev = np.empty_like(x)
    tmp = np.empty_like(x)
    tgt = np.empty_like(x)
    rec = np.empty((B, T, 3, M), dtype=f32) if record else None
    chi = np.zeros((B, T), dtype=np.float64)
    contact_xy: list[list[np.ndarray]] = [[] for _ in range(B)]
    final = np.empty((B, 3, M), dtype=f32)
    was = np.zeros((B, P, Nh), dtype=bool)  # contact in the previous frame
    was_from = P  # was is False below this level
    empty = np.zeros((0, 2), dtype=f32)
    touched = True  # the previous frame had contact work (or is frame 0's placement)
    next_try = 1
    air_mask = np.zeros(T, dtype=bool)
    # Upper levels in closed form while the tip works (UpperLevels): c0 is the first column
    # integrated, lv0 the first level searched for contact (0 and F without a window).
    win: UpperLevels | None = None
    next_win = 1
    c0, lv0 = F, 0
    Rrest_key: np.ndarray | None = None
    Rrest = np.empty_like(x)  # R_t rest of the frame's rotation Rrest_key, columns Rrest_from..
    Rrest_from = 0
    rest_cols: dict[int, np.ndarray] = {}  # rest[:, c:] contiguous, per first column c
    upper_lv = np.zeros(T, dtype=np.int64)  # levels run in closed form per frame (0: none)

    def close_window(i_last: int) -> None:
        """Write the window's upper levels of frames t0 + i_last (x) and the one before (x_prev)."""
        k = win.K
        x.reshape(B, 3, P, Nh)[:, :, :k] = win.state(i_last)
        x_prev.reshape(B, 3, P, Nh)[:, :, :k] = win.state(i_last - 1)

    t = 0
    while t < T:
        air_try = air is not None and t >= next_try and not touched and air.candidate[t]
        if win is not None and air_try:  # leave the window before trying cheap air
            close_window(t - 1 - win.t0)
            upper_lv[t : win.t_end] = 0
            win, c0, lv0 = None, F, 0
        if win is None and air is not None and t >= next_win and not air_try and t >= 1:
            cand = UpperLevels(air, t, x.reshape(B, 3, P, Nh), x_prev.reshape(B, 3, P, Nh), WINDOW_FRAMES, pen_all)
            if cand.ok:
                win, c0, lv0 = cand, cand.K * Nh, cand.K
                upper_lv[t : cand.t_end] = cand.K
            else:
                next_win = t + 16
        # Cheap air: from a relaxed, untouched state, run the candidate frames ahead in closed form.
        if air_try:
            A1, r1 = air.fit(x.reshape(B, 3, P, Nh))
            A2, r2 = air.fit(x_prev.reshape(B, 3, P, Nh))
            resid = max(r1, r2)
            if resid > AIR_RELAX_TOL_MM:
                next_try = t + air.frames_to_relax(resid)
            else:
                t1 = t + int(np.argmin(air.candidate[t:])) if not air.candidate[t:].all() else T
                n, A = air.run(t, t1, A1, A2)
                if n == 0:
                    next_try = t + 8  # the lagging tuft dips below the margin: integrate for a while
                else:
                    xs = np.empty((B, 3, P, Nh), dtype=f32)
                    for i in range(n):
                        ti = t + i
                        if rec is not None:
                            air.reconstruct(A[i], xs)
                            rec[:, ti] = xs.reshape(B, 3, M)
                        if ti in last_frames:
                            for b in np.flatnonzero(last == ti):
                                air.reconstruct(A[i, b : b + 1], xs[b : b + 1])
                                final[b] = xs[b].reshape(3, M)
                        for b in range(B):
                            contact_xy[b].append(empty)
                    air.reconstruct(A[n - 1], x.reshape(B, 3, P, Nh))
                    if n >= 2:
                        air.reconstruct(A[n - 2], x_prev.reshape(B, 3, P, Nh))
                    else:
                        air.reconstruct(A1, x_prev.reshape(B, 3, P, Nh))
                    air_mask[t : t + n] = True
                    t += n
                    next_try = t + 1
                    continue

        Rt = Rf[:, t]  # (B, 3, 3)
        pt = pf[:, t]  # (B, 3)
        # Targets of eq. (1): p_t + R_t rest_k.
        # R_t rest is kept while the rotation repeats (the /s protocol's brush never turns), and
        # inside a window only for the integrated columns c0.. (a turning brush's frames).
        need = 0 if win is None else c0
        if Rrest_key is None or need < Rrest_from or not np.array_equal(Rt, Rrest_key):
            Rrest_key, Rrest_from = Rt.copy(), need
            if need not in rest_cols:
                rest_cols[need] = np.ascontiguousarray(rest[:, need:])
            np.matmul(Rt, rest_cols[need], out=Rrest[:, :, need:])
        fused = use_kernels and t > 0
        if fused:
            # Steps 1-3 and each level's lowest height / count within eps in one compiled sweep.
            kernels.integrate(x, x_prev, Rrest, pt, gain_free, damping, c0, F, win is None, lv0, Nh, eps,
                              zmin_k, nlow_k, npred_k, levels_k)
            x, x_prev = x_prev, x
        else:
            if win is None:
                np.add(Rrest, pt[:, :, None], out=tgt)
            else:
                np.add(Rrest[:, :, c0:], pt[:, :, None], out=tgt[:, :, c0:])
            if t == 0:
                x[...] = tgt
                x_prev[...] = tgt
            else:
                # 1. Explicit integration of the free particles: x_hat = x + damping (x - x_prev).
                tf = tmp[:, :, c0:]
                np.subtract(x[:, :, c0:], x_prev[:, :, c0:], out=tf)
                x, x_prev = x_prev, x
                xf = x[:, :, c0:]
                np.multiply(tf, damping, out=xf)
                xf += x_prev[:, :, c0:]
                # 3. Alignment projection, eq. (3): x_hat + s_k (p_tgt - x_hat).
                np.subtract(tgt[:, :, c0:], xf, out=tf)
                tf *= gain_free[c0 - F:]
                xf += tf
                # 2. Root placement: the kinematic particles follow the handle rigidly.
                if win is None:
                    x[:, :, :F] = tgt[:, :, :F]
        xl = x.reshape(B, 3, P, Nh)
        zl = xl[:, 2]  # (B, P, Nh)
        # chi_t before contact handling drives w_t and the spreading (eq. 2); the first level
        # within eps (k_low) and the first below the paper (k_neg) of the state before contact handling.
        if fused:
            k_low, k_neg = int(levels_k[0]), int(levels_k[1])
            chi_pred = npred_k / M if k_low < P else zeros_B
        else:
            zmin = zl[:, lv0:].min(axis=-1)  # (B, P - lv0)
            lowest = zmin.min(axis=0) if B > 1 else zmin[0]  # (P - lv0,) over the batch
            low_lv = lowest <= eps
            k_low = lv0 + int(low_lv.argmax()) if low_lv.size and (low_lv[-1] or low_lv.any()) else P
            k_neg = P
            if k_low < P:
                chi_pred = np.count_nonzero(zl[:, k_low:] <= eps, axis=(1, 2)) / M
                below = lowest < 0.0  # below the paper implies within eps of it
                if below.any():
                    k_neg = lv0 + int(below.argmax())
            else:
                chi_pred = zeros_B

        # 4. Contact folding where the axial reference a_k = p + (1 - kappa_k) L u is below the paper.
        k0 = int(pen_first[t])
        any_pen = k0 < P
        if any_pen:
            pen = pen_all[:, t]
            fp = fold.at(t)
            w = np.minimum(np.maximum(chi_pred / W_SATURATION, 0.0), 1.0).astype(f32)[:, None]  # (B, 1), clipped
            # eq. (2): d_k = (w_t d_k^axis - (1 - w_t) v_hat) / |...|, x and y side by side (B, 2 Nh).
            vxy = np.repeat(vh32[:, t], Nh, axis=-1)
            g = w * fp["daxy"] - (1 - w) * vxy
            n = np.hypot(g[:, :Nh], g[:, Nh:])
            if n.min() > 1e-6:
                g[:, :Nh] /= n
                g[:, Nh:] /= n
            else:  # the two directions cancel: fall back on d_k^axis
                ok = np.concatenate([n, n], axis=-1) > 1e-6
                g = np.where(ok, g / np.where(ok, np.concatenate([n, n], axis=-1), 1.0), fp["daxy"])
            # Pi_cf's folded target inside eq. (3) adds s_k (q_k - p_tgt) to the step-3 result:
            # s_k ell_k (axial u_xy + axial d_k) + s_k (g_k - 1) beta_k r_xy, i.e. per level the
            # two coefficients (s_k ell_k, s_k spread beta_k) times the two rows (B, 2, 2 Nh).
            sk = gain32[k0:]
            ell = fold.ell[:, t, k0:]  # (B, K)
            # Radial spreading grows with chi_t, ramped in over spread_ramp_mm of fold length.
            spread = (f32(prm.spreading) * chi_pred.astype(f32))[:, None] * fold.ramp[:, t, k0:]
            coef = np.empty((B, P - k0, 2), dtype=f32)  # (B, K, 2), contiguous as np.stack's
            np.multiply(sk, ell, out=coef[..., 0])
            np.multiply(sk, spread * beta[k0:], out=coef[..., 1])
            rows = np.empty((B, 2, 2 * Nh), dtype=f32)  # (B, 2, 2 Nh)
            np.multiply(g, fp["axial"], out=rows[:, 0])
            rows[:, 0] += fp["uxy"]
            rows[:, 1] = fp["rxy"]
            off = np.matmul(coef, rows)  # (B, K, 2 Nh)
            xl[:, 0, k0:] += off[:, :, :Nh]
            xl[:, 1, k0:] += off[:, :, Nh:]
            if pen_tail[t]:  # the usual case: every level from the first penetrating one down
                zl[:, k0:] = 0.0
            else:
                zl[:, k0:][pen[:, k0:]] = 0.0
        # Unilateral paper constraint, only on the levels that reach below it (the fold put
        # the penetrating levels at z = 0 and moved no z otherwise).
        kz = k_neg
        if kz < P and not use_kernels:
            np.maximum(zl[:, kz:], 0.0, out=zl[:, kz:])

        # Contact bookkeeping over the levels that reach the paper: within eps before the
        # fold, or penetrating (put on the paper by it).
        kc = min(k_low, k0)
        if kc < P and use_kernels:
            # z >= 0, the contact set, friction and the contact xy in one compiled sweep each.
            fric = t > 0 and was_from < P
            counts = np.empty(B, dtype=np.int64)
            for b in range(B):
                xy = kernels.contact_pass(x[b], x_prev[b], was[b], kz, kc, was_from, fric, eps, keep, Nh)
                counts[b] = xy.shape[1]
                contact_xy[b].append(xy.T if counts[b] else empty)
            was_from = kc
            chi[:, t] = counts / M
            touched = True
        elif kc < P:
            now = zl[:, kc:] <= eps  # (B, P - kc, Nh)
            # Friction: particles in contact now and in the previous frame keep only
            # (1 - friction) of their tangential displacement.
            if t > 0 and was_from < P:
                both = now & was[:, kc:]
                if both.any():
                    xs_, ps_ = xl[:, :2, kc:], x_prev.reshape(B, 3, P, Nh)[:, :2, kc:]  # x and y at once
                    np.copyto(xs_, ps_ + keep * (xs_ - ps_), where=both[:, None])
            was[:, min(was_from, kc):] = False
            was[:, kc:] = now
            was_from = kc
            counts = np.count_nonzero(now, axis=(1, 2))
            chi[:, t] = counts / M
            for b in range(B):
                if counts[b]:  # (n, 2), a view of a fresh copy, in the order of a boolean mask
                    contact_xy[b].append(np.compress(now[b].ravel(), xl[b, :2, kc:].reshape(2, -1), axis=1).T)
                else:
                    contact_xy[b].append(empty)
            touched = True
        else:
            if was_from < P:
                was[:, was_from:] = False
                was_from = P
            for b in range(B):
                contact_xy[b].append(empty)
            touched = bool(any_pen)
        if win is not None and t == win.t_end - 1:
            close_window(t - win.t0)
            win, c0, lv0 = None, F, 0
            next_win = t + 1
        if rec is not None:
            rec[:, t] = x
            if win is not None:
                rec[:, t].reshape(B, 3, P, Nh)[:, :, : win.K] = win.state(t - win.t0)
        if t in last_frames:
            for b in np.flatnonzero(last == t):
                final[b] = x[b]
                if win is not None:
                    final[b].reshape(3, P, Nh)[:, : win.K] = win.state(t - win.t0, b)
        t += 1
    if not np.all(np.isfinite(final)):
        raise FloatingPointError("bristle particles became non-finite; check BrushParams gains")
    final_out = final.reshape(B, 3, P, Nh).transpose(0, 3, 2, 1)  # (B, Nh, P, 3)
    rec_out = rec.reshape(B, T, 3, P, Nh).transpose(0, 1, 4, 3, 2) if rec is not None else None
    return chi, contact_xy, final_out, rec_out, air_mask, upper_lv


def simulate_batch(
    trajs: Sequence[Trajectory],
    params: BrushParams = BrushParams(),
    canvas: Canvas = DEFAULT_CANVAS,
    seed: int = 0,
    *,
    record_particles: bool = False,
    ink: bool = True,
    engine: Literal["fast", "reference"] = "fast",
    air: Literal["cheap", "full"] = "cheap",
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
        engine: "fast" (default) or "reference", the loop that rendered the committed /s rows
            (:mod:`callibench.sim.reference`, every frame integrated; ``air`` does not apply),
            its footprints frame by frame with the frozen code of :mod:`~callibench.sim.reference_section`.
            Kept so that both can be compared and timed in one process.
        air: for the fast engine, "cheap" (default) runs frames with the relaxed tuft well
            above the paper in closed form (:mod:`callibench.sim.air`, the same motion up to
            float rounding and a 1e-3 mm relax tolerance); "full" integrates every frame and
            is bit-identical to the reference engine.
    """
    if engine not in ENGINES:
        raise ValueError(f"simulate: engine must be one of {ENGINES}, got {engine!r}")
    if air not in AIR_MODES:
        raise ValueError(f"simulate: air must be one of {AIR_MODES}, got {air!r}")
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
    Nh, P = int(params.n_bristles), int(params.n_particles)
    t0 = time.perf_counter()
    if engine == "reference":
        chi, contact_xy, fin, rc = run_particles_reference(geo, pos, R, vhat, last, record_particles)
        final = fin.reshape(len(trajs), 3, Nh, P).transpose(0, 2, 3, 1)
        rec = rc.reshape(len(trajs), T, 3, Nh, P).transpose(0, 1, 3, 4, 2) if rc is not None else None
        air_mask = np.zeros(T, dtype=bool)
        upper_lv = np.zeros(T, dtype=np.int64)
    else:
        chi, contact_xy, final, rec, air_mask, upper_lv = _run_particles(geo, pos, R, vhat, last, record_particles,
                                                                         air == "cheap")
    t_particles = time.perf_counter() - t0

    results = []
    for b, tr in enumerate(trajs):
        Tb = len(tr)
        n_contact = np.array([len(c) for c in contact_xy[b][:Tb]], dtype=np.int64)
        has = n_contact >= params.min_contact_particles
        contours = np.full((Tb, N_POINTS, 2), np.nan)
        acc = InkAccumulator(canvas)
        exposure = frame_exposure(tr.t)
        t0 = time.perf_counter()
        on = np.flatnonzero(has)
        if engine == "reference":  # frame by frame with the frozen code of the start
            for t in on:
                contours[t] = reference_section.footprint_contour(contact_xy[b][t], params)
        elif len(on):  # the canonical layout of all frames at once (equal to float rounding)
            contours[on] = footprint_contours([contact_xy[b][t] for t in on], params)
        t1 = time.perf_counter()
        if ink:
            if engine == "reference":
                for t in np.flatnonzero(has):
                    acc.add(contours[t], exposure=float(exposure[t]))
            else:  # the same image bit for bit, the scanlines of many frames at once
                acc.add_many(contours[has], exposure[has])
        t_sec, t_ink = t1 - t0, time.perf_counter() - t1
        states = ContactStates.empty(Tb)
        if np.any(has):
            mu, sigma, F = encode_canonical(contours[has])
            states.c[has] = 1.0
            states.mu[has], states.sigma[has], states.F[has] = mu, sigma, F
        final_b = np.ascontiguousarray(final[b])
        up = upper_lv[:Tb]
        parts = np.ascontiguousarray(rec[b, :Tb]) if rec is not None else None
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
                timings={"particles_s": t_particles / len(trajs), "sections_s": t_sec, "ink_s": t_ink,
                         "air_frames": int(air_mask[:Tb].sum()), "upper_frames": int(np.count_nonzero(up)),
                         "upper_levels_mean": float(up[up > 0].mean()) if up.any() else 0.0},
                air=air_mask[:Tb].copy(),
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
    engine: Literal["fast", "reference"] = "fast",
    air: Literal["cheap", "full"] = "cheap",
) -> SimResult:
    """Simulate one trajectory: contact states, contact fraction, footprints and ink.

    See :func:`simulate_batch` for the arguments. Raises ValueError for a trajectory with
    fewer than 2 frames, non-finite poses or non-unit quaternions. Poses pushed far
    through the paper are clamped (``SimResult.clamped``), never simulated as given.
    """
    return simulate_batch([traj], params, canvas, seed, record_particles=record_particles, ink=ink,
                          engine=engine, air=air)[0]
