"""Issue 14, evaluation side, in the fuzz corpus style: crafted results and prediction files (one
per defect class) and drawn mutations, each classified by ``fuzzkit.outcome`` against its verdict
from the documented rules (tests/fuzzkit_eval.py). ``pytest -m fuzz`` draws many more."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fuzzkit as fk
import fuzzkit_eval as fe

_TMP = Path(tempfile.mkdtemp(prefix="eval-fuzz-"))


@pytest.fixture(scope="module")
def base():
    return fe.base_run(_TMP)


def _names():
    return ["results: metric null, no failure, no reason", "results: metric NaN", "results: IoU of 1e300",
            "results: failure key renamed", "results: failure key missing", "results: train id inside collected",
            "results: non-object line", "results: no sample_id", "results: prediction path ../",
            "results: another sample's prediction", "results: unchanged", "predictions: NaN width",
            "predictions: times in ms", "predictions: garbage bytes", "predictions: symlink leaving the folder",
            "predictions: stroke index past the points", "predictions: valid centerline"]


@pytest.mark.parametrize("k", range(len(_names())), ids=_names())
def test_eval_crafted_case(base, tmp_path, k):
    case = fe.eval_crafted_cases(_TMP)[k]
    assert case.name == _names()[k]
    cat, detail = fk.outcome(case, tmp_path)
    want = "ok" if case.verdict == "ok" else "clean error"
    assert cat == want, f"{case.name} ({case.verdict}): {cat}: {detail}"


def _examples(default: int) -> int:
    return int(os.environ.get("CALLIBENCH_FUZZ_EXAMPLES", default))


def _property(kind, seed, tmp_path_factory):
    rng = np.random.default_rng(seed)
    case = fe.results_case(rng, 0, _TMP) if kind == "results" else fe.prediction_case(rng, 0, _TMP)
    cat, detail = fk.outcome(case, tmp_path_factory.mktemp("c"))
    assert cat in ("ok", "clean error"), f"{kind} seed {seed}: {case.name} ({case.verdict}): {cat}: {detail}"
    if case.verdict == "error":
        assert cat == "clean error"


@settings(max_examples=_examples(40), deadline=None, suppress_health_check=list(HealthCheck))
@given(seed=st.integers(0, 2**32 - 1))
def test_property_results_files(base, tmp_path_factory, seed):
    _property("results", seed, tmp_path_factory)


@settings(max_examples=_examples(60), deadline=None, suppress_health_check=list(HealthCheck))
@given(seed=st.integers(0, 2**32 - 1))
def test_property_prediction_files(base, tmp_path_factory, seed):
    _property("predictions", seed, tmp_path_factory)


@pytest.mark.fuzz
@settings(max_examples=_examples(5000), deadline=None, suppress_health_check=list(HealthCheck))
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(["results", "predictions"]))
def test_fuzz_long_eval(base, tmp_path_factory, seed, kind):
    _property(kind, seed, tmp_path_factory)
