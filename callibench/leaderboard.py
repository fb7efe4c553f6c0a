"""Result rows -> leaderboard tables (Markdown, LaTeX, HTML, CSV) and a bar plot.

Tables are built from stored rows only, never by rerunning a method. One table per
(dataset, split); one line per (method, protocol, calibration); one column per metric
that has a value in that table, with its direction (↑ higher is better, ↓ lower).
Each cell is the mean over the samples where the metric applies with a seeded
percentile-bootstrap 95% interval of the mean; ``n`` counts every sample, ``failed``
the rows whose prediction or render failed (a failed sample has no metric values: it is
counted, never dropped silently). References (``oracle``) are set apart below the methods
and never bolded; the best method value per column is bold. Synthetic data is labelled
"CalliTraj-synth (synthetic)" in the caption.

Output is deterministic: the same rows give the same bytes.
"""

from __future__ import annotations

import html
import io
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

__all__ = [
    "GroupSummary",
    "MetricStat",
    "bootstrap_ci",
    "load_result_rows",
    "summarize",
    "render_tables",
    "to_markdown",
    "to_latex",
    "to_html",
    "to_csv",
    "plot_bars",
]

GROUP_KEY = ("dataset", "split", "method", "protocol", "calibration")


def bootstrap_ci(values: Sequence[float], *, n_boot: int = 2000, seed: int = 0, level: float = 0.95) -> tuple[float, float, float]:
    """Mean of ``values`` and its percentile-bootstrap interval at ``level``.

    ``n_boot`` resamples of size n with replacement drawn by ``numpy.random.default_rng(seed)``.
    Returns (mean, low, high); a single value gives (v, v, v). Raises ValueError when empty.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        raise ValueError("bootstrap_ci needs at least one value")
    mean = float(v.mean())
    if v.size == 1:
        return mean, mean, mean
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, size=(n_boot, v.size))].mean(axis=1)
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [a, 1.0 - a])
    # The percentile interval of a mean always brackets it up to float rounding; clamp that.
    return mean, float(min(lo, mean)), float(max(hi, mean))


@dataclass(frozen=True)
class MetricStat:
    """Mean, 95% interval and number of samples with a value, of one metric in one group."""

    mean: float
    low: float
    high: float
    n: int


@dataclass
class GroupSummary:
    """One leaderboard line: a (dataset, split, method, protocol, calibration) group."""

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
    stats: dict[str, MetricStat] = field(default_factory=dict)

    @property
    def label(self) -> str:
        cal = f" ({self.calibration})" if self.calibration and self.calibration != "sim" else ""
        return f"{self.method}/{self.protocol}{cal}"


def load_result_rows(paths: Iterable[str | Path]) -> list[dict[str, Any]]:
    """Rows of every JSONL file (each file once; a truncated last line is dropped with a warning)."""
    from .evaluate import read_rows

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


def _one(rows: list[dict[str, Any]], key: str, where: str) -> Any:
    vals = {repr(r.get(key)) for r in rows}
    if len(vals) > 1:
        raise ValueError(f"{where}: rows disagree on {key} ({', '.join(sorted(vals))}); they are not comparable")
    return rows[0].get(key)


def summarize(rows: Sequence[dict[str, Any]], *, n_boot: int = 2000, seed: int = 0) -> list[GroupSummary]:
    """Group rows and compute every metric's mean and bootstrap 95% interval.

    Raises ValueError for a sample present twice in one group, or for rows of one group that
    differ in method version, protocol version or settings, metric versions or dataset hash.
    """
    from .metrics import METRICS

    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r.get(k) for k in GROUP_KEY), []).append(r)
    out = []
    for key in sorted(groups, key=lambda k: tuple("" if x is None else str(x) for x in k)):
        g = groups[key]
        where = "/".join(str(k) for k in key if k is not None)
        ids = [r["sample_id"] for r in g]
        if len(set(ids)) != len(ids):
            dup = next(s for s in ids if ids.count(s) > 1)
            raise ValueError(f"{where}: sample {dup!r} appears more than once; merge shards of one run only once")
        for k in ("method_version", "protocol_version", "protocol_hash", "metric_versions", "dataset_hash", "seed"):
            _one(g, k, where)
        gs = GroupSummary(
            dataset=str(key[0]), split=str(key[1]), method=str(key[2]), protocol=str(key[3]), calibration=key[4],
            is_reference=bool(_one(g, "is_reference", where)), synthetic=bool(_one(g, "synthetic", where)),
            method_version=str(g[0].get("method_version")), protocol_version=str(g[0].get("protocol_version")),
            n=len(g), n_failed=sum(1 for r in g if r.get("failure")),
        )
        for name in METRICS:
            vals = [r["metrics"][name] for r in g if r.get("metrics", {}).get(name) is not None]
            if vals:
                m, lo, hi = bootstrap_ci(vals, n_boot=n_boot, seed=seed)
                gs.stats[name] = MetricStat(m, lo, hi, len(vals))
        out.append(gs)
    return out


# --------------------------------------------------------------------------- layout


def _tables(summary: Sequence[GroupSummary]) -> list[tuple[str, str, bool, list[GroupSummary], list[str]]]:
    """(dataset, split, synthetic, lines with methods first then references, metric names)."""
    from .metrics import METRICS

    by: dict[tuple[str, str], list[GroupSummary]] = {}
    for g in summary:
        by.setdefault((g.dataset, g.split), []).append(g)
    out = []
    for (ds, sp), gs in sorted(by.items()):
        gs = sorted(gs, key=lambda g: (g.is_reference, g.method, g.protocol, g.calibration or ""))
        metrics = [m for m in METRICS if any(m in g.stats for g in gs)]
        out.append((ds, sp, any(g.synthetic for g in gs), gs, metrics))
    return out


def _caption(ds: str, sp: str, synthetic: bool) -> str:
    data = f"CalliTraj-synth (synthetic; dataset {ds})" if synthetic else ds
    return (f"{data}, split {sp}: mean over samples [bootstrap 95% interval]; "
            "n samples, failed samples have no metric values; references set apart")


def _digits(name: str) -> int:
    from .metrics import METRICS

    return 2 if METRICS[name].unit else 4


def _best(gs: list[GroupSummary], name: str) -> float | None:
    from .metrics import METRICS

    vals = [g.stats[name].mean for g in gs if not g.is_reference and name in g.stats]
    if not vals:
        return None
    return max(vals) if METRICS[name].higher_is_better else min(vals)


def _header(name: str, tex: bool = False) -> str:
    from .metrics import METRICS

    s = METRICS[name]
    arrow = ("$\\uparrow$" if s.higher_is_better else "$\\downarrow$") if tex else ("↑" if s.higher_is_better else "↓")
    unit = f" ({s.unit})" if s.unit else ""
    name = name.replace("_", "\\_") if tex else name
    return f"{name}{unit} {arrow}"


def _cell(g: GroupSummary, name: str, best: float | None) -> tuple[str, bool]:
    st = g.stats.get(name)
    if st is None:
        return "–", False
    d = _digits(name)
    text = f"{st.mean:.{d}f} [{st.low:.{d}f}, {st.high:.{d}f}]"
    return text, (best is not None and not g.is_reference and f"{st.mean:.{d}f}" == f"{best:.{d}f}")


def _name(g: GroupSummary) -> str:
    return g.label + (" (reference)" if g.is_reference else "")


def to_markdown(summary: Sequence[GroupSummary]) -> str:
    """Markdown tables, one per (dataset, split)."""
    parts = []
    for ds, sp, syn, gs, metrics in _tables(summary):
        lines = [f"**{_caption(ds, sp, syn)}**", "",
                 "| Method | n | failed | " + " | ".join(_header(m) for m in metrics) + " |",
                 "|---|---:|---:|" + "---:|" * len(metrics)]
        best = {m: _best(gs, m) for m in metrics}
        sep_done = False
        for g in gs:
            if g.is_reference and not sep_done and any(not x.is_reference for x in gs):
                lines.append("| *references* | | |" + " |" * len(metrics))
            sep_done = sep_done or g.is_reference
            cells = []
            for m in metrics:
                t, b = _cell(g, m, best[m])
                cells.append(f"**{t}**" if b else t)
            lines.append(f"| {_name(g)} | {g.n} | {g.n_failed} | " + " | ".join(cells) + " |")
        parts.append("\n".join(lines) + "\n")
    return "\n".join(parts)


def _tex_escape(s: str) -> str:
    for a, b in (("\\", "\\textbackslash{}"), ("&", "\\&"), ("%", "\\%"), ("_", "\\_"), ("#", "\\#"), ("$", "\\$")):
        s = s.replace(a, b)
    return s


def to_latex(summary: Sequence[GroupSummary]) -> str:
    """LaTeX tables (booktabs), one ``table`` per (dataset, split)."""
    parts = []
    for ds, sp, syn, gs, metrics in _tables(summary):
        best = {m: _best(gs, m) for m in metrics}
        lines = ["\\begin{table}[t]", "\\centering", f"\\caption{{{_tex_escape(_caption(ds, sp, syn))}}}",
                 "\\begin{tabular}{l" + "r" * (2 + len(metrics)) + "}", "\\toprule",
                 "Method & n & failed & " + " & ".join(_header(m, tex=True) for m in metrics) + " \\\\", "\\midrule"]
        sep_done = False
        for g in gs:
            if g.is_reference and not sep_done and any(not x.is_reference for x in gs):
                lines.append("\\midrule")
            sep_done = sep_done or g.is_reference
            cells = []
            for m in metrics:
                t, b = _cell(g, m, best[m])
                t = "--" if t == "–" else t
                cells.append(f"\\textbf{{{t}}}" if b else t)
            lines.append(f"{_tex_escape(_name(g))} & {g.n} & {g.n_failed} & " + " & ".join(cells) + " \\\\")
        lines += ["\\bottomrule", "\\end{tabular}", "\\end{table}"]
        parts.append("\n".join(lines) + "\n")
    return "\n".join(parts)


def to_html(summary: Sequence[GroupSummary]) -> str:
    """A static HTML page with one table per (dataset, split)."""
    out = ["<!DOCTYPE html>", "<html><head><meta charset=\"utf-8\"><title>callibench leaderboard</title>",
           "<style>table{border-collapse:collapse;margin:1em 0}td,th{padding:2px 8px;border-bottom:1px solid #ccc;"
           "text-align:right}td:first-child,th:first-child{text-align:left}tr.ref td{color:#555;font-style:italic}"
           "tr.sep td{border-top:2px solid #000}caption{text-align:left;font-weight:bold}</style></head><body>",
           "<h1>callibench leaderboard</h1>"]
    for ds, sp, syn, gs, metrics in _tables(summary):
        best = {m: _best(gs, m) for m in metrics}
        out.append(f"<table><caption>{html.escape(_caption(ds, sp, syn))}</caption>")
        out.append("<tr><th>Method</th><th>n</th><th>failed</th>" + "".join(f"<th>{html.escape(_header(m))}</th>" for m in metrics) + "</tr>")
        sep_done = False
        for g in gs:
            cls = []
            if g.is_reference:
                cls.append("ref")
                if not sep_done and any(not x.is_reference for x in gs):
                    cls.append("sep")
                sep_done = True
            cells = []
            for m in metrics:
                t, b = _cell(g, m, best[m])
                cells.append(f"<td><b>{html.escape(t)}</b></td>" if b else f"<td>{html.escape(t)}</td>")
            attr = f" class=\"{' '.join(cls)}\"" if cls else ""
            out.append(f"<tr{attr}><td>{html.escape(_name(g))}</td><td>{g.n}</td><td>{g.n_failed}</td>{''.join(cells)}</tr>")
        out.append("</table>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def to_csv(summary: Sequence[GroupSummary]) -> str:
    """Long-format CSV: one line per (group, metric) with mean, interval and counts."""
    import csv

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["dataset", "split", "synthetic", "method", "method_version", "protocol", "protocol_version",
                "calibration", "is_reference", "n", "n_failed", "metric", "mean", "ci_low", "ci_high", "n_valid"])
    for _, _, _, gs, metrics in _tables(summary):
        for g in gs:
            for m in metrics:
                st = g.stats.get(m)
                vals = [f"{st.mean:.6g}", f"{st.low:.6g}", f"{st.high:.6g}", st.n] if st else ["", "", "", 0]
                w.writerow([g.dataset, g.split, int(g.synthetic), g.method, g.method_version, g.protocol,
                            g.protocol_version, g.calibration or "", int(g.is_reference), g.n, g.n_failed, m, *vals])
    return buf.getvalue()


FORMATS = {"md": to_markdown, "tex": to_latex, "html": to_html, "csv": to_csv}


def render_tables(summary: Sequence[GroupSummary], fmt: str) -> str:
    """The tables in format ``fmt`` ("md", "tex", "html" or "csv")."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; have {', '.join(FORMATS)}")
    return FORMATS[fmt](summary)


