"""Rotations and bases used throughout callibench.

Quaternions are unit quaternions in scipy order (x, y, z, w). Conversions to and
from matrices go through :class:`scipy.spatial.transform.Rotation`; what scipy
does not offer (sign continuity, array-wise slerp between paired quaternions, the
6D representation, the DCT-II basis as a matrix) is written here.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "normalize_quat",
    "quat_continuity",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_slerp",
    "quat_angle_between",
    "rot6d_to_matrix",
    "matrix_to_rot6d",
    "dct2_basis",
]


def normalize_quat(q: np.ndarray, *, name: str = "quat", tol: float | None = None) -> np.ndarray:
    """Return ``q`` (..., 4) scaled to unit norm.

    With ``tol`` set, quaternions whose norm differs from 1 by more than ``tol`` raise
    ``ValueError`` instead of being rescaled (a sign of corrupt data, not of rounding).
    Zero or non-finite quaternions always raise.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1] != 4:
        raise ValueError(f"{name} must have a last axis of length 4 (x, y, z, w), got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        bad = np.argwhere(~np.all(np.isfinite(q.reshape(-1, 4)), axis=-1)).ravel()
        raise ValueError(f"{name} has non-finite values at index {int(bad[0])}")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    flat = n.reshape(-1)
    if np.any(flat < 1e-12):
        raise ValueError(f"{name} has a zero quaternion at index {int(np.argmax(flat < 1e-12))}")
    if tol is not None:
        off = np.abs(flat - 1.0)
        if np.any(off > tol):
            i = int(np.argmax(off > tol))
            raise ValueError(
                f"{name} is not a unit quaternion at index {i} (norm {flat[i]:.6g}, tolerance {tol}); "
                "store unit quaternions in (x, y, z, w) order"
            )
    return q / n


def quat_continuity(q: np.ndarray) -> np.ndarray:
    """Flip signs along axis 0 of ``q`` (T, 4) so that consecutive quaternions have a
    non-negative dot product. q and -q are the same rotation; interpolation and
    learning need the representative that does not jump."""
    q = np.array(q, dtype=np.float64, copy=True)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"quat must have shape (T, 4), got {q.shape}")
    if len(q) < 2:
        return q
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    # A flip at step i flips every later quaternion relative to the raw sequence.
    flips = np.cumprod(np.where(dots < 0.0, -1.0, 1.0))
    q[1:] *= flips[:, None]
    return q


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) xyzw -> rotation matrices (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) xyzw with w >= 0."""
    m = np.asarray(m, dtype=np.float64)
    q = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat()
    q = np.where(q[:, 3:4] < 0, -q, q)
    return q.reshape(m.shape[:-2] + (4,))


def quat_slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray | float) -> np.ndarray:
    """Spherical linear interpolation between paired unit quaternions.

    q0, q1: (..., 4) xyzw; s: fraction in [0, 1], broadcast against (...).
    Takes the shorter arc (flips q1 when the dot product is negative).
    """
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_t = np.sin(theta)
    near = sin_t < 1e-9
    safe = np.where(near, 1.0, sin_t)
    w0 = np.where(near, 1.0 - s, np.sin((1.0 - s) * theta) / safe)
    w1 = np.where(near, s, np.sin(s * theta) / safe)
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def quat_angle_between(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Geodesic angle in radians, in [0, pi], between paired unit quaternions (..., 4)."""
    dot = np.abs(np.sum(np.asarray(q0, float) * np.asarray(q1, float), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def rot6d_to_matrix(r6: np.ndarray) -> np.ndarray:
    """The continuous 6D rotation representation (Zhou et al., CVPR 2019) -> matrices.

    r6: (..., 6), the first two columns of a rotation matrix, [a1; a2], unnormalised.
    Gram–Schmidt: b1 = a1/|a1|, b2 = unit(a2 - (b1.a2) b1), b3 = b1 x b2.
    Returns (..., 3, 3) with columns b1, b2, b3.
    """
    r6 = np.asarray(r6, dtype=np.float64)
    if r6.shape[-1] != 6:
        raise ValueError(f"r6 must have a last axis of length 6, got shape {r6.shape}")
    a1, a2 = r6[..., :3], r6[..., 3:]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    a2p = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = a2p / np.linalg.norm(a2p, axis=-1, keepdims=True)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def matrix_to_rot6d(m: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> 6D representation (..., 6): first column, then second."""
    m = np.asarray(m, dtype=np.float64)
    return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def dct2_basis(m: int, k: int | None = None) -> np.ndarray:
    """Orthonormal DCT-II basis Phi of shape (m, k) (columns are basis vectors).

    Phi[n, j] = c_j cos(pi (n + 1/2) j / m), c_0 = sqrt(1/m), c_j = sqrt(2/m).
    For a signal x of length m, ``Phi.T @ x`` equals ``scipy.fft.dct(x, norm='ortho')[:k]``
    and ``Phi @ alpha`` inverts it when k = m (eq. 7 of the paper keeps k = K_c).
    """
    if m < 1:
        raise ValueError(f"m must be >= 1, got {m}")
    k = m if k is None else k
    if not 1 <= k <= m:
        raise ValueError(f"k must be in [1, m={m}], got {k}")
    n = np.arange(m)[:, None]
    j = np.arange(k)[None, :]
    phi = np.cos(np.pi * (n + 0.5) * j / m) * np.sqrt(2.0 / m)
    phi[:, 0] = np.sqrt(1.0 / m)
    return phi


# ---------------------------------------------------------------------------------------------
# Cumulative cubic B-spline on SE(3) (positions: cubic B-spline on R^3; rotations: the
# cumulative form on SO(3) through the exponential map, Kim, Kim & Shin 1995). Written in torch
# so that a learner can differentiate through it; :func:`se3_bspline` is the numpy face.
# ---------------------------------------------------------------------------------------------

# Cumulative basis B~_j(u) = sum_k C[j, k] u^k for j = 1, 2, 3 (B~_0 = 1):
#   B~_1 = (5 + 3u - 3u^2 + u^3) / 6,  B~_2 = (1 + 3u + 3u^2 - 2u^3) / 6,  B~_3 = u^3 / 6.
_CUM_BASIS = np.array([[5.0, 3.0, -3.0, 1.0], [1.0, 3.0, 3.0, -2.0], [0.0, 0.0, 0.0, 1.0]]) / 6.0
# Ordinary uniform cubic basis B_j(u), j = 0..3, the same way:
#   B_0 = (1 - u)^3 / 6, B_1 = (4 - 6u^2 + 3u^3) / 6, B_2 = (1 + 3u + 3u^2 - 3u^3) / 6, B_3 = u^3 / 6.
_BASIS = np.array([[1.0, -3.0, 3.0, -1.0], [4.0, 0.0, -6.0, 3.0], [1.0, 3.0, 3.0, -3.0], [0.0, 0.0, 0.0, 1.0]]) / 6.0

__all__ += ["quat_mul_torch", "quat_exp_torch", "quat_log_torch", "se3_bspline_torch", "se3_bspline"]


def quat_mul_torch(a, b):
    """Hamilton product a b of quaternions (..., 4) xyzw (torch), scipy's ``Rotation(a) * Rotation(b)``."""
    import torch

    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        dim=-1,
    )


def quat_exp_torch(r):
    """Rotation vectors r (..., 3), radians, -> unit quaternions (..., 4) xyzw with w >= 0 for |r| <= pi.

    q = (sin(|r|/2) r/|r|, cos(|r|/2)); near |r| = 0 the series of sin(x/2)/x keeps it (and its
    gradient) finite."""
    import torch

    th2 = (r * r).sum(-1, keepdim=True)
    small = th2 < 1e-12
    th = torch.sqrt(torch.where(small, torch.ones_like(th2), th2))
    k = torch.where(small, 0.5 - th2 / 48.0, torch.sin(0.5 * th) / th)
    w = torch.where(small, 1.0 - th2 / 8.0, torch.cos(0.5 * th))
    return torch.cat([k * r, w], dim=-1)


def quat_log_torch(q):
    """Unit quaternions (..., 4) xyzw -> rotation vectors (..., 3), radians, of the shorter arc
    (q and -q give the same vector, |r| <= pi): r = 2 atan2(|v|, |w|) v / |v| with v signed as w."""
    import torch

    v, w = q[..., :3], q[..., 3:]
    sgn = torch.where(w < 0, -torch.ones_like(w), torch.ones_like(w))
    v, w = v * sgn, w * sgn
    s2 = (v * v).sum(-1, keepdim=True)
    small = s2 < 1e-12
    s = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))
    # 2 atan2(s, w) / s -> 2 / w (1 - s^2 / (3 w^2)) as s -> 0 (w -> 1 for a unit quaternion).
    k = torch.where(small, 2.0 / w * (1.0 - s2 / (3.0 * w * w)), 2.0 * torch.atan2(s, w) / s)
    return k * v


