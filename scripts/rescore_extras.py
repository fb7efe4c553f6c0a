"""Add the extra image metrics (boundary_f, width_profile) to existing result rows.

Usage::

    .venv/bin/python scripts/rescore_extras.py RESULTS.jsonl [...] [--predictions-from DIR ...]
        [--root DATASET=PATH ...] [--dry-run]

No method is rerun. Each row's saved prediction file (``row["prediction"]``, beside the
results file, or under a ``--predictions-from DIR``: committed lines keep only a subset of
their prediction files, the rest travel in ``callibench leaderboard --pack`` archives; a row's
``prediction_sha256``, where recorded, must match) holds its render under the row's protocol
(``render``, uint8 coverage x 255) and, for /m, /s and forward rows, the reference ink (``input``, the same encoding). Robot
rows save the executed render without the reference; their reference is read from the split
(``--root DATASET=PATH`` for a CalliTraj root; the font sets and the demo root need none). Both extras
binarize at 0.5, which 8-bit rounding never crosses, so the values are those the run would
have recorded. As a check, the row's recorded IoU must be reproduced exactly from the same
pair, else the file is refused.

Each row gets the two values in ``metrics``, their versions in ``metric_versions`` and a
recomputed ``metric_suite_hash``; a failed row (no render) gets null values, as a failed row
of a new run has. A row already carrying both extras at the current versions is left as it
is. Each file is rewritten atomically, only when every row of it could be handled: a row
without its prediction file or reference stops that file with a message naming the file,
line and the fix (exit 2), and nothing of that file is changed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from callibench.atomic import atomic_write_text
from callibench.canvas import DEFAULT_CANVAS, Canvas
from callibench.hashing import json_hash
from callibench.metrics import METRICS, iou

EXTRAS = tuple(name for name, s in METRICS.items() if s.extra)


class RescoreError(Exception):
    """A row that cannot be re-scored; the message names file, line and fix."""


class References:
    """Reference images of the rows' splits, for rows whose prediction file has no ``input``."""

    def __init__(self, roots: dict[str, str], predictions_from: list[Path] | None = None) -> None:
        self.roots = roots
        self.predictions_from = list(predictions_from or [])
        self._splits: dict[tuple[str, str], Any] = {}

    def get(self, row: dict[str, Any], where: str) -> tuple[np.ndarray, Canvas]:
        from callibench.eval.splits import load_split

        key = (row["dataset"], row["split"])
        if key not in self._splits:
            # No --root: the split's default location (the font data, or the built-in demo root).
            hint = f"pass --root {row['dataset']}=PATH, the root the rows were made from"
            root = self.roots.get(row["dataset"])
            if root is None and row["dataset"] == "callibench-demo":
                from callibench.eval.splits import demo_data_root

                root = demo_data_root()
            try:
                src = load_split(row["split"], root)
            except Exception as e:
                raise RescoreError(f"{where}: the prediction file has no reference image ('input') and split "
                                   f"{row['split']!r} of {row['dataset']!r} does not load ({e}); {hint}") from e
            if src.content_hash != row["dataset_hash"]:
                raise RescoreError(f"{where}: split {row['split']!r} found has content hash {src.content_hash}, "
                                   f"the row was scored on {row['dataset_hash']} of {row['dataset']!r}; {hint}")
            self._splits[key] = src
        s = self._splits[key].load(row["sample_id"])
        if s.image is None:
            raise RescoreError(f"{where}: sample {row['sample_id']!r} has no ink image in its split")
        return s.image, s.canvas


def _u8(z: Any, key: str) -> np.ndarray | None:
    return z[key].astype(np.float32) / 255.0 if key in z.files else None


def _find_prediction(row: dict[str, Any], folders: list[Path], where: str) -> Path:
    """The row's saved prediction: beside the results file, else in a ``--predictions-from``
    folder; where the row records ``prediction_sha256`` the file's arrays must match it."""
    from callibench.eval.predictions import prediction_sha256

    want = row.get("prediction_sha256")
    for d in folders:
        pf = d / row["prediction"]
        if pf.is_file() and (want is None or prediction_sha256(pf) == want):
            return pf
    raise RescoreError(f"{where}: saved prediction {row['prediction']}"
                       f"{' with sha256 ' + want if want else ''} is in none of {', '.join(map(str, folders))}; "
                       "pass --predictions-from DIR (an unpacked `callibench leaderboard --pack` archive, "
                       "or the results folder of a commit that has them) or rerun this line")


