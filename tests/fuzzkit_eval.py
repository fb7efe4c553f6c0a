"""Hostile inputs for the evaluation side (issue 14): results files and ``--predictions`` files.

The same :class:`fuzzkit.Case` protocol and :func:`fuzzkit.outcome` classification as the
readers' kit; used by ``tests/test_fuzz_eval.py`` and ``scripts/fuzz_report.py --sets results
predictions eval-crafted``. Verdicts come from the documented rules (docs/evaluation.md), stated
here by construction of each mutation, not from the code under test:

* results: a row lacking or renaming a required field, a wrong type, a NaN / inf / out-of-range
  metric value (ranges restated below), a null without a reason, a foreign or duplicate sample id,
  a non-object line, a cut last line, a prediction path leaving the folder or naming another
  sample, a malformed failure: "error". A value within range, a null with its reason, a valid
  failure row, the file unchanged: "ok". Byte flips are not drawn for results: a row has no checksum of its own (only its
  prediction's ``prediction_sha256``), so a flipped digit of a value or a timing within range
  cannot be told from a real one; that is documented, not fuzzed.
* prediction files: NaN values, times in ms (a 2 s path lasting 2000 s, over the 600 s bound),
  a bad kind, a missing array, wrong dtype or shape, a broken stroke index, pickled objects, an
  empty prediction, a symlink out of the folder: "error". Unchanged, extra arrays, times x10
  (20 s): "ok". Byte flips and truncation: "either" (accepted only with the original's arrays).

A case "accepts" when check-results finds no problem (results) or the file loads into a checked
prediction of the run's kind (predictions); a refusal is the package's own error
(:class:`callibench.errors.CliError` carrying the message). The leaderboard is run on every
results case too: a ValueError that does not name the file, any other exception, or a mean
outside the metric's range is a traceback / silent wrong.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any, Callable

import numpy as np

from fuzzkit import Case

# Declared metric ranges (docs/metrics.md), restated on purpose.
RANGES = {"iou": (0.0, 1.0), "cldice": (0.0, 1.0), "psnr": (0.0, 100.0), "enc": (-1.0, 1.0),
          "boundary_f": (0.0, 1.0), "width_profile": (0.0, math.inf)}
IMAGE_METRICS = tuple(RANGES)
WRONG_TYPE = {"schema": "3", "sample_id": 7, "method": ["m"], "output_kind": 1, "is_reference": "no",
              "dataset": {"a": 1}, "synthetic": 1, "split": None, "protocol": 2, "seed": "0", "shard": {},
              "split_n": 5.5, "metrics": [], "metric_errors": "x", "timings": 0, "failure": "boom",
              "prediction": 3, "prediction_sha256": 5, "sample_meta": [], "metric_versions": "1"}
MAX_PRED_DURATION_S = 600.0
_BASE: dict[str, Any] = {}


def base_run(tmp: Path) -> dict[str, Any]:
    """skeleton /m on the demo's collected split (5 rows, their predictions) and a train id; cached."""
    if not _BASE:
        from callibench.data.demo import write_demo_root
        from callibench.eval.runner import evaluate
        from callibench.eval.splits import load_split
        from callibench.methods import get_method
        from callibench.protocols import ProtocolM

        root = write_demo_root(tmp / "demo")
        src = load_split("collected", root)
        out = tmp / "base" / "skeleton__callibench-demo__collected__m.jsonl"
        evaluate(get_method("skeleton"), src, ProtocolM(), out, progress=False)
        _BASE.update(out=out, text=out.read_text(), rows=[json.loads(x) for x in out.read_text().splitlines()],
                     train_id=load_split("train", root).ids[0], canvas=src.load(src.ids[0]).canvas,
                     ids=list(src.ids))
    return _BASE


def _refuse(msg: str) -> None:
    from callibench.errors import CliError

    raise CliError(msg)


# ---------------------------------------------------------------- results files


def _results_run(text: str | bytes, base: dict[str, Any]) -> Callable[[Path], Any]:
    def run(d: Path) -> Any:
        from callibench.eval.check import check_results
        from callibench.leaderboard import load_result_rows, summarize

        f = d / base["out"].name
        shutil.copytree(base["out"].with_suffix(".predictions"), d / base["out"].with_suffix(".predictions").name)
        f.write_bytes(text if isinstance(text, bytes) else text.encode())
        problems, _ = check_results([f])
        try:
            for g in summarize(load_result_rows([f]), n_boot=20):
                for name, st in g.stats.items():
                    lo, hi = RANGES.get(name, (-math.inf, math.inf))
                    if not (math.isfinite(st.mean) and lo - 1e-9 <= st.mean <= hi + 1e-9):
                        raise RuntimeError(f"leaderboard averaged an invalid {name} value: {st.mean!r}")
        except ValueError as e:
            if str(f) not in str(e) and "disagree" not in str(e) and "more than once" not in str(e):
                raise RuntimeError(f"leaderboard error names neither the file nor the line: {e}") from None
        if problems:
            _refuse(problems[0])
        return [json.loads(x) for x in f.read_text().splitlines() if x.strip()]
    return run


