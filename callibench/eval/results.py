"""The one result-row schema: what a row holds, which rows form one table line, and the file
that holds them.

* :data:`REQUIRED_FIELDS`: every field a row has, with its JSON type (checked by
  ``check-results``); :data:`ROW_SCHEMA` is their version.
* :data:`LINE_KEY` (+ the arm and control rate of robot rows, :func:`line_key`): rows with
  the same key form one run and one leaderboard line; ``compare`` pairs rows within it.
* :data:`CONSISTENT_FIELDS`: the fields every row of one line must share. The one list is
  used by the run writer (resuming into a file of other settings is refused), by
  ``check-results`` and by the leaderboard, so none of them can merge rows another refuses.
* JSONL I/O: :func:`append_row` writes one complete line and fsyncs it; :func:`read_rows`
  drops (and with ``repair`` removes) a half-written last line left by a crash.
* File names: :func:`result_filename` builds ``<method>__<dataset>__<split>__<protocol>
  [__<calibration>][__<arm>][__shard-i-of-n].jsonl`` and :func:`parse_result_filename` reads
  it back, so ``check-results`` can hold a file's rows to its name.
"""

from __future__ import annotations

import json
import math
import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

from .. import __version__
from ..atomic import atomic_write_text
from ..hashing import json_hash

__all__ = [
    "ROW_SCHEMA",
    "LINE_KEY",
    "CONSISTENT_FIELDS",
    "REQUIRED_FIELDS",
    "ResultName",
    "parse_shard",
    "safe_name",
    "prediction_stem",
    "result_filename",
    "parse_result_filename",
    "read_rows",
    "append_row",
    "ids_hash",
    "line_key",
    "row_key_problem",
    "line_label",
    "group_lines",
    "shared_value",
    "is_finite_number",
    "robot_info",
    "row_base",
    "refuse_other_settings",
    "encoder_version",
    "NO_TRAJECTORY_DATASETS",
    "metrics_not_applicable",
    "metric_value_problem",
]

# 3: rows record ``prediction_sha256`` (the saved prediction's content hash), so a row stays
# checkable when its prediction file is not committed.
ROW_SCHEMA = 3
# Rows with equal values here (plus a robot row's arm and control rate) are one run / one line.
LINE_KEY: tuple[str, ...] = ("dataset", "split", "method", "protocol", "calibration")
# Fields that every row of one line must share: check-results, the leaderboard and the run
# writer all refuse to mix rows that differ in any of them.
CONSISTENT_FIELDS: tuple[str, ...] = (
    "schema", "method_version", "output_kind", "is_reference", "dataset_hash", "synthetic", "protocol_version",
    "protocol_hash", "calibration_hash", "seed", "callibench_version", "metric_versions", "metric_suite_hash",
    "encoder_version", "brush_hash", "split_n", "split_ids_hash",
)
_NONE = type(None)
REQUIRED_FIELDS: dict[str, tuple[type, ...]] = {
    "schema": (int,), "sample_id": (str,), "method": (str,), "method_version": (str,), "output_kind": (str,),
    "is_reference": (bool,), "dataset": (str,), "dataset_hash": (str,), "synthetic": (bool,), "split": (str,),
    "protocol": (str,), "protocol_version": (str,), "protocol_settings": (dict,), "protocol_hash": (str,),
    "calibration": (str, _NONE), "calibration_hash": (str, _NONE), "seed": (int,),
    "callibench_version": (str,), "metric_versions": (dict,), "metric_suite_hash": (str,),
    "encoder_version": (str, _NONE), "brush_hash": (str, _NONE), "shard": (list,),
    "limit": (int, _NONE), "split_n": (int,), "split_ids_hash": (str,), "metrics": (dict,),
    "metric_errors": (dict,), "timings": (dict,), "failure": (dict, _NONE), "prediction": (str, _NONE),
    "prediction_sha256": (str, _NONE), "sample_meta": (dict,),
}
_SHARD_RE = re.compile(r"shard-(\d+)-of-(\d+)")
_CALIBRATIONS = ("sim", "callirewrite")  # as callibench.protocols.CALIBRATIONS (kept import-free here)


def parse_shard(text: str) -> tuple[int, int]:
    """``"i/n"`` -> (i, n) with 0 <= i < n."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if not m or not 0 <= int(m.group(1)) < int(m.group(2)):
        raise ValueError(f"--shard must be i/n with 0 <= i < n (e.g. 0/4), got {text!r}")
    return int(m.group(1)), int(m.group(2))


def safe_name(name: str) -> str:
    """``name`` with every run of characters outside ``[A-Za-z0-9._-]`` replaced by ``_``."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "x"


