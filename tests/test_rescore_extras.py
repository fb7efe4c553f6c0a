"""scripts/rescore_extras.py on results files written in a tmp dir: the extras it adds equal
the metric functions on the float images, the row's versions and suite hash follow, a
second run changes nothing, and a row it cannot re-score leaves the file untouched."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import numpy as np
import pytest

from callibench.canvas import DEFAULT_CANVAS
from callibench.hashing import json_hash
from callibench.metrics import METRICS, boundary_f, iou, width_profile_error

_SPEC = importlib.util.spec_from_file_location("rescore_extras", Path(__file__).parents[1] / "scripts" / "rescore_extras.py")
rescore = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(rescore)


def _images(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:256, :256]
    ref = np.clip(14.5 - np.hypot(yy - 128, xx - rng.uniform(100, 150)), 0, 1).astype(np.float32)
    ref[60:70, 40:200] = 1.0
    pred = np.clip(16.5 - np.hypot(yy - 130, xx - 128), 0, 1).astype(np.float32)
    pred[58:71, 45:190] = rng.uniform(0.3, 1.0, size=(13, 145)).astype(np.float32)
    return pred, ref


def _write(tmp: Path, n: int = 3) -> tuple[Path, list[tuple[np.ndarray, np.ndarray]]]:
    pdir = tmp / "m__x__s__m.predictions"
    pdir.mkdir()
    rows, pairs = [], []
    versions = {k: s.version for k, s in METRICS.items() if not s.extra}
    for k in range(n):
        pred, ref = _images(k)
        q = lambda a: np.round(np.clip(a, 0, 1) * 255).astype(np.uint8)  # noqa: E731  (the saved format)
        np.savez_compressed(pdir / f"s{k}.npz", kind=np.array("centerline"), points=np.zeros((0, 2)),
                            widths=np.zeros(0), offsets=np.zeros(1, np.int64), render=q(pred), input=q(ref))
        rows.append({"sample_id": f"s{k}", "dataset": "x", "split": "s", "dataset_hash": "h", "failure": None,
                     "prediction": f"{pdir.name}/s{k}.npz", "metric_versions": dict(versions),
                     "metric_suite_hash": json_hash(versions), "metrics": {"iou": iou(pred, ref), "psnr": 1.0}})
        pairs.append((pred, ref))
    rows.append({"sample_id": "failed", "dataset": "x", "split": "s", "dataset_hash": "h", "prediction": None,
                 "failure": {"stage": "predict", "error": "E"}, "metric_versions": dict(versions),
                 "metric_suite_hash": json_hash(versions), "metrics": {"iou": None}})
    f = tmp / "m__x__s__m.jsonl"
    f.write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))
    return f, pairs


def test_adds_extras_equal_to_direct_scoring(tmp_path: Path, capsys) -> None:
    f, pairs = _write(tmp_path)
    assert rescore.main([str(f)]) == 0
    rows = [json.loads(x) for x in f.read_text().splitlines()]
    for r, (pred, ref) in zip(rows, pairs):
        assert r["metrics"]["boundary_f"] == boundary_f(pred, ref)
        assert r["metrics"]["width_profile"] == width_profile_error(pred, ref, canvas=DEFAULT_CANVAS)
        assert 0.0 < r["metrics"]["boundary_f"] < 1.0 and r["metrics"]["width_profile"] > 0.0
        assert r["metric_versions"]["boundary_f"] == METRICS["boundary_f"].version
        assert r["metric_suite_hash"] == json_hash(r["metric_versions"])
        assert r["metrics"]["psnr"] == 1.0  # other values untouched
    assert rows[-1]["metrics"]["boundary_f"] is None and rows[-1]["metrics"]["width_profile"] is None
    assert "rescored 4" in capsys.readouterr().out
    before = f.read_bytes()
    assert rescore.main([str(f)]) == 0
    assert f.read_bytes() == before and "unchanged 4" in capsys.readouterr().out


def test_dry_run_writes_nothing(tmp_path: Path) -> None:
    f, _ = _write(tmp_path)
    before = f.read_bytes()
    assert rescore.main([str(f), "--dry-run"]) == 0
    assert f.read_bytes() == before


@pytest.mark.parametrize("damage, match", [
    ("missing", "saved prediction .* is in none of"),
    ("iou", "they are not the scored pair"),
    ("truncated", "no newline"),
])
def test_refuses_and_leaves_the_file(tmp_path: Path, capsys, damage: str, match: str) -> None:
    f, _ = _write(tmp_path)
    if damage == "missing":
        (tmp_path / "m__x__s__m.predictions" / "s1.npz").unlink()
    elif damage == "iou":
        lines = f.read_text().splitlines()
        r = json.loads(lines[2])
        r["metrics"]["iou"] = 0.5
        lines[2] = json.dumps(r, sort_keys=True)
        f.write_text("\n".join(lines) + "\n")
    else:
        f.write_bytes(f.read_bytes()[:-5])
    before = f.read_bytes()
    assert rescore.main([str(f)]) == 2
    err = capsys.readouterr().err
    assert str(f) in err
    assert re.search(match, err)
    assert f.read_bytes() == before


def test_bad_root_argument(capsys) -> None:
    assert rescore.main(["x.jsonl", "--root", "nopath"]) == 2
    assert "DATASET=PATH" in capsys.readouterr().err


def test_predictions_from_another_folder_checked_by_hash(tmp_path: Path, capsys) -> None:
    from callibench.eval.predictions import prediction_sha256

    f, pairs = _write(tmp_path)
    pdir = tmp_path / "m__x__s__m.predictions"
    lines = [json.loads(x) for x in f.read_text().splitlines()]
    for r in lines[:-1]:
        r["prediction_sha256"] = prediction_sha256(tmp_path / r["prediction"])
    f.write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in lines))
    elsewhere = tmp_path / "pack"
    pdir.rename(tmp_path / "moved")
    (elsewhere / pdir.name).parent.mkdir()
    (tmp_path / "moved").rename(elsewhere / pdir.name)
    # A stale copy with the same name beside the results file is skipped by its hash.
    pdir.mkdir()
    np.savez_compressed(pdir / "s0.npz", render=np.zeros((256, 256), np.uint8), input=np.zeros((256, 256), np.uint8))
    before = f.read_bytes()
    assert rescore.main([str(f)]) == 2 and "--predictions-from" in capsys.readouterr().err
    assert f.read_bytes() == before
    assert rescore.main([str(f), "--predictions-from", str(elsewhere)]) == 0
    rows = [json.loads(x) for x in f.read_text().splitlines()]
    assert [r["metrics"]["boundary_f"] for r in rows[:-1]] == [boundary_f(p, q) for p, q in pairs]