def _dump(rows: list[Any]) -> str:
    return "".join(json.dumps(r) + "\n" for r in rows)


def _expect_rows(orig: list[dict]) -> Callable[[Any], list[str]]:
    return lambda rows: [] if rows == orig else ["accepted rows differ from the original's"]


def results_case(rng: np.random.Generator, k: int, tmp: Path) -> Case:
    base = base_run(tmp)
    rows = json.loads(json.dumps(base["rows"]))
    i = int(rng.integers(len(rows)))
    r = rows[i]
    cls = int(rng.integers(20))
    verdict = "error"
    name = ""
    if cls == 0:
        m = str(rng.choice(IMAGE_METRICS))
        r["metrics"][m] = float(rng.choice([math.nan, math.inf, -math.inf]))
        name = "metric not finite"
    elif cls == 1:
        m = str(rng.choice(IMAGE_METRICS))
        lo, hi = RANGES[m]
        r["metrics"][m] = float(lo - 10.0 ** rng.uniform(-3, 3)) if rng.random() < 0.5 or math.isinf(hi) \
            else float(hi + 10.0 ** rng.uniform(-3, 300))
        name = "metric out of range"
    elif cls == 2:
        m = str(rng.choice(IMAGE_METRICS))
        lo, hi = RANGES[m]
        r["metrics"][m] = float(rng.uniform(lo, min(hi, 50.0)))
        name, verdict = "metric in range", "ok"
    elif cls == 3:
        r["metrics"][str(rng.choice(IMAGE_METRICS))] = None
        name = "metric null without a reason"
    elif cls == 4:
        m = str(rng.choice(IMAGE_METRICS))
        r["metrics"][m] = None
        r["metric_errors"][m] = "RuntimeError: fuzz"
        name, verdict = "metric null with its reason", "ok"
    elif cls == 5:
        del r[str(rng.choice(sorted(WRONG_TYPE)))]
        name = "field missing"
    elif cls == 6:
        f = str(rng.choice(["failure", "metrics", "sample_id", "split_n"]))
        r[f + "_"] = r.pop(f)
        name = "field renamed"
    elif cls == 7:
        f = str(rng.choice(sorted(WRONG_TYPE)))
        r[f] = WRONG_TYPE[f]
        name = "field of the wrong type"
    elif cls == 8:
        r.update(sample_id=base["train_id"], prediction=None, prediction_sha256=None)
        name = "foreign sample id"
    elif cls == 9:
        rows.append(dict(r))
        name = "sample twice"
    elif cls == 10:
        rows.insert(i, [1, 2] if rng.random() < 0.5 else "text")
        name = "non-object line"
    elif cls == 11:
        text = _dump(rows)
        return Case("last line cut", "error", _results_run(text[: len(text) - int(rng.integers(2, 200))], base))
    elif cls == 12:
        m = str(rng.choice(IMAGE_METRICS))
        r["metric_errors"][m] = "RuntimeError: fuzz"  # the value stays: a value and an error at once
        name = "metric with a value and an error"
    elif cls == 13 and r["prediction"] is not None:
        r["prediction"] = str(rng.choice(["/etc/hostname", "../" + Path(r["prediction"]).name,
                                          r["prediction"].replace("/", "/../../")]))
        name = "prediction path leaves the folder"
    elif cls == 14 and r["prediction"] is not None:
        j = (i + 1) % len(rows)
        if rows[j]["prediction"] is None:
            return Case("unchanged", "ok", _results_run(base["text"], base), expect=_expect_rows(rows))
        r.update(prediction=rows[j]["prediction"], prediction_sha256=rows[j]["prediction_sha256"])
        name = "prediction of another sample"
    elif cls == 15:
        r["failure"] = [{"stage": 1}, {"error": "x"}, "boom", {"stage": "predict"}][int(rng.integers(4))]
        name = "failure malformed"
    elif cls == 16:
        r.update(failure={"stage": "predict", "error": "fuzz"}, metrics={m: None for m in r["metrics"]},
                 metric_errors={}, prediction=None, prediction_sha256=None)
        name, verdict = "valid failure row", "ok"
    elif cls == 17:
        r["metric_errors"] = {str(rng.choice(IMAGE_METRICS)): [5, None, 3.0, ""][int(rng.integers(4))]}
        name = "metric error not text"
    elif cls == 18:
        r["metrics"][str(rng.choice(IMAGE_METRICS))] = str(rng.choice(["0.5", "high", "[]"]))
        name = "metric not a number"
    else:
        return Case("unchanged", "ok", _results_run(base["text"], base), expect=_expect_rows(rows))
    text = _dump(rows)
    return Case(name, verdict, _results_run(text, base), expect=_expect_rows(rows) if verdict == "ok" else None,
                size=len(text))


