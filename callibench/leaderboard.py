"""Result rows -> the paper's leaderboard tables (Markdown, LaTeX, HTML, CSV) and a bar plot
(Fig. 5-style figures: :mod:`callibench.viz.figures`).

Tables are built from stored rows only, never by rerunning a method. Rows are grouped into
lines by :func:`callibench.eval.results.line_key` (dataset, split, method, protocol,
calibration[, arm, control rate]) and every row of a line must agree on
:data:`callibench.eval.results.CONSISTENT_FIELDS` (the list ``check-results`` uses); rows of the
shards of one run merge here (the loader takes every file; a sample present twice is an
error). Each cell is the mean over the samples where the value applies with a seeded
percentile-bootstrap 95% interval of the mean; every line shows ``n`` (samples with a row,
"n of N" when the run does not cover its split) and ``failed`` (rows whose load, prediction
or render failed: they have no values and are counted, never dropped). A metric that failed
on rows that did not fail as a whole (its ``metric_errors`` entry, a null without a reason, a
NaN or a value outside the metric's declared range) is counted per metric: its cell then
shows its own ``n (failed)``, the samples its mean is over and the samples it failed on, so
no cell averages fewer samples than it shows.

Layouts (:func:`build_tables`):

* Table I, forward models: rows whose protocol is ``"forward"`` (the method is the forward
  model) or ``"forward:<model>"``; one table per (dataset, split), the image metrics.
* Table II, ink: protocols /m and /s on the font script sets and ``collected``; one column
  group per split (``regular``, ``running``, ``cursive``, ``clerical``, then ``collected`` of
  each dataset) with clDice, PSNR and Enc where present.
* Table III, trajectories: /m and /s on ``collected``: cosine, RMSE, Fréchet, orientation MAE.
* Table IV, robot execution: protocol ``"robot"``: the ink metrics of what the arm executed
  and ``row["robot"]``'s ``pos_err_mean_mm``, ``pos_err_max_mm``, ``ori_err_mean_deg``,
  ``reachability``, ``limit_violations``; ``arm`` and ``control_rate_hz`` label the line.
* Table V, ablations: the /s lines on ``collected`` of the methods in :data:`TABLE_V_METHODS`
  (CalliMaster and its variants with one ingredient removed) with mIoU, clDice, PSNR, Enc and
  boundary-F; built only for a dataset where at least two of those methods have lines.
* All metrics: every /m and /s line of each (dataset, split), every metric with a value.

Arrows give the direction (↑ higher is better, ↓ lower), the best method value of each
column is bold, references (``is_reference``, e.g. ``oracle``) are set apart below the
methods and never bold, synthetic data is labelled CalliTraj-synth. Output is
deterministic: the same rows give the same bytes.
"""

from __future__ import annotations

import io
import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from .eval.results import (
    CONSISTENT_FIELDS,
    group_lines,
    is_finite_number,
    line_label,
    metric_value_problem,
    metrics_not_applicable,
    read_rows,
    robot_info,
    shared_value,
)
from .stats import bootstrap_ci  # re-exported: the one bootstrap of tables, summaries and metrics

__all__ = [
    "GroupSummary",
    "MetricStat",
    "Column",
    "Table",
    "ROBOT_FIELDS",
    "ROBOT_LABEL_FIELDS",
    "TABLE_V_METHODS",
    "bootstrap_ci",
    "load_result_rows",
    "result_files",
    "summarize",
    "build_tables",
    "render_tables",
    "write_all",
    "to_markdown",
    "to_latex",
    "to_html",
    "to_csv",
    "plot_bars",
    "METRIC_TITLES",
    "data_label",
]

FONT_SPLITS = ("regular", "running", "cursive", "clerical")
INK_COLUMNS = ("cldice", "psnr", "enc")
TRAJ_COLUMNS = ("xyz_cosine", "rmse", "frechet", "orientation_mae")
# Table V (the paper's ablations, issue 19): the full method first, then one ingredient removed each.
TABLE_V_METHODS: tuple[str, ...] = ("callimaster", "callimaster-nopt", "callimaster-nomi", "callimaster-no6dof")
TABLE_V_COLUMNS = ("iou", "cldice", "psnr", "enc", "boundary_f")
# Numeric fields of row["robot"] (Table IV): unit, higher is better, digits.
ROBOT_FIELDS: dict[str, tuple[str, bool, int]] = {
    "pos_err_mean_mm": ("mm", False, 2),
    "pos_err_max_mm": ("mm", False, 2),
    "ori_err_mean_deg": ("deg", False, 2),
    "reachability": ("", True, 4),
    "limit_violations": ("", False, 2),
}
ROBOT_LABEL_FIELDS: tuple[str, ...] = ("arm", "control_rate_hz")
FILES = {"md": "README.md", "tex": "leaderboard.tex", "html": "index.html", "csv": "leaderboard.csv"}


