"""Mamba block and selective scan (callibench.forward.mamba)."""

from __future__ import annotations

import pytest
import torch

from callibench.forward.mamba import Mamba, ResidualMambaBlock, selective_scan, selective_scan_ref

torch.set_num_threads(1)


def _inputs(Bt=2, T=37, Dm=6, N=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(Bt, T, Dm, generator=g, dtype=torch.float64)
    delta = torch.rand(Bt, T, Dm, generator=g, dtype=torch.float64) * 0.8
    A = -torch.rand(Dm, N, generator=g, dtype=torch.float64) * 4
    B = torch.randn(Bt, T, N, generator=g, dtype=torch.float64)
    C = torch.randn(Bt, T, N, generator=g, dtype=torch.float64)
    D = torch.randn(Dm, generator=g, dtype=torch.float64)
    return u, delta, A, B, C, D


def _naive(u, delta, A, B, C, D):
    """Element-by-element recurrence h[b, d, n] = exp(delta A) h + delta B u, y = sum_n C h + D u."""
    Bt, T, Dm = u.shape
    N = A.shape[1]
    y = torch.zeros_like(u)
    for b in range(Bt):
        for d in range(Dm):
            h = [0.0] * N
            for t in range(T):
                acc = 0.0
                for n in range(N):
                    h[n] = float(torch.exp(delta[b, t, d] * A[d, n])) * h[n] + float(delta[b, t, d] * B[b, t, n] * u[b, t, d])
                    acc += float(C[b, t, n]) * h[n]
                y[b, t, d] = acc + float(D[d] * u[b, t, d])
    return y


def test_reference_scan_equals_naive_recurrence():
    args = _inputs(Bt=1, T=9, Dm=3, N=2)
    torch.testing.assert_close(selective_scan_ref(*args), _naive(*args))


@pytest.mark.parametrize("method", ["sequential", "parallel"])
@pytest.mark.parametrize("chunk", [1, 5, 16, 64])
def test_chunked_scan_equals_recurrence(method, chunk):
    args = _inputs()
    torch.testing.assert_close(selective_scan(*args, chunk=chunk, method=method), selective_scan_ref(*args))


def test_recompute_gives_same_gradients():
    args = [a.clone().requires_grad_() for a in _inputs(T=20)]
    g1 = torch.autograd.grad(selective_scan(*args, chunk=8).sum(), args)
    g2 = torch.autograd.grad(selective_scan(*args, chunk=8, recompute=True).sum(), args)
    g3 = torch.autograd.grad(selective_scan_ref(*args).sum(), args)
    for a, b, c in zip(g1, g2, g3):
        torch.testing.assert_close(a, b)
        torch.testing.assert_close(a, c)


@pytest.mark.parametrize("scan", ["sequential", "parallel"])
def test_mamba_is_causal_and_matches_reference(scan):
    torch.manual_seed(0)
    m = Mamba(8, d_state=4, chunk=8, scan=scan).double()
    x = torch.randn(2, 30, 8, dtype=torch.float64)
    y = m(x)
    torch.testing.assert_close(y, m(x, reference_scan=True))
    t = 17
    x2 = x.clone()
    x2[:, t + 1 :] = torch.randn(2, 30 - t - 1, 8, dtype=torch.float64) * 5
    y2 = m(x2)
    torch.testing.assert_close(y2[:, : t + 1], y[:, : t + 1])
    assert not torch.allclose(y2[:, t + 1 :], y[:, t + 1 :])
    # And by the Jacobian: d y_t / d x_s = 0 for s > t.
    xs = x[:1, :12].clone().requires_grad_()
    J = torch.autograd.functional.jacobian(lambda z: m(z).sum(-1), xs)  # (1, 12, 1, 12, 8)
    Jm = J[0, :, 0].abs().sum(-1)  # (12 outputs, 12 inputs)
    assert torch.all(torch.triu(Jm, diagonal=1) == 0)
    assert torch.all(torch.diagonal(Jm) > 0)


def test_residual_block_shapes_and_steps():
    blk = ResidualMambaBlock(12, d_state=8)
    x = torch.randn(3, 20, 12)
    assert blk(x).shape == x.shape
    # Initial steps Delta = softplus(bias) lie in [dt_min, dt_max].
    dt = torch.nn.functional.softplus(blk.mixer.dt_proj.bias.detach())
    assert float(dt.min()) >= 1e-3 - 1e-6 and float(dt.max()) <= 1e-1 + 1e-6


@pytest.mark.skipif(not __import__("callibench.forward.mamba", fromlist=["x"]).native_scan_available(),
                    reason="native scan kernel unavailable (no C++ compiler)")
def test_native_scan_equals_the_sequential_reference_and_gradchecks():
    from callibench.forward.mamba import selective_scan, selective_scan_ref

    g = torch.Generator().manual_seed(0)
    Bt, T, Dm, N = 3, 37, 5, 4  # T not a multiple of the kernel's 16-frame segments
    u = torch.randn(Bt, T, Dm, generator=g, dtype=torch.float64, requires_grad=True)
    delta = (torch.rand(Bt, T, Dm, generator=g, dtype=torch.float64) * 0.5 + 0.01).requires_grad_()
    A = (-torch.rand(Dm, N, generator=g, dtype=torch.float64) * 3 - 0.1).requires_grad_()
    B = torch.randn(Bt, T, N, generator=g, dtype=torch.float64, requires_grad=True)
    C = torch.randn(Bt, T, N, generator=g, dtype=torch.float64, requires_grad=True)
    D = torch.randn(Dm, generator=g, dtype=torch.float64, requires_grad=True)
    args = (u, delta, A, B, C, D)
    ref = selective_scan_ref(*args)
    out = selective_scan(*args, method="native")
    torch.testing.assert_close(out, ref, rtol=0, atol=1e-12)
    gr = torch.autograd.grad((ref**2).sum(), args)
    gn = torch.autograd.grad((out**2).sum(), args)
    for a, b in zip(gr, gn):
        torch.testing.assert_close(b, a, rtol=1e-10, atol=1e-10)
    short = (u[:, :20], delta[:, :20], A, B[:, :20], C[:, :20], D)
    assert torch.autograd.gradcheck(lambda *x: selective_scan(*x, method="native"), short)
    # float32 agrees with the float32 chunked scan to rounding.
    a32 = [x.detach().float() for x in args]
    torch.testing.assert_close(selective_scan(*a32, method="native"), selective_scan(*a32, method="sequential"),
                               rtol=1e-4, atol=1e-5)


@pytest.mark.skipif(not __import__("callibench.forward.mamba", fromlist=["x"]).native_scan_available(),
                    reason="native scan kernel unavailable (no C++ compiler)")
def test_native_block_with_fused_softplus_and_gate_equals_the_torch_block():
    """Mamba on the native scan (softplus of delta, the scan and the SiLU gate in one kernel node, B, C and z
    read in place from the projections) against the same block on the chunked torch scan and on the
    sequential reference: outputs and every parameter and input gradient, float64; gradcheck of the
    fused node with strided B, C, z and a pre-activation above softplus' threshold of 20."""
    from callibench.forward.mamba import _NativeScan

    torch.manual_seed(0)
    m = Mamba(8, d_state=4, chunk=8, scan="native").double()
    x = torch.randn(2, 37, 8, dtype=torch.float64, requires_grad=True)
    outs, grads = [], []
    for scan in ("native", "sequential"):
        m.scan = scan
        y = m(x)
        outs.append(y)
        grads.append(torch.autograd.grad((y**2).sum(), [x, *m.parameters()]))
    torch.testing.assert_close(outs[0], m(x, reference_scan=True), rtol=0, atol=1e-12)
    torch.testing.assert_close(outs[0], outs[1], rtol=0, atol=1e-12)
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)
    # Frozen block (the kernel skips d loss / d A) and no-grad forward (no checkpoints kept): same values.
    m.scan = "native"
    for p in m.parameters():
        p.requires_grad_(False)
    torch.testing.assert_close(torch.autograd.grad((m(x) ** 2).sum(), x)[0], grads[1][0], rtol=1e-10, atol=1e-10)
    with torch.no_grad():
        torch.testing.assert_close(m(x), outs[1], rtol=0, atol=1e-12)

    g = torch.Generator().manual_seed(1)
    Bt, T, Dm, N = 2, 21, 5, 3
    u = torch.randn(Bt, T, Dm, generator=g, dtype=torch.float64, requires_grad=True)
    xd = torch.randn(Bt, T, Dm, generator=g, dtype=torch.float64) - 2
    xd[0, 3, 1] = 25.0  # softplus passes x through above 20
    xd.requires_grad_()
    A = (-torch.rand(Dm, N, generator=g, dtype=torch.float64) * 3 - 0.1).requires_grad_()
    proj = torch.randn(Bt, T, 1 + 2 * N, generator=g, dtype=torch.float64, requires_grad=True)
    zz = torch.randn(Bt, T, 2 * Dm, generator=g, dtype=torch.float64, requires_grad=True)
    D = torch.randn(Dm, generator=g, dtype=torch.float64, requires_grad=True)

    def fused(u, xd, A, proj, zz, D):
        _, B, C = torch.split(proj, [1, N, N], dim=-1)  # strided column blocks, read in place
        return _NativeScan.apply(u, xd, A, B, C, D, zz[..., Dm:], True, True)

    def torch_ref(u, xd, A, proj, zz, D):
        _, B, C = torch.split(proj, [1, N, N], dim=-1)
        return selective_scan_ref(u, torch.nn.functional.softplus(xd), A, B, C, D) * torch.nn.functional.silu(zz[..., Dm:])

    args = (u, xd, A, proj, zz, D)
    torch.testing.assert_close(fused(*args), torch_ref(*args), rtol=0, atol=1e-12)
    assert torch.autograd.gradcheck(fused, args)