def results_cases(n: int, seed: int, tmp: Path) -> list[Case]:
    rng = np.random.default_rng(seed)
    return [results_case(rng, k, tmp) for k in range(n)]


# ---------------------------------------------------------------- prediction files


def _six_dof_arrays(t_scale: float = 1.0) -> dict[str, np.ndarray]:
    t = np.linspace(0.0, 2.0, 60) * t_scale
    pos = np.column_stack([np.linspace(20, 60, 60), np.full(60, 40.0), np.full(60, 1.0)])
    return {"kind": np.array("6dof"), "t": t, "pos": pos, "quat": np.tile([0, 0, 0, 1.0], (60, 1))}


def _centerline_arrays() -> dict[str, np.ndarray]:
    pts = np.array([[10.0, 10.0], [40.0, 12.0], [70.0, 15.0], [20.0, 50.0], [60.0, 55.0]])
    return {"kind": np.array("centerline"), "points": pts, "widths": np.array([1.0, 2.0, 1.5, 2.0, 1.0]),
            "offsets": np.array([0, 3, 5])}


def _npz(arrays: dict[str, np.ndarray], *, pickle: bool = False) -> bytes:
    import io

    buf = io.BytesIO()
    np.savez(buf, allow_pickle=pickle, **arrays)
    return buf.getvalue()


def _pred_run(blob: bytes, base: dict[str, Any], link_out: bool = False) -> Callable[[Path], Any]:
    def run(d: Path) -> Any:
        from callibench.eval.predictions import PredictionDirMethod
        from callibench.eval.results import prediction_stem
        from callibench.methods import check_prediction

        sid = base["ids"][0]
        folder = d / "preds"
        folder.mkdir()
        target = folder / f"{prediction_stem(sid)}.npz"
        if link_out:
            (d / "outside.npz").write_bytes(blob)
            target.symlink_to(d / "outside.npz")
        else:
            target.write_bytes(blob)
        try:
            m = PredictionDirMethod(folder)
            pred = m.predict(None, base["canvas"], sample_id=sid)
            check_prediction(pred, m.output)
        except (ValueError, FileNotFoundError) as e:  # what the run records as the sample's failure
            _refuse(f"{type(e).__name__}: {e}")
        return pred
    return run


def _same_prediction(arrays: dict[str, np.ndarray]) -> Callable[[Any], list[str]]:
    def check(pred: Any) -> list[str]:
        from callibench.eval.predictions import prediction_arrays

        got = prediction_arrays(pred)
        want = {k: v for k, v in arrays.items() if k in got}
        same = set(got) == set(want) and all(np.array_equal(np.asarray(got[k]), np.asarray(want[k])) for k in got)
        return [] if same else ["the prediction read differs from the one written"]
    return check