@dataclass(frozen=True)
class MetricStat:
    """Mean, 95% interval and number of samples with a value, of one metric in one line."""

    mean: float
    low: float
    high: float
    n: int


@dataclass
class GroupSummary:
    """One leaderboard line: a (dataset, split, method, protocol, calibration[, arm, rate]) group.

    ``stats`` is keyed by metric name, and ``robot.<field>`` for the robot fields.
    ``n_expected`` is the run's split size (``split_n`` of its rows; ``n`` when unknown).
    ``metric_failed`` counts, per metric, the rows without a row failure on which the metric
    applies but has no valid value (an error, a null without a reason, NaN, out of range);
    rows with a failure are counted once in ``n_failed``.
    """

    dataset: str
    split: str
    method: str
    protocol: str
    calibration: str | None
    is_reference: bool
    synthetic: bool
    method_version: str
    protocol_version: str
    n: int
    n_failed: int
    n_expected: int = 0
    metric_failed: dict[str, int] = field(default_factory=dict)
    arm: str | None = None
    control_rate_hz: float | None = None
    subset: str | None = None
    stats: dict[str, MetricStat] = field(default_factory=dict)

    @property
    def family(self) -> str:
        """"forward", "robot" or "ink" (the /m and /s protocols)."""
        if self.protocol == "forward" or self.protocol.startswith("forward:"):
            return "forward"
        return "robot" if self.protocol == "robot" else "ink"

    @property
    def label(self) -> str:
        """The line's name: ``method/protocol`` [(calibration)], the forward model, or method + arm."""
        if self.family == "forward":
            model = self.protocol.partition(":")[2] or self.method
            return model if self.method in (model, "oracle") else f"{model} ({self.method})"
        cal = f" ({self.calibration})" if self.calibration and self.calibration != "sim" else ""
        if self.family == "robot":
            rate = f", {self.control_rate_hz:g} Hz" if self.control_rate_hz is not None else ""
            return f"{self.method} on {self.arm or '?'}{rate}{cal}"
        return f"{self.method}/{self.protocol}{cal}"

    @property
    def line_key(self) -> tuple:
        """The line's identity across splits (Table II)."""
        cal = self.calibration or ""
        return (self.is_reference, self.method, self.protocol, cal not in ("", "sim"), cal, self.arm or "",
                -1.0 if self.control_rate_hz is None else self.control_rate_hz)