def prediction_stem(sample_id: str) -> str:
    """The file stem of a sample's saved prediction: the id itself where it is made of
    ``[A-Za-z0-9._-]`` only, else :func:`safe_name` of it plus ``-`` and 8 hex digits of the
    SHA-256 of the id (leading dots dropped), so that ids differing only in other characters
    (``永.png``, ``水.png``, both ``.png`` under :func:`safe_name`) never share a file."""
    import hashlib

    name = safe_name(sample_id)
    if name == sample_id:
        return name
    stem = name.lstrip(".") or "id"  # never a hidden file (``永.png`` -> ``png-<hash>``)
    return f"{stem}-{hashlib.sha256(sample_id.encode('utf-8', 'surrogatepass')).hexdigest()[:8]}"


def result_filename(method: str, dataset: str, split: str, protocol: Any, calibration: str | None,
                    shard: tuple[int, int] = (0, 1), arm: str | None = None) -> str:
    """``<method>__<dataset>__<split>__<protocol>[__<calibration>][__<arm>][__shard-i-of-n].jsonl``.

    ``protocol`` is a protocol object (its ``name``) or a name; ``arm`` only for robot rows
    of an arm other than the built-in one. :func:`parse_result_filename` reads it back.
    """
    pname = protocol if isinstance(protocol, str) else protocol.name
    parts = [method, dataset, split, pname] + ([calibration] if calibration else []) + ([arm] if arm else [])
    if shard[1] > 1:
        parts.append(f"shard-{shard[0]}-of-{shard[1]}")
    return "__".join(safe_name(p) for p in parts) + ".jsonl"


@dataclass(frozen=True)
class ResultName:
    """The parts of a result-file name (each as :func:`safe_name` wrote it)."""

    method: str
    dataset: str
    split: str
    protocol: str
    calibration: str | None
    arm: str | None
    shard: tuple[int, int]

    def disagreements(self, row: dict[str, Any]) -> list[str]:
        """The fields of ``row`` whose value does not give this name (``[]`` when it agrees)."""
        bad = [f for f in ("method", "dataset", "split", "protocol")
               if safe_name(str(row.get(f))) != getattr(self, f)]
        cal = row.get("calibration")
        if (safe_name(cal) if cal else None) != self.calibration:
            bad.append("calibration")
        if self.shard[1] > 1 and list(row.get("shard") or []) != list(self.shard):
            bad.append("shard")
        if self.arm is not None and safe_name(str(robot_info(row).get("arm"))) != self.arm:
            bad.append("robot.arm")
        return bad


def parse_result_filename(name: str | os.PathLike) -> ResultName:
    """Read back a :func:`result_filename` name. Raises ValueError naming what does not parse."""
    base = Path(name).name
    if not base.endswith(".jsonl"):
        raise ValueError(f"{base}: a results file name ends in .jsonl")
    parts = base[: -len(".jsonl")].split("__")
    shard = (0, 1)
    if parts and (m := _SHARD_RE.fullmatch(parts[-1])):
        shard = (int(m.group(1)), int(m.group(2)))
        parts = parts[:-1]
        if not 0 <= shard[0] < shard[1]:
            raise ValueError(f"{base}: shard {shard[0]} of {shard[1]} is out of range")
    if len(parts) < 4 or not all(parts):
        raise ValueError(f"{base}: expected <method>__<dataset>__<split>__<protocol>[__<calibration>]"
                         f"[__<arm>][__shard-i-of-n].jsonl")
    method, dataset, split, protocol, *rest = parts
    calibration = arm = None
    if rest and rest[0] in _CALIBRATIONS and protocol in ("s", "robot"):
        calibration = rest.pop(0)
    if rest and protocol == "robot":
        arm = rest.pop(0)
    if rest:
        raise ValueError(f"{base}: unexpected name part(s) {rest} after protocol {protocol!r} "
                         f"(a calibration is one of {', '.join(_CALIBRATIONS)}; only robot files name an arm)")
    return ResultName(method, dataset, split, protocol, calibration, arm, shard)


def read_rows(path: str | os.PathLike, *, repair: bool = False) -> list[dict[str, Any]]:
    """The rows of a JSONL result file ([] when it does not exist).

    A last line without its newline (or not valid JSON) is a write cut short by a crash:
    it is dropped with a warning, and with ``repair`` the file is rewritten atomically
    without it. An invalid line elsewhere, a line that is not a JSON object, or a row
    without a text ``sample_id`` raises ValueError naming the file and line number (the file
    was edited or corrupted; ``callibench check-results`` lists every problem).
    """
    p = Path(path)
    if not p.exists():
        return []
    lines = p.read_bytes().split(b"\n")
    tail = lines.pop()  # b"" when the file ends with a newline
    rows, good = [], []
    for k, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
            if k == len(lines) - 1 and not tail:
                tail = line  # a complete-looking last line that does not parse: same as cut short
                break
            raise ValueError(f"{p}: line {k + 1} is not valid JSON; the file is corrupted") from None
        if not isinstance(row, dict):
            raise ValueError(f"{p}: line {k + 1} is a JSON {type(row).__name__}, not a row (a JSON object); "
                             f"the file is corrupted")
        if not isinstance(row.get("sample_id"), str):
            raise ValueError(f"{p}: line {k + 1} has no text 'sample_id' (got {row.get('sample_id')!r:.60}); "
                             f"the file is corrupted")
        why = row_key_problem(row)
        if why is not None:
            raise ValueError(f"{p}: line {k + 1}: {why}; the file is corrupted")
        rows.append(row)
        good.append(line)
    if tail.strip():
        warnings.warn(f"{p}: dropping a truncated last line ({len(tail)} bytes) left by an interrupted run", stacklevel=2)
        if repair:
            atomic_write_text(p, "".join(g.decode() + "\n" for g in good))
    return rows