def _pad_controls(pos, quat):
    """Reflect one control pose past each end (P_-1 = 2 P_0 - P_1; R_-1 = R_0 Exp(-Log(R_0^-1 R_1)))
    so that the spline starts at P_0, R_0 and ends at P_N-1, R_N-1 exactly."""
    import torch

    conj = torch.tensor([-1.0, -1.0, -1.0, 1.0], dtype=quat.dtype, device=quat.device)
    p = torch.cat([2 * pos[..., :1, :] - pos[..., 1:2, :], pos, 2 * pos[..., -1:, :] - pos[..., -2:-1, :]], dim=-2)
    d0 = quat_log_torch(quat_mul_torch(quat[..., :1, :] * conj, quat[..., 1:2, :]))
    d1 = quat_log_torch(quat_mul_torch(quat[..., -2:-1, :] * conj, quat[..., -1:, :]))
    q_first = quat_mul_torch(quat[..., :1, :], quat_exp_torch(-d0))
    q_last = quat_mul_torch(quat[..., -1:, :], quat_exp_torch(d1))
    return p, torch.cat([q_first, quat, q_last], dim=-2)


def se3_bspline_torch(pos, quat, s, *, pad: bool = True):
    """Uniform cumulative cubic B-spline on SE(3), evaluated at control-index times ``s`` (torch).

    Args:
        pos: (..., N, 3) control positions (any unit, e.g. mm), N >= 2 (N >= 4 without ``pad``).
        quat: (..., N, 4) control orientations, unit quaternions xyzw (sign flips between
            neighbours are resolved here, so q and -q give the same curve).
        s: (K,) or (..., K) times in units of the knot spacing: control pose i sits at s = i.
            Values outside the valid range are clamped to it.
        pad: True (default): one reflected control pose is added past each end, so the curve
            is defined on s in [0, N - 1] and passes exactly through the first and last control
            pose. False: the plain spline, defined on s in [1, N - 2].

    Returns:
        ``(pos, quat)``: (..., K, 3) and (..., K, 4) unit quaternions, differentiable w.r.t.
        ``pos`` and ``quat``. On segment i (s = i + u, u in [0, 1)), with controls i-1..i+2,

            p(s) = sum_j B_j(u) P_{i-1+j},
            R(s) = R_{i-1} prod_{j=1..3} Exp(B~_j(u) Log(R_{i+j-2}^-1 R_{i+j-1})),

        B_j the uniform cubic basis and B~_j its cumulative sums. A cubic B-spline approximates,
        it does not interpolate: at a knot, p(i) = (P_{i-1} + 4 P_i + P_{i+1}) / 6. Both parts
        are C2 in s (position to its second derivative; orientation to angular acceleration).
    """
    import torch

    if pos.shape[-1] != 3 or quat.shape[-1] != 4 or pos.shape[:-1] != quat.shape[:-1]:
        raise ValueError(f"pos must be (..., N, 3) and quat (..., N, 4) with the same N; got {tuple(pos.shape)} and {tuple(quat.shape)}")
    N = pos.shape[-2]
    if N < (2 if pad else 4):
        raise ValueError(f"the SE(3) spline needs at least {2 if pad else 4} control poses{'' if pad else ' without padding'}, got {N}")
    quat = quat / torch.linalg.norm(quat, dim=-1, keepdim=True)
    # Sign continuity (q_i . q_{i-1} >= 0), so that q_{i-1} Exp(...) stays on one sheet of S^3.
    dots = (quat[..., 1:, :] * quat[..., :-1, :]).sum(-1)
    flips = torch.cumprod(torch.where(dots < 0, -torch.ones_like(dots), torch.ones_like(dots)), dim=-1)
    quat = torch.cat([quat[..., :1, :], quat[..., 1:, :] * flips[..., None]], dim=-2)
    if pad:
        pos, quat = _pad_controls(pos, quat)
        s = s + 1.0
    n = pos.shape[-2]
    s = torch.as_tensor(s, dtype=pos.dtype, device=pos.device)
    s = s.clamp(1.0, n - 2.0)
    i = torch.floor(s).clamp(max=n - 3).long()  # segment index: controls i-1 .. i+2
    u = (s - i.to(s.dtype))[..., None]  # (..., K, 1)
    powers = torch.cat([torch.ones_like(u), u, u * u, u * u * u], dim=-1)  # (..., K, 4)
    B = powers @ torch.as_tensor(_BASIS, dtype=pos.dtype, device=pos.device).T  # (..., K, 4)
    Bc = powers @ torch.as_tensor(_CUM_BASIS, dtype=pos.dtype, device=pos.device).T  # (..., K, 3)

    batch = pos.shape[:-2]
    K = s.shape[-1]
    i = i.expand(*batch, K) if i.ndim == 1 else i

    def take(x, off):  # x (..., n, D) -> rows i + off: (..., K, D)
        idx = (i + off)[..., None].expand(*i.shape, x.shape[-1])
        return torch.gather(x, -2, idx)

    p_out = sum(B[..., j : j + 1] * take(pos, j - 1) for j in range(4))
    conj = torch.tensor([-1.0, -1.0, -1.0, 1.0], dtype=quat.dtype, device=quat.device)
    # Relative rotations d_k = Log(R_{k-1}^-1 R_k) for k = 1..n-1, stored at index k.
    d = quat_log_torch(quat_mul_torch(quat[..., :-1, :] * conj, quat[..., 1:, :]))
    d = torch.cat([torch.zeros_like(d[..., :1, :]), d], dim=-2)
    q_out = take(quat, -1)
    for j in range(1, 4):
        q_out = quat_mul_torch(q_out, quat_exp_torch(Bc[..., j - 1 : j] * take(d, j - 1)))
    q_out = q_out / torch.linalg.norm(q_out, dim=-1, keepdim=True)
    return p_out, q_out