def result_files(paths: Iterable[str | Path]) -> list[Path]:
    """JSONL files of ``paths``: a folder gives its ``*.jsonl`` (sorted), a file itself."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(p.glob("*.jsonl"))
        elif p.exists():
            out.append(p)
        else:
            raise FileNotFoundError(f"{p}: no such results file or folder")
    return out


def load_result_rows(paths: Iterable[str | Path]) -> list[dict[str, Any]]:
    """Rows of every JSONL file (each file once; a truncated last line is dropped with a warning).

    Shard files of one run are simply read together: their rows form one line each. A line
    that is not a row (not JSON, not an object, no ``sample_id``) raises ValueError naming the
    file and line number (:func:`~callibench.eval.results.read_rows`).
    """
    rows: list[dict[str, Any]] = []
    seen: set[Path] = set()
    for p in paths:
        rp = Path(p).resolve()
        if rp in seen:
            continue
        seen.add(rp)
        if not rp.exists():
            raise FileNotFoundError(f"{p}: no such results file")
        rows += read_rows(rp)
    return rows


def _subset_statement(rows: list[dict[str, Any]]) -> str | None:
    """How a robot run chose its samples (row["robot"]["subset"]), as one line for the caption."""
    sub = robot_info(rows[0]).get("subset") if rows and rows[0].get("protocol") == "robot" else None
    if not isinstance(sub, dict):
        return None
    return f"subset {sub.get('name')}: {sub.get('rule')} ({sub.get('size')} of {sub.get('split_size')})"


def _metrics_of(row: dict[str, Any]) -> dict[str, Any]:
    m = row.get("metrics")
    return m if isinstance(m, dict) else {}


def summarize(rows: Sequence[dict[str, Any]], *, n_boot: int = 2000, seed: int = 0) -> list[GroupSummary]:
    """Group rows into lines and compute every value's mean and bootstrap 95% interval.

    Raises ValueError for a sample present twice in one line, or for rows of one line that
    differ in any field of :data:`~callibench.eval.results.CONSISTENT_FIELDS` (versions,
    settings, hashes, seed; the list ``check-results`` uses). Warns
    when a line covers fewer samples than its split holds.
    """
    from .metrics import METRICS

    out = []
    for key, g in group_lines(rows).items():
        where = line_label(key)
        ids = [r["sample_id"] for r in g]
        if len(set(ids)) != len(ids):
            dup = next(s for s in ids if ids.count(s) > 1)
            raise ValueError(f"{where}: sample {dup!r} appears more than once; merge shards of one run only once")
        for k in CONSISTENT_FIELDS:
            shared_value(g, k, where)
        expected = max([int(r["split_n"]) for r in g if isinstance(r.get("split_n"), int)], default=len(g))
        if expected > len(g):
            warnings.warn(f"{where}: {len(g)} of {expected} samples have rows (a shard or part of the run is missing)",
                          stacklevel=2)
        gs = GroupSummary(
            dataset=str(key[0]), split=str(key[1]), method=str(key[2]), protocol=str(key[3]), calibration=key[4],
            is_reference=bool(g[0].get("is_reference")), synthetic=bool(g[0].get("synthetic")),
            method_version=str(g[0].get("method_version")), protocol_version=str(g[0].get("protocol_version")),
            n=len(g), n_failed=sum(1 for r in g if r.get("failure")), n_expected=expected,
            arm=key[5], control_rate_hz=key[6],
            subset=_subset_statement(g),
        )
        values: dict[str, list[float]] = {}
        for name in METRICS:
            values[name] = []
            for r in g:
                m = _metrics_of(r)
                mv = r.get("metric_versions")
                if name not in m and not (isinstance(mv, dict) and name in mv):
                    continue  # a metric the row's suite did not have (registered later)
                v = m.get(name)
                if v is not None and metric_value_problem(name, v) is None:
                    values[name].append(float(v))
                elif not r.get("failure") and (v is not None or name not in metrics_not_applicable(r)):
                    gs.metric_failed[name] = gs.metric_failed.get(name, 0) + 1
        if gs.family == "robot":
            for f in ROBOT_FIELDS:
                values[f"robot.{f}"] = [float(robot_info(r)[f]) for r in g if is_finite_number(robot_info(r).get(f))]
        for name, vals in values.items():
            if vals:
                m, lo, hi = bootstrap_ci(vals, n_boot=n_boot, seed=seed)
                gs.stats[name] = MetricStat(m, lo, hi, len(vals))
        out.append(gs)
    return out


# --------------------------------------------------------------------------- layout


@dataclass(frozen=True)
class Column:
    """A value column: ``key`` into :attr:`GroupSummary.stats`, its title, unit, direction, digits."""

    key: str
    title: str
    unit: str
    higher_is_better: bool
    digits: int

    def header(self, tex: bool = False) -> str:
        arrow = ("$\\uparrow$" if self.higher_is_better else "$\\downarrow$") if tex else ("↑" if self.higher_is_better else "↓")
        unit = f" ({self.unit})" if self.unit else ""
        return f"{_tex_escape(self.title) if tex else self.title}{unit} {arrow}"


@dataclass
class Table:
    """One table: a title, a caption, column groups (title, columns) and lines.

    ``lines`` holds, per line, its label, whether it is a reference, and per column group
    the :class:`GroupSummary` giving its cells (None: no row of that line in that group).
    """

    name: str
    title: str
    caption: str
    groups: list[tuple[str, list[Column]]]
    lines: list[tuple[str, bool, list[GroupSummary | None]]]


METRIC_TITLES = {"iou": "mIoU", "cldice": "clDice", "psnr": "PSNR", "enc": "Enc", "xyz_cosine": "cosine", "rmse": "RMSE",
           "frechet": "Fréchet", "orientation_mae": "orient. MAE"}


def _metric_column(name: str) -> Column:
    from .metrics import METRICS

    s = METRICS[name]
    return Column(name, METRIC_TITLES.get(name, name), s.unit, s.higher_is_better, 2 if s.unit else 4)


def _robot_column(f: str) -> Column:
    unit, hib, d = ROBOT_FIELDS[f]
    return Column(f"robot.{f}", f.replace("_mm", "").replace("_deg", ""), unit, hib, d)


def _present(gs: Sequence[GroupSummary], names: Iterable[str]) -> list[Column]:
    from .metrics import METRICS

    return [_metric_column(n) for n in names if n in METRICS and any(n in g.stats for g in gs)]


def _synthetic_name(ds: str) -> str:
    """What a synthetic dataset is called in tables: CalliTraj-synth for the generator's roots,
    the demo set and the synthetic (clerical) font set by their own names; never passed off as
    CalliTraj-synth or as real data."""
    if ds.startswith("callitraj-synth"):
        return "CalliTraj-synth"
    return "synthetic demo set" if ds == "callibench-demo" else "synthetic set"


def data_label(ds: str, synthetic: bool) -> str:
    """How a dataset is named in captions: synthetic data by its synthetic name (:func:`_synthetic_name`) and folder."""
    return f"{_synthetic_name(ds)} (synthetic; dataset {ds})" if synthetic else ds


def _sort_lines(gs: Iterable[GroupSummary]) -> list[GroupSummary]:
    return sorted(gs, key=lambda g: g.line_key)


def _per_split_tables(name: str, title: str, gs: Sequence[GroupSummary], cols_of: Any) -> list[Table]:
    by: dict[tuple[str, str], list[GroupSummary]] = {}
    for g in gs:
        by.setdefault((g.dataset, g.split), []).append(g)
    out = []
    for (ds, sp), lines in sorted(by.items()):
        cols = cols_of(lines)
        if not cols and name == "III":
            continue  # no trajectory metric applies (no recorded trajectories)
        if not cols:  # every sample failed: the line still shows its counts
            cols = [_metric_column(m) for m in ("iou", "cldice", "psnr")]
        lines = _sort_lines(lines)
        syn = any(g.synthetic for g in lines)
        subsets = sorted({g.subset for g in lines if g.subset})
        note = "".join(f"; {x}" for x in subsets)
        out.append(Table(name, f"{title}: {data_label(ds, syn)}, split {sp}",
                         f"{data_label(ds, syn)}, split {sp}{note}", [("", cols)],
                         [(g.label, g.is_reference, [g]) for g in lines]))
    return out


def build_tables(summary: Sequence[GroupSummary]) -> list[Table]:
    """The paper's layouts from a summary (see the module docstring), in order I, II, III, IV, V, all metrics."""
    from .metrics import METRICS, paper_metrics_of_kind

    fwd = [g for g in summary if g.family == "forward"]
    robot = [g for g in summary if g.family == "robot"]
    ink = [g for g in summary if g.family == "ink"]
    tables = _per_split_tables("I", "Table I. Forward models", fwd,
                               lambda ls: _present(ls, paper_metrics_of_kind("image")))
    t2 = [g for g in ink if g.split in FONT_SPLITS or g.split == "collected"]
    if t2:
        keys = sorted({(g.dataset, g.split) for g in t2},
                      key=lambda k: (FONT_SPLITS.index(k[1]) if k[1] in FONT_SPLITS else len(FONT_SPLITS), k[0]))
        cols = _present(t2, INK_COLUMNS)
        if cols:
            groups, by_key = [], {}
            for ds, sp in keys:
                syn = any(g.synthetic for g in t2 if (g.dataset, g.split) == (ds, sp))
                groups.append((sp if sp in FONT_SPLITS else f"{sp} ({_synthetic_name(ds) + ' ' if syn else ''}{ds})", cols))
            for g in t2:
                by_key.setdefault(g.line_key, {})[(g.dataset, g.split)] = g
            lines = []
            for lk in sorted(by_key):
                cells = [by_key[lk].get(k) for k in keys]
                any_g = next(c for c in cells if c is not None)
                lines.append((any_g.label, any_g.is_reference, cells))
            tables.append(Table("II", "Table II. Ink of /m and /s renders per script set and collected",
                                "one column group per split", groups, lines))
    tables += _per_split_tables("III", "Table III. Trajectories", [g for g in ink if g.split == "collected"],
                                lambda ls: _present(ls, TRAJ_COLUMNS))
    tables += _per_split_tables(
        "IV", "Table IV. Robot execution", robot,
        lambda ls: _present(ls, paper_metrics_of_kind("image"))
        + [_robot_column(f) for f in ROBOT_FIELDS if any(f"robot.{f}" in g.stats for g in ls)])
    ablations = [g for g in ink if g.split == "collected" and g.protocol == "s" and g.method in TABLE_V_METHODS]
    # Only on a dataset where two of these methods have lines (something to compare a variant with).
    compared = {ds for ds in {g.dataset for g in ablations} if len({g.method for g in ablations if g.dataset == ds}) > 1}
    ablations = [g for g in ablations if g.dataset in compared]
    tables += _per_split_tables("V", "Table V. Ablations of CalliMaster (/s)", ablations,
                                lambda ls: _present(ls, TABLE_V_COLUMNS))
    # Never empty: a line whose every sample failed still shows its counts.
    tables += _per_split_tables("all", "All metrics", ink, lambda ls: _present(ls, METRICS) or [
        _metric_column(m) for m in METRICS if METRICS[m].kind == "image"])
    return tables


