"""CalliMaster's whole-character predictor f_theta: model parts, eq. 10, MAE masking, seeded and resumable
stages, checkpoints and the registered method's input checks (tiny configs; each test a few seconds)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from callibench.baselines.callimaster.character import (
    GRN,
    CharCheckpointError,
    CharConfig,
    CharacterPredictor,
    UNorm,
    load_character,
    prepare_input,
    rot6d_to_matrix_torch,
    save_character,
    sup_loss,
)
from callibench.baselines.callimaster.mae import MAEConfig, MAEData, MAEModel, patch_keep_mask
from callibench.baselines.callimaster.train_char import load_char_settings, train_mae, train_stage4
from callibench.canvas import Canvas
from callibench.geometry import rot6d_to_matrix

TINY = CharConfig(name="tiny", image_px=32, widths=(8, 16), depths=(1, 1), d_model=16, detail_level=0, n_heads=2,
                  n_layers=1, dim_ff=32)


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def _char_image(px: int = 64) -> np.ndarray:
    """A cross of two bars (ink 1 on paper 0)."""
    im = np.zeros((px, px), np.float32)
    im[px // 2 - 3 : px // 2 + 3, px // 6 : -px // 6] = 1.0
    im[px // 6 : -px // 6, px // 2 - 3 : px // 2 + 3] = 1.0
    return im


def _pseudo_arrays(n: int, cfg: CharConfig, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    T = cfg.T
    x = np.stack([prepare_input(np.roll(_char_image(), int(rng.integers(-8, 8)), axis=1), cfg) for _ in range(n)])
    t = np.linspace(0, 1, T)
    u = np.zeros((n, T, 9), np.float32)
    u[..., 0] = 20 + 40 * t + rng.normal(0, 1, (n, 1))
    u[..., 1] = 40 + 10 * np.sin(6 * t)
    u[..., 2] = 3 + 2 * np.cos(9 * t)
    u[..., 3], u[..., 7] = 1.0, 1.0  # identity rotation's first two columns
    contact = (np.sin(12 * t) > 0).astype(np.float32)[None].repeat(n, 0)
    phase = np.where(contact > 0, 2, 0).astype(np.int64)
    return {"x": x.astype(np.float16), "u": u, "contact": contact, "phase": phase,
            "duration": rng.uniform(2, 4, n).astype(np.float32)}


# --------------------------------------------------------------------------- model parts


def test_grn_matches_the_convnext_v2_formula() -> None:
    torch.manual_seed(0)
    g = GRN(5)
    with torch.no_grad():
        g.gamma.normal_()
        g.beta.normal_()
    x = torch.randn(2, 3, 4, 5)
    xn = x.numpy().astype(np.float64)
    G = np.sqrt((xn**2).sum(axis=(1, 2), keepdims=True))
    N = G / (G.mean(axis=-1, keepdims=True) + 1e-6)
    ref = g.gamma.detach().numpy() * (xn * N) + g.beta.detach().numpy() + xn
    np.testing.assert_allclose(g(x).detach().numpy(), ref, rtol=1e-5, atol=1e-5)


def test_rot6d_torch_equals_geometry_and_gives_rotations() -> None:
    r6 = np.random.default_rng(1).normal(size=(50, 6))
    R = rot6d_to_matrix_torch(torch.from_numpy(r6)).numpy()
    np.testing.assert_allclose(R, rot6d_to_matrix(r6), atol=1e-12)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_forward_shapes_and_decode_ranges() -> None:
    torch.manual_seed(0)
    m = CharacterPredictor(TINY, UNorm())
    x = torch.from_numpy(np.stack([prepare_input(_char_image(), TINY)] * 2))
    out = m(x)
    assert out["u"].shape == (2, 384, 9) and out["contact_logit"].shape == (2, 384)
    assert out["phase_logit"].shape == (2, 384, 4) and out["log_duration"].shape == (2,)
    xyz, R, cp, dur = m.decode(out)
    assert xyz.shape == (2, 384, 3) and R.shape == (2, 384, 3, 3)
    eye = torch.einsum("btji,btjk->btik", R, R)
    assert torch.allclose(eye, torch.eye(3).expand_as(eye), atol=1e-5)
    assert bool(((cp > 0) & (cp < 1)).all()) and bool((dur > 0).all())
    with pytest.raises(ValueError, match="input must be"):
        m(torch.zeros(1, 3, 64, 64))


def test_ink_only_and_centerline_switches() -> None:
    c = CharConfig(**{**TINY.to_dict(), "inputs": "i", "output": "centerline", "widths": (8, 16), "depths": (1, 1)})
    m = CharacterPredictor(c)
    X = prepare_input(_char_image(), c)
    assert X.shape == (1, 32, 32)
    out = m(torch.from_numpy(X)[None])
    assert out["u"].shape == (1, 384, 3)
    _, R, _, _ = m.decode(out)
    assert torch.equal(R[0, 0], torch.eye(3))


def test_named_configs_build_and_the_paper_config_runs_a_forward() -> None:
    small = CharConfig.from_dict(load_char_settings("small")["model"])
    paper = CharConfig.from_dict(load_char_settings("paper")["model"])
    assert small.T == paper.T == 384 and paper.image_px == 256
    torch.manual_seed(0)
    m = CharacterPredictor(paper)
    with torch.no_grad():
        out = m(torch.zeros(1, 3, 256, 256))
    assert out["u"].shape == (1, 384, 9)
    assert sum(p.numel() for p in m.parameters()) > 10 * sum(p.numel() for p in CharacterPredictor(small).parameters())


# --------------------------------------------------------------------------- eq. 10


def test_sup_loss_golden_value() -> None:
    """u^ = u + 1 everywhere (|d| >= beta: Smooth L1 = |d| - beta / 2 = 0.95), differences equal,
    zero logits (BCE = ln 2, CE over 4 phases = ln 4), duration off by 1."""
    B, T = 2, 384
    u = torch.randn(B, T, 9)
    batch = {"u_n": u, "contact": (torch.rand(B, T) > 0.5).float(), "phase": torch.randint(0, 4, (B, T)),
             "log_dur_n": torch.zeros(B)}
    out = {"u": u + 1.0, "contact_logit": torch.zeros(B, T), "phase_logit": torch.zeros(B, T, 4), "log_duration": torch.ones(B)}
    loss, terms = sup_loss(out, batch)
    want = 3 * 0.95 + 0.1 * math.log(2) + 0.1 * math.log(4) + 0.1 * 0.95
    assert float(loss) == pytest.approx(want, rel=1e-5)
    assert terms["d1"] == pytest.approx(0.0, abs=1e-6) and terms["d2"] == pytest.approx(0.0, abs=1e-6)
    # a ramp offset k * t / T: first differences off by 1/T each (< beta: 0.5 d^2 / beta), second ones equal
    ramp = torch.arange(T, dtype=torch.float32)[None, :, None] / T
    out2 = dict(out, u=u + ramp)
    _, t2 = sup_loss(out2, batch)
    assert t2["d1"] == pytest.approx(0.5 * (1 / T) ** 2 / 0.1, rel=1e-3)
    assert t2["d2"] == pytest.approx(0.0, abs=1e-9)


# --------------------------------------------------------------------------- MAE


def test_mae_masks_exact_count_and_no_leak_from_masked_patches() -> None:
    keep = patch_keep_mask(4, 8, 0.6, [[0, 0, i] for i in range(4)])
    assert keep.shape == (4, 1, 8, 8) and np.all((1 - keep).reshape(4, -1).sum(1) == round(0.6 * 64))
    assert not np.array_equal(keep[0], keep[1])
    torch.manual_seed(0)
    m = MAEModel(TINY, MAEConfig(0.6, 8, 16)).eval()
    x = torch.from_numpy(np.stack([prepare_input(_char_image(), TINY)] * 2))
    k = torch.from_numpy(patch_keep_mask(2, 4, 0.6, [[1, 0, 0], [1, 0, 1]]))
    up = torch.nn.functional.interpolate(k, size=(32, 32))
    x2 = x + (1 - up) * torch.rand_like(x) * 5
    with torch.no_grad():
        assert torch.allclose(m(x, k), m(x2, k), atol=1e-6)  # masked pixels cannot be seen
        assert not torch.allclose(m(x, k), m(x + up * 0.5, k))  # visible ones are


# --------------------------------------------------------------------------- seeded, resumable stages


class _Killer:
    """Wraps a data source; raises KeyboardInterrupt on the ``at``-th batch call (a kill mid-run)."""

    def __init__(self, data, at: int) -> None:
        self.data, self.at, self.calls = data, at, 0

    def __len__(self) -> int:
        return len(self.data)

    def batch(self, indices, epoch):
        self.calls += 1
        if self.calls == self.at:
            raise KeyboardInterrupt("killed")
        return self.data.batch(indices, epoch)


def _params(m: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in m.state_dict().items()}


def test_stage4_killed_and_restarted_equals_uninterrupted(tmp_path: Path, monkeypatch) -> None:
    arrays = _pseudo_arrays(24, TINY)
    st = {"epochs": 2, "batch_size": 8, "lr": 3e-3, "weight_decay": 0.01, "checkpoint_every": 2}
    full, norm, _ = train_stage4(arrays, TINY, st, tmp_path / "full", encoder_state=None, seed=3, progress=False, log=lambda m: None)
    assert full.finished and full.step == 6
    # the kill: the data source dies on its 5th batch (after the checkpoint at step 4)
    import callibench.baselines.callimaster.train_char as tc

    real = tc.PseudoData
    monkeypatch.setattr(tc, "PseudoData", lambda *a, **k: _Killer(real(*a, **k), 5))
    with pytest.raises(KeyboardInterrupt):
        train_stage4(arrays, TINY, st, tmp_path / "cut", encoder_state=None, seed=3, progress=False, log=lambda m: None)
    monkeypatch.setattr(tc, "PseudoData", real)
    again, _, _ = train_stage4(arrays, TINY, st, tmp_path / "cut", encoder_state=None, seed=3, progress=False, log=lambda m: None)
    assert again.resumed_from == 4 and again.finished
    a, b = _params(full.model), _params(again.model)
    assert all(torch.equal(a[k], b[k]) for k in a)
    # the trained model moved away from its initialisation and fits better than at the start
    assert full.rows[-1]["train_loss"] < full.rows[0]["train_loss"]
    # another seed gives other parameters
    other, _, _ = train_stage4(arrays, TINY, st, tmp_path / "other", encoder_state=None, seed=4, progress=False, log=lambda m: None)
    assert not all(torch.equal(a[k], _params(other.model)[k]) for k in a)


def test_mae_resumes_to_the_same_parameters_and_inits_stage4(tmp_path: Path) -> None:
    x = _pseudo_arrays(16, TINY)["x"]
    st = {"mask_ratio": 0.6, "patch_px": 8, "decoder_dim": 16, "epochs": 2, "batch_size": 8, "lr": 2e-3, "checkpoint_every": 1}
    full = train_mae(x, TINY, st, tmp_path / "full", seed=0, progress=False, log=lambda m: None)
    part = train_mae(x, TINY, st, tmp_path / "cut", seed=0, max_steps=3, progress=False, log=lambda m: None)
    assert part.step == 3 and not part.finished
    rest = train_mae(x, TINY, st, tmp_path / "cut", seed=0, progress=False, log=lambda m: None)
    a, b = _params(full.model), _params(rest.model)
    assert rest.resumed_from == 3 and all(torch.equal(a[k], b[k]) for k in a)
    enc = {k[len("encoder."):]: v for k, v in a.items() if k.startswith("encoder.")}
    res, _, _ = train_stage4(_pseudo_arrays(8, TINY), TINY, {"epochs": 1, "batch_size": 8, "lr": 1e-9, "checkpoint_every": 5},
                             tmp_path / "s4", encoder_state=enc, seed=0, progress=False, log=lambda m: None)
    # lr ~ 0: the Stage IV encoder still holds the MAE encoder's weights
    got = res.model.encoder.state_dict()
    assert all(torch.allclose(got[k], enc[k], atol=1e-6) for k in enc)


# --------------------------------------------------------------------------- checkpoints and the method


def _tiny_checkpoint(path: Path) -> Path:
    torch.manual_seed(0)
    m = CharacterPredictor(TINY, UNorm.fit(_pseudo_arrays(4, TINY)["u"], np.array([2.0, 3.0, 2.5, 3.5])))
    return save_character(path, m, {"stage": 4, "note": "test"})


def test_checkpoint_roundtrip_and_other_config_refused(tmp_path: Path) -> None:
    p = _tiny_checkpoint(tmp_path / "ck")
    m, cfg = load_character(p, expect=TINY)
    torch.manual_seed(0)
    ref = CharacterPredictor(TINY)
    x = torch.from_numpy(prepare_input(_char_image(), TINY))[None]
    torch.manual_seed(0)
    assert cfg["stage"] == 4
    m2, _ = load_character(p)
    with torch.no_grad():
        assert torch.equal(m(x)["u"], m2(x)["u"])
    other = CharConfig(**{**TINY.to_dict(), "d_model": 32, "widths": (8, 16), "depths": (1, 1)})
    with pytest.raises(CharCheckpointError, match="d_model: checkpoint 16, expected 32"):
        load_character(p, expect=other)


def _method(tmp_path: Path):
    from callibench.baselines.callimaster.method import CallimasterMethod

    m = CallimasterMethod(weights=_tiny_checkpoint(tmp_path / "ck"))
    m.expect_dict = TINY.to_dict()
    m.setup("cpu")
    return m


def test_method_predicts_a_finite_trajectory_and_scales_to_the_canvas(tmp_path: Path) -> None:
    m = _method(tmp_path)
    im = _char_image(64)
    tr = m.predict(im, Canvas(80.0, 64), sample_id="a")
    assert len(tr) == 384 and tr.contact is not None and tr.contact.shape == (384,)
    assert np.all(np.isfinite(tr.pos)) and np.all(np.isfinite(tr.quat))
    np.testing.assert_allclose(np.linalg.norm(tr.quat, axis=1), 1.0, atol=1e-9)
    assert tr.t[0] == 0.0 and tr.t[-1] == pytest.approx(m.last_info["duration_s"])
    big = m.predict(im, Canvas(160.0, 64), sample_id="a")
    np.testing.assert_allclose(big.pos[:, :2], 2 * tr.pos[:, :2], rtol=1e-9)
    np.testing.assert_allclose(big.pos[:, 2], tr.pos[:, 2])
    # another resolution of the same cell is resized (the same X at 32 px)
    tr128 = m.predict(np.kron(im, np.ones((2, 2), np.float32)), Canvas(80.0, 128), sample_id="a")
    np.testing.assert_allclose(tr128.pos, tr.pos, atol=1e-4)


def test_method_refuses_bad_images(tmp_path: Path) -> None:
    m = _method(tmp_path)
    c = Canvas(80.0, 64)
    im = _char_image(64)
    with pytest.raises(ValueError, match="inverted"):
        m.predict(1.0 - im, c, sample_id="inv")
    with pytest.raises(ValueError, match="no ink"):
        m.predict(np.zeros((64, 64), np.float32), c, sample_id="blank")
    with pytest.raises(ValueError, match="no ink"):
        m.predict(np.full((64, 64), 0.3, np.float32), c, sample_id="faint")
    with pytest.raises(ValueError, match="differs from the canvas"):
        m.predict(im, Canvas(80.0, 128), sample_id="size")
    with pytest.raises(ValueError, match="square"):
        m.predict(im[:, :40], Canvas(80.0, 64), sample_id="rect")
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        m.predict(im * 2, c, sample_id="range")


def test_method_never_returns_nan(tmp_path: Path) -> None:
    m = _method(tmp_path)
    with torch.no_grad():
        m.net.u_head.bias[0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        m.predict(_char_image(64), Canvas(80.0, 64), sample_id="nan")


def test_method_refuses_a_checkpoint_of_another_config(tmp_path: Path) -> None:
    from callibench.baselines.callimaster.method import CallimasterMethod

    m = CallimasterMethod(weights=_tiny_checkpoint(tmp_path / "ck"))  # expects the small config
    with pytest.raises(CharCheckpointError, match="image_px: checkpoint 32, expected 128"):
        m.setup("cpu")


def test_registered() -> None:
    from callibench.methods import available_methods

    reg = available_methods()
    assert reg["callimaster"].target.endswith("callimaster.method:CallimasterMethod")
    assert reg["callimaster-stage4"].target.endswith("callimaster.method:CallimasterStage4Method")


def test_stage5_trains_through_the_real_loss_with_a_frozen_teacher(tmp_path: Path) -> None:
    """Stage V at the tiny config through A2's L_real (frozen committed surrogate, 32 px render): the
    loss is finite, the student moves, the Stage IV model it started from (and Omega_vel's teacher) does not."""
    from callibench.baselines.callimaster.real_loss import RealLossWeights, default_surrogate
    from callibench.baselines.callimaster.train_char import train_stage5

    torch.manual_seed(0)
    init = CharacterPredictor(TINY, UNorm.fit(_pseudo_arrays(4, TINY)["u"], np.array([2.0, 3.0, 2.5, 3.5])))
    before = _params(init)
    img = np.stack([_char_image(32)] * 4)
    arrays = {"x": np.stack([prepare_input(i, TINY) for i in img]), "target_ink": img,
              "skeleton_len_mm": np.full(4, 100.0, np.float32)}
    st = {"epochs": 1, "batch_size": 2, "lr": 1e-3, "render_px": 32, "checkpoint_every": 5, "max_samples": None}
    res = train_stage5(arrays, init, st, tmp_path / "s5", surrogate=default_surrogate(), weights=RealLossWeights(),
                       seed=0, progress=False, log=lambda m: None)
    assert res.finished and res.step == 2
    row = res.rows[-1]
    assert np.isfinite(row["train_loss"]) and {"train_img", "train_z", "train_vel"} <= set(row)
    after = _params(res.model)
    assert any(not torch.equal(before[k], after[k]) for k in before)
    assert all(torch.equal(before[k], v) for k, v in _params(init).items())
