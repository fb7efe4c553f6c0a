"""Issue 14, evaluation side: tables never lie about n, bad prediction files fail their sample,
ids that differ only in odd characters keep their own files, paths stay in their folders, and
the results reader never lets a traceback out (crafted cases and hypothesis properties)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from callibench.canvas import Canvas
from callibench.cli import main
from callibench.eval.check import check_results
from callibench.eval.predictions import PredictionDirMethod, check_prediction_bounds, load_prediction, save_prediction
from callibench.eval.results import metrics_not_applicable, prediction_stem, read_rows, result_filename, safe_name
from callibench.eval.runner import evaluate
from callibench.eval.splits import load_image_folder, load_split
from callibench.leaderboard import load_result_rows, render_tables, summarize
from callibench.methods import get_method
from callibench.metrics import METRICS
from callibench.protocols import ProtocolM, ProtocolS
from callibench.sim import BrushParams
from callibench.trajectory import Centerline, Trajectory

TINY = BrushParams(n_bristles=48, n_particles=10, n_kinematic=2)
FAST = settings(max_examples=int(os.environ.get("CALLIBENCH_FUZZ_EXAMPLES", "60")), deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@pytest.fixture(scope="module")
def run_m(demo_root, tmp_path_factory):
    """skeleton /m on the demo's collected split (5 samples), in a folder of its own."""
    d = tmp_path_factory.mktemp("runm")
    src = load_split("collected", demo_root)
    out = d / result_filename("skeleton", src.dataset, src.split, ProtocolM(), None)
    rows = evaluate(get_method("skeleton"), src, ProtocolM(), out, progress=False)
    return out, rows, src


def _copy_run(run_m, dest: Path) -> Path:
    out = run_m[0]
    shutil.copytree(out.parent, dest)
    return dest / out.name


def _write(p: Path, rows, tail: str = "") -> None:
    p.write_text("".join(json.dumps(r) + "\n" for r in rows) + tail)


# --------------------------------------------------------------------------- tables never lie about n


def test_a_null_a_nan_an_out_of_range_value_and_a_foreign_id(run_m, demo_root, tmp_path):
    """Every cell shows the samples its mean is over and the failures; check-results names each problem."""
    f = _copy_run(run_m, tmp_path / "r")
    rows = read_rows(f)
    train_id = load_split("train", demo_root).ids[0]
    rows[0]["metrics"]["iou"] = None                      # null without a reason
    rows[1]["metrics"]["cldice"] = float("nan")           # NaN (json writes it as NaN)
    rows[2]["metrics"]["iou"] = 1e300                     # outside [0, 1]
    rows[3]["metrics"]["psnr"] = None                     # null with its reason: counted, not a problem
    rows[3]["metric_errors"] = {"psnr": "ValueError: boom"}
    foreign = dict(rows[4], sample_id=train_id, prediction=None)  # a train id inside collected
    rows[4] = foreign
    _write(f, rows)

    problems, summary = check_results([f], split_ids=lambda ds, sp: load_split(sp, demo_root).ids)
    text = "\n".join(problems)
    assert f"{f}:1: metric 'iou' is null without a reason" in text
    assert f"{f}:2: metric 'cldice' = nan" in text and "not a finite number" in text
    assert f"{f}:3: metric 'iou' = 1e+300" in text and "outside the metric's declared range [0, 1]" in text
    assert f"not in split 'collected': {train_id!r} ({f}:5)" in text
    assert "split_ids_hash mismatch" in text
    assert not any(f"{f}:4:" in p for p in problems)  # the recorded reason makes that null valid
    assert len(problems) == 5, problems
    assert summary["runs"]["callibench-demo/collected/skeleton/m"]["metric_failures"] == 1

    g = {x.label: x for x in summarize(read_rows(f), n_boot=200)}["skeleton/m"]
    orig = run_m[1]
    assert g.n == 5 and g.n_failed == 0
    assert g.metric_failed == {"iou": 2, "cldice": 1, "psnr": 1}
    # Each mean is over exactly the valid values (an independent recomputation).
    want_iou = [r["metrics"]["iou"] for r in orig[1:2] + orig[3:5]]
    assert g.stats["iou"].n == 3 and g.stats["iou"].mean == pytest.approx(np.mean(want_iou))
    assert g.stats["cldice"].n == 4 and g.stats["psnr"].n == 4 and g.stats["enc"].n == 5
    md = render_tables([g], "md")
    table = md[md.index("### All metrics"):].splitlines()
    heads = next(x for x in table if x.startswith("| Method |"))
    line = next(x for x in table if x.startswith("| skeleton/m |"))
    cols = [c.strip() for c in heads.strip("|").split("|")][1:]
    cells = [c.strip() for c in line.strip("|").split("|")][1:]
    by = dict(zip(cols, (c.strip("*") for c in cells)))
    assert by["n (failed)"] == "5 (0)"
    assert by["mIoU ↑"].endswith("; n 3 (2)") and by["clDice ↑"].endswith("; n 4 (1)")
    assert by["PSNR (dB) ↑"].endswith("; n 4 (1)") and by["Enc ↑"].count(";") == 0
    assert "a cell ending in n k (f)" in md


