"""A Mamba block (selective state space model, Gu & Dao) in plain PyTorch, for CPU use.

For an input sequence x (B, T, d_model) the block computes

    (u, z) = in_proj(x)                      u, z: (B, T, d_inner), d_inner = expand * d_model
    u = SiLU(causal depthwise conv1d(u))     kernel d_conv, left padding only
    (dt, B_t, C_t) = x_proj(u)               input-dependent step, input and output matrices
    Delta = softplus(dt_proj(dt))            (B, T, d_inner), one step per channel and frame
    A = -exp(A_log)                          (d_inner, d_state), diagonal, negative real
    h_t = exp(Delta_t A) * h_{t-1} + Delta_t B_t u_t          (zero-order-hold A, Euler B)
    y_t = C_t . h_t + D * u_t
    out = out_proj(y * SiLU(z))

Everything is causal: y_t depends on x_1..x_t only. The scan runs in chunks of
``chunk`` frames (:func:`selective_scan`): inside a chunk either a vectorised sequential
recurrence (CPU default) or a log-depth (Hillis-Steele) scan that composes the affine maps
h -> a h + b in parallel over time (only products of decays in (0, 1], so no overflow);
the chunk's end state is carried into the next one. :func:`selective_scan_ref` is the
plain sequential recurrence that the chunked scan is tested against.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as Fn
from torch import nn
from torch.utils.checkpoint import checkpoint

__all__ = ["selective_scan", "selective_scan_ref", "native_scan_available", "Mamba", "ResidualMambaBlock"]


def selective_scan_ref(
    u: torch.Tensor, delta: torch.Tensor, A: torch.Tensor, B: torch.Tensor, C: torch.Tensor, D: torch.Tensor
) -> torch.Tensor:
    """The selective scan as a sequential recurrence (reference).

    Args:
        u: (Bt, T, Dm) inputs. delta: (Bt, T, Dm) positive steps. A: (Dm, N) negative decay
        rates. B, C: (Bt, T, N) input and output matrices. D: (Dm,) skip gain.

    Returns:
        (Bt, T, Dm) outputs y_t = C_t . h_t + D u_t with h_t = exp(delta_t A) h_{t-1} + delta_t B_t u_t.
    """
    Bt, T, Dm = u.shape
    h = u.new_zeros(Bt, Dm, A.shape[1])
    ys = []
    for t in range(T):
        a = torch.exp(delta[:, t, :, None] * A)
        h = a * h + (delta[:, t] * u[:, t])[:, :, None] * B[:, t, None, :]
        ys.append((h * C[:, t, None, :]).sum(-1))
    return torch.stack(ys, dim=1) + u * D


def _scan_chunk_parallel(
    h0: torch.Tensor, u: torch.Tensor, delta: torch.Tensor, A: torch.Tensor, B: torch.Tensor, C: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """One chunk of L frames from state h0 (Bt, Dm, N) by a log-depth scan: (y (Bt, L, Dm) without the skip, h_L)."""
    a = torch.exp(delta[..., None] * A)  # (Bt, L, Dm, N)
    b = (delta * u)[..., None] * B[:, :, None, :]
    L = a.shape[1]
    k = 1
    while k < L:
        # Compose each frame's map with the one k frames earlier: (a, b) o (a', b') = (a a', a b' + b).
        b = torch.cat([b[:, :k], a[:, k:] * b[:, :-k] + b[:, k:]], dim=1)
        a = torch.cat([a[:, :k], a[:, k:] * a[:, :-k]], dim=1)
        k *= 2
    h = a * h0[:, None] + b
    y = torch.einsum("bldn,bln->bld", h, C)
    return y, h[:, -1]


def _scan_chunk_sequential(
    h0: torch.Tensor, u: torch.Tensor, delta: torch.Tensor, A: torch.Tensor, B: torch.Tensor, C: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """One chunk of L frames: decays and inputs for the whole chunk at once, then one fused
    multiply-add per frame. Returns (y (Bt, L, Dm) without the skip, h_L)."""
    a = torch.exp(delta[..., None] * A)  # (Bt, L, Dm, N)
    b = (delta * u)[..., None] * B[:, :, None, :]
    h = h0
    hs = []
    # unbind, not a[:, i]: the backward of one unbind stacks the frame gradients once, while
    # each a[:, i] would scatter into its own full-size zero gradient (quadratic in L).
    for ai, bi in zip(a.unbind(1), b.unbind(1)):
        h = torch.addcmul(bi, ai, h)
        hs.append(h)
    y = torch.einsum("bldn,bln->bld", torch.stack(hs, dim=1), C)
    return y, h


_CHUNK_SCANS = {"sequential": _scan_chunk_sequential, "parallel": _scan_chunk_parallel}
# Frames between the native scan's stored states (its backward recomputes each segment from one).
_NATIVE_SEGMENT = 16
_native_configured = False


def _native_lib():
    """The native scan library (``scan_kernel.cpp``, see :mod:`callibench.forward.native`) or None."""
    global _native_configured
    from . import native

    lib = native.load("scan")
    if lib is not None and not _native_configured:
        import ctypes

        p, i64, i32 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_int
        for suf in ("f32", "f64"):
            getattr(lib, f"cb_scan_forward_{suf}").argtypes = [p] * 7 + [i64] * 7 + [p] * 3 + [i32, i32]
            getattr(lib, f"cb_scan_backward_{suf}").argtypes = [p] * 8 + [i64] * 7 + [p] * 9 + [i32, i32]
            getattr(lib, f"cb_conv_silu_forward_{suf}").argtypes = [p, i64, p, p] + [i64] * 4 + [p, p, i32]
            getattr(lib, f"cb_conv_silu_backward_{suf}").argtypes = [p, i64, p, p, p] + [i64] * 4 + [p, p, p, i32]
        _native_configured = True
    return lib


def native_scan_available(x: torch.Tensor | None = None) -> bool:
    """True when the native scan is built and (given ``x``) applies to it: a CPU float32/float64 tensor."""
    if x is not None and (x.device.type != "cpu" or x.dtype not in (torch.float32, torch.float64)):
        return False
    return _native_lib() is not None


def _frames(x: torch.Tensor, dt: torch.dtype) -> tuple[torch.Tensor, int]:
    """``x`` (Bt, T, n) as ``dt`` with unit column stride and frames ``ld`` apart (a column block of a
    wider contiguous tensor qualifies as it is, without a copy): (tensor, ld)."""
    x = x.detach().to(dt)
    Bt, T, n = x.shape
    ld = x.stride(1) if T > 1 else n
    if n > 0 and x.stride(2) == 1 and (T == 1 or x.stride(1) >= n) and (Bt == 1 or x.stride(0) == T * ld):
        return x, ld
    return x.contiguous(), n


_SOFTPLUS, _NO_GRAD_A, _NO_CKPT = 1, 2, 4  # scan_kernel.cpp's flags


class _NativeScan(torch.autograd.Function):
    """The selective scan in C (forward and its adjoint), whole sequences at once, no (Bt, T, Dm, N) tensor;
    optionally with delta = softplus(delta) and the output gated by SiLU(z) inside the kernel (one node)."""

    @staticmethod
    def forward(ctx, u, delta, A, B, C, D, z, softplus, keep):  # type: ignore[override]
        lib = _native_lib()
        dt = u.dtype
        u, delta, A, D = (x.detach().to(dt).contiguous() for x in (u, delta, A, D))
        (B, ldb), (C, ldc) = _frames(B, dt), _frames(C, dt)
        if ldb != ldc:
            (B, ldb), (C, ldc) = (B.contiguous(), B.shape[2]), (C.contiguous(), C.shape[2])
        z, ldz = _frames(z, dt) if z is not None else (None, 0)
        Bt, T, Dm = u.shape
        N = A.shape[1]
        K = _NATIVE_SEGMENT
        y = torch.empty_like(u)
        # keep=False (no backward pass to follow): no checkpoints or ungated outputs are kept.
        ypre = torch.empty_like(u) if z is not None and keep else None
        ck = torch.empty(Bt, (T + K - 1) // K + 1, N, Dm, dtype=dt) if keep else None  # state-major (scan_kernel.cpp)
        flags = (_SOFTPLUS if softplus else 0) | (0 if keep else _NO_CKPT)
        f = lib.cb_scan_forward_f32 if dt == torch.float32 else lib.cb_scan_forward_f64
        f(u.data_ptr(), delta.data_ptr(), A.data_ptr(), B.data_ptr(), C.data_ptr(), D.data_ptr(),
          z.data_ptr() if z is not None else None, Bt, T, Dm, N, K, ldb, ldz, y.data_ptr(),
          ypre.data_ptr() if ypre is not None else None, ck.data_ptr() if ck is not None else None, flags,
          torch.get_num_threads())
        ctx.save_for_backward(u, delta, A, B, C, D, z, ypre, ck)
        ctx.ld, ctx.flags = (ldb, ldz), flags
        return y

    @staticmethod
    def backward(ctx, gy):  # type: ignore[override]
        u, delta, A, B, C, D, z, ypre, ck = ctx.saved_tensors
        lib = _native_lib()
        gy = gy.contiguous().to(u.dtype)
        Bt, T, Dm = u.shape
        N = A.shape[1]
        gu, gdelta = torch.empty_like(u), torch.empty_like(delta)
        gB = torch.zeros(Bt, T, N, dtype=u.dtype)
        gC = torch.zeros(Bt, T, N, dtype=u.dtype)
        gA = torch.zeros(Bt, Dm, N, dtype=u.dtype)
        gD = torch.zeros(Bt, Dm, dtype=u.dtype)
        gz = torch.empty_like(u) if z is not None else None
        f = lib.cb_scan_backward_f32 if u.dtype == torch.float32 else lib.cb_scan_backward_f64
        f(u.data_ptr(), delta.data_ptr(), A.data_ptr(), B.data_ptr(), C.data_ptr(), D.data_ptr(),
          z.data_ptr() if z is not None else None, ypre.data_ptr() if ypre is not None else None,
          Bt, T, Dm, N, _NATIVE_SEGMENT, *ctx.ld, ck.data_ptr(), gy.data_ptr(), gu.data_ptr(), gdelta.data_ptr(),
          gA.data_ptr(), gB.data_ptr(), gC.data_ptr(), gD.data_ptr(), gz.data_ptr() if gz is not None else None,
          ctx.flags | (0 if ctx.needs_input_grad[2] else _NO_GRAD_A), torch.get_num_threads())
        return gu, gdelta, gA.sum(0) if ctx.needs_input_grad[2] else None, gB, gC, gD.sum(0), gz, None, None


def _native_scan(u, delta, A, B, C, D, z=None, softplus=False):  # type: ignore[no-untyped-def]
    """:class:`_NativeScan` (arguments as there), keeping what its backward needs only where one can follow."""
    keep = torch.is_grad_enabled() and any(x is not None and x.requires_grad for x in (u, delta, A, B, C, D, z))
    return _NativeScan.apply(u, delta, A, B, C, D, z, softplus, keep)


class _NativeConvSiLU(torch.autograd.Function):
    """SiLU(causal depthwise conv1d(x)) in C, x (Bt, T, Dm) read in place (frames may be ``ld`` apart),
    weight (Dm, 1, Kc), bias (Dm,): no transposes, padding or separate SiLU node."""

    @staticmethod
    def forward(ctx, x, weight, bias):  # type: ignore[override]
        lib = _native_lib()
        dt = x.dtype
        x, ld = _frames(x, dt)
        w, b = weight.detach().to(dt).reshape(weight.shape[0], -1).contiguous(), bias.detach().to(dt).contiguous()
        Bt, T, Dm = x.shape
        pre, out = torch.empty(Bt, T, Dm, dtype=dt), torch.empty(Bt, T, Dm, dtype=dt)
        f = lib.cb_conv_silu_forward_f32 if dt == torch.float32 else lib.cb_conv_silu_forward_f64
        f(x.data_ptr(), ld, w.data_ptr(), b.data_ptr(), Bt, T, Dm, w.shape[1], pre.data_ptr(), out.data_ptr(),
          torch.get_num_threads())
        ctx.save_for_backward(x, w, pre)
        ctx.ld, ctx.wshape = ld, weight.shape
        return out

    @staticmethod
    def backward(ctx, gout):  # type: ignore[override]
        x, w, pre = ctx.saved_tensors
        lib = _native_lib()
        dt = x.dtype
        gout = gout.contiguous().to(dt)
        Bt, T, Dm = x.shape
        gx = torch.empty(Bt, T, Dm, dtype=dt)
        gw, gb = torch.zeros(Bt, Dm, w.shape[1], dtype=dt), torch.zeros(Bt, Dm, dtype=dt)
        f = lib.cb_conv_silu_backward_f32 if dt == torch.float32 else lib.cb_conv_silu_backward_f64
        f(x.data_ptr(), ctx.ld, w.data_ptr(), pre.data_ptr(), gout.data_ptr(), Bt, T, Dm, w.shape[1], gx.data_ptr(),
          gw.data_ptr(), gb.data_ptr(), torch.get_num_threads())
        return gx, gw.sum(0).reshape(ctx.wshape), gb.sum(0)


def _resolve(method: str, u: torch.Tensor) -> str:
    """``method`` with "auto" resolved ("native" where it applies to ``u`` and builds, else "sequential")."""
    if method == "auto":
        return "native" if native_scan_available(u) else "sequential"
    if method == "native" and not native_scan_available(u):
        raise RuntimeError("scan method 'native' needs CPU float32/float64 tensors and a C++ compiler: "
                           f"{__import__('callibench.forward.native', fromlist=['reason']).reason('scan') or f'got {u.device} {u.dtype}'}")
    return method


def selective_scan(
    u: torch.Tensor,
    delta: torch.Tensor,
    A: torch.Tensor,
    B: torch.Tensor,
    C: torch.Tensor,
    D: torch.Tensor,
    chunk: int = 32,
    method: str = "sequential",
    recompute: bool = False,
) -> torch.Tensor:
    """The selective scan of :func:`selective_scan_ref`, in chunks of ``chunk`` frames.

    Same arguments and result as :func:`selective_scan_ref`. ``method``:

    * ``"sequential"`` (default, fastest on a CPU, where the scan is memory-bound): per chunk
      the decays exp(delta A) and inputs delta B u are computed for all frames in one
      vectorised step, then the recurrence is one fused multiply-add per frame;
    * ``"parallel"``: a log-depth Hillis-Steele scan inside each chunk (log2(chunk) steps
      over (Bt, chunk, Dm, N) tensors; more arithmetic, fewer sequential steps; suits GPUs);
    * ``"native"``: the recurrence and its adjoint in C (``scan_kernel.cpp``) over whole
      sequences, parallel over the batch, storing the state only every 16 frames (backward
      recomputes each 16-frame segment): no (Bt, T, Dm, N) tensor at all, ``chunk`` and
      ``recompute`` unused; CPU float32/float64 only;
    * ``"auto"``: "native" where it applies and builds, else "sequential" (:class:`Mamba`'s default).

    With ``recompute`` (and gradients enabled) each chunk is recomputed in backward
    (activation checkpointing), so training memory is O(T/chunk x Bt Dm N) for the carried
    states plus one chunk's intermediates instead of O(T Bt Dm N) (about 5 tensors of
    Bt T Dm N floats: 0.9 GB for 32 x 384 frames at the paper's d_inner 384, N 16), at the
    cost of a second forward pass.
    """
    method = _resolve(method, u)
    if method == "native":
        return _native_scan(u, delta, A, B, C, D)
    if method not in _CHUNK_SCANS:
        raise ValueError(f"scan method must be one of {sorted(_CHUNK_SCANS) + ['auto', 'native']}, got {method!r}")
    fn = _CHUNK_SCANS[method]
    Bt, T, Dm = u.shape
    h = u.new_zeros(Bt, Dm, A.shape[1])
    ys = []
    grad = recompute and torch.is_grad_enabled() and any(x.requires_grad for x in (u, delta, A, B, C))
    for s in range(0, T, chunk):
        e = min(T, s + chunk)
        args = (h, u[:, s:e], delta[:, s:e], A, B[:, s:e], C[:, s:e])
        y, h = checkpoint(fn, *args, use_reentrant=False) if grad else fn(*args)
        ys.append(y)
    return torch.cat(ys, dim=1) + u * D


class Mamba(nn.Module):
    """One Mamba mixer (selective SSM with gating), causal over the time axis.

    Args:
        d_model: channels in and out.
        d_state: state size N per channel.
        d_conv: kernel length of the causal depthwise convolution, frames.
        expand: d_inner = expand * d_model.
        dt_rank: rank of the step projection; None = ceil(d_model / 16).
        dt_min, dt_max: range of the initial steps Delta (log-uniform).
        chunk: scan chunk length, frames.
        scan: "auto" (default), "native", "sequential" or "parallel" (see :func:`selective_scan`).
        recompute: checkpoint the scan chunks in backward (see :func:`selective_scan`).
    """

    def __init__(
        self,
        d_model: int,
        d_state: int = 16,
        d_conv: int = 4,
        expand: int = 2,
        dt_rank: int | None = None,
        dt_min: float = 1e-3,
        dt_max: float = 1e-1,
        chunk: int = 32,
        scan: str = "auto",
        recompute: bool = False,
    ) -> None:
        super().__init__()
        self.d_model, self.d_state, self.d_conv = d_model, d_state, d_conv
        self.d_inner = expand * d_model
        self.dt_rank = dt_rank or math.ceil(d_model / 16)
        self.chunk = chunk
        self.scan = scan
        self.recompute = recompute
        self.in_proj = nn.Linear(d_model, 2 * self.d_inner, bias=False)
        self.conv = nn.Conv1d(self.d_inner, self.d_inner, d_conv, groups=self.d_inner, bias=True)
        self.x_proj = nn.Linear(self.d_inner, self.dt_rank + 2 * d_state, bias=False)
        self.dt_proj = nn.Linear(self.dt_rank, self.d_inner, bias=True)
        self.out_proj = nn.Linear(self.d_inner, d_model, bias=False)
        # S4D-real initialisation A_n = -(n + 1); steps log-uniform in [dt_min, dt_max] through
        # the inverse softplus of the bias, as in the Mamba paper.
        A = torch.arange(1, d_state + 1, dtype=torch.float32).repeat(self.d_inner, 1)
        self.A_log = nn.Parameter(torch.log(A))
        self.D = nn.Parameter(torch.ones(self.d_inner))
        dt = torch.exp(torch.rand(self.d_inner) * (math.log(dt_max) - math.log(dt_min)) + math.log(dt_min))
        with torch.no_grad():
            self.dt_proj.bias.copy_(dt + torch.log(-torch.expm1(-dt)))
            nn.init.uniform_(self.dt_proj.weight, -self.dt_rank**-0.5, self.dt_rank**-0.5)

    def forward(self, x: torch.Tensor, *, reference_scan: bool = False) -> torch.Tensor:
        """x (B, T, d_model) -> (B, T, d_model), causal. ``reference_scan`` uses the sequential scan."""
        T = x.shape[1]
        u, z = self.in_proj(x).chunk(2, dim=-1)
        native = not reference_scan and _resolve(self.scan, u) == "native"
        if native:  # conv + SiLU in one kernel node, reading u in place from in_proj's output
            u = _NativeConvSiLU.apply(u, self.conv.weight, self.conv.bias)
        else:
            # Causal depthwise conv: pad d_conv - 1 frames on the left only.
            u = self.conv(Fn.pad(u.transpose(1, 2), (self.d_conv - 1, 0)))[..., :T].transpose(1, 2)
            u = Fn.silu(u)
        dt, Bm, Cm = torch.split(self.x_proj(u), [self.dt_rank, self.d_state, self.d_state], dim=-1)
        A = -torch.exp(self.A_log)
        if native:
            # One kernel node for softplus, the scan and the SiLU gate; B, C and z are read in place from
            # the projections' outputs.
            return self.out_proj(_native_scan(u, self.dt_proj(dt), A, Bm, Cm, self.D, z, True))
        delta = Fn.softplus(self.dt_proj(dt))
        if reference_scan:
            y = selective_scan_ref(u, delta, A, Bm, Cm, self.D)
        else:
            y = selective_scan(u, delta, A, Bm, Cm, self.D, self.chunk, self.scan, self.recompute)
        return self.out_proj(y * Fn.silu(z))


class ResidualMambaBlock(nn.Module):
    """Pre-norm residual block x + Mamba(LayerNorm(x)); arguments as :class:`Mamba`."""

    def __init__(self, d_model: int, **kw: int | float | str) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(d_model)
        self.mixer = Mamba(d_model, **kw)  # type: ignore[arg-type]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, T, d_model) -> (B, T, d_model)."""
        return x + self.mixer(self.norm(x))
