"""The /m -> /s macro drop with a within-set paired bootstrap (baselines/callirewrite/drop.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from callibench.baselines.callirewrite.drop import drop_report, load_sets, macro_pair, main
from callibench.eval.results import result_filename


def test_macro_is_the_mean_of_set_means_not_the_pooled_mean():
    # Set 1: 2 samples, /m 1.0 and 0.8 (mean 0.9), /s 0.5 each. Set 2: 4 samples, /m 0.6, /s 0.6.
    # Macro /m = (0.9 + 0.6) / 2 = 0.75 (pooled would be 0.7), macro /s = 0.55, diff -0.2.
    rep = macro_pair([(np.array([1.0, 0.8]), np.array([0.5, 0.5])), (np.full(4, 0.6), np.full(4, 0.6))], n_boot=500)
    assert rep["macro_a"] == pytest.approx(0.75) and rep["macro_b"] == pytest.approx(0.55)
    assert rep["diff"] == pytest.approx(-0.2)
    # Set 1's differences are -0.5 and -0.3: resampled set means lie in [-0.5, -0.3], set 2's is 0,
    # so every resampled macro difference lies in [-0.25, -0.15] and both ends are reachable.
    lo, hi = rep["ci95"]
    assert -0.25 - 1e-12 <= lo <= -0.2 <= hi <= -0.15 + 1e-12 and lo < hi


def test_constant_differences_give_a_degenerate_interval_whatever_the_values():
    rng = np.random.default_rng(3)
    sets = []
    for n, shift in ((5, -0.1), (9, -0.3)):
        a = rng.uniform(0.5, 1.0, n)
        sets.append((a, a + shift))
    rep = macro_pair(sets, n_boot=300, seed=1)
    assert rep["diff"] == pytest.approx(-0.2)
    assert rep["ci95"] == pytest.approx([-0.2, -0.2], abs=1e-12)  # paired: the values' spread cancels
    assert rep["ci95_a"][0] < rep["ci95_a"][1]  # while each arm's own interval does not


def test_seeded_and_refuses_empty_or_unequal_sets():
    sets = [(np.array([0.1, 0.4, 0.9]), np.array([0.2, 0.2, 0.5]))]
    assert macro_pair(sets, seed=7, n_boot=200) == macro_pair(sets, seed=7, n_boot=200)
    with pytest.raises(ValueError, match="at least one set"):
        macro_pair([])
    with pytest.raises(ValueError, match="set 0"):
        macro_pair([(np.array([1.0]), np.array([1.0, 2.0]))])


def _row(sid: str, cldice, psnr, failure=None) -> dict:
    return {"sample_id": sid, "failure": failure, "metrics": {"cldice": cldice, "psnr": psnr}}


def _write(d, split, protocol, cal, rows):
    f = d / result_filename("callirewrite", "fonts", split, protocol, cal)
    f.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")


def test_files_are_paired_by_sample_id_and_missing_sets_are_listed(tmp_path, capsys):
    _write(tmp_path, "regular", "m", None, [_row("a", 0.9, 20.0), _row("b", 0.8, 18.0), _row("c", None, None, "boom")])
    # /s rows in another order, one failed, one sample only in /s.
    _write(tmp_path, "regular", "s", "sim", [_row("b", 0.6, 16.0), _row("a", 0.7, 17.0), _row("c", None, None, "x"),
                                             _row("z", 0.1, 1.0)])
    _write(tmp_path, "running", "m", None, [_row("a", 1.0, 30.0)])  # no /s file for running
    rep = drop_report(load_sets(tmp_path, "callirewrite", [("regular", "fonts"), ("running", "fonts")]), n_boot=200)
    e = rep["drops"]["cldice:s_sim"]
    assert e["sets"] == ["regular"] and e["missing"] == ["running"]
    per = e["per_set"]["regular"]
    assert per["paired"] == 2 and per["unpaired"] == 1 and per["failed_a"] == 1 and per["no_value"] == 1
    assert e["diff"] == pytest.approx(((0.7 - 0.9) + (0.6 - 0.8)) / 2)
    assert rep["drops"]["psnr:s_sim"]["diff"] == pytest.approx(-2.5)
    assert rep["drops"]["cldice:s_callirewrite"]["missing"] == ["regular", "running"]
    assert main(["--results", str(tmp_path), "--set", "regular=fonts", "--n-boot", "100"]) == 0
    assert "-0.2000" in capsys.readouterr().out


def test_a_sample_twice_in_one_file_is_refused_naming_the_file(tmp_path):
    _write(tmp_path, "regular", "m", None, [_row("a", 0.9, 20.0), _row("a", 0.8, 18.0)])
    with pytest.raises(ValueError, match=r"regular__m\.jsonl.*'a' appears twice"):
        load_sets(tmp_path, "callirewrite", [("regular", "fonts")])