def _fmt(st: MetricStat, d: int) -> str:
    return f"{st.mean:.{d}f} [{st.low:.{d}f}, {st.high:.{d}f}]"


def _best(t: Table, gi: int, c: Column) -> str | None:
    vals = [cells[gi].stats[c.key].mean for _, ref, cells in t.lines
            if not ref and cells[gi] is not None and c.key in cells[gi].stats]
    if not vals:
        return None
    return f"{(max(vals) if c.higher_is_better else min(vals)):.{c.digits}f}"


def _metric_cell(g: GroupSummary, key: str, st: MetricStat | None, d: int) -> str:
    """A value cell: mean [interval], followed by the metric's own ``n (failed)`` where the metric
    failed on rows the line counts as scored (else the line's ``n (failed)`` holds for it)."""
    k = g.metric_failed.get(key, 0)
    text = "–" if st is None else _fmt(st, d)
    if k:
        text += f"; n {0 if st is None else st.n} ({g.n_failed + k})"
    return text


def _count(g: GroupSummary | None) -> str:
    if g is None:
        return "–"
    n = f"{g.n}" if g.n >= g.n_expected else f"{g.n} of {g.n_expected}"
    return f"{n} ({g.n_failed})"


def _cells(t: Table) -> list[tuple[str, bool, list[tuple[str, bool]]]]:
    """Per line: label, reference flag, and per column (count columns included) (text, bold)."""
    best = {(gi, c.key): _best(t, gi, c) for gi, (_, cols) in enumerate(t.groups) for c in cols}
    out = []
    for label, ref, cells in t.lines:
        row: list[tuple[str, bool]] = []
        for gi, (_, cols) in enumerate(t.groups):
            g = cells[gi]
            row.append((_count(g), False))
            for c in cols:
                st = g.stats.get(c.key) if g is not None else None
                if g is None:
                    row.append(("–", False))
                else:
                    bold = st is not None and not ref and f"{st.mean:.{c.digits}f}" == best[(gi, c.key)]
                    row.append((_metric_cell(g, c.key, st, c.digits), bold))
        out.append((label + (" (reference)" if ref else ""), ref, row))
    return out


