"""Table I forward models (callibench.eval.table1): centerline geometry, rows and layout."""

from __future__ import annotations

import numpy as np
import pytest

from callibench.canvas import Canvas
from callibench.eval.fidelity import fidelity_summary
from callibench.eval.table1 import (
    ForwardModel,
    ForwardProtocol,
    depth_to_width,
    run_table1,
    trajectory_centerline,
)
from callibench.sim.calibration import WidthDepthMap, width_map
from callibench.trajectory import Trajectory


def test_depth_to_width_inverts_the_calibration():
    cal = width_map("sim")
    f = depth_to_width(cal)
    w = np.linspace(cal.width_mm[0], cal.width_mm[-1], 17)
    np.testing.assert_allclose(f(-cal(w)), w, atol=1e-9)
    assert f(100.0) == pytest.approx(cal.width_mm[-1])
    assert np.all(np.diff(f(np.linspace(0.0, 10.0, 50))) >= 0)
    # Flat knots (equal heights) keep the widest width: still a function of depth.
    flat = WidthDepthMap("x", (0.5, 1.0, 2.0), (0.0, -1.0, -1.0))
    assert depth_to_width(flat)(1.0) == pytest.approx(2.0)


def test_trajectory_centerline_strokes_are_the_runs_below_the_paper():
    t = np.arange(10) * 0.01
    z = np.array([1.0, -0.5, -1.0, -0.5, 1.0, 1.0, -2.0, -2.0, 0.5, 0.5])
    pos = np.column_stack([np.arange(10.0), np.full(10, 40.0), z])
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (10, 1))
    cl = trajectory_centerline(Trajectory(t, pos, quat), lambda d: 2.0 * np.asarray(d))
    assert len(cl) == 2
    np.testing.assert_allclose(cl.strokes[0][:, 0], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(cl.widths[0], [1.0, 2.0, 1.0])
    np.testing.assert_allclose(cl.widths[1], [4.0, 4.0])
    up = Trajectory(t, np.column_stack([pos[:, :2], np.ones(10)]), quat)
    assert len(trajectory_centerline(up, lambda d: d)) == 0


def _disc_model(name: str, radius_mm: float) -> ForwardModel:
    """A fast stand-in forward model: a disc at the first pressed frame's tip."""

    def render(traj: Trajectory, canvas: Canvas) -> np.ndarray:
        v, u = np.mgrid[0 : canvas.px, 0 : canvas.px] + 0.5
        x, y = u * canvas.mm_per_px, canvas.size_mm - v * canvas.mm_per_px
        k = int(np.argmax(traj.pos[:, 2] < 0))
        return (np.hypot(x - traj.pos[k, 0], y - traj.pos[k, 1]) < radius_mm).astype(np.float32)

    return ForwardModel(name, "test", ForwardProtocol(name, None, {"r": radius_mm}), render)


def test_run_table1_writes_rows_that_make_table_i(tmp_path):
    from callibench.data.demo import write_demo_root
    from callibench.eval.check import check_results
    from callibench.leaderboard import build_tables, summarize

    root = write_demo_root(tmp_path / "demo")
    models = [_disc_model("particle", 3.0), _disc_model("surrogate", 2.5)]
    res = run_table1(root, models, tmp_path / "results", split="collected", log=lambda s: None)
    assert res["n"] == 5 and all(len(v) == 5 for v in res["rows"].values())
    row = res["rows"]["particle"][0]
    assert row["protocol"] == "forward" and row["method"] == "particle" and row["failure"] is None
    assert 0.0 <= row["metrics"]["iou"] <= 1.0
    problems, _ = check_results(sorted((tmp_path / "results").glob("*.jsonl")))
    assert problems == []
    tables = [t for t in build_tables(summarize([r for v in res["rows"].values() for r in v])) if t.name == "I"]
    assert len(tables) == 1 and [label for label, _, _ in tables[0].lines] == ["particle", "surrogate"]
    summ = fidelity_summary(res)
    assert summ["sur_vs_particle"]["n"] == 5 and 0.0 < summ["sur_vs_particle"]["iou"] < 1.0
    assert summ["miou_drop"] == pytest.approx(summ["mean"]["particle"]["iou"] - summ["mean"]["surrogate"]["iou"])
    # A rerun finds every sample done and appends nothing.
    again = run_table1(root, models, tmp_path / "results", split="collected", log=lambda s: None)
    assert all(len(v) == 5 for v in again["rows"].values()) and len(again["pairs"]) == 5
    assert fidelity_summary(again)["sur_vs_particle"]["iou"] == pytest.approx(summ["sur_vs_particle"]["iou"])
