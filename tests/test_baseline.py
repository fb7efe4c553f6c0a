"""The paper's Baseline (baselines/baseline): path targets by hand, shapes, learning a known stroke,
bad input (blank, NaN, another config's checkpoint, missing weights) and the registry (tiny configs)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from callibench.baselines.baseline.method import BaselineMethod
from callibench.baselines.baseline.model import (
    BaselineCheckpointError,
    BaselinePredictor,
    baseline_loss,
    load_baseline,
    path_targets,
    save_baseline,
    to_centerline,
)
from callibench.baselines.baseline.train import FontPathData, train_baseline
from callibench.baselines.callimaster.character import CharConfig, prepare_input
from callibench.canvas import Canvas
from callibench.trajectory import Centerline

TINY = CharConfig(name="tiny", image_px=32, output="centerline", widths=(8, 16), depths=(1, 1), d_model=16,
                  detail_level=0, n_heads=2, n_layers=1, dim_ff=32)


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def _two_strokes() -> Centerline:
    """Stroke 1: (10, 60) -> (40, 60), 30 mm, width 4 -> 2; stroke 2: (20, 20) -> (20, 30), 10 mm, width 3."""
    s1 = np.stack([np.linspace(10, 40, 31), np.full(31, 60.0)], 1)
    s2 = np.stack([np.full(11, 20.0), np.linspace(20, 30, 11)], 1)
    return Centerline([s1, s2], [np.linspace(4, 2, 31), np.full(11, 3.0)])


def test_path_targets_by_hand():
    T = 50
    tg = path_targets(_two_strokes(), 80.0, T)
    # pieces: stroke 30 mm, jump |(40,60)->(20,20)| = sqrt(400 + 1600) = 44.72 mm, stroke 10 mm;
    # total 84.72 mm; minima 2 + 1 + 2 = 5; the 45 free points by length: 15.93, 23.75, 5.31 -> floors 15, 23, 5
    # (43), the 2 left to the largest remainders (0.93, 0.75) -> 16, 24, 5 -> counts 18, 25, 7.
    assert tg.xy.shape == (T, 2) and tg.width.shape == (T,) and tg.pen.shape == (T,)
    assert tg.pen.tolist() == [1.0] * 18 + [0.0] * 25 + [1.0] * 7
    xy = tg.xy * 80.0
    np.testing.assert_allclose(xy[0], [10, 60]); np.testing.assert_allclose(xy[17], [40, 60])
    np.testing.assert_allclose(xy[18 + 25], [20, 20]); np.testing.assert_allclose(xy[-1], [20, 30])
    np.testing.assert_allclose(np.diff(xy[:18, 0]), 30 / 17)  # evenly spaced along the stroke
    np.testing.assert_allclose(tg.width[:18], np.linspace(4, 2, 18), atol=1e-9)
    np.testing.assert_allclose(tg.width[-7:], 3.0)
    # jump points strictly between the strokes' ends, on the straight line, no width
    j = xy[18:43]
    f = (np.arange(25) + 1) / 26
    np.testing.assert_allclose(j, np.array([40, 60]) + f[:, None] * np.array([-20, -40]))
    assert np.all(tg.width[18:43] == 0)


def test_path_targets_refuses_empty_and_too_many_pieces():
    with pytest.raises(ValueError, match="no strokes"):
        path_targets(Centerline([], []), 80.0)
    with pytest.raises(ValueError, match="more than T"):
        path_targets(_two_strokes(), 80.0, T=4)


def test_shapes_and_loss_terms():
    m = BaselinePredictor(TINY)
    out = m(torch.zeros(2, 3, 32, 32))
    assert out["xy"].shape == (2, 384, 2) and out["width"].shape == (2, 384) and out["pen_logit"].shape == (2, 384)
    assert torch.all(out["width"] >= 0)
    assert not any(k.startswith(("trunk.u_head", "trunk.contact_head", "trunk.phase_head", "trunk.dur_head")) for k in m.state_dict())
    with pytest.raises(ValueError, match=r"\(B, 3, 32, 32\)"):
        m(torch.zeros(1, 1, 32, 32))
    # the loss is zero at the targets (width unsupervised where the pen is up)
    tg = path_targets(_two_strokes(), 80.0, 384)
    b = {"xy": torch.tensor(tg.xy[None], dtype=torch.float32), "width": torch.tensor(tg.width[None], dtype=torch.float32),
         "pen": torch.tensor(tg.pen[None], dtype=torch.float32)}
    perfect = {"xy": b["xy"], "width": b["width"] + 5.0 * (1 - b["pen"]), "pen_logit": (b["pen"] * 2 - 1) * 50}
    loss, terms = baseline_loss(perfect, b)
    assert float(loss) < 1e-6 and terms["width"] == 0.0


def test_to_centerline_runs_and_nan():
    xy = np.stack([np.linspace(0.1, 0.9, 10), np.full(10, 0.5)], 1)
    p = np.array([0.9, 0.9, 0.1, 0.1, 0.8, 0.8, 0.8, 0.2, 0.7, 0.1])
    cl = to_centerline(xy, np.full(10, 2.0), p, size_mm=40.0)
    assert [len(s) for s in cl.strokes] == [2, 3, 1]
    np.testing.assert_allclose(cl.strokes[1][:, 0], xy[4:7, 0] * 40)
    np.testing.assert_allclose(cl.widths[0], 1.0)  # 2 mm on the 80 mm cell -> 1 mm on a 40 mm one
    bad = xy.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        to_centerline(bad, np.full(10, 2.0), p, size_mm=40.0)


def _bar_example() -> tuple[np.ndarray, Centerline]:
    """A horizontal bar 8 mm wide from x = 15 to 65 mm at y = 40 mm on an 80 mm, 32 px canvas, and its stroke."""
    cv = Canvas(80.0, 32)
    X, Y = cv.pixel_centers_mm()
    img = ((np.abs(Y - 40) <= 4) & (X >= 15) & (X <= 65)).astype(np.float32)
    s = np.stack([np.linspace(15, 65, 51), np.full(51, 40.0)], 1)
    return img, Centerline([s], [np.full(51, 8.0)])


def test_learns_a_known_stroke(tmp_path):
    img, cl = _bar_example()
    x = prepare_input(img, TINY)[None]
    tg = path_targets(cl, 80.0, TINY.T)
    targets = {"xy": tg.xy[None].astype(np.float32), "width": tg.width[None].astype(np.float32), "pen": tg.pen[None].astype(np.float32)}
    st = {"epochs": 150, "batch_size": 1, "lr": 0.01, "weight_decay": 0.0, "checkpoint_every": 1000}
    res = train_baseline(x, targets, TINY, st, tmp_path / "run", encoder_state=None, val_idx=np.zeros(0, np.int64),
                         seed=0, progress=False, log=lambda m: None)
    assert res.finished
    with torch.no_grad():
        out = res.model(torch.from_numpy(x))
    pred = to_centerline(out["xy"][0].numpy(), out["width"][0].numpy(), torch.sigmoid(out["pen_logit"][0]).numpy(), 80.0)
    pts = np.concatenate(pred.strokes)
    assert len(pts) > 300  # (almost) every query pen-down, as in the target
    assert np.abs(pts[:, 1] - 40).max() < 2.0  # on the bar's line
    assert pts[:, 0].min() < 18 and pts[:, 0].max() > 62  # from one end to the other
    assert abs(float(np.median(np.concatenate(pred.widths))) - 8.0) < 1.5


def test_font_path_data_batches():
    d = FontPathData(np.zeros((3, 3, 32, 32), np.float16), np.zeros((3, 384, 2)), np.zeros((3, 384)), np.ones((3, 384)), channels=1)
    b = d.batch(np.array([2, 0]), 0)
    assert b["x"].shape == (2, 1, 32, 32) and b["x"].dtype == torch.float32 and b["pen"].shape == (2, 384)
    with pytest.raises(ValueError, match="must agree"):
        FontPathData(np.zeros((3, 3, 32, 32)), np.zeros((2, 384, 2)), np.zeros((3, 384)), np.zeros((3, 384)))


def _method_with(tmp_path, model: BaselinePredictor) -> BaselineMethod:
    save_baseline(tmp_path / "w", model, {"test": True})
    m = BaselineMethod(weights=tmp_path / "w")
    m.net = load_baseline(tmp_path / "w", expect=TINY)[0]  # tiny weights (the method's own config is "small")
    return m


def test_bad_input_blank_inverted_nan(tmp_path):
    torch.manual_seed(0)
    m = _method_with(tmp_path, BaselinePredictor(TINY))
    cv = Canvas(80.0, 32)
    with pytest.raises(ValueError, match="no ink"):
        m.predict(np.zeros((32, 32), np.float32), cv, sample_id="blank")
    with pytest.raises(ValueError, match="inverted"):
        m.predict(np.ones((32, 32), np.float32), cv, sample_id="inv")
    img, _ = _bar_example()
    with pytest.raises(ValueError, match="canvas"):
        m.predict(img, Canvas(80.0, 64), sample_id="size")
    with torch.no_grad():
        m.net.xy_head.bias[0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        m.predict(img, cv, sample_id="nan")


def test_checkpoint_round_trip_and_other_config_refused(tmp_path):
    torch.manual_seed(1)
    model = BaselinePredictor(TINY)
    save_baseline(tmp_path / "w", model, {"note": "tiny"})
    back, cfg = load_baseline(tmp_path / "w", expect=TINY)
    x = torch.rand(1, 3, 32, 32)
    with torch.no_grad():
        torch.testing.assert_close(back(x)["xy"], model.eval()(x)["xy"])
    assert cfg["note"] == "tiny"
    with pytest.raises(BaselineCheckpointError, match="d_model: checkpoint 16, expected 24"):
        load_baseline(tmp_path / "w", expect=CharConfig(**{**TINY.to_dict(), "d_model": 24, "widths": (8, 16), "depths": (1, 1)}))
    m = BaselineMethod(weights=tmp_path / "w")  # expects the small config
    with pytest.raises(BaselineCheckpointError, match="another config"):
        m.setup()


def test_missing_weights_name_the_training_command(tmp_path):
    m = BaselineMethod(weights=tmp_path / "none")
    assert m.version.endswith("missing")
    with pytest.raises(FileNotFoundError, match="baselines.baseline.train"):
        m.setup()


def test_registered_config_and_versions_per_config():
    """The registered method loads small-anchored (version 2); the session-4 small checkpoint keeps version 1."""
    from callibench.baselines.baseline.method import CONFIG_NAME, CONFIG_VERSIONS, METHOD_VERSION

    assert CONFIG_NAME == "small-anchored" and CONFIG_VERSIONS[CONFIG_NAME] == METHOD_VERSION == "2"
    assert BaselineMethod().version.startswith("2+") and BaselineMethod(config="small").version.startswith("1+")
    assert BaselineMethod().expect_dict["position"] == "anchored"


def test_registered():
    from callibench.methods import get_method

    m = get_method("baseline")
    assert m.name == "baseline" and m.output == "centerline" and not m.uses_reference