def rescore_row(row: dict[str, Any], base: Path, refs: References, where: str) -> bool:
    """Add the extras to one row in place; False when it already had them (unchanged)."""
    versions = row.get("metric_versions") or {}
    metrics = row.get("metrics") or {}
    if all(versions.get(n) == METRICS[n].version and n in metrics for n in EXTRAS):
        return False
    values: dict[str, float | None] = {n: None for n in EXTRAS}
    if row.get("prediction") is not None:
        pf = _find_prediction(row, [base, *refs.predictions_from], where)
        with np.load(pf, allow_pickle=False) as z:
            render, ref = _u8(z, "render"), _u8(z, "input")
        if render is not None:
            canvas = Canvas(DEFAULT_CANVAS.size_mm, render.shape[1])
            if ref is None:
                ref, canvas = refs.get(row, where)
            rec = metrics.get("iou")
            if rec is not None and iou(render, ref) != rec:
                raise RescoreError(f"{where}: the saved render and reference give IoU {iou(render, ref)!r}, the row "
                                   f"recorded {rec!r}; they are not the scored pair, so this row is not re-scored")
            for n in EXTRAS:
                spec = METRICS[n]
                values[n] = float(spec(render, ref, **({"canvas": canvas} if spec.takes_canvas else {})))
    for n in EXTRAS:
        metrics[n] = values[n]
        versions[n] = METRICS[n].version
    row["metrics"], row["metric_versions"] = metrics, versions
    row["metric_suite_hash"] = json_hash(versions)
    return True


def rescore_file(path: Path, refs: References, *, dry_run: bool = False) -> dict[str, int]:
    """Re-score every row of one JSONL results file; rewrite it atomically when anything changed."""
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        raise RescoreError(f"{path}: the last line has no newline (a write cut short); repair the file first")
    rows, counts = [], {"rows": 0, "rescored": 0, "unchanged": 0, "null (no render)": 0}
    for k, line in enumerate(data.split(b"\n")):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as e:
            raise RescoreError(f"{path}:{k + 1}: not valid JSON ({e.msg})") from e
        changed = rescore_row(row, path.parent, refs, f"{path}:{k + 1}")
        counts["rows"] += 1
        counts["rescored" if changed else "unchanged"] += 1
        if changed and all(row["metrics"][n] is None for n in EXTRAS):
            counts["null (no render)"] += 1
        rows.append(row)
    if counts["rescored"] and not dry_run:
        text = "".join(json.dumps(r, ensure_ascii=False, sort_keys=True, allow_nan=False) + "\n" for r in rows)
        atomic_write_text(path, text)
    return counts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", nargs="+", type=Path, help="JSONL results files")
    ap.add_argument("--root", action="append", default=[], metavar="DATASET=PATH",
                    help="CalliTraj root of a dataset, for rows whose prediction file has no reference image")
    ap.add_argument("--predictions-from", action="append", default=[], type=Path, metavar="DIR",
                    help="also look for prediction files here (rows name them relative to a results folder): "
                         "an unpacked `callibench leaderboard --pack` archive, for rows whose file is not committed")
    ap.add_argument("--dry-run", action="store_true", help="score and report, write nothing")
    a = ap.parse_args(argv)
    roots = {}
    for spec in a.root:
        name, sep, p = spec.partition("=")
        if not sep or not name or not p:
            print(f"--root {spec!r}: expected DATASET=PATH, e.g. --root callibench-demo=/data/demo", file=sys.stderr)
            return 2
        roots[name] = p
    refs, status = References(roots, a.predictions_from), 0
    for p in a.results:
        try:
            c = rescore_file(p, refs, dry_run=a.dry_run)
        except (RescoreError, FileNotFoundError) as e:
            print(f"error: {e}", file=sys.stderr)
            status = 2
            continue
        print(f"{p}: " + ", ".join(f"{k} {v}" for k, v in c.items()) + (" (dry run)" if a.dry_run else ""))
    return status


if __name__ == "__main__":
    sys.exit(main())
