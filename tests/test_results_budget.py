"""Results that fit in git: the committed leaderboard stays under its budget, keeps predictions
only for the documented subset, and every committed row is vouched for by its prediction hash."""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from callibench.eval.budget import (BUDGET_BYTES, COMMITTED_FIRST_N, PAIR_FIRST_N, PAIR_MODELS, committed_ids,
                                    is_repacked, prediction_files, prune_predictions, repack_prediction, tree_bytes)
from callibench.eval.check import check_results
from callibench.eval.predictions import arrays_sha256, prediction_sha256, save_prediction
from callibench.eval.results import group_lines, read_rows
from callibench.trajectory import Trajectory

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "leaderboard" / "results"
TABLES_ROWS = 15_000  # rows of Tables I-V complete (issue 13)
MORE_PAIR_LINES = 2  # room for two more Table I pair lines (e.g. surrogate-small, surrogate-paper)

needs_results = pytest.mark.skipif(not RESULTS.is_dir(), reason="no committed leaderboard/results")


def _lines():
    for f in sorted(RESULTS.glob("*.jsonl")):
        for rows in group_lines(read_rows(f)).values():
            yield f, rows


@needs_results
def test_leaderboard_is_under_budget_now_and_projected_with_tables_one_to_five():
    now = tree_bytes(REPO / "leaderboard")
    assert now < BUDGET_BYTES, f"leaderboard/ is {now / 2**20:.1f} MiB"
    line_bytes, pair_bytes, n_rows, n_pair_lines = 0, 0, 0, 0
    for f, rows in _lines():
        kept = [p for r in rows if r["sample_id"] in committed_ids(rows) for p in prediction_files(f, r) if p.exists()]
        size = sum(len(json.dumps(r, sort_keys=True)) + 1 for r in rows) + sum(p.stat().st_size for p in kept)
        if rows[0]["protocol"] == "forward" and rows[0]["method"] in PAIR_MODELS:
            pair_bytes += size  # Table I pair lines: one split, their first PAIR_FIRST_N predictions kept
            n_pair_lines += 1
        else:
            line_bytes, n_rows = line_bytes + size, n_rows + len(rows)
    # Projection: Tables I-V at 15,000 rows, the other lines at today's bytes per row (its row
    # and its share of its line's committed predictions), Table I's pair lines as committed plus
    # MORE_PAIR_LINES more of their mean size, and everything else in leaderboard/ (tables,
    # figures) as it is.
    other = tree_bytes(REPO / "leaderboard") - tree_bytes(RESULTS)
    pairs = pair_bytes * (1 + MORE_PAIR_LINES / max(n_pair_lines, 1))
    projected = line_bytes / n_rows * TABLES_ROWS + pairs + other
    print(f"now {now / 2**20:.1f} MiB, projected {projected / 2**20:.1f} MiB "
          f"({line_bytes / n_rows:.0f} B per row, pairs {pair_bytes / 2**20:.1f} MiB in {n_pair_lines} lines + "
          f"{MORE_PAIR_LINES} more, other {other / 2**20:.1f} MiB)")
    assert projected < BUDGET_BYTES, f"projected {projected / 2**20:.1f} MiB"


@needs_results
def test_only_the_documented_subset_of_predictions_is_committed():
    named = set()
    for f, rows in _lines():
        keep = committed_ids(rows)
        for r in rows:
            for p in prediction_files(f, r):
                named.add(p.resolve())
                if p.exists():
                    assert r["sample_id"] in keep, f"{p} is outside the committed subset of its line"
        if not (rows[0]["protocol"] == "forward" and rows[0]["method"] in PAIR_MODELS):
            assert all((f.parent / r["prediction"]).exists() for r in rows if r["sample_id"] in keep)
    stray = [p for p in RESULTS.rglob("*") if p.is_file() and p.suffix != ".jsonl" and p.resolve() not in named]
    assert stray == [], f"files no row names: {stray[:3]}"


@needs_results
def test_committed_rows_pass_check_results_with_absent_predictions():
    files = sorted(RESULTS.glob("*.jsonl"))
    rows = [r for f in files for r in read_rows(f)]
    assert rows and all(r["prediction"] is None or len(r["prediction_sha256"]) == 16 for r in rows)
    problems, summary = check_results(files)
    assert problems == [] and summary["rows"] == len(rows)


@needs_results
def test_every_committed_prediction_is_repacked():
    """Kept files are stored compactly (prune_predictions repacks them; rerun it on files copied in by hand)."""
    loose = [p for p in RESULTS.rglob("*.npz") if not is_repacked(p)]
    assert loose == [], f"{len(loose)} prediction files not repacked, e.g. {loose[:2]}: run prune_predictions on their lines"