def plot_bars(summary: Sequence[GroupSummary], metric: str, path: str | Path) -> None:
    """Bar plot of ``metric`` with 95% intervals: one panel per (dataset, split), one bar per line.

    References are drawn hatched. Written with matplotlib's Agg backend to ``path``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .metrics import get_metric

    spec = get_metric(metric)
    tables = [t for t in _tables(summary) if metric in t[4]]
    if not tables:
        warnings.warn(f"no values of {metric!r} to plot", stacklevel=2)
        tables = []
    fig, axes = plt.subplots(1, max(1, len(tables)), figsize=(3.2 * max(1, len(tables)) + 1, 3.2), squeeze=False)
    for ax, (ds, sp, syn, gs, _) in zip(axes[0], tables):
        gs = [g for g in gs if metric in g.stats]
        m = np.array([g.stats[metric].mean for g in gs])
        err = np.array([[g.stats[metric].mean - g.stats[metric].low for g in gs],
                        [g.stats[metric].high - g.stats[metric].mean for g in gs]])
        bars = ax.bar(range(len(gs)), m, yerr=err, capsize=3, color=["#bbbbbb" if g.is_reference else "#4c72b0" for g in gs])
        for b, g in zip(bars, gs):
            if g.is_reference:
                b.set_hatch("//")
        ax.set_xticks(range(len(gs)), [g.label for g in gs], rotation=30, ha="right", fontsize=8)
        ax.set_title(f"{'CalliTraj-synth ' if syn else ''}{sp}", fontsize=9)
        ax.set_ylabel(f"{metric}{' (' + spec.unit + ')' if spec.unit else ''} {'↑' if spec.higher_is_better else '↓'}")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, metadata={"Software": None} if str(path).endswith(".png") else None)
    plt.close(fig)