def append_row(path: str | os.PathLike, row: dict[str, Any]) -> None:
    """Append ``row`` as one complete JSON line, flushed and fsynced before returning."""
    line = (json.dumps(row, ensure_ascii=False, sort_keys=True, allow_nan=False) + "\n").encode()
    with open(path, "ab") as f:
        f.write(line)
        f.flush()
        os.fsync(f.fileno())


def ids_hash(ids: Iterable[str]) -> str:
    """16-hex-digit hash of a set of sample ids (sorted, order-free): a run's coverage check."""
    return json_hash(sorted(ids))


def robot_info(row: dict[str, Any]) -> dict[str, Any]:
    """``row["robot"]`` where it is a dict, else ``{}``."""
    v = row.get("robot")
    return v if isinstance(v, dict) else {}


def row_key_problem(row: dict[str, Any]) -> str | None:
    """Why a row's line identity (:func:`line_key`) cannot be read: a :data:`LINE_KEY` field that
    is neither text nor null, or a robot row's ``robot.arm`` / ``robot.control_rate_hz`` of the
    wrong type. None when it can."""
    for k in LINE_KEY:
        v = row.get(k)
        if v is not None and not isinstance(v, str):
            return f"field {k!r} is a JSON {type(v).__name__}, not text"
    if row.get("protocol") == "robot":
        rb = robot_info(row)
        if rb.get("arm") is not None and not isinstance(rb["arm"], str):
            return f"robot.arm is a JSON {type(rb['arm']).__name__}, not text"
        rate = rb.get("control_rate_hz")
        if rate is not None and not is_finite_number(rate):
            return f"robot.control_rate_hz is {rate!r:.40}, not a finite number (Hz)"
    return None


def line_key(row: dict[str, Any]) -> tuple:
    """The run / table line of a row: :data:`LINE_KEY` + (arm, control rate) of robot rows."""
    rb = robot_info(row) if row.get("protocol") == "robot" else {}
    rate = rb.get("control_rate_hz")
    return tuple(row.get(k) for k in LINE_KEY) + (rb.get("arm"), None if rate is None else float(rate))


def line_label(key: tuple) -> str:
    """``dataset/split/method/protocol[/calibration][/arm/rate]`` of a :func:`line_key`."""
    return "/".join(str(k) for k in key if k is not None)


def group_lines(rows: Iterable[dict[str, Any]]) -> dict[tuple, list[dict[str, Any]]]:
    """Rows grouped by :func:`line_key`, keys in a deterministic order (None sorts as "")."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(line_key(r), []).append(r)
    return {k: groups[k] for k in sorted(groups, key=lambda k: tuple("" if x is None else str(x) for x in k))}


def shared_value(rows: Sequence[dict[str, Any]], key: str, where: str) -> Any:
    """The value of ``key`` that every row shares (missing reads as null); ValueError naming
    ``where``, the field and the values when rows disagree."""
    vals = {json.dumps(r.get(key), sort_keys=True) for r in rows}
    if len(vals) > 1:
        raise ValueError(f"{where}: rows disagree on {key} ({', '.join(sorted(vals))}); they are not comparable")
    return rows[0].get(key) if rows else None


def is_finite_number(v: Any) -> bool:
    """True for an int or float (not a bool) that is finite."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


# Datasets whose samples have no recorded trajectory (the font script sets, the user's own images).
NO_TRAJECTORY_DATASETS: tuple[str, ...] = ("fonts", "images")
_TRAJ_METRICS_FALLBACK = ("xyz_cosine", "rmse", "frechet", "orientation_mae")


