"""``callibench check-results``: are these result files one complete, consistent set of runs?"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Sequence

from .predictions import prediction_sha256
from .results import (
    CONSISTENT_FIELDS,
    REQUIRED_FIELDS,
    ROW_SCHEMA,
    ids_hash,
    is_finite_number,
    line_key,
    line_label,
    parse_result_filename,
)

__all__ = ["check_results"]


def check_results(paths: Sequence[str | os.PathLike], *, check_names: bool = True) -> tuple[list[str], dict[str, Any]]:
    """Check result files (one run, or several runs, or the shards of a run).

    Checks: every line parses (a truncated last line is a problem too); every row has the
    fields of :data:`REQUIRED_FIELDS` with their types and ``schema == ROW_SCHEMA``; metric
    values are finite numbers or null and named in ``metric_versions``; a failure is
    ``{stage, error}``; the file's name parses (:func:`~callibench.eval.results.parse_result_filename`)
    and every row agrees with it; a saved prediction that is present has the content hash
    the row records (``prediction_sha256``), and one that is absent is accepted only when its
    hash is recorded (predictions are committed for a subset; ``callibench leaderboard
    --pack`` holds the rest); per line (:func:`~callibench.eval.results.line_key`), merged
    over all files given: no sample
    twice, the fields of :data:`CONSISTENT_FIELDS` identical in every row, and the sample ids
    exactly those of the run (their count is ``split_n`` and their :func:`ids_hash` is
    ``split_ids_hash``), i.e. every shard present.

    ``check_names=False`` skips the file-name checks (a file given its own name with
    ``callibench evaluate --out FILE.jsonl``).

    Returns (problems, {"rows": int, "runs": {run label: {"n": int, "expected": int, "failed": int}}}).
    """
    problems: list[str] = []
    rows: list[tuple[Path, int, dict[str, Any]]] = []
    names: dict[Path, Any] = {}
    for p in map(Path, paths):
        if not p.exists():
            problems.append(f"{p}: no such file")
            continue
        names[p] = None
        if check_names:
            try:
                names[p] = parse_result_filename(p)
            except ValueError as e:
                problems.append(f"{p}: file name does not parse: {e} (rename it to the name its rows give, "
                                f"or check with --any-name)")
        lines = p.read_bytes().split(b"\n")
        if lines and lines[-1].strip():
            problems.append(f"{p}: the last line has no newline (a write cut short); rerun the evaluation to redo it")
        for k, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                r = json.loads(line)
            except json.JSONDecodeError as e:
                problems.append(f"{p}:{k + 1}: not valid JSON ({e.msg})")
                continue
            if not isinstance(r, dict):
                problems.append(f"{p}:{k + 1}: a row must be a JSON object, got {type(r).__name__}")
                continue
            rows.append((p, k + 1, r))
    runs: dict[tuple, list[tuple[Path, int, dict[str, Any]]]] = {}
    for p, ln, r in rows:
        where = f"{p}:{ln}"
        bad = False
        for f, types in REQUIRED_FIELDS.items():
            if f not in r:
                problems.append(f"{where}: missing field {f!r}")
                bad = True
            elif not isinstance(r[f], types) or (isinstance(r[f], bool) and bool not in types):
                problems.append(f"{where}: field {f!r} is {type(r[f]).__name__}, expected {'/'.join(t.__name__ for t in types)}")
                bad = True
        if bad:
            continue
        if r["schema"] != ROW_SCHEMA:
            problems.append(f"{where}: schema {r['schema']}, this callibench writes {ROW_SCHEMA}")
        for name, v in r["metrics"].items():
            if name not in r["metric_versions"]:
                problems.append(f"{where}: metric {name!r} has no entry in metric_versions")
            if v is not None and not is_finite_number(v):
                problems.append(f"{where}: metric {name!r} = {v!r} is neither a finite number nor null")
        fl = r["failure"]
        if fl is not None and not (isinstance(fl.get("stage"), str) and isinstance(fl.get("error"), str)):
            problems.append(f"{where}: failure must be null or {{'stage': str, 'error': str}}, got {fl!r}")
        if r["prediction"] is not None:
            problems += _check_prediction_file(where, p.parent / r["prediction"], r)
        if p in names and names[p] is not None:
            bad_fields = names[p].disagreements(r)
            if bad_fields:
                problems.append(f"{where}: field(s) {', '.join(map(repr, bad_fields))} disagree with the file name "
                                f"{p.name} (" + ", ".join(f"{f}={_field(r, f)!r}" for f in bad_fields) + ")")
        runs.setdefault(line_key(r), []).append((p, ln, r))
    summary: dict[str, Any] = {"rows": len(rows), "runs": {}}
    for key, items in sorted(runs.items(), key=lambda kv: tuple(str(x) for x in kv[0])):
        label = line_label(key)
        seen: dict[str, str] = {}
        for p, ln, r in items:
            if r["sample_id"] in seen:
                problems.append(f"{label}: sample {r['sample_id']!r} twice ({seen[r['sample_id']]} and {p}:{ln})")
            else:
                seen[r["sample_id"]] = f"{p}:{ln}"
        for f in CONSISTENT_FIELDS:
            vals = {json.dumps(r[f], sort_keys=True) for _, _, r in items}
            if len(vals) > 1:
                problems.append(f"{label}: rows disagree on {f!r} ({', '.join(sorted(vals))}); they are not one run")
        first = items[0][2]
        expected = first["split_n"]
        if len(seen) != expected:
            shards = sorted({tuple(r["shard"]) for _, _, r in items})
            problems.append(f"{label}: {len(seen)} of {expected} samples present (shards given: "
                            f"{', '.join(f'{a}/{b}' for a, b in shards)}); the split is not fully covered")
        elif ids_hash(seen) != first["split_ids_hash"]:
            problems.append(f"{label}: the sample ids differ from those of the split (split_ids_hash mismatch)")
        summary["runs"][label] = {"n": len(seen), "expected": expected,
                                  "failed": sum(1 for _, _, r in items if r["failure"])}
    if not rows and not problems:
        problems.append("no result rows in " + ", ".join(map(str, paths)))
    return problems, summary


def _field(row: dict[str, Any], name: str) -> Any:
    return (row.get("robot") or {}).get("arm") if name == "robot.arm" else row.get(name)


def _check_prediction_file(where: str, path: Path, row: dict[str, Any]) -> list[str]:
    """A present prediction must hash to the row's ``prediction_sha256``; an absent one needs that hash."""
    want = row.get("prediction_sha256")
    if not path.exists():
        if want is None:
            return [f"{where}: saved prediction {row['prediction']} is missing and the row records no "
                    f"prediction_sha256 to vouch for it"]
        return []
    if want is None:
        return []
    try:
        got = prediction_sha256(path)
    except ValueError as e:
        return [f"{where}: {e}"]
    if got != want:
        return [f"{where}: saved prediction {row['prediction']} has content hash {got}, the row records "
                f"prediction_sha256 {want} (the file was replaced or damaged)"]
    return []