def prediction_case(rng: np.random.Generator, k: int, tmp: Path) -> Case:
    base = base_run(tmp)
    six = rng.random() < 0.5
    arrays = _six_dof_arrays() if six else _centerline_arrays()
    keys = [x for x in arrays if x != "kind"]
    cls = int(rng.integers(14))
    if cls == 0:
        return Case("unchanged", "ok", _pred_run(_npz(arrays), base), expect=_same_prediction(arrays))
    if cls == 1:
        key = str(rng.choice([x for x in keys if x != "offsets"]))
        a = arrays[key].astype(np.float64).copy()
        a.flat[int(rng.integers(a.size))] = float(rng.choice([math.nan, math.inf]))
        arrays[key] = a
        return Case("NaN or inf value", "error", _pred_run(_npz(arrays), base))
    if cls == 2 and six:
        return Case("times in ms", "error", _pred_run(_npz(_six_dof_arrays(1000.0)), base))
    if cls == 3 and six:
        a = _six_dof_arrays(10.0)
        return Case("times x10 (20 s)", "ok", _pred_run(_npz(a), base), expect=_same_prediction(a))
    if cls == 4:
        arrays["kind"] = np.array(str(rng.choice(["6DOF", "", "centreline", "ink", "trajectory"])))
        return Case("unknown kind", "error", _pred_run(_npz(arrays), base))
    if cls == 5:
        del arrays[str(rng.choice(keys))]
        return Case("array missing", "error", _pred_run(_npz(arrays), base))
    if cls == 6:
        key = str(rng.choice(keys))
        arrays[key] = np.array([str(x) for x in np.ravel(arrays[key])])
        return Case("array of text", "error", _pred_run(_npz(arrays), base))
    if cls == 7:
        key = str(rng.choice(keys))
        a = arrays[key]
        arrays[key] = a[..., :-1] if a.ndim == 2 else a[:-1]
        return Case("wrong shape", "error", _pred_run(_npz(arrays), base))
    if cls == 8 and not six:
        arrays["offsets"] = [np.array([0, 6]), np.array([1, 5]), np.array([0, 3, 3, 5]), np.array([0, 4, 2, 5]),
                             np.array([0.0, 5.0])][int(rng.integers(5))]
        return Case("broken stroke index", "error", _pred_run(_npz(arrays), base))
    if cls == 9:
        arrays[str(rng.choice(keys))] = np.array([{"a": 1}, None], dtype=object)
        return Case("pickled object array", "error", _pred_run(_npz(arrays, pickle=True), base))
    if cls == 10:
        empty = {"kind": np.array("6dof"), "t": np.zeros(1), "pos": np.zeros((1, 3)), "quat": np.array([[0, 0, 0, 1.0]])} \
            if six else {"kind": np.array("centerline"), "points": np.zeros((0, 2)), "widths": np.zeros(0),
                         "offsets": np.array([0])}
        return Case("empty prediction", "error", _pred_run(_npz(empty), base))
    if cls == 11:
        return Case("symlink out of the folder", "error", _pred_run(_npz(arrays), base, link_out=True))
    if cls == 12:
        blob = bytearray(_npz(arrays))
        if rng.random() < 0.5:
            for _ in range(int(rng.integers(1, 4))):
                blob[int(rng.integers(len(blob)))] ^= 1 << int(rng.integers(8))
            return Case("byte flip", "either", _pred_run(bytes(blob), base), expect=_same_prediction(arrays))
        return Case("truncated", "either", _pred_run(bytes(blob[: int(rng.integers(len(blob)))]), base),
                    expect=_same_prediction(arrays))
    arrays["extra"] = np.arange(3)
    return Case("extra array", "ok", _pred_run(_npz(arrays), base),
                expect=_same_prediction({k: v for k, v in arrays.items() if k != "extra"}))


def prediction_cases(n: int, seed: int, tmp: Path) -> list[Case]:
    rng = np.random.default_rng(seed)
    return [prediction_case(rng, k, tmp) for k in range(n)]


def eval_crafted_cases(tmp: Path) -> list[Case]:
    """One case per evaluation-side defect class of issue 14, each with its verdict."""
    base = base_run(tmp)
    rows = json.loads(json.dumps(base["rows"]))

    def mutated(fn: Callable[[list[dict]], Any]) -> str:
        rs = json.loads(json.dumps(rows))
        fn(rs)
        return _dump(rs)

    cases = [
        ("results: metric null, no failure, no reason", lambda rs: rs[0]["metrics"].update(iou=None)),
        ("results: metric NaN", lambda rs: rs[0]["metrics"].update(cldice=math.nan)),
        ("results: IoU of 1e300", lambda rs: rs[0]["metrics"].update(iou=1e300)),
        ("results: failure key renamed", lambda rs: rs[0].update(failed=rs[0].pop("failure"))),
        ("results: failure key missing", lambda rs: rs[0].pop("failure")),
        ("results: train id inside collected",
         lambda rs: rs[0].update(sample_id=base["train_id"], prediction=None, prediction_sha256=None)),
        ("results: non-object line", lambda rs: rs.insert(1, [1, 2, 3])),
        ("results: no sample_id", lambda rs: rs[1].pop("sample_id")),
        ("results: prediction path ../", lambda rs: rs[0].update(prediction="../x.npz")),
        ("results: another sample's prediction",
         lambda rs: rs[0].update(prediction=rs[1]["prediction"], prediction_sha256=rs[1]["prediction_sha256"])),
    ]
    out = [Case(name, "error", _results_run(mutated(fn), base)) for name, fn in cases]
    out.append(Case("results: unchanged", "ok", _results_run(base["text"], base), expect=_expect_rows(rows)))
    c = _centerline_arrays()
    nan_c = dict(c, widths=np.array([1.0, np.nan, 1.0, 1.0, 1.0]))
    out += [
        Case("predictions: NaN width", "error", _pred_run(_npz(nan_c), base)),
        Case("predictions: times in ms", "error", _pred_run(_npz(_six_dof_arrays(1000.0)), base)),
        Case("predictions: garbage bytes", "error", _pred_run(b"garbage", base)),
        Case("predictions: symlink leaving the folder", "error", _pred_run(_npz(c), base, link_out=True)),
        Case("predictions: stroke index past the points", "error",
             _pred_run(_npz(dict(c, offsets=np.array([0, 3, 9]))), base)),
        Case("predictions: valid centerline", "ok", _pred_run(_npz(c), base), expect=_same_prediction(c)),
    ]
    return out
