"""Table I keeps one surrogate line per checkpoint (callibench.eval.table1.SURROGATE_CHECKPOINTS):
each line's name, checkpoint and pairs against the particle teacher stay its own."""

from __future__ import annotations

import numpy as np
import pytest

from callibench.eval.fidelity import fidelity_summary
from callibench.eval.table1 import SURROGATE_CHECKPOINTS, make_models, run_table1
from callibench.hashing import file_sha256

from test_forward_table1 import _disc_model  # the fast stand-in forward model


def test_a_named_surrogate_line_is_paired_with_the_teacher_under_its_own_name(tmp_path):
    from callibench.data.demo import write_demo_root
    from callibench.leaderboard import build_tables, summarize

    root = write_demo_root(tmp_path / "demo")
    models = [_disc_model("particle", 3.0), _disc_model("surrogate-small", 2.5)]
    res = run_table1(root, models, tmp_path / "results", split="collected", log=lambda s: None)
    assert res["surrogate"] == "surrogate-small" and len(res["pairs"]) == 5
    # Concentric discs of radius 2.5 and 3 mm: IoU = (2.5 / 3)^2 = 0.694 up to the pixel grid
    # (~8 px radii), and exactly the pixel count of the two masks drawn here.
    from callibench.eval.splits import load_split

    source = load_split("collected", data=root)
    for p in res["pairs"]:
        s = source.load(p["sample_id"])
        a, b = (m.render(s.trajectory, s.canvas) > 0.5 for m in models)
        assert p["iou"] == pytest.approx(np.logical_and(a, b).sum() / np.logical_or(a, b).sum(), abs=1e-12)
        assert p["iou"] == pytest.approx((2.5 / 3.0) ** 2, abs=0.06)
    summ = fidelity_summary(res)
    assert summ["surrogate"] == "surrogate-small" and summ["sur_vs_particle"]["n"] == 5
    assert summ["miou_drop"] == pytest.approx(summ["mean"]["particle"]["iou"] - summ["mean"]["surrogate-small"]["iou"])
    tables = [t for t in build_tables(summarize([r for v in res["rows"].values() for r in v])) if t.name == "I"]
    assert [label for label, _, _ in tables[0].lines] == ["particle", "surrogate-small"]


def test_each_surrogate_line_loads_its_own_committed_checkpoint():
    (m,) = make_models(None, names=["surrogate"])
    ck = file_sha256(SURROGATE_CHECKPOINTS["surrogate"] / "model.safetensors")[:16]
    assert m.name == "surrogate" and m.version.endswith(f"ck.{ck}") and m.protocol.settings["checkpoint_hash"] == ck
    assert m.recipe is not None and m.recipe[0] == str(SURROGATE_CHECKPOINTS["surrogate"])


def test_a_config_named_line_refuses_a_checkpoint_of_another_config():
    with pytest.raises(ValueError, match="model.name is 'small'.*'paper' config"):
        make_models(SURROGATE_CHECKPOINTS["surrogate"], names=["surrogate-paper"])
    with pytest.raises(ValueError, match="unknown forward model"):
        make_models(None, names=["surrogate2"])


def test_surrogate_small_is_the_v2_checkpoint_not_the_one_callimaster_was_trained_through():
    (old,) = make_models(None, names=["surrogate"])
    (new,) = make_models(None, names=["surrogate-small"])
    assert new.name == "surrogate-small" and new.protocol.settings["config"] == "small"
    assert new.protocol.settings["checkpoint_hash"] != old.protocol.settings["checkpoint_hash"]
    assert new.recipe is not None and new.recipe[0] == str(SURROGATE_CHECKPOINTS["surrogate-small"])
    import json

    cfg = json.loads((SURROGATE_CHECKPOINTS["surrogate-small"] / "config.json").read_text())
    assert cfg["data"]["n_logs"] == 1000 and cfg["teacher"]["split"] == "train" and cfg["teacher"]["n_sequences"] == 540
