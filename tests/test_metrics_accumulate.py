"""ImageMetrics (callibench.metrics.accumulate): update on numpy or torch batches, compute()
equal to the metric functions one sample at a time and to the leaderboard's bootstrap."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from callibench import leaderboard, stats
from callibench.metrics import METRICS, boundary_f, cldice, iou, psnr, width_profile_error
from callibench.metrics.accumulate import ImageMetrics, MetricValue

REPO = Path(__file__).resolve().parents[1]
NAMES = ["iou", "cldice", "psnr", "boundary_f", "width_profile"]
FUNCS = {"iou": iou, "cldice": cldice, "psnr": psnr, "boundary_f": boundary_f, "width_profile": width_profile_error}


def _pairs(n: int = 6, size: int = 48, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """(n, size, size) float32 predictions and targets: discs and bars, the predictions shifted and blurred."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:size, :size]
    tg, pr = [], []
    for _ in range(n):
        cx, cy, r = rng.uniform(14, 34), rng.uniform(14, 34), rng.uniform(5, 11)
        t = ((xx - cx) ** 2 + (yy - cy) ** 2 <= r * r) | ((abs(yy - cy) < 2) & (abs(xx - cx) < 16))
        dx, dy = rng.integers(-3, 4, size=2)
        p = np.roll(np.roll(t, dx, axis=1), dy, axis=0).astype(np.float32)
        p = np.clip(p * rng.uniform(0.6, 1.0) + rng.uniform(0, 0.2, p.shape), 0, 1).astype(np.float32)
        tg.append(t.astype(np.float32))
        pr.append(p)
    return np.stack(pr), np.stack(tg)


def test_equal_to_the_metric_functions_one_sample_at_a_time():
    pred, target = _pairs()
    acc = ImageMetrics(NAMES, n_boot=300, seed=1)
    acc.update(pred[:4], target[:4])  # a batch
    acc.update(pred[4], target[4])  # a single (H, W) image
    acc.update(pred[5:, None], target[5:, None])  # (B, 1, H, W)
    assert len(acc) == 6
    got = acc.compute()
    for name in NAMES:
        ref = [FUNCS[name](p, t) for p, t in zip(pred, target)]
        assert acc.values[name] == ref
        m, lo, hi = stats.bootstrap_ci(ref, n_boot=300, seed=1)
        assert got[name] == MetricValue(m, lo, hi, 6)
        assert got[name].mean == pytest.approx(float(np.mean(ref)), abs=1e-12)
        assert got[name].low <= got[name].mean <= got[name].high


def test_torch_batches_give_the_numpy_values():
    torch = pytest.importorskip("torch")
    pred, target = _pairs(4)
    a, b = ImageMetrics(["iou", "psnr"]), ImageMetrics(["iou", "psnr"])
    a.update(pred, target)
    b.update(torch.from_numpy(pred)[:, None].requires_grad_(True), torch.from_numpy(target)[:, None])
    assert a.values == b.values and a.compute() == b.compute()


def test_equal_to_the_committed_rows_and_their_leaderboard_cell():
    """The saved renders of the committed rows, scored again: each thresholded metric equals the
    row's value, and compute() equals the leaderboard's summary of those rows."""
    from callibench.eval.predictions import load_saved_prediction

    res = REPO / "leaderboard" / "results"
    rows = [json.loads(x) for x in (res / "skeleton__fonts__regular__s__sim.jsonl").read_text().splitlines()]
    rows = [r for r in rows if (res / r["prediction"]).exists()]
    assert len(rows) >= 3
    acc = ImageMetrics(["iou", "cldice"], n_boot=500)
    for r in rows:
        _, rendered, reference = load_saved_prediction(res / r["prediction"])
        acc.update(rendered, reference)
    assert acc.values["iou"] == [r["metrics"]["iou"] for r in rows]
    assert acc.values["cldice"] == [r["metrics"]["cldice"] for r in rows]
    with pytest.warns(UserWarning):  # 5 of the split's 200: a partial line
        (g,) = leaderboard.summarize(rows, n_boot=500)
    for name in ("iou", "cldice"):
        st, got = g.stats[name], acc.compute()[name]
        assert (got.mean, got.low, got.high, got.n) == (st.mean, st.low, st.high, st.n)
    assert leaderboard.bootstrap_ci is stats.bootstrap_ci  # one bootstrap


def test_reset_default_metrics_and_errors():
    pred, target = _pairs(2)
    acc = ImageMetrics(["iou"])
    with pytest.raises(ValueError, match="no samples yet"):
        acc.compute()
    acc.update(pred, target)
    acc.reset()
    assert len(acc) == 0 and acc.values == {"iou": []}
    assert [s.name for s in ImageMetrics().specs] == [n for n, s in METRICS.items() if s.kind == "image"]
    with pytest.raises(ValueError, match="image metrics only"):
        ImageMetrics(["iou", "rmse"])
    with pytest.raises(ValueError, match="unknown metric 'iuo'; did you mean 'iou'"):
        ImageMetrics(["iuo"])
    with pytest.raises(ValueError, match="differ in shape"):
        acc.update(pred, target[:1])
    with pytest.raises(ValueError, match="floating point"):
        acc.update((pred > 0.5).astype(np.uint8), target)
    with pytest.raises(ValueError, match="shape"):
        acc.update(pred[0, 0], target[0, 0])
    with pytest.raises(ValueError):  # a pixel outside [0, 1]: the metric refuses, nothing of the batch kept
        acc.update(pred * 2.0 + 0.5, target)
    assert len(acc) == 0
    one = ImageMetrics(["iou"])
    one.update(pred[0], target[0])
    v = one.compute()["iou"]
    assert v.n == 1 and v.low == v.mean == v.high and not math.isnan(v.mean)