def metrics_not_applicable(row: dict[str, Any]) -> set[str]:
    """The metrics that are null *by design* in a row, known from its output kind, protocol and
    split alone (a null anywhere else needs a recorded reason, ``metric_errors`` or ``failure``):

    * every trajectory metric under /m and for Table I's forward models (no trajectory is scored),
      and on a split without recorded trajectories (:data:`NO_TRAJECTORY_DATASETS`, or an own-image
      folder ``images:<name>``);
    * ``orientation_mae`` of a Centerline method (its converted trajectory has the protocol's
      vertical brush, not the method's prediction).
    """
    try:
        from ..metrics import metrics_of_kind

        traj = [s.name for s in metrics_of_kind("trajectory")]
    except ImportError:  # pragma: no cover - the metrics package is always installed
        traj = list(_TRAJ_METRICS_FALLBACK)
    protocol, split = str(row.get("protocol")), str(row.get("split"))
    na: set[str] = set()
    if (protocol in ("m", "forward") or protocol.startswith("forward:") or row.get("output_kind") == "ink"
            or row.get("dataset") in NO_TRAJECTORY_DATASETS or split.startswith("images:")):
        na.update(traj)
    if row.get("output_kind") == "centerline":
        na.add("orientation_mae")
    return na


def metric_value_problem(name: str, value: Any) -> str | None:
    """Why ``value`` cannot be metric ``name``'s value (None when it can): not a number, not
    finite, or outside the registry's declared range (with a 1e-9 relative slack for rounding)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"returned {type(value).__name__} {value!r:.60}, not a number"
    if not math.isfinite(value):
        return f"returned {value!r}, not a finite number"
    from ..metrics import METRICS

    spec = METRICS.get(name)
    if spec is None:
        return None
    lo, hi = spec.range
    slack = 1e-9 * max(1.0, abs(value))
    if value < lo - slack or value > hi + slack:
        return f"value {value:.6g} is outside the metric's declared range [{lo:g}, {hi:g}]"
    return None


def encoder_version() -> str | None:
    """Version of the Enc metric's encoder where the metric registry has one, else None."""
    from ..metrics import METRICS

    spec = METRICS.get("enc")
    if spec is None:
        return None
    return str(getattr(spec, "encoder_version", None) or spec.version)


def row_base(method: Any, source: Any, protocol: Any, *, calibration_name: str | None, calibration: Any,
             seed: int, shard: tuple[int, int] = (0, 1), limit: int | None = None,
             covered_ids: Sequence[str] | None = None) -> dict[str, Any]:
    """The fields every row of one run shares: identity, versions and hashes.

    ``source`` is a :class:`~callibench.eval.splits.SplitSource`; ``protocol`` any object with
    ``name``, ``version``, ``to_dict()``, ``settings_hash()`` and (where a brush renders)
    ``brush``. ``covered_ids`` are the ids the run is meant to cover (default: the whole
    split), recorded as ``split_n`` and ``split_ids_hash`` for the coverage check.
    """
    from ..metrics import METRICS
    from ..protocols import brush_hash, calibration_hash

    ids = list(source.ids) if covered_ids is None else list(covered_ids)
    metric_versions = {k: s.version for k, s in METRICS.items()}
    brush = getattr(protocol, "brush", None)
    return {
        "schema": ROW_SCHEMA,
        "method": method.name,
        "method_version": str(method.version),
        "output_kind": method.output,
        "is_reference": bool(getattr(method, "uses_reference", False)),
        "dataset": source.dataset,
        "dataset_hash": source.content_hash,
        "synthetic": source.synthetic,
        "split": source.split,
        "protocol": protocol.name,
        "protocol_version": protocol.version,
        "protocol_settings": protocol.to_dict(),
        "protocol_hash": protocol.settings_hash(),
        "calibration": calibration_name,
        "calibration_hash": calibration_hash(calibration) if calibration is not None else None,
        "seed": int(seed),
        "callibench_version": __version__,
        "metric_versions": metric_versions,
        "metric_suite_hash": json_hash(metric_versions),
        "encoder_version": encoder_version(),
        "brush_hash": brush_hash(brush) if brush is not None else None,
        "shard": [int(shard[0]), int(shard[1])],
        "limit": None if limit is None else int(limit),
        "split_n": len(ids),
        "split_ids_hash": ids_hash(ids),
    }


def refuse_other_settings(out: Path, existing: Sequence[dict[str, Any]], base: dict[str, Any]) -> None:
    """A results file holds one run: rows of other settings (e.g. made by an older simulator
    or protocol version) would make the file unreadable as one leaderboard line, so resuming
    into it is refused with the fields that differ."""
    fields = LINE_KEY + CONSISTENT_FIELDS
    stale = next((r for r in existing if any(r.get(k) != base.get(k) for k in fields)), None)
    if stale is None:
        return
    diff = [f"{k} {stale.get(k)!r} -> {base.get(k)!r}" for k in fields if stale.get(k) != base.get(k)]
    raise ValueError(
        f"{out} holds rows of another run ({'; '.join(diff)}): they cannot be resumed or mixed with this one. "
        f"Write to another --out, or remove {out.name} and its .predictions folder to redo the run"
    )