def se3_bspline(
    pos: np.ndarray, quat: np.ndarray, t: np.ndarray, *, t0: float = 0.0, dt: float = 1.0, pad: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Evaluate the cumulative cubic SE(3) B-spline of control poses at times ``t`` (numpy, float64).

    Args:
        pos: (N, 3) control positions, mm. quat: (N, 4) unit quaternions xyzw.
        t: (K,) query times, s; control pose i sits at t0 + i dt (uniform knots).
        t0: time of the first control pose, s. dt: knot spacing, s (> 0).
        pad: see :func:`se3_bspline_torch` (True: the curve spans [t0, t0 + (N-1) dt] and starts and
            ends exactly at the first and last control pose; times outside are clamped).

    Returns:
        (K, 3) positions, mm, and (K, 4) unit quaternions xyzw (sign-continuous along t when the
        controls are). The spline approximates the interior control poses (it does not pass
        through them): see :func:`se3_bspline_torch`.
    """
    import torch

    if not dt > 0:
        raise ValueError(f"dt must be > 0 s, got {dt}")
    pos = np.asarray(pos, dtype=np.float64)
    quat = normalize_quat(quat, name="quat")
    if pos.ndim != 2 or pos.shape[1] != 3 or quat.shape != (len(pos), 4):
        raise ValueError(f"pos must be (N, 3) mm and quat (N, 4) xyzw; got {pos.shape} and {quat.shape}")
    if not np.all(np.isfinite(pos)):
        raise ValueError("pos has non-finite values")
    s = (np.asarray(t, dtype=np.float64).reshape(-1) - t0) / dt
    p, q = se3_bspline_torch(torch.from_numpy(pos), torch.from_numpy(quat), torch.from_numpy(s), pad=pad)
    return p.numpy(), q.numpy()


def check_quat_tol(tol: float) -> float:
    """``tol`` as a float if it is a usable tolerance on |q| - 1 (finite, in [0, 1)), else ValueError."""
    t = float(tol)
    if not (math.isfinite(t) and 0.0 <= t < 1.0):
        raise ValueError(f"quaternion tolerance must be a finite number in [0, 1), got {tol!r}")
    return t


def unit_quat_problem(q: "tuple[float, ...] | list[float] | np.ndarray", tol: float) -> tuple[str | None, float]:
    """Why ``q`` (4,) xyzw is not a usable unit quaternion, and its norm: (None, norm) when it is.

    The reason reads after "has a": "zero quaternion", "non-unit quaternion (norm ..., tolerance ...)".

    The one check shared by the MCAP reader and the converters: every component a finite
    number, norm not below 1e-12 (zero: an unset orientation), ||q| - 1| <= ``tol``.
    """
    if len(q) != 4 or not all(isinstance(c, (int, float, np.floating)) and not isinstance(c, bool) and math.isfinite(c) for c in q):
        return "quaternion without four finite components", math.nan
    n = math.sqrt(sum(float(c) * float(c) for c in q))
    if n < 1e-12:
        return "zero quaternion", n
    if not abs(n - 1.0) <= tol:
        return f"non-unit quaternion (norm {n:.6g}, tolerance {tol:g})", n
    return None, n
