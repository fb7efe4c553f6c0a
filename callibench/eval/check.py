"""``callibench check-results``: are these result files one complete, consistent set of runs?"""

from __future__ import annotations

import difflib
import json
import os
from pathlib import Path
from typing import Any, Callable, Sequence

from .predictions import prediction_sha256
from .results import (
    CONSISTENT_FIELDS,
    REQUIRED_FIELDS,
    ROW_SCHEMA,
    ids_hash,
    line_key,
    line_label,
    metric_value_problem,
    metrics_not_applicable,
    parse_result_filename,
    prediction_stem,
    row_key_problem,
)

__all__ = ["check_results"]


def check_results(paths: Sequence[str | os.PathLike], *, check_names: bool = True,
                  split_ids: Callable[[str, str], Sequence[str] | None] | None = None) -> tuple[list[str], dict[str, Any]]:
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

    Values (:func:`_check_values`): a metric value is a finite number within the registry's
    declared range; a null needs a reason: the row's ``failure``, an entry of ``metric_errors``
    ({metric: reason}), or the metric not applying by design
    (:func:`~callibench.eval.results.metrics_not_applicable`: output kind, protocol, split).
    A saved prediction lies inside the results file's folder (no absolute path, no ``..``, no
    symlink out of it) under the name its sample id gives
    (:func:`~callibench.eval.results.prediction_stem`). A run holding more ids than its split, or
    other ids, is named as such; ``split_ids(dataset, split)`` (the split's ids, or None where
    unknown) names the foreign ids (a train id inside ``collected``).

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
                renamed = difflib.get_close_matches(f, [k for k in r if k not in REQUIRED_FIELDS], n=1, cutoff=0.6)
                hint = f" (the row has {renamed[0]!r}: renamed?)" if renamed else ""
                problems.append(f"{where}: missing field {f!r}{hint}")
                bad = True
            elif not isinstance(r[f], types) or (isinstance(r[f], bool) and bool not in types):
                problems.append(f"{where}: field {f!r} is {type(r[f]).__name__}, expected {'/'.join(t.__name__ for t in types)}")
                bad = True
        if bad:
            continue
        if r["schema"] != ROW_SCHEMA:
            problems.append(f"{where}: schema {r['schema']}, this callibench writes {ROW_SCHEMA}")
        key_why = row_key_problem(r)
        if key_why is not None:
            problems.append(f"{where}: {key_why}")
            continue
        sh = r["shard"]
        if not (len(sh) == 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in sh) and 0 <= sh[0] < sh[1]):
            problems.append(f"{where}: shard must be [i, n] with 0 <= i < n, got {sh!r:.60}")
            continue
        problems += _check_values(where, r)
        fl = r["failure"]
        if fl is not None and not (isinstance(fl.get("stage"), str) and isinstance(fl.get("error"), str)):
            problems.append(f"{where}: failure must be null or {{'stage': str, 'error': str}}, got {fl!r}")
        if r["prediction"] is not None:
            problems += _check_prediction_file(where, p.parent, r)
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
        known = split_ids(first["dataset"], first["split"]) if split_ids is not None else None
        if known is not None:
            foreign = sorted(set(seen) - set(known))
            if foreign:
                problems.append(f"{label}: {len(foreign)} sample id(s) not in split {first['split']!r}: "
                                + ", ".join(f"{s!r} ({seen[s]})" for s in foreign[:10]) + ("..." if len(foreign) > 10 else ""))
        if len(seen) > expected:
            problems.append(f"{label}: {len(seen)} samples, more than the {expected} of the split: rows of "
                            f"other samples (another split's ids?) are mixed in")
        elif len(seen) != expected:
            shards = sorted({tuple(r["shard"]) for _, _, r in items})
            limits = sorted({int(r["limit"]) for _, _, r in items if isinstance(r.get("limit"), int)})
            why = f"; the run was made with --limit {', '.join(map(str, limits))}" if limits else ""
            problems.append(f"{label}: {len(seen)} of {expected} samples present (shards given: "
                            f"{', '.join(f'{a}/{b}' for a, b in shards)}){why}; the split is not fully covered")
        elif ids_hash(seen) != first["split_ids_hash"]:
            problems.append(f"{label}: the sample ids differ from those of the split (split_ids_hash mismatch): "
                            f"ids of another split are mixed in, or ids were edited")
        summary["runs"][label] = {"n": len(seen), "expected": expected,
                                  "failed": sum(1 for _, _, r in items if r["failure"]),
                                  "metric_failures": sum(len(r["metric_errors"]) for _, _, r in items if not r["failure"])}
    if not rows and not problems:
        problems.append("no result rows in " + ", ".join(map(str, paths)))
    return problems, summary


