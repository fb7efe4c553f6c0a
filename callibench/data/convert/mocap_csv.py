"""Motion-capture CSV exports -> one CalliTraj log.

The CSV has one header row of column names (after ``skip_rows`` preamble lines, as
Motive and Vicon exports have), then one row per frame with a time, the tracked rigid
body's position and its orientation quaternion. Column names are options (defaults
``t, x, y, z, qx, qy, qz, qw``); the time unit (s, ms, us, ns) and the position unit
(m, mm) must be stated, because exports differ and a wrong guess is a silent 1000x error.

Rows are checked strictly; errors give the file line number (1-based, counting the
preamble and the header) and the column. A blank cell counts as non-finite (mocap
exports leave cells blank where a marker was occluded).
"""

from __future__ import annotations

import csv
import decimal
import math
import os
import re
from dataclasses import dataclass, fields
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from ...geometry import check_quat_tol, unit_quat_problem
from ...trajectory import UNIT_QUAT_TOL
from ..bounds import DEFAULT_LIMITS, Limits
from ._common import ConversionResult, MetaOptions, write_converted
from .calibration import Calibration
from .errors import ConversionError

__all__ = ["CsvColumns", "TIME_UNITS_NS", "POSITION_UNITS_MM", "read_mocap_csv", "convert_mocap_csv"]

TIME_UNITS_NS: dict[str, int] = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1_000, "ns": 1}
POSITION_UNITS_MM: dict[str, float] = {"m": 1000.0, "mm": 1.0}
# A number as exports write it: optional sign, digits with one optional point, optional exponent;
# or nan/inf. Python's float() also takes '1_000' and non-ASCII digits, which no export writes.
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:nan|inf|infinity)", re.IGNORECASE | re.ASCII)
_MAX_TIME_EXP = 20  # |time| below 1e20 in its unit before scaling: beyond, no clock (the ns result must fit int64)


@dataclass(frozen=True)
class CsvColumns:
    """Names of the CSV columns holding time, position (x, y, z) and quaternion (qx, qy, qz, qw)."""

    t: str = "t"
    x: str = "x"
    y: str = "y"
    z: str = "z"
    qx: str = "qx"
    qy: str = "qy"
    qz: str = "qz"
    qw: str = "qw"

    def names(self) -> list[str]:
        """Column names in the order t, x, y, z, qx, qy, qz, qw."""
        return [getattr(self, f.name) for f in fields(self)]


@dataclass
class CsvPoses:
    """Poses read from a CSV, in the source frame.

    Attributes:
        t_ns: (T,) int64 timestamps in ns, strictly increasing.
        pos_mm: (T, 3) tracked-body positions, mm.
        quat: (T, 4) unit quaternions xyzw (normalised).
        n_dropped: rows dropped as non-finite (only with ``drop_nonfinite``).
        dropped_lines: the file line numbers of the dropped rows.
    """

    t_ns: np.ndarray
    pos_mm: np.ndarray
    quat: np.ndarray
    n_dropped: int
    dropped_lines: list[int]


def _cell_float(path: Path, line: int, col: str, cell: str) -> float:
    s = cell.strip()
    if s == "":
        return math.nan
    if not _NUMBER.fullmatch(s):
        raise ConversionError(path, f"line {line} column {col!r} is {cell[:40]!r}, not a number", "Repair the cell or re-export the CSV")
    return float(s)


def _cell_time_ns(path: Path, line: int, col: str, cell: str, scale: int) -> int | None:
    """Exact ns from the decimal text (float parsing would lose ns on epoch times); None if not finite."""
    s = cell.strip()
    if s == "":
        return None
    if not _NUMBER.fullmatch(s):
        raise ConversionError(path, f"line {line} column {col!r} is {cell[:40]!r}, not a number", "Repair the cell or re-export the CSV")
    try:
        d = Decimal(s)
    except InvalidOperation:  # pragma: no cover - the pattern admits only Decimal syntax
        raise ConversionError(path, f"line {line} column {col!r} is {cell[:40]!r}, not a number", "Repair the cell or re-export the CSV") from None
    if not d.is_finite():
        return None
    if d != 0 and d.adjusted() >= _MAX_TIME_EXP:
        raise ConversionError(path, f"line {line} column {col!r} is {cell[:40]!r}, beyond any clock (|t| >= 1e{_MAX_TIME_EXP})", "Check the time column and --time-unit")
    # Exact: an own context with enough digits, so no rounding and no Overflow trap.
    ctx = decimal.Context(prec=60, Emax=10**6, Emin=-(10**6))
    ns = int(ctx.multiply(d, Decimal(scale)).to_integral_value(rounding=ROUND_HALF_EVEN, context=ctx))
    if not -(2**63) <= ns < 2**63:
        raise ConversionError(path, f"line {line} column {col!r} is {cell[:40]!r}, beyond the int64 ns range", "Check the time column and --time-unit")
    return ns