def _headers(t: Table, tex: bool = False) -> list[str]:
    hs = []
    for gt, cols in t.groups:
        pre = f"{_tex_escape(gt) if tex else gt}: " if gt else ""
        hs.append(f"{pre}n (failed)")
        hs += [f"{pre}{c.header(tex)}" for c in cols]
    return hs


def _caption(t: Table) -> str:
    text = (f"{t.caption}. Mean over samples [percentile bootstrap 95% interval]; n (failed): samples with a row "
            "(failed ones have no values and are counted); best method value bold; references set apart")
    if any(c is not None and c.metric_failed for _, _, cells in t.lines for c in cells):
        text += ("; a cell ending in n k (f): its mean is over k samples, the metric failed on f "
                 "(row failures included)")
    return text + partial_note(t)


def partial_lines(t: Table) -> list[str]:
    """``"<line> on <dataset>/<split>: n of N"`` for each line of ``t`` with fewer samples than its split."""
    return [f"{label} on {g.dataset}/{g.split}: {g.n} of {g.n_expected}"
            for label, _, cells in t.lines for g in cells if g is not None and g.n < g.n_expected]


def partial_note(t: Table) -> str:
    """The caption's mark of partial lines (``"; partial: ..."``), or "" when every line covers its split."""
    lines = partial_lines(t)
    return f"; partial (fewer samples than the split): {'; '.join(lines)}" if lines else ""


