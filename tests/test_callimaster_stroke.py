"""CalliMaster's stroke predictor g_phi: targets (eq. 7), model shapes, L_act weights (eq. 8),
the Stage III loss (eq. 9), checkpoints, an overfit-one-batch run, and bad stroke inputs."""

import math

import cv2
import numpy as np
import pytest
import scipy.fft
import torch

from callibench.baselines.callimaster.data import (
    MIN_INK_PX,
    build_synth_strokes,
    check_stroke_image,
)
from callibench.baselines.callimaster.stroke import (
    K_COEF,
    M_CONTROL,
    PoseNorm,
    StrokeConfig,
    StrokeDataError,
    StrokePredictor,
    action_loss,
    coefficient_weights,
    control_poses,
    controls_from_coefficients,
    controls_to_trajectory,
    dct_targets,
    load_predictor,
    save_predictor,
)
from callibench.baselines.callimaster.train import SynthStrokeData, _shift
from callibench.baselines.callimaster.weak import arc_resample, midline_loss, spline_batch
from callibench.sim.scenes import brush_quat
from callibench.trajectory import Trajectory, resample_polyline

TINY = StrokeConfig(name="tiny", image_px=32, widths=(8, 16), d_model=32, n_heads=2, n_layers=1, dim_ff=64)