def read_mocap_csv(
    path: str | os.PathLike,
    *,
    time_unit: str,
    position_unit: str,
    columns: CsvColumns = CsvColumns(),
    delimiter: str = ",",
    skip_rows: int = 0,
    drop_nonfinite: bool = False,
    quat_tol: float = UNIT_QUAT_TOL,
) -> CsvPoses:
    """Read and check a mocap CSV (see the module docstring).

    Args:
        path: the CSV file.
        time_unit: unit of the time column: "s", "ms", "us" or "ns".
        position_unit: unit of x, y, z: "m" or "mm".
        columns: the column names.
        delimiter: field separator.
        skip_rows: lines before the header row to ignore.
        drop_nonfinite: drop rows with a blank, NaN or infinite value in a used column
            (and count them) instead of raising.
        quat_tol: tolerance on |q| - 1 before a quaternion counts as corrupt.
    """
    path = Path(path)
    if not isinstance(delimiter, str) or len(delimiter) != 1 or delimiter in ('"', "\r", "\n"):
        raise ConversionError(path, f"--delimiter {delimiter!r} is not one character (other than a quote or a line break)", "Give one character, e.g. ',' ';' or '\\t'")
    if isinstance(skip_rows, bool) or not isinstance(skip_rows, int) or skip_rows < 0:
        raise ConversionError(path, f"--skip-rows {skip_rows!r} is not an integer >= 0", "Give the number of preamble lines before the header row")
    try:
        quat_tol = check_quat_tol(quat_tol)
    except (TypeError, ValueError) as e:
        raise ConversionError(path, f"--quat-tol: {e}", "The default is 1e-3") from None
    if time_unit not in TIME_UNITS_NS:
        raise ValueError(f"time_unit must be one of {list(TIME_UNITS_NS)}, got {time_unit!r}")
    if position_unit not in POSITION_UNITS_MM:
        raise ValueError(f"position_unit must be one of {list(POSITION_UNITS_MM)}, got {position_unit!r}")
    scale_ns, scale_mm = TIME_UNITS_NS[time_unit], POSITION_UNITS_MM[position_unit]
    names = columns.names()
    t_list: list[int] = []
    vals: list[list[float]] = []
    dropped: list[int] = []
    if path.is_dir():
        raise ConversionError(path, "is a folder, not a CSV file", "Give the CSV files themselves (e.g. DIR/*.csv)")
    try:
        f = open(path, newline="", encoding="utf-8-sig")
    except FileNotFoundError:
        raise ConversionError(path, "no such CSV file", "Check the path") from None
    except OSError as e:
        raise ConversionError(path, f"cannot open the CSV ({e.strerror})", "Check the path and its permissions") from None
    with f:
        reader = csv.reader(f, delimiter=delimiter)
        header: list[str] | None = None
        try:
            for row in reader:
                line = reader.line_num
                if line <= skip_rows:
                    continue
                if header is None:
                    header = [h.strip() for h in row]
                    missing = [c for c in names if c not in header]
                    if missing:
                        raise ConversionError(
                            path,
                            f"line {line} (header) lacks column{'s' if len(missing) > 1 else ''} {', '.join(repr(m) for m in missing)} "
                            f"(columns present: {', '.join(repr(h) for h in header) or 'none'})",
                            "Name the columns with --time-col, --pos-cols and --quat-cols, or set --skip-rows to reach the header row",
                        )
                    dup = [c for c in names if header.count(c) > 1]
                    if dup:
                        raise ConversionError(path, f"line {line} (header) has column {dup[0]!r} more than once", "Rename the duplicate columns")
                    idx = [header.index(c) for c in names]
                    width = max(idx) + 1
                    continue
                if not any(c.strip() for c in row):
                    continue  # blank line
                if len(row) < width:
                    raise ConversionError(
                        path, f"line {line} has {len(row)} fields, the used columns need {width}", "Repair the row or re-export the CSV"
                    )
                t = _cell_time_ns(path, line, names[0], row[idx[0]], scale_ns)
                v = [_cell_float(path, line, names[k], row[idx[k]]) for k in range(1, 8)]
                bad = [names[0]] if t is None else []
                bad += [names[k] for k in range(1, 8) if not math.isfinite(v[k - 1])]
                if bad:
                    if drop_nonfinite:
                        dropped.append(line)
                        continue
                    cell = row[idx[names.index(bad[0])]].strip()
                    raise ConversionError(
                        path,
                        f"line {line} column {bad[0]!r} is {repr(cell) if cell else 'blank'}, not a finite number",
                        "Repair the row, or pass --drop-nonfinite to drop such rows (they are counted)",
                    )
                assert t is not None
                if t_list and t <= t_list[-1]:
                    raise ConversionError(
                        path,
                        f"line {line} column {names[0]!r}: time does not increase ({t_list[-1]} ns then {t} ns)",
                        "Sort the rows by time and remove duplicate frames",
                    )
                q = v[3:]
                why, qn = unit_quat_problem(q, quat_tol)
                if why is not None:
                    raise ConversionError(
                        path,
                        f"line {line}: columns ({', '.join(names[4:])}) hold a {why}",
                        "Export unit quaternions (x, y, z, w)" if "zero" in why
                        else "Check the quaternion columns and their order, or raise --quat-tol for coarsely rounded exports",
                    )
                t_list.append(t)
                vals.append(v[:3] + [c / qn for c in q])
        except csv.Error as e:
            raise ConversionError(path, f"line {reader.line_num} is not valid CSV ({e})", "Check --delimiter and the quoting") from None
        except UnicodeDecodeError as e:
            raise ConversionError(path, f"not UTF-8 text ({e.reason} at byte {e.start})", "Re-export the CSV as UTF-8") from None
    if header is None:
        raise ConversionError(path, f"no header row (the file has {skip_rows} or fewer lines)", "Check --skip-rows and the file")
    if not t_list:
        what = f"no data rows left ({len(dropped)} non-finite rows dropped)" if dropped else "no data rows"
        raise ConversionError(path, what, "The CSV needs at least one valid frame")
    a = np.asarray(vals, dtype=np.float64)
    return CsvPoses(
        t_ns=np.asarray(t_list, dtype=np.int64), pos_mm=a[:, :3] * scale_mm, quat=a[:, 3:], n_dropped=len(dropped), dropped_lines=dropped
    )