def to_markdown(summary: Sequence[GroupSummary], *, preamble: str = "") -> str:
    """Markdown: an optional ``preamble``, then each table with a heading and caption."""
    parts = [preamble.rstrip() + "\n"] if preamble else []
    for t in build_tables(summary):
        heads = _headers(t)
        lines = [f"### {t.title}", "", f"*{_caption(t)}*", "",
                 "| Method | " + " | ".join(heads) + " |", "|---|" + "---:|" * len(heads)]
        sep = False
        for label, ref, row in _cells(t):
            if ref and not sep and any(not r for _, r, _ in t.lines):
                lines.append("| *references* |" + " |" * len(heads))
            sep = sep or ref
            lines.append(f"| {label} | " + " | ".join(f"**{x}**" if b else x for x, b in row) + " |")
        parts.append("\n".join(lines) + "\n")
    return "\n".join(parts)


def _tex_escape(s: str) -> str:
    for a, b in (("\\", "\\textbackslash{}"), ("&", "\\&"), ("%", "\\%"), ("_", "\\_"), ("#", "\\#"), ("$", "\\$"),
                 ("–", "--"), ("é", "\\'e")):
        s = s.replace(a, b)
    return s


def to_latex(summary: Sequence[GroupSummary]) -> str:
    """LaTeX tables (booktabs), one ``table`` each."""
    parts = []
    for t in build_tables(summary):
        heads = _headers(t, tex=True)
        lines = ["\\begin{table}[t]", "\\centering", f"\\caption{{{_tex_escape(t.title + '. ' + _caption(t))}}}",
                 "\\begin{tabular}{l" + "r" * len(heads) + "}", "\\toprule",
                 "Method & " + " & ".join(heads) + " \\\\", "\\midrule"]
        sep = False
        for label, ref, row in _cells(t):
            if ref and not sep and any(not r for _, r, _ in t.lines):
                lines.append("\\midrule")
            sep = sep or ref
            cells = [f"\\textbf{{{_tex_escape(x)}}}" if b else _tex_escape(x) for x, b in row]
            lines.append(f"{_tex_escape(label)} & " + " & ".join(cells) + " \\\\")
        lines += ["\\bottomrule", "\\end{tabular}", "\\end{table}"]
        parts.append("\n".join(lines) + "\n")
    return "\n".join(parts)


def to_html(summary: Sequence[GroupSummary], *, scale_csv: str | Path | None = None) -> str:
    """The static HTML page: :func:`callibench.viz.leaderboard_html.render_page`."""
    from .viz.leaderboard_html import render_page

    return render_page(summary, scale_csv=scale_csv)


def to_csv(summary: Sequence[GroupSummary]) -> str:
    """Long-format CSV: one line per (line, value) with mean, interval and counts."""
    import csv

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["dataset", "split", "synthetic", "method", "method_version", "protocol", "protocol_version",
                "calibration", "arm", "control_rate_hz", "is_reference", "n", "n_expected", "n_failed", "metric",
                "mean", "ci_low", "ci_high", "n_valid"])
    for g in sorted(summary, key=lambda g: (g.dataset, g.split) + g.line_key):
        for m, st in sorted(g.stats.items()):
            w.writerow([g.dataset, g.split, int(g.synthetic), g.method, g.method_version, g.protocol,
                        g.protocol_version, g.calibration or "", g.arm or "",
                        "" if g.control_rate_hz is None else f"{g.control_rate_hz:g}", int(g.is_reference),
                        g.n, g.n_expected, g.n_failed, m, f"{st.mean:.6g}", f"{st.low:.6g}", f"{st.high:.6g}", st.n])
    return buf.getvalue()