def _stroke(n=90, tilt=0.3, seed=0, rate=120.0):
    """A smooth synthetic stroke: an arc pressed into the paper, the brush tilting as it goes."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 1, n)
    a = rng.uniform(0, 2 * np.pi)
    cx, cy, r = rng.uniform(30, 50, 2).tolist() + [rng.uniform(8, 15)]
    xy = np.stack([cx + r * np.cos(a + 1.5 * s), cy + r * np.sin(a + 1.5 * s)], -1)
    z = -1.5 * np.sin(np.pi * s)
    q = np.stack([brush_quat(tilt * si, a + si) for si in s])
    return Trajectory(np.arange(n) / rate, np.concatenate([xy, z[:, None]], 1), q)


def test_control_poses_uniform_in_time_and_sign_continuous():
    tr = _stroke(77)
    flipped = tr.quat.copy()
    flipped[::2] *= -1  # every other quaternion as its antipode: the same rotations
    tr2 = Trajectory(tr.t, tr.pos, flipped)
    c, d = control_poses(tr2)
    assert c.shape == (M_CONTROL, 7) and d == pytest.approx(tr.t[-1] - tr.t[0])
    q = c[:, 3:]
    assert q[0, 3] >= 0 and np.all(np.sum(q[1:] * q[:-1], -1) > 0)
    # positions at 48 equally spaced times, linear interpolation of the frames (independent: np.interp)
    t48 = np.linspace(tr.t[0], tr.t[-1], M_CONTROL)
    for k in range(3):
        np.testing.assert_allclose(c[:, k], np.interp(t48, tr.t, tr.pos[:, k]), atol=1e-9)


def test_dct_targets_match_scipy_and_round_trip():
    cs = np.stack([control_poses(_stroke(seed=i))[0] for i in range(4)])
    norm = PoseNorm.fit(cs, np.ones(4))
    cn = norm.normalize(cs)
    alpha = dct_targets(cn)
    assert alpha.shape == (4, K_COEF, 7)
    ref = scipy.fft.dct(cn, axis=1, norm="ortho")[:, :K_COEF]  # independent reference
    np.testing.assert_allclose(alpha, ref, atol=1e-10)
    # K = M is an exact round trip through the model's inverse path (de-normalise + renormalise)
    full = torch.from_numpy(dct_targets(cn, M_CONTROL))
    back = controls_from_coefficients(full, norm).numpy()
    np.testing.assert_allclose(back, cs, atol=1e-8)
    # K_c = 32 of a smooth stroke: the low-pass keeps it within 0.05 mm and 0.1 degree
    low = controls_from_coefficients(torch.from_numpy(alpha), norm).numpy()
    assert np.abs(low[..., :3] - cs[..., :3]).max() < 0.05
    ang = 2 * np.degrees(np.arccos(np.clip(np.abs(np.sum(low[..., 3:] * cs[..., 3:], -1)), 0, 1)))
    assert ang.max() < 0.1


def test_model_shapes_small_config_and_any_input_size():
    m = StrokePredictor(StrokeConfig())
    for px in (96, 256):
        out = m(torch.rand(2, px, px))
        assert out["alpha"].shape == (2, K_COEF, 7)
        assert out["controls_n"].shape == (2, M_CONTROL, 7)
        assert out["log_dur_n"].shape == (2,)
    controls, dur = m.decode(out)
    assert controls.shape == (2, M_CONTROL, 7) and torch.all(dur > 0)
    torch.testing.assert_close(controls[..., 3:].norm(dim=-1), torch.ones(2, M_CONTROL))
    with pytest.raises(ValueError, match="divisible"):
        StrokePredictor(StrokeConfig(image_px=90))


def test_coefficient_weights_and_loss_terms_by_hand():
    w = coefficient_weights(K_COEF, 8.0)
    assert w.mean() == pytest.approx(1.0) and np.all(np.diff(w) < 0)
    assert w[0] / w[-1] == pytest.approx(math.exp(31 / 8))
    B = 2
    alpha = torch.randn(B, K_COEF, 7, dtype=torch.float64)
    phi = torch.from_numpy(scipy.fft.idct(np.eye(M_CONTROL), axis=0, norm="ortho")[:, :K_COEF])
    cn = torch.einsum("mk,bkc->bmc", phi, alpha)
    ld = torch.zeros(B, dtype=torch.float64)
    perfect = {"alpha": alpha.clone(), "controls_n": cn.clone(), "log_dur_n": ld.clone()}
    assert float(action_loss(perfect, alpha, cn, ld)["loss"]) == 0.0
    # One coefficient off by delta: coef = w_k delta^2 / (B K 7); the pose terms see Phi[:, k] delta,
    # all below the Smooth L1 beta (0.1), so S = 0.5 e^2 / beta averaged (hand formula).
    k, c, delta = 3, 1, 0.05
    a2 = alpha.clone()
    a2[0, k, c] += delta
    p2 = torch.einsum("mk,bkc->bmc", phi, a2)
    out = {"alpha": a2, "controls_n": p2, "log_dur_n": ld.clone() + 0.02}
    t = action_loss(out, alpha, cn, ld)
    assert float(t["coef"]) == pytest.approx(w[k] * delta**2 / (B * K_COEF * 7), rel=1e-9)
    e = (phi[:, k] * delta).numpy()
    pose = 0.5 * np.sum(e**2) / 0.1 / (B * M_CONTROL * 7)
    xyz = 0.5 * np.sum(e**2) / 0.1 / (B * M_CONTROL * 3)
    de = np.diff(e)
    diff = 0.5 * np.sum(de**2) / 0.1 / (B * (M_CONTROL - 1) * 7)
    dur = 0.5 * 0.02**2 / 0.1
    assert float(t["pose"]) == pytest.approx(pose, rel=1e-9)
    assert float(t["xyz"]) == pytest.approx(xyz, rel=1e-9)
    assert float(t["diff"]) == pytest.approx(diff, rel=1e-9)
    expect = w[k] * delta**2 / (B * K_COEF * 7) + 0.2 * pose + 0.2 * xyz + 0.25 * diff + 0.1 * dur
    assert float(t["loss"]) == pytest.approx(expect, rel=1e-9)


def test_controls_to_trajectory_spans_the_duration_and_starts_on_the_first_pose():
    c, d = control_poses(_stroke(100))
    tr = controls_to_trajectory(c, d, rate_hz=120.0)
    assert len(tr) == round(d * 120) + 1 and tr.t[-1] == pytest.approx(d)
    np.testing.assert_allclose(tr.pos[0], c[0, :3], atol=1e-9)
    np.testing.assert_allclose(tr.pos[-1], c[-1, :3], atol=1e-9)


def test_arc_resample_matches_resample_polyline_and_midline_is_zero_on_the_median():
    rng = np.random.default_rng(1)
    path = np.cumsum(rng.normal(size=(50, 2)), 0) + 40
    pts, total = arc_resample(torch.from_numpy(path)[None], torch.ones(1, 50, dtype=torch.float64), 16)
    (ref,) = resample_polyline(path, 16)  # independent: callibench.trajectory
    np.testing.assert_allclose(pts[0].numpy(), ref, atol=1e-9)
    assert float(total[0]) == pytest.approx(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    mu = torch.from_numpy(path)[None]
    ones = torch.ones(1, 50, dtype=torch.float64)
    assert float(midline_loss(mu, ones, ones, torch.from_numpy(ref)[None])) < 1e-12
    # no contact at all: the ungated path is used, and the loss still has a gradient
    mu2 = mu.clone().requires_grad_(True)
    l = midline_loss(mu2, torch.zeros_like(ones), ones, torch.from_numpy(ref + 3.0)[None])
    l.backward()
    assert float(l.detach()) > 0 and torch.isfinite(mu2.grad).all() and mu2.grad.abs().sum() > 0


def test_spline_batch_masks_frames_past_each_duration():
    c = torch.from_numpy(np.stack([control_poses(_stroke(60, seed=i))[0] for i in range(2)]))
    pos, quat, mask = spline_batch(c, torch.tensor([0.5, 1.0], dtype=torch.float64), 120.0)
    assert pos.shape == (2, 121, 3) and mask[0].sum() == 61 and mask[1].sum() == 121
    torch.testing.assert_close(pos[0, 60:], pos[0, 60:61].expand(61, 3))  # held at its end


def test_checkpoint_round_trip_and_mismatch_refused(tmp_path):
    torch.manual_seed(0)
    m = StrokePredictor(TINY, PoseNorm())
    save_predictor(tmp_path / "w", m, {"stage": 2})
    m2, cfg = load_predictor(tmp_path / "w", expect=TINY)
    x = torch.rand(3, 32, 32)
    m.eval()
    torch.testing.assert_close(m(x)["alpha"], m2(x)["alpha"])
    assert cfg["stage"] == 2
    with pytest.raises(ValueError, match="d_model"):
        load_predictor(tmp_path / "w", expect=StrokeConfig(**{**TINY.to_dict(), "widths": TINY.widths, "d_model": 48}))


def _line_image(c: np.ndarray, px: int) -> np.ndarray:
    img = np.zeros((px, px), np.float32)
    uv = np.stack([c[:, 0] / 80 * px, (80 - c[:, 1]) / 80 * px], -1).astype(np.int32)
    cv2.polylines(img, [uv], False, 1.0, thickness=2)
    return img


def test_overfit_one_batch_loss_drops_tenfold():
    """8 strokes, 150 AdamW steps of L_act on the tiny config: the loss falls by at least 10x."""
    torch.manual_seed(0)
    cs = np.stack([control_poses(_stroke(80, seed=i))[0] for i in range(8)])
    norm = PoseNorm.fit(cs, np.full(8, 0.66))
    cn = norm.normalize(cs)
    batch = {
        "image": torch.from_numpy(np.stack([_line_image(c, 32) for c in cs])),
        "alpha": torch.from_numpy(dct_targets(cn)).float(),
        "controls_n": torch.from_numpy(cn).float(),
        "log_dur_n": torch.zeros(8),
    }
    m = StrokePredictor(TINY, norm)
    opt = torch.optim.AdamW(m.parameters(), 3e-3)
    first = None
    for _ in range(150):
        loss = action_loss(m(batch["image"]), batch["alpha"], batch["controls_n"], batch["log_dur_n"])["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = float(loss.detach()) if first is None else first
    assert float(loss.detach()) < first / 10, (first, float(loss.detach()))


def test_shift_augmentation_moves_image_and_targets_together():
    img = np.zeros((32, 32), np.float32)
    img[10, 12] = 1
    out = _shift(img, 3, -2)
    assert out[8, 15] == 1 and out.sum() == 1
    cs = np.stack([control_poses(_stroke(seed=i))[0] for i in range(2)])

    class S:
        images = np.zeros((2, 32, 32), np.uint8)
        controls, durations = cs, np.ones(2)

    norm = PoseNorm.fit(cs, np.ones(2))
    d = SynthStrokeData(S, norm, shift_px=3, seed=5)
    b1, b2 = d.batch(np.array([0, 1]), 0), d.batch(np.array([0, 1]), 0)
    torch.testing.assert_close(b1["alpha"], b2["alpha"])  # randomness from (seed, epoch, index) only
    dx = (b1["controls_n"][0, :, 0] * norm.std[0] + norm.mean[0]) - torch.from_numpy(cs[0, :, 0]).float()
    assert torch.allclose(dx, dx[0].expand_as(dx), atol=1e-4)  # one rigid shift in x
    assert abs(float(dx[0]) / (80 / 32) - round(float(dx[0]) / (80 / 32))) < 1e-3  # whole pixels


# --------------------------------------------------------------------------- bad input


def test_bad_strokes_raise_named_errors():
    tr = _stroke(40)
    with pytest.raises(StrokeDataError, match="at least 2 frames") as e:
        control_poses(tr.slice(0, 1))
    assert e.value.reason == "too_short"
    bad = _stroke(40)
    bad.pos[5, 1] = np.nan  # corrupted after construction
    with pytest.raises(StrokeDataError, match="non-finite") as e:
        control_poses(bad)
    assert e.value.reason == "non_finite"
    with pytest.raises(StrokeDataError, match="no ink") as e:
        check_stroke_image(np.zeros((64, 64)), "x")
    assert e.value.reason == "no_ink"
    few = np.zeros((64, 64))
    few[0, : MIN_INK_PX - 1] = 1
    with pytest.raises(StrokeDataError):
        check_stroke_image(few, "x")


def test_synth_builder_counts_bad_logs_and_keeps_going(tmp_path):
    import shutil

    from callibench.data.demo import write_demo_root

    root = write_demo_root(tmp_path / "demo")
    from callibench.data.dataset import CalliTrajDataset

    ds = CalliTrajDataset(root, "collected")
    bad = root / ds.index.iloc[0]["path"]
    bad.write_bytes(b"not an mcap")  # an unreadable log among good ones
    s = build_synth_strokes(root, "collected", image_px=32, cache=tmp_path / "cache", progress=False, max_logs=3)
    assert s.skipped["unreadable_log"] == 1
    assert len(s) > 0 and s.images.shape[1:] == (32, 32) and np.all(np.isfinite(s.controls))
    assert s.sources["n_strokes"] == len(s) and "synthetic" in s.sources["dataset"]
    # the cache serves the same strokes on a second pass
    s2 = build_synth_strokes(root, "collected", image_px=32, cache=tmp_path / "cache", progress=False, max_logs=3)
    assert s2.keys == s.keys and np.array_equal(s2.images, s.images)
    shutil.rmtree(tmp_path / "cache")


# --------------------------------------------------------------------------- committed checkpoints


def test_committed_checkpoints_reproduce_their_reference_outputs():
    """Predictions of the committed weights on a fixed batch (regenerate with
    ``python -m callibench.baselines.callimaster.make_reference_outputs`` only on purpose)."""
    from safetensors.torch import load_file

    from callibench.baselines.callimaster.make_reference_outputs import REFERENCE, outputs

    ref = load_file(str(REFERENCE))
    now = outputs()
    assert set(now) == set(ref)
    for k in ref:
        torch.testing.assert_close(now[k], ref[k], atol=1e-5, rtol=1e-4, msg=k)
    for stage in ("stage2-small", "stage3-small"):
        assert torch.all(now[f"{stage}.duration"] > 0)


def test_stage3_loss_has_finite_gradients_through_the_frozen_surrogate():
    from callibench.baselines.callimaster.train import make_stage3_loss
    from callibench.baselines.callimaster.weak import weak_loss
    from callibench.canvas import Canvas
    from callibench.forward.surrogate import load_checkpoint
    import callibench

    from pathlib import Path

    sur, _ = load_checkpoint(Path(callibench.__file__).parent / "assets" / "surrogate" / "small")
    for p in sur.parameters():
        p.requires_grad_(False)
    c = torch.from_numpy(np.stack([control_poses(_stroke(60, seed=i))[0] for i in range(2)])).float().requires_grad_(True)
    target = torch.zeros(2, 64, 64)
    target[:, 20:30, 10:50] = 1.0
    med = torch.from_numpy(np.stack([resample_polyline(c[i, :, :2].detach().numpy(), 32)[0] for i in range(2)])).float()
    r = weak_loss(c, torch.tensor([0.5, 0.5]), sur, target, med, Canvas(80.0, 64), lambda_mid=0.1)
    r["loss"].backward()
    assert torch.isfinite(r["loss"]) and torch.isfinite(c.grad).all() and c.grad[..., :3].abs().sum() > 0
    assert r["ink"].shape == (2, 64, 64) and float(r["mid"]) < 1.0  # the centres sit near their own path
    assert all(p.grad is None for p in sur.parameters())  # frozen
    # the training-loop face: a model's decode feeds the same loss
    m = StrokePredictor(TINY, PoseNorm())
    loss = make_stage3_loss(sur, 64, 0.1, max_frames=200)
    out = loss(m, {"image": torch.rand(2, 32, 32), "target": target, "medians": med})
    out["loss"].backward()
    assert all(torch.isfinite(p.grad).all() for p in m.parameters() if p.grad is not None)


def test_eval_stroke_paired_against_another_run():
    """--against: this run's Stage III minus the other run's on the same strokes, per stroke; refused
    when the other run evaluated other strokes or saved no per-stroke values."""
    from callibench.baselines.callimaster.eval_stroke import paired_against

    mine = {"font": {"stage3": {"ink_iou": np.array([0.5, 0.4, 0.3])}}}
    data = {"font": {"chars": "abc"}}
    other = {"data": data, "per_stroke": {"font": {"stage3": {"ink_iou": [0.4, 0.4, 0.5]}}}}
    d = paired_against(mine, other, data)["font"]["ink_iou"]
    assert abs(d["mean"] - (0.1 + 0.0 - 0.2) / 3) < 1e-12 and (d["wins"], d["ties"], d["losses"], d["n"]) == (1, 1, 1, 3)
    with pytest.raises(ValueError, match="different strokes"):
        paired_against(mine, other, {"font": {"chars": "abd"}})
    with pytest.raises(ValueError, match="no per_stroke"):
        paired_against(mine, {"data": data}, data)