def convert_mocap_csv(
    csv_path: str | os.PathLike,
    output: str | os.PathLike,
    *,
    time_unit: str,
    position_unit: str,
    columns: CsvColumns = CsvColumns(),
    calibration: Calibration | None = None,
    meta: MetaOptions | None = None,
    delimiter: str = ",",
    skip_rows: int = 0,
    drop_nonfinite: bool = False,
    quat_tol: float = UNIT_QUAT_TOL,
    overwrite: bool = False,
    limits: Limits = DEFAULT_LIMITS,
) -> ConversionResult:
    """Convert a mocap CSV into a CalliTraj log at ``output`` (atomically).

    Positions are converted to mm, times to ns, then the calibration maps the tracked
    body's poses to brush-tip poses in the paper frame. ``meta.sample_id`` None means the
    CSV's file name without suffix. ``limits`` bounds duration and frame count; positions must
    lie in the canvas cell plus its margin (docs/callitraj-format.md, "Bounds"). Other
    arguments as :func:`read_mocap_csv`.
    """
    from ... import __version__

    path = Path(csv_path)
    calibration = calibration or Calibration()
    meta = meta or MetaOptions()
    poses = read_mocap_csv(
        path,
        time_unit=time_unit,
        position_unit=position_unit,
        columns=columns,
        delimiter=delimiter,
        skip_rows=skip_rows,
        drop_nonfinite=drop_nonfinite,
        quat_tol=quat_tol,
    )
    if meta.sample_id is None:
        meta = MetaOptions(**{**meta.__dict__, "sample_id": path.stem})
    notes = [f"time converted from {time_unit} to ns", f"positions converted from {position_unit} to mm" if position_unit != "mm" else "positions in mm"]
    if poses.n_dropped:
        notes.append(f"dropped {poses.n_dropped} rows with non-finite values (lines {poses.dropped_lines[:10]}{' ...' if poses.n_dropped > 10 else ''})")
    if not calibration.is_identity:
        notes.append(f"calibration applied from {calibration.source}")
    extra = {
        "source": {
            "file": path.name,
            "format": "mocap-csv",
            "columns": dict(zip(["t", "x", "y", "z", "qx", "qy", "qz", "qw"], columns.names())),
            "time_unit": time_unit,
            "position_unit": position_unit,
            "dropped_nonfinite_rows": poses.n_dropped,
        },
        "notes": notes,
    }
    out, warns = write_converted(
        output,
        source=str(path),
        t_ns=poses.t_ns,
        pos_src_mm=poses.pos_mm,
        quat_src=poses.quat,
        calibration=calibration,
        meta=meta,
        generator=f"callibench.convert.mocap_csv {__version__}",
        extra=extra,
        overwrite=overwrite,
        limits=limits,
    )
    return ConversionResult(path=out, n_poses=int(len(poses.t_ns)), n_dropped=poses.n_dropped, notes=notes, warnings=warns)
