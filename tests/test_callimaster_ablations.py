"""CalliMaster's Table V variants (baselines/callimaster/ablations.py): each differs from the small config
in exactly its one switch, nopt is the Stage IV model, missing weights name the training command,
no6dof decodes positions into a Centerline whose widths invert the calibration (tiny nets)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from callibench.baselines.callimaster.ablations import (
    VARIANTS,
    CallimasterNo6DoFMethod,
    CallimasterNoMIMethod,
    CallimasterNoPTMethod,
    depth_to_width,
    train_command,
    variant_settings,
)
from callibench.baselines.callimaster.character import CharacterPredictor, CharConfig, UNorm, prepare_input
from callibench.baselines.callimaster.method import CONFIG_NAME, CallimasterStage4Method
from callibench.baselines.callimaster.train_char import load_char_settings, mae_source
from callibench.canvas import Canvas
from callibench.trajectory import Centerline, Trajectory


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def _tiny(**kw) -> CharConfig:
    return CharConfig(name="tiny", image_px=32, widths=(8, 16), depths=(1, 1), d_model=16, detail_level=0, n_heads=2,
                      n_layers=1, dim_ff=32, **kw)


def _bar(px: int = 32) -> np.ndarray:
    im = np.zeros((px, px), np.float32)
    im[px // 2 - 2 : px // 2 + 2, 4:-4] = 1.0
    return im


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_variant_differs_in_one_switch_only(variant):
    base, var = load_char_settings(CONFIG_NAME), variant_settings(variant)
    assert var["model"]["name"] == f"{CONFIG_NAME}-{variant}"
    diff = {k for k in base["model"] if base["model"][k] != var["model"][k]} - {"name"}
    assert diff == set(VARIANTS[variant])
    for stage in ("unlabeled", "mae", "stage4", "stage5"):  # same budgets
        assert var[stage] == base[stage]
    with pytest.raises(ValueError, match="unknown ablation variant"):
        variant_settings("nothing")


@pytest.mark.parametrize("base", ["small", "small-anchored"])
def test_variants_share_the_base_mae_only_when_their_inputs_are_the_same(base):
    """no6dof (same encoder inputs) starts Stage IV from the base's MAE; nomi (ink only) trains its own."""
    assert variant_settings("no6dof", base)["mae_from"] == mae_source(load_char_settings(base))
    nomi = variant_settings("nomi", base)
    assert "mae_from" not in nomi and mae_source(nomi) == f"{base}-nomi"


def test_nopt_is_the_stage4_model():
    a, b = CallimasterNoPTMethod(), CallimasterStage4Method()
    assert a.name == "callimaster-nopt" and a.weights_path == b.weights_path and a.version == b.version
    assert a.output == "6dof"


@pytest.mark.parametrize("cls,variant", [(CallimasterNoMIMethod, "nomi"), (CallimasterNo6DoFMethod, "no6dof")])
def test_missing_weights_name_the_command_and_never_fall_back(tmp_path, cls, variant):
    m = cls(weights=tmp_path / "absent")
    assert m.version.endswith("missing")
    with pytest.raises(FileNotFoundError, match=f"--variant {variant}"):
        m.setup()
    assert "--variant " + variant in train_command(variant)


def test_depth_to_width_inverts_the_calibration():
    from callibench.protocols import load_calibration

    cal = load_calibration("sim")
    w = np.asarray(cal.width_mm)
    mids = (w[1:] + w[:-1]) / 2  # strictly monotone between knots: the round trip is exact
    np.testing.assert_allclose(depth_to_width(cal(mids)), mids, rtol=1e-9)
    assert depth_to_width(5.0) == pytest.approx(w[0])  # airborne -> the first knot's width
    assert depth_to_width(-100.0) == pytest.approx(w[-1])


def _no6dof_with(contact_bias: float) -> CallimasterNo6DoFMethod:
    cfg = _tiny(output="centerline")
    norm = UNorm()
    net = CharacterPredictor(cfg, norm).eval()
    with torch.no_grad():
        net.u_head.weight.zero_()
        net.u_head.bias.copy_(torch.tensor([0.5, -1.0, -1.6]))  # -> x 47.5, y 25, z -3 mm
        net.contact_head.weight.zero_()
        net.contact_head.bias.fill_(contact_bias)
    m = CallimasterNo6DoFMethod(weights="/nonexistent")
    m.net = net  # a tiny net in place of trained weights
    return m


