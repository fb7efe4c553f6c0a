"""Neural contact surrogate, eq. (4), checkpoints and Stage I (callibench.forward.surrogate, .stage1)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from callibench.canvas import Canvas
from callibench.contact import STATE_DIM
from callibench.forward.raster import image_loss, render_states
from callibench.forward.surrogate import (
    CONFIGS,
    ContactSurrogate,
    Normalization,
    load_checkpoint,
    save_checkpoint,
    surrogate_features,
    surrogate_loss,
)

torch.set_num_threads(1)
TINY = dataclasses.replace(CONFIGS["small"], d_model=16, n_blocks=1, d_state=4)
ASSET = Path(__file__).resolve().parents[1] / "callibench" / "assets" / "surrogate" / "small"


def _traj(B=2, T=24, seed=0):
    g = torch.Generator().manual_seed(seed)
    pos = torch.cumsum(torch.randn(B, T, 3, generator=g) * 0.3, dim=1) + torch.tensor([40.0, 40.0, 0.0])
    quat = torch.nn.functional.normalize(torch.tensor([0.1, 0.0, 0.0, 1.0]) + 0.01 * torch.randn(B, T, 4, generator=g), dim=-1)
    return pos, quat


def test_features_layout():
    pos, quat = _traj()
    norm = Normalization(pos_center=[40, 40, 0], pos_scale=[10, 10, 2], vel_scale=[0.5, 0.5, 0.5])
    s = surrogate_features(pos, quat, norm)
    assert s.shape == (2, 24, 11)
    torch.testing.assert_close(s[..., :3], (pos - torch.tensor([40.0, 40, 0])) / torch.tensor([10.0, 10, 2]))
    torch.testing.assert_close(s[:, 0, 7:10], torch.zeros(2, 3))
    torch.testing.assert_close(s[:, 5, 7:10], (pos[:, 5] - pos[:, 4]) / 0.5)
    torch.testing.assert_close(s[..., 10], s[..., 7:10].norm(dim=-1), atol=1e-5, rtol=1e-5)
    # q and -q give the same features.
    torch.testing.assert_close(surrogate_features(pos, -quat, norm), s)


def test_loss_geometry_only_on_contact_frames():
    torch.manual_seed(0)
    model = ContactSurrogate(TINY)
    pos, quat = _traj()
    out = model(pos, quat)
    assert out["sigma"].min() > 0
    tgt = torch.zeros(2, 24, STATE_DIM)
    base = surrogate_loss(out, tgt)
    assert float(base["F"]) == 0 and float(base["mu"]) == 0
    # Changing geometry targets on non-contact frames changes nothing.
    tgt2 = tgt.clone()
    tgt2[..., 1:] = 5.0
    assert float(surrogate_loss(out, tgt2)["loss"]) == pytest.approx(float(base["loss"]))
    tgt2[0, 3, 0] = 1.0
    l3 = surrogate_loss(out, tgt2)
    assert float(l3["mu"]) > 0 and float(l3["F"]) > 0
    # Masked (padded) frames count for nothing.
    mask = torch.ones(2, 24, dtype=torch.bool)
    mask[0, 3] = False
    assert float(surrogate_loss(out, tgt2, mask)["mu"]) == 0


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    model = ContactSurrogate(TINY, Normalization(pos_center=[1, 2, 3], pos_scale=[4, 5, 6], vel_scale=[0.1, 0.2, 0.3]))
    save_checkpoint(tmp_path / "ck", model, {"data_hash": "abc"})
    back, cfg = load_checkpoint(tmp_path / "ck")
    assert cfg["data_hash"] == "abc" and back.config == TINY and back.norm == model.norm
    pos, quat = _traj()
    with torch.no_grad():
        torch.testing.assert_close(back(pos, quat)["F"], model(pos, quat)["F"])


def test_gradients_reach_trajectory_through_frozen_surrogate():
    torch.manual_seed(0)
    model = ContactSurrogate(TINY)
    for p in model.parameters():
        p.requires_grad_(False)
    with torch.no_grad():
        model.head.bias[0] = 3.0  # contact everywhere, so that the renderer sees footprints
        model.head.bias[3] = 1.0
        model.head.bias[4] = 1.0  # F: c_+1 = 1, a circle
    pos, quat = _traj(B=1, T=10)
    pos = pos.clone().requires_grad_()
    quat = quat.clone().requires_grad_()
    out = model(pos, quat)
    ink = render_states(out["c"], out["mu"], out["sigma"], out["F"], Canvas(80.0, 64))
    target = torch.zeros_like(ink)
    target[:, 20:40, 20:40] = 1.0
    image_loss(ink, target)["loss"].backward()
    assert pos.grad is not None and torch.isfinite(pos.grad).all() and pos.grad.abs().sum() > 0
    assert quat.grad is not None and quat.grad.abs().sum() > 0
    assert all(p.grad is None for p in model.parameters())


def test_stage1_tiny_run_and_cache(tmp_path):
    from callibench.data.demo import write_demo_root
    from callibench.forward.stage1 import TrainSettings, build_teacher_data, save_trained, simulator_version, train_surrogate
    from callibench.sim import BrushParams

    root = write_demo_root(tmp_path / "demo")
    prm = BrushParams(n_bristles=40, n_particles=10, n_kinematic=2)
    msgs: list[str] = []
    data = build_teacher_data(root, "train", params=prm, rate_hz=60.0, n_aug=1, log=msgs.append)
    assert data.states.shape[-1] == STATE_DIM and data.pos.shape[0] == 2 * 5
    assert (data.states[..., 0][data.mask] > 0.5).any()
    msgs.clear()
    again = build_teacher_data(root, "train", params=prm, rate_hz=60.0, n_aug=1, log=msgs.append)
    assert any("10 from the cache" in m and "0 to simulate" in m for m in msgs), msgs
    np.testing.assert_array_equal(again.states, data.states)
    assert data.meta["simulator_version"] == simulator_version() and len(simulator_version()) >= 16
    # Another brush is another teacher: nothing is reused.
    msgs.clear()
    build_teacher_data(root, "train", params=dataclasses.replace(prm, friction=0.31), rate_hz=60.0, n_aug=0,
                       log=msgs.append)
    assert any("0 from the cache" in m for m in msgs), msgs
    cfg = dataclasses.replace(TINY, rate_hz=60.0)
    model, rows = train_surrogate(data, cfg, TrainSettings(epochs=2, batch_size=5), log=msgs.append)
    assert len(rows) == 2 and np.isfinite(rows[-1]["train_loss"])
    # Continuing keeps the model (weights, config, normalisation) and trains it further.
    before = {k: v.clone() for k, v in model.state_dict().items()}
    again_model, again_rows = train_surrogate(data, TINY, TrainSettings(epochs=1, batch_size=5), init=model,
                                              log=msgs.append)
    assert again_model is model and again_model.config.rate_hz == 60.0 and np.isfinite(again_rows[-1]["train_loss"])
    assert any(not torch.equal(before[k], v) for k, v in model.state_dict().items())
    save_trained(tmp_path / "ck", model, data, TrainSettings(epochs=2), rows)
    _, info = load_checkpoint(tmp_path / "ck")
    assert info["data_hash"] == data.meta["data_hash"] and info["brush"]["n_bristles"] == 40
    assert info["simulator_version"] == simulator_version()


def test_cli_registers_train_surrogate():
    from callibench.cli import build_parser

    args = build_parser().parse_args(["train", "surrogate", "--epochs", "1", "--config", "small"])
    assert args.epochs == 1 and args.func.__name__ == "cmd_train_surrogate"


@pytest.mark.skipif(not (ASSET / "config.json").is_file(), reason="no committed checkpoint")
def test_committed_checkpoint_loads_and_predicts():
    model, cfg = load_checkpoint(ASSET)
    assert cfg["model"]["name"] == "small" and len(cfg["data_hash"]) == 64
    pos, quat = _traj(B=1, T=16)
    out = model(pos, quat)
    assert torch.isfinite(out["F"]).all() and out["sigma"].min() > 0