def test_rows_with_failures_add_to_the_metric_count(run_m, tmp_path):
    f = _copy_run(run_m, tmp_path / "r")
    rows = read_rows(f)
    rows[0] = dict(rows[0], failure={"stage": "predict", "error": "x"}, metrics={k: None for k in rows[0]["metrics"]},
                   prediction=None, prediction_sha256=None)
    rows[1]["metric_errors"] = {"iou": "RuntimeError: y"}
    rows[1]["metrics"]["iou"] = None
    g = summarize(rows, n_boot=50)[0]
    assert (g.n, g.n_failed, g.metric_failed, g.stats["iou"].n) == (5, 1, {"iou": 1}, 3)
    md = render_tables([g], "md")
    assert "| 5 (1) |" in md and "; n 3 (2)" in md
    assert check_results([f.parent / f.name])[0] == []  # untouched copy is clean
    _write(f, rows)
    assert check_results([f])[0] == []  # both nulls carry their reason


def test_nulls_by_design_are_not_failures():
    base = {"output_kind": "centerline", "protocol": "s", "dataset": "callitraj-synth-x", "split": "collected"}
    assert metrics_not_applicable(base) == {"orientation_mae"}
    assert metrics_not_applicable(dict(base, output_kind="6dof")) == set()
    traj = {"xyz_cosine", "rmse", "frechet", "orientation_mae"}
    assert metrics_not_applicable(dict(base, protocol="m")) == traj
    assert metrics_not_applicable(dict(base, output_kind="6dof", dataset="fonts", split="regular")) == traj
    assert metrics_not_applicable(dict(base, dataset="images", split="images:mine")) == traj
    assert metrics_not_applicable(dict(base, output_kind="ink", protocol="forward")) == traj
    assert not any(metrics_not_applicable(base) & {s.name for s in METRICS.values() if s.kind == "image"})


def test_a_renamed_failure_key_and_non_object_lines(run_m, tmp_path):
    f = _copy_run(run_m, tmp_path / "r")
    rows = read_rows(f)
    rows[0]["failed"] = rows[0].pop("failure")
    _write(f, rows[:3] + [[1, 2]] + rows[3:] + ["just text"])
    problems = check_results([f])[0]
    assert f"{f}:1: missing field 'failure' (the row has 'failed': renamed?)" in problems
    assert f"{f}:4: a row must be a JSON object, got list" in problems
    assert f"{f}:7: a row must be a JSON object, got str" in problems


