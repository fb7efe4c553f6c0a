"""The anchored (soft-argmax) position head of f_theta and the Baseline (CharConfig.position):
the token-grid frame against Canvas, a hand-derived soft-argmax value, the offset bound, the
u-channel wiring through the action normalisation, and that configs/checkpoints without the field
still build the linear head (tiny configs; each test well under a second)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from callibench.baselines.baseline.model import BaselinePredictor, load_baseline, save_baseline
from callibench.baselines.callimaster.character import CELL_MM, CharConfig, CharacterPredictor, SoftArgmaxAnchor, UNorm
from callibench.baselines.callimaster.train_char import HERE as CM_DIR
from callibench.canvas import Canvas

TINY = CharConfig(name="tiny", image_px=32, widths=(8, 16), depths=(1, 1), d_model=16, detail_level=0, n_heads=2,
                  n_layers=1, dim_ff=32)
ANCH = CharConfig(**{**TINY.to_dict(), "widths": (8, 16), "depths": (1, 1), "position": "anchored"})


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def _sharp_anchor(side: int, d: int = 16) -> SoftArgmaxAnchor:
    """q and k projections = identity, so attention logits are h . token / sqrt(d)."""
    a = SoftArgmaxAnchor(d, side)
    with torch.no_grad():
        for lin in (a.q, a.k):
            lin.weight.copy_(torch.eye(d))
            lin.bias.zero_()
    return a


def test_grid_is_the_canvas_frame_of_the_token_centres() -> None:
    """Token (r, c) of a row-major side x side grid covers pixel (c, r) of a side-px canvas: its centre
    through Canvas.px_to_mm, over the cell side, is the anchor's grid point (x right, y up)."""
    side = 5
    a = SoftArgmaxAnchor(8, side)
    cv = Canvas(size_mm=CELL_MM, px=side)
    r, c = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
    uv = np.stack([c.reshape(-1) + 0.5, r.reshape(-1) + 0.5], -1)
    np.testing.assert_allclose(a.grid.numpy(), cv.px_to_mm(uv) / CELL_MM, atol=1e-6)


def test_soft_argmax_hand_value_and_offset_bound() -> None:
    side, d = 4, 16
    a = _sharp_anchor(side, d)
    tokens = torch.zeros(1, side * side, d)
    j = 0 * side + 3  # row 0 (top), column 3 (right): centre (3.5 / 4, 1 - 0.5 / 4)
    tokens[0, j, 0] = 100.0
    h = torch.zeros(1, 2, d)
    h[0, 0, 0] = 100.0  # attends to token j only (logit 2500 vs 0)
    xy = a(h, tokens)
    assert torch.allclose(xy[0, 0], torch.tensor([0.875, 0.875]), atol=1e-5)
    assert torch.allclose(xy[0, 1], a.grid.mean(0), atol=1e-6)  # h = 0: uniform attention -> the grid's mean
    with torch.no_grad():
        a.offset.bias.fill_(1e3)  # tanh saturates: the offset is exactly offset_cells / side in x and y
    assert torch.allclose(a(h, tokens)[0, 0], torch.tensor([0.875 + 0.25, 0.875 + 0.25]), atol=1e-5)
    with pytest.raises(ValueError, match="detail tokens"):
        a(h, tokens[:, :-1])


def test_anchored_f_theta_puts_the_anchor_into_u_through_the_normalisation() -> None:
    torch.manual_seed(0)
    norm = UNorm(mean=[30.0, 50.0, 4.0, 1, 0, 0, 0, 1, 0], std=[12.0, 9.0, 3.0] + [0.1] * 6)
    m = CharacterPredictor(ANCH, norm).eval()
    x = torch.rand(2, 3, 32, 32)
    with torch.no_grad():
        out = m(x)
        _, h, detail = m.query_states(x)
        xy = m.anchor(h, detail)
        xyz, _, _, _ = m.decode(out)
    assert out["u"].shape == (2, 384, 9)
    np.testing.assert_allclose(xyz[..., :2].numpy(), (xy * CELL_MM).numpy(), rtol=1e-5, atol=1e-4)
    side = 8  # 32 px / 4, detail level 0
    lo, hi = (0.5 - 1.0) / side * CELL_MM, (side - 0.5 + 1.0) / side * CELL_MM
    assert float(xyz[..., :2].min()) >= lo - 1e-4 and float(xyz[..., :2].max()) <= hi + 1e-4
    lin = CharacterPredictor(TINY)
    assert not hasattr(lin, "anchor") and hasattr(m, "anchor")


def test_configs_without_the_field_and_the_committed_checkpoints_stay_linear() -> None:
    d = TINY.to_dict()
    d.pop("position"), d.pop("anchor_offset_cells")
    assert CharConfig.from_dict(d) == TINY and TINY.position == "linear"
    with pytest.raises(ValueError, match="position must be one of"):
        CharConfig(**{**d, "widths": (8, 16), "depths": (1, 1), "position": "argmax"})
    for name in ("char-stage4-small", "char-stage5-small"):
        cfg = json.loads((CM_DIR / "weights" / name / "config.json").read_text("utf-8"))
        assert "position" not in cfg["model"] and CharConfig.from_dict(cfg["model"]).position == "linear"


def test_anchored_baseline_has_no_linear_xy_head_and_round_trips(tmp_path) -> None:
    c = CharConfig(**{**ANCH.to_dict(), "widths": (8, 16), "depths": (1, 1), "output": "centerline"})
    torch.manual_seed(0)
    m = BaselinePredictor(c).eval()
    assert not hasattr(m, "xy_head") and not any(k.startswith("xy_head") for k in m.state_dict())
    x = torch.rand(1, 3, 32, 32)
    with torch.no_grad():
        a = m(x)
        _, h, detail = m.trunk.query_states(x)
        np.testing.assert_allclose(a["xy"].numpy(), m.trunk.anchor(h, detail).numpy(), atol=1e-6)
    save_baseline(tmp_path / "b", m, {})
    m2, cfg = load_baseline(tmp_path / "b", c)
    assert cfg["model"]["position"] == "anchored"
    with torch.no_grad():
        assert torch.equal(m2(x)["xy"], a["xy"])
    lin = BaselinePredictor(CharConfig(**{**c.to_dict(), "widths": (8, 16), "depths": (1, 1), "position": "linear"}))
    assert hasattr(lin, "xy_head") and not any(k.startswith("trunk.anchor") for k in lin.state_dict())