@pytest.mark.skipif(not __import__("callibench.forward.mamba", fromlist=["x"]).native_scan_available(),
                    reason="native scan kernel unavailable (no C++ compiler)")
def test_native_causal_conv_silu_equals_torch_and_gradchecks():
    """The native SiLU(causal depthwise conv) on a strided column block (as it reads in_proj's output)
    against torch's conv1d with left padding, float64; gradcheck; T shorter than the kernel."""
    from callibench.forward.mamba import _NativeConvSiLU

    g = torch.Generator().manual_seed(2)
    for T in (11, 2):
        xx = torch.randn(2, T, 10, generator=g, dtype=torch.float64, requires_grad=True)
        w = torch.randn(5, 1, 4, generator=g, dtype=torch.float64, requires_grad=True)
        b = torch.randn(5, generator=g, dtype=torch.float64, requires_grad=True)
        ref = torch.nn.functional.silu(torch.nn.functional.conv1d(
            torch.nn.functional.pad(xx[..., 5:].transpose(1, 2), (3, 0)), w, b, groups=5)).transpose(1, 2)
        torch.testing.assert_close(_NativeConvSiLU.apply(xx[..., 5:], w, b), ref, rtol=0, atol=1e-12)
        assert torch.autograd.gradcheck(lambda xx, w, b: _NativeConvSiLU.apply(xx[..., 5:], w, b), (xx, w, b))