def _field(row: dict[str, Any], name: str) -> Any:
    return (row.get("robot") or {}).get("arm") if name == "robot.arm" else row.get(name)


def _check_values(where: str, r: dict[str, Any]) -> list[str]:
    """Problems of a row's ``metrics`` and ``metric_errors`` (see :func:`check_results`)."""
    from ..metrics import METRICS

    out = []
    errors = r["metric_errors"]
    na = metrics_not_applicable(r)
    for name in r["metric_versions"]:
        if name not in r["metrics"]:
            out.append(f"{where}: metric {name!r} of metric_versions has no entry in metrics (null where it has no value)")
    for name, why in errors.items():
        if not isinstance(why, str) or not why:
            out.append(f"{where}: metric_errors[{name!r}] must be the reason as text, got {why!r}")
        if name not in r["metrics"]:
            out.append(f"{where}: metric_errors names {name!r}, which is not a metric of the row")
    for name, v in r["metrics"].items():
        if name not in r["metric_versions"]:
            out.append(f"{where}: metric {name!r} has no entry in metric_versions")
        if v is None:
            if r["failure"] is None and name not in errors and name not in na and name in METRICS:
                out.append(f"{where}: metric {name!r} is null without a reason (no failure, no metric_errors "
                           f"entry, and it applies to a {r['output_kind']} method under /{r['protocol']} on "
                           f"{r['dataset']}/{r['split']})")
            continue
        why = metric_value_problem(name, v)
        if why is not None:
            out.append(f"{where}: metric {name!r} = {v!r:.40}: {why.replace('returned ', 'is ')}")
        elif name in errors:
            out.append(f"{where}: metric {name!r} has both a value and an error ({errors[name]!r:.80})")
    return out


def _inside(base: Path, rel: str) -> str | None:
    """Why ``rel`` (a row's ``prediction``) leaves ``base`` (None when it stays inside)."""
    if "\0" in rel or not rel.strip():
        return "is not a usable path (empty or with a NUL character)"
    rp = Path(rel)
    if rp.is_absolute() or rel.startswith(("/", "\\")) or (len(rel) > 1 and rel[1] == ":"):
        return "is an absolute path; rows hold paths relative to their results file"
    if ".." in rp.parts or "\\" in rel:
        return "leaves the results folder ('..' or a backslash)"
    full = base / rp
    if full.exists() or full.is_symlink():
        real, top = full.resolve(), base.resolve()
        if not real.is_relative_to(top):
            return f"resolves to {real}, outside the results folder {top} (a symlink?)"
    return None


def _check_prediction_file(where: str, base: Path, row: dict[str, Any]) -> list[str]:
    """A saved prediction stays in the results folder, is named for its row's sample id, and when
    present hashes to the row's ``prediction_sha256``; an absent one needs that hash."""
    why = _inside(base, row["prediction"])
    if why is not None:
        return [f"{where}: saved prediction {row['prediction']} {why}"]
    path = base / row["prediction"]
    want_name = f"{prediction_stem(row['sample_id'])}.npz"
    if path.name != want_name:
        return [f"{where}: saved prediction {row['prediction']} is not the file of sample {row['sample_id']!r} "
                f"(its file is named {want_name})"]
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