def test_no6dof_decodes_a_centerline():
    m = _no6dof_with(5.0)
    cl = m.predict(_bar(), Canvas(40.0, 32), sample_id="bar")
    assert isinstance(cl, Centerline) and len(cl) == 1 and len(cl.strokes[0]) == 384
    np.testing.assert_allclose(cl.strokes[0][0], [47.5 / 2, 25.0 / 2], atol=1e-6)  # 80 mm cell -> 40 mm canvas
    np.testing.assert_allclose(cl.widths[0], depth_to_width(-3.0) / 2, rtol=1e-6)
    with pytest.raises(ValueError, match="no contact"):
        _no6dof_with(-5.0).predict(_bar(), Canvas(40.0, 32), sample_id="bar")
    with pytest.raises(ValueError, match="no ink"):
        m.predict(np.zeros((32, 32), np.float32), Canvas(40.0, 32), sample_id="blank")
    with torch.no_grad():
        m.net.u_head.bias[0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        m.predict(_bar(), Canvas(40.0, 32), sample_id="nan")


def test_nomi_predicts_from_ink_alone():
    torch.manual_seed(0)
    net = CharacterPredictor(_tiny(inputs="i"), UNorm()).eval()
    m = CallimasterNoMIMethod(weights="/nonexistent")
    m.net = net
    tr = m.predict(_bar(), Canvas(80.0, 32), sample_id="bar")
    assert isinstance(tr, Trajectory) and len(tr.t) == 384 and np.all(np.isfinite(tr.pos))
    with torch.no_grad():
        with pytest.raises(ValueError, match=r"\(B, 1, 32, 32\)"):
            net(torch.zeros(1, 3, 32, 32))


def test_registered():
    from callibench.methods import get_method

    for name, out in (("callimaster-nopt", "6dof"), ("callimaster-nomi", "6dof"), ("callimaster-no6dof", "centerline")):
        m = get_method(name)
        assert m.name == name and m.output == out


def test_no6dof_output_trains_through_stage5_loss():
    """The upright (identity-rotation) positions of output "centerline" pass L_real (eq. 11) through the
    frozen surrogate and renderer with finite gradients on the position head (a short 0.4 s character)."""
    from callibench.baselines.callimaster.real_loss import RealLossWeights
    from callibench.baselines.callimaster.train_char import make_stage5_loss

    torch.manual_seed(0)
    net = CharacterPredictor(_tiny(output="centerline"), UNorm(log_dur_mean=float(np.log(0.4)), log_dur_std=0.05))
    x = torch.from_numpy(prepare_input(_bar(), net.config))[None]
    target = torch.from_numpy(_bar())[None]  # 32 px coverage of the 80 mm cell
    loss_fn = make_stage5_loss(None, RealLossWeights(), None, render_px=32)
    out = loss_fn(net, {"x": x, "target_ink": target, "skeleton_len_mm": torch.tensor([60.0])})
    out["loss"].backward()
    g = net.u_head.weight.grad
    assert torch.isfinite(out["loss"]) and g is not None and torch.all(torch.isfinite(g)) and float(g.abs().sum()) > 0


def test_baseline_target_module_form():
    from callibench.methods import baseline_target

    assert baseline_target("skeleton:SkeletonMethod") == "callibench.baselines.skeleton.method:SkeletonMethod"
    assert baseline_target("callimaster:ablations:X") == "callibench.baselines.callimaster.ablations:X"
    for bad in ("callimaster", "callimaster:", ":X", "callimaster::X", "callimaster:ablations:"):
        with pytest.raises(ValueError, match="must have the form"):
            baseline_target(bad)


def test_nomi_chain_mae_to_stage4_on_ink_alone(tmp_path):
    """inputs "i": MAE pretrains a 1-channel encoder, which Stage IV loads; an [I, S, D] encoder is refused."""
    from callibench.baselines.callimaster.train_char import load_mae_encoder, save_mae, train_mae, train_stage4

    cfg = _tiny(inputs="i")
    rng = np.random.default_rng(0)
    n, T = 8, cfg.T
    x = np.stack([prepare_input(np.roll(_bar(), int(rng.integers(-4, 4)), axis=0), _tiny()) for _ in range(n)]).astype(np.float16)
    st = {"mask_ratio": 0.6, "patch_px": 8, "decoder_dim": 16, "epochs": 1, "batch_size": 4, "lr": 2e-3, "checkpoint_every": 10}
    mae = train_mae(x, cfg, st, tmp_path / "mae", seed=0, progress=False, log=lambda m: None)
    assert mae.finished and mae.model.encoder.stem[0].in_channels == 1
    save_mae(tmp_path / "mae-w", mae.model, {})
    enc, _ = load_mae_encoder(tmp_path / "mae-w", cfg)
    with pytest.raises(ValueError, match="inputs"):
        load_mae_encoder(tmp_path / "mae-w", _tiny())
    t = np.linspace(0, 1, T)
    u = np.zeros((n, T, 9), np.float32)
    u[..., 0], u[..., 1], u[..., 2], u[..., 3], u[..., 7] = 20 + 40 * t, 40.0, 2.0, 1.0, 1.0
    arrays = {"x": x, "u": u, "contact": np.ones((n, T), np.float32), "phase": np.full((n, T), 2, np.int64),
              "duration": np.full(n, 3.0, np.float32)}
    res, _, _ = train_stage4(arrays, cfg, {"epochs": 1, "batch_size": 4, "lr": 1e-3, "checkpoint_every": 10}, tmp_path / "s4",
                             encoder_state=enc, seed=0, progress=False, log=lambda m: None)
    assert res.finished
    with torch.no_grad():
        out = res.model(torch.from_numpy(x[:2, :1].astype(np.float32)))
    assert out["u"].shape == (2, T, 9) and torch.all(torch.isfinite(out["u"]))