FORMATS = {"md": to_markdown, "tex": to_latex, "html": to_html, "csv": to_csv}


def render_tables(summary: Sequence[GroupSummary], fmt: str, **kw: Any) -> str:
    """The tables in format ``fmt`` ("md", "tex", "html" or "csv"); ``kw`` goes to :func:`to_markdown` or :func:`to_html`."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; have {', '.join(FORMATS)}")
    return FORMATS[fmt](summary, **kw) if fmt in ("md", "html") else FORMATS[fmt](summary)


def markdown_preamble(files: Sequence[Path], n_rows: int, base: Path | None = None) -> str:
    """The heading of ``leaderboard/README.md``: where the rows come from and how to rebuild."""
    names = [p.relative_to(base).as_posix() if base is not None and p.is_relative_to(base) else p.name for p in files]
    return ("# callibench leaderboard\n\n"
            f"Built by `callibench leaderboard` from {n_rows} stored result rows in {len(files)} files "
            "(never by rerunning a method). The commands that made the committed rows are in "
            "[COMMANDS.md](COMMANDS.md) (`bash leaderboard/make.sh --rerun`, `bash leaderboard/synth.sh ROOT`); "
            "the tables alone are rebuilt with `bash leaderboard/make.sh`. Every method line paired against the "
            "reference on the same samples: [comparisons.md](comparisons.md).\n\n"
            + "".join(f"- `{n}`\n" for n in names))


def write_all(summary: Sequence[GroupSummary], out_dir: str | Path, *, preamble: str = "",
              scale_csv: str | Path | None = None) -> list[Path]:
    """Write README.md (Markdown), leaderboard.tex, index.html and leaderboard.csv into ``out_dir``;
    the page shows the scale cards of ``scale_csv`` (``callibench leaderboard --scale``) where given."""
    from .atomic import atomic_write_text

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for fmt, name in FILES.items():
        kw = {"md": {"preamble": preamble}, "html": {"scale_csv": scale_csv}}.get(fmt, {})
        atomic_write_text(out_dir / name, render_tables(summary, fmt, **kw))
        paths.append(out_dir / name)
    return paths


def plot_bars(summary: Sequence[GroupSummary], metric: str, path: str | Path) -> None:
    """Bar plot of ``metric`` with 95% intervals: one panel per (dataset, split), one bar per line.

    References are drawn hatched. Written with matplotlib's Agg backend to ``path``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .metrics import get_metric

    spec = get_metric(metric)
    by: dict[tuple[str, str], list[GroupSummary]] = {}
    for g in summary:
        if metric in g.stats:
            by.setdefault((g.dataset, g.split), []).append(g)
    if not by:
        warnings.warn(f"no values of {metric!r} to plot", stacklevel=2)
    fig, axes = plt.subplots(1, max(1, len(by)), figsize=(3.2 * max(1, len(by)) + 1, 3.2), squeeze=False)
    for ax, ((ds, sp), gs) in zip(axes[0], sorted(by.items())):
        gs = _sort_lines(gs)
        m = np.array([g.stats[metric].mean for g in gs])
        err = np.array([[g.stats[metric].mean - g.stats[metric].low for g in gs],
                        [g.stats[metric].high - g.stats[metric].mean for g in gs]])
        bars = ax.bar(range(len(gs)), m, yerr=err, capsize=3, color=["#bbbbbb" if g.is_reference else "#4c72b0" for g in gs])
        for b, g in zip(bars, gs):
            if g.is_reference:
                b.set_hatch("//")
        ax.set_xticks(range(len(gs)), [g.label for g in gs], rotation=30, ha="right", fontsize=8)
        syn = next((g.dataset for g in gs if g.synthetic), None)
        ax.set_title(f"{_synthetic_name(syn) + ' (synthetic) ' if syn else ''}{sp}", fontsize=9)
        ax.set_ylabel(f"{metric}{' (' + spec.unit + ')' if spec.unit else ''} {'↑' if spec.higher_is_better else '↓'}")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, metadata={"Software": None} if str(path).endswith(".png") else None)
    plt.close(fig)