@pytest.mark.parametrize("line, why", [
    ("[1, 2, 3]", "line 2 is a JSON list, not a row"),
    ('{"method": "m1"}', "line 2 has no text 'sample_id'"),
    ('{"sample_id": 7}', "line 2 has no text 'sample_id'"),
    ("{not json", "line 2 is not valid JSON"),
])
def test_the_leaderboard_names_file_and_line_instead_of_a_traceback(run_m, tmp_path, capsys, line, why):
    f = _copy_run(run_m, tmp_path / "r")
    text = f.read_text().splitlines(keepends=True)
    f.write_text(text[0] + line + "\n" + "".join(text[1:]))
    assert main(["leaderboard", "--results", str(f.parent)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{f}: {why}" in err and "Traceback" not in err
    with pytest.raises(ValueError, match=re.escape(why)):
        load_result_rows([f])


# --------------------------------------------------------------------------- scoring: per-metric failures


@pytest.mark.parametrize("bad, reason", [
    (float("nan"), "not a finite number"),
    (float("inf"), "not a finite number"),
    ("0.5", "not a number"),
    (1e300, "outside the metric's declared range"),
    (-0.5, "outside the metric's declared range"),
])
def test_a_metric_that_returns_garbage_is_an_explicit_error(run_m, demo_root, tmp_path, monkeypatch, bad, reason):
    monkeypatch.setitem(METRICS, "cldice", dataclasses.replace(METRICS["cldice"], fn=lambda *a, **k: bad))
    src = load_split("collected", demo_root)
    rows = evaluate(get_method("skeleton"), src, ProtocolM(), tmp_path / "x.jsonl", limit=2, progress=False)
    for r in rows:
        assert r["failure"] is None and r["metrics"]["cldice"] is None and r["metrics"]["iou"] is not None
        assert reason in r["metric_errors"]["cldice"]
    problems = check_results([tmp_path / "x.jsonl"], check_names=False)[0]
    assert [p for p in problems if "samples present" not in p] == []  # a --limit run, else valid


def test_a_64px_log_whose_metrics_all_fail_is_a_failure_with_its_reason(tmp_path, monkeypatch):
    """End to end: a 64 px canvas root scored by skeleton /m; when no metric yields a value the row
    is a failure at ``score`` naming every metric's reason, never a row of nulls passing as scored."""
    from callibench.data.demo import write_demo_root

    root = write_demo_root(tmp_path / "demo64", Canvas(80.0, 64))
    src = load_split("collected", root)
    ok = evaluate(get_method("skeleton"), src, ProtocolM(), tmp_path / "ok.jsonl", limit=1, progress=False)
    assert ok[0]["failure"] is None and 0 < ok[0]["metrics"]["iou"] <= 1 and ok[0]["metric_errors"] == {}

    def nan(*a, **k):
        return float("nan")

    def boom(*a, **k):
        raise RuntimeError("canvas too small")

    for k, name in enumerate(s.name for s in METRICS.values() if s.kind == "image"):
        monkeypatch.setitem(METRICS, name, dataclasses.replace(METRICS[name], fn=nan if k % 2 else boom))
    out = tmp_path / "bad.jsonl"
    (r,) = evaluate(get_method("skeleton"), src, ProtocolM(), out, limit=1, progress=False)
    assert all(v is None for v in r["metrics"].values())
    assert r["failure"]["stage"] == "score" and "no metric could be scored" in r["failure"]["error"]
    assert "canvas too small" in r["failure"]["error"] and "not a finite number" in r["failure"]["error"]
    g = summarize([r], n_boot=10)[0]
    assert (g.n, g.n_failed) == (1, 1)
    assert not [p for p in check_results([out], check_names=False)[0] if "null" in p]


# --------------------------------------------------------------------------- --predictions DIR


def _six_dof(t_scale: float = 1.0) -> Trajectory:
    """A 2 s straight stroke at 30 Hz (times multiplied by ``t_scale``)."""
    t = np.linspace(0.0, 2.0, 60) * t_scale
    pos = np.column_stack([np.linspace(20, 60, 60), np.full(60, 40.0), np.full(60, 1.0)])
    return Trajectory(t, pos, np.tile([0, 0, 0, 1.0], (60, 1)), None)


def test_bad_stray_and_foreign_prediction_files_fail_their_sample_and_the_run_goes_on(run_m, tmp_path):
    out, ref_rows, src = run_m
    pdir = tmp_path / "preds"
    shutil.copytree(out.with_suffix(".predictions"), pdir)
    ids = sorted(src.ids)
    (pdir / "0000-stray.npz").write_bytes(b"not a zip")  # sorts first: it used to decide the kind and abort
    (pdir / "zzz-unrelated.npz").write_bytes(b"PK\x03\x04junk")
    save_prediction(pdir / f"{ids[0]}.npz", _six_dof())  # the other kind
    np.savez(pdir / f"{ids[1]}.npz", kind=np.array("centerline"), points=np.array([[1.0, 2.0], [np.nan, 3.0]]),
             widths=np.array([1.0, 1.0]), offsets=np.array([0, 2]))  # NaN
    (pdir / f"{ids[2]}.npz").write_bytes(b"\x00" * 64)  # damaged
    outside = tmp_path / "elsewhere.npz"
    shutil.copy(out.with_suffix(".predictions") / f"{ids[3]}.npz", outside)
    (pdir / f"{ids[3]}.npz").unlink()
    (pdir / f"{ids[3]}.npz").symlink_to(outside)  # a symlink that leaves the folder
    m = PredictionDirMethod(pdir)
    assert m.output == "centerline" and m.file_kinds == {"centerline": 3, "6dof": 1}
    rows = evaluate(m, src, ProtocolM(), tmp_path / "p.jsonl", progress=False)
    by = {r["sample_id"]: r for r in rows}
    assert len(rows) == 5
    assert by[ids[0]]["failure"]["stage"] == "check" and "returned Trajectory" in by[ids[0]]["failure"]["error"]
    assert by[ids[1]]["failure"]["stage"] == "predict" and "non-finite" in by[ids[1]]["failure"]["error"]
    assert by[ids[2]]["failure"]["stage"] == "predict" and f"{ids[2]}.npz: malformed" in by[ids[2]]["failure"]["error"]
    assert "outside the predictions folder" in by[ids[3]]["failure"]["error"]
    ref = {r["sample_id"]: r for r in ref_rows}
    assert by[ids[4]]["failure"] is None and by[ids[4]]["metrics"] == ref[ids[4]]["metrics"]
    assert check_results([tmp_path / "p.jsonl"], check_names=False)[0] == []


def test_a_folder_with_no_readable_file_or_a_tie_of_kinds_is_refused(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    (d / "a.npz").write_bytes(b"x")
    with pytest.raises(ValueError, match="none of the 1 .npz files is a prediction file"):
        PredictionDirMethod(d)
    save_prediction(d / "b.npz", _six_dof())
    save_prediction(d / "c.npz", Centerline([np.array([[1.0, 1.0], [5.0, 5.0]])], [np.array([1.0, 1.0])]))
    with pytest.raises(ValueError, match="as many 6-DoF as centerline"):
        PredictionDirMethod(d)
    with pytest.raises(FileNotFoundError, match="no such predictions folder"):
        PredictionDirMethod(tmp_path / "nope")


def test_times_in_milliseconds_are_caught_by_the_duration_bound(demo_root, tmp_path):
    src = load_split("collected", demo_root)
    d = tmp_path / "ms"
    d.mkdir()
    sid = src.ids[0]
    save_prediction(d / f"{prediction_stem(sid)}.npz", _six_dof(t_scale=1000.0))  # a 2 s path stamped in ms
    m = PredictionDirMethod(d)
    with pytest.raises(ValueError, match=r"lasts 2000 s, more than the bound of 600 s.*in ms"):
        m.predict(None, src.load(sid).canvas, sample_id=sid)
    check_prediction_bounds(_six_dof(), "ok.npz")  # seconds pass
    (r,) = evaluate(m, src, ProtocolS(brush=TINY), tmp_path / "s.jsonl", limit=1, progress=False)
    assert r["failure"]["stage"] == "predict" and "in ms" in r["failure"]["error"]  # refused before simulating
    assert r["timings"]["render_s"] is None


# --------------------------------------------------------------------------- ids, names, paths


def test_ids_differing_only_in_odd_characters_get_their_own_files(tmp_path):
    assert safe_name("永.png") == safe_name("水.png")  # what used to collide
    a, b = prediction_stem("永.png"), prediction_stem("水.png")
    assert a != b and re.fullmatch(r"png-[0-9a-f]{8}", a) and safe_name(a) == a
    assert prediction_stem("demo-c-04e00") == "demo-c-04e00"  # safe ids keep their committed names
    folder = tmp_path / "imgs"
    folder.mkdir()
    for k, name in enumerate(("永.png", "水.png")):
        img = np.full((64, 64), 240, np.uint8)
        img[20 + 10 * k:30 + 10 * k, 8:56] = 10
        Image.fromarray(img).save(folder / name)
    src = load_image_folder(folder, Canvas(80.0, 64))
    out = tmp_path / "res" / result_filename("skeleton", src.dataset, src.split, ProtocolM(), None)
    rows = evaluate(get_method("skeleton"), src, ProtocolM(), out, progress=False)
    files = {r["sample_id"]: r["prediction"] for r in rows}
    assert len(set(files.values())) == 2 and all((out.parent / p).exists() for p in files.values())
    for r in rows:
        got = load_prediction(out.parent / r["prediction"])
        assert isinstance(got, Centerline)
    assert check_results([out])[0] == []
    # --predictions finds each sample's own file.
    m = PredictionDirMethod(out.with_suffix(".predictions"))
    again = evaluate(m, src, ProtocolM(), tmp_path / "again.jsonl", progress=False)
    assert [r["metrics"] for r in again] == [r["metrics"] for r in rows]
    # A row pointing at another sample's file is caught even though the hash would match that file.
    swapped = [dict(rows[0], prediction=rows[1]["prediction"], prediction_sha256=rows[1]["prediction_sha256"]), rows[1]]
    _write(out, swapped)
    (problem,) = check_results([out])[0]
    sid = rows[0]["sample_id"]
    assert f"is not the file of sample {sid!r}" in problem and f"named {prediction_stem(sid)}.npz" in problem


@pytest.mark.parametrize("make, why", [
    (lambda d, r: "/etc/passwd", "is an absolute path"),
    (lambda d, r: f"../{r['sample_id']}.npz", "leaves the results folder"),
    (lambda d, r: "..\\x.npz", "leaves the results folder"),
    (lambda d, r: _symlink_out(d, r), "outside the results folder"),
])
def test_check_results_refuses_prediction_paths_that_leave_the_folder(run_m, tmp_path, make, why):
    f = _copy_run(run_m, tmp_path / "r")
    rows = read_rows(f)
    rows[0]["prediction"] = make(f.parent, rows[0])
    _write(f, rows)
    (problem,) = check_results([f])[0]
    assert f"{f}:1: saved prediction" in problem and why in problem


def _symlink_out(d: Path, r: dict) -> str:
    rel = Path(r["prediction"])
    target = d.parent / "outside.npz"
    shutil.copy(d / rel, target)
    (d / rel).unlink()
    (d / rel).symlink_to(target)
    return str(rel)


# --------------------------------------------------------------------------- properties of the results reader

_JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                     lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
                     max_leaves=12)


@FAST
@given(lines=st.lists(st.one_of(_JSON.map(json.dumps), st.binary(max_size=40).map(lambda b: b.decode("latin-1"))),
                      max_size=6))
def test_property_results_reader_raises_only_its_own_errors(tmp_path_factory, lines):
    """read_rows, check-results and the leaderboard on arbitrary lines: rows or one ValueError,
    check-results a list of problems; never another exception."""
    d = tmp_path_factory.mktemp("prop")
    f = d / "skeleton__callibench-demo__collected__m.jsonl"
    f.write_bytes("".join(x.replace("\n", " ") + "\n" for x in lines).encode("utf-8", "surrogatepass"))
    try:
        rows = read_rows(f)
    except ValueError as e:
        assert str(f) in str(e) and "line" in str(e)
        rows = None
    if rows is not None:
        assert all(isinstance(r, dict) and isinstance(r["sample_id"], str) for r in rows)
        try:
            summarize(rows, n_boot=10)
        except ValueError:
            pass
    problems, summary = check_results([f])
    assert isinstance(problems, list) and all(isinstance(p, str) for p in problems)
    assert problems or summary["rows"] > 0


@FAST
@given(data=st.data())
def test_property_mutated_rows_are_caught_or_counted(run_m, data):
    """One field of a valid row replaced by an arbitrary JSON value: check-results names a problem
    unless the row is still valid, and the leaderboard either refuses the line (ValueError) or
    averages only valid values (every mean within the metric's range)."""
    out, rows, _ = run_m
    rows = [json.loads(json.dumps(r)) for r in rows]
    k = data.draw(st.integers(0, len(rows) - 1))
    field = data.draw(st.sampled_from(sorted(rows[k]) + [f"metrics.{m}" for m in sorted(rows[k]["metrics"])]))
    value = data.draw(_JSON)
    if field.startswith("metrics."):
        rows[k]["metrics"][field.split(".", 1)[1]] = value
    else:
        rows[k][field] = value
    d = out.parent / f"mut-{data.draw(st.integers(0, 10**9))}"
    d.mkdir()
    try:
        f = d / out.name
        f.write_text("".join(json.dumps(r) + "\n" for r in rows))
        shutil.copytree(out.with_suffix(".predictions"), d / out.with_suffix(".predictions").name)
        problems, _ = check_results([f])
        try:
            summ = summarize(read_rows(f), n_boot=10)
        except ValueError:
            return
        for g in summ:
            for name, stt in g.stats.items():
                lo, hi = METRICS[name].range
                assert lo - 1e-9 <= stt.mean <= hi + 1e-9 and math.isfinite(stt.mean)
            if not problems:
                assert sum(s.n for s in g.stats.values()) >= 1
    finally:
        shutil.rmtree(d)