def _rows(method: str, protocol: str, n: int) -> list[dict]:
    ids = [f"s{k:03d}" for k in range(n)][::-1]  # file order is not sorted order
    return [{"sample_id": i, "method": method, "protocol": protocol} for i in ids]


def test_pair_lines_keep_their_first_pair_ids_and_every_other_line_its_first_five():
    assert PAIR_FIRST_N > COMMITTED_FIRST_N
    for m in PAIR_MODELS:
        assert committed_ids(_rows(m, "forward", 100)) == {f"s{k:03d}" for k in range(PAIR_FIRST_N)}
    assert committed_ids(_rows("centerline", "forward", 100)) == {f"s{k:03d}" for k in range(COMMITTED_FIRST_N)}
    assert committed_ids(_rows("surrogate", "s", 100)) == {f"s{k:03d}" for k in range(COMMITTED_FIRST_N)}
    assert committed_ids(_rows("particle", "forward", 7)) == {f"s{k:03d}" for k in range(7)}
    assert committed_ids([]) == set()


def _saved(tmp_path: Path, name: str = "p.npz") -> tuple[Path, str]:
    rng = np.random.default_rng(0)
    T = 600
    t = np.arange(T) / 120.0
    pos = np.cumsum(rng.normal(0.0, 0.2, (T, 3)), axis=0).round(6) + 40.0
    quat = rng.normal(size=(T, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    render = np.zeros((64, 64), np.float32)
    render[20:40, 10:50] = rng.uniform(0.0, 1.0, (20, 40))
    path = tmp_path / name
    sha = save_prediction(path, Trajectory(t, pos, quat, rng.uniform(size=T) > 0.5), render, render.T.copy())
    return path, sha


def test_repack_keeps_every_array_and_the_row_hash_and_is_smaller_and_deterministic(tmp_path):
    path, sha = _saved(tmp_path)
    with np.load(path) as z:
        before = {k: z[k] for k in z.files}
    size = path.stat().st_size
    saved = repack_prediction(path, sha)
    assert saved > 0 and path.stat().st_size == size - saved and is_repacked(path)
    with np.load(path) as z:
        after = {k: z[k] for k in z.files}
    assert list(after) == list(before)
    for k in before:
        assert after[k].dtype == before[k].dtype and after[k].shape == before[k].shape
        assert np.array_equal(after[k], before[k])
    assert prediction_sha256(path) == sha == arrays_sha256(before)
    assert all(i.compress_type == zipfile.ZIP_LZMA for i in zipfile.ZipFile(path).infolist())
    data = path.read_bytes()
    assert repack_prediction(path, sha) == 0 and path.read_bytes() == data  # already repacked: untouched
    other, sha2 = _saved(tmp_path, "q.npz")
    repack_prediction(other)
    assert sha2 == sha and other.read_bytes() == data  # same arrays -> same bytes (fixed member times)


def test_repack_refuses_a_file_that_is_not_the_rows_prediction(tmp_path):
    path, sha = _saved(tmp_path)
    data = path.read_bytes()
    with pytest.raises(ValueError, match="prediction_sha256 0123456789abcdef"):
        repack_prediction(path, "0123456789abcdef")
    assert path.read_bytes() == data


@needs_results
def test_prune_removes_outside_the_subset_repacks_inside_and_check_results_still_passes(tmp_path):
    """On a copy of one committed line: a deflate-packed kept file is repacked, a file put at an
    id outside the subset is removed, and check-results passes on the result."""
    src = next(f for f in sorted(RESULTS.glob("*__s.jsonl")) if len(read_rows(f)) > COMMITTED_FIRST_N)
    dst = tmp_path / src.name
    shutil.copy(src, dst)
    shutil.copytree(src.with_suffix(".predictions"), dst.with_suffix(".predictions"))
    rows = read_rows(dst)
    keep = committed_ids(rows)
    kept_row = next(r for r in rows if r["sample_id"] in keep and r["prediction"])
    kept = dst.parent / kept_row["prediction"]
    with np.load(kept) as z:
        np.savez_compressed(kept, **{k: z[k] for k in z.files})  # as save_prediction writes it
    assert not is_repacked(kept)
    out_row = next(r for r in rows if r["sample_id"] not in keep and r["prediction"] and r["prediction_sha256"])
    stray = dst.parent / out_row["prediction"]
    shutil.copy(kept, stray)
    got = prune_predictions([dst])
    assert got["removed"] == 1 and not stray.exists()
    assert got["repacked"] >= 1 and got["mismatched"] == 0
    assert all(is_repacked(dst.parent / r["prediction"]) for r in rows if r["sample_id"] in keep and r["prediction"])
    assert prediction_sha256(kept) == kept_row["prediction_sha256"]
    problems, summary = check_results([dst])
    assert problems == [] and summary["rows"] == len(rows)
