"""Paired comparison of two result runs: is line A better than line B on the same samples?

A leaderboard shows each line's mean with its own interval; two lines whose intervals
overlap can still differ reliably when the difference is consistent sample by sample. This
module pairs the rows of two runs by ``sample_id`` and reports, per metric:

* the means of A and B over the samples where both have a finite value,
* the mean paired difference ``A - B`` with a seeded percentile-bootstrap 95% interval
  (samples are resampled as pairs),
* wins / ties / losses of A, counted in the metric's better direction,
* the two-sided Wilcoxon signed-rank p-value (:func:`scipy.stats.wilcoxon`),
* a verdict: "A better", "B better" (the bootstrap interval excludes 0 on that side), or
  "no clear difference".

Nothing is dropped silently: samples failed in either run, samples present in only one
run, and samples where a metric has no value in one run are counted in the report.

Both runs must be on the same dataset, split and dataset content hash, and score with the
same metric versions; otherwise :class:`ValueError` names the field that differs.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any, Sequence

import numpy as np

from .eval.results import is_finite_number, line_key, shared_value
from .leaderboard import METRIC_TITLES, bootstrap_ci

__all__ = ["MetricComparison", "Comparison", "paired_bootstrap_ci", "compare_rows", "to_markdown", "plot_pairs"]

# Row fields both runs must share for a paired comparison to mean anything.
SAME_FIELDS = ("dataset", "split", "dataset_hash", "metric_versions", "synthetic")
# Float difference under which two per-sample values count as a tie.
TIE_TOL = 1e-12


def paired_bootstrap_ci(a: Sequence[float], b: Sequence[float], *, n_boot: int = 2000, seed: int = 0,
                        level: float = 0.95) -> tuple[float, float, float]:
    """Mean of ``a - b`` and its percentile-bootstrap interval, resampling (a_i, b_i) as pairs.

    Args:
        a, b: per-sample values of the same n samples in the same order, n >= 1.
        n_boot: resamples, drawn by ``numpy.random.default_rng(seed)``.
        level: interval coverage in (0, 1).

    Returns:
        (mean difference, low, high); a single pair gives (d, d, d).

    Raises:
        ValueError: when the lengths differ or n == 0.
    """
    if np.shape(a) != np.shape(b):
        raise ValueError(f"paired values need equal lengths, got {len(a)} and {len(b)}")
    if len(a) == 0:
        raise ValueError("paired_bootstrap_ci needs at least one pair")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    # Resampling the pairs and averaging their differences is the bootstrap of the differences.
    return bootstrap_ci(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64), n_boot=n_boot, seed=seed,
                        level=level)


@dataclass
class MetricComparison:
    """One metric of a paired comparison. Differences are ``A - B`` in the metric's unit."""

    metric: str
    higher_is_better: bool
    n_pairs: int
    n_missing_a: int
    n_missing_b: int
    mean_a: float | None
    mean_b: float | None
    diff: float | None
    diff_low: float | None
    diff_high: float | None
    wins_a: int
    ties: int
    wins_b: int
    wilcoxon_p: float | None
    verdict: str


@dataclass
class Comparison:
    """A paired comparison of run A against run B on one (dataset, split)."""

    label_a: str
    label_b: str
    dataset: str
    split: str
    synthetic: bool
    n_a: int
    n_b: int
    n_common: int
    only_a: int
    only_b: int
    failed_a: int
    failed_b: int
    level: float
    metrics: list[MetricComparison] = field(default_factory=list)

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1, sort_keys=True)


def _label(rows: Sequence[dict[str, Any]]) -> str:
    r = rows[0]
    cal = r.get("calibration")
    cal_s = f" ({cal})" if cal and r.get("protocol") in ("s", "robot") and r.get("output_kind") == "centerline" else ""
    return f"{r.get('method')}/{r.get('protocol')}{cal_s}"


def _index(rows: Sequence[dict[str, Any]], name: str) -> dict[str, dict[str, Any]]:
    if not rows:
        raise ValueError(f"run {name} has no rows")
    out: dict[str, dict[str, Any]] = {}
    for r in rows:
        sid = r.get("sample_id")
        if sid in out:
            raise ValueError(f"run {name}: sample {sid!r} appears twice; merge shards with check-results first")
        out[sid] = r
    return out


def _wilcoxon(d: np.ndarray) -> float | None:
    from scipy.stats import wilcoxon

    if d.size == 0 or not np.any(np.abs(d) > TIE_TOL):
        return None  # all ties: the test is undefined
    return float(wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)


def compare_rows(rows_a: Sequence[dict[str, Any]], rows_b: Sequence[dict[str, Any]], *,
                 metrics: Sequence[str] | None = None, n_boot: int = 2000, seed: int = 0,
                 level: float = 0.95) -> Comparison:
    """Pair two runs' rows by sample id and compare every shared metric (see module docstring).

    Args:
        rows_a, rows_b: result rows (``evaluate``/``replay`` JSONL rows) of the two runs; each
            run must hold one row per sample (shards merged).
        metrics: metric names to compare (default: every registered metric with a value in
            both runs, in registry order).
        n_boot, seed, level: the paired bootstrap (see :func:`paired_bootstrap_ci`).

    Raises:
        ValueError: a run is empty or holds a sample twice, the runs are on different data
            (the differing field is named), or a requested metric is unknown.
    """
    from .metrics.registry import METRICS, get_metric

    ia, ib = _index(rows_a, "A"), _index(rows_b, "B")
    for key in SAME_FIELDS:
        va, vb = shared_value(rows_a, key, "run A"), shared_value(rows_b, key, "run B")
        if json.dumps(va, sort_keys=True) != json.dumps(vb, sort_keys=True):
            raise ValueError(f"runs are not comparable: {key!r} is {va!r} in A and {vb!r} in B")
    common = sorted(set(ia) & set(ib))
    names = list(metrics) if metrics else [
        m for m in METRICS if any(is_finite_number((ia[s].get("metrics") or {}).get(m)) and
                                  is_finite_number((ib[s].get("metrics") or {}).get(m)) for s in common)]
    out = Comparison(label_a=_label(rows_a), label_b=_label(rows_b), dataset=rows_a[0].get("dataset"),
                     split=rows_a[0].get("split"), synthetic=bool(rows_a[0].get("synthetic")),
                     n_a=len(ia), n_b=len(ib), n_common=len(common), only_a=len(set(ia) - set(ib)),
                     only_b=len(set(ib) - set(ia)), failed_a=sum(bool(r.get("failure")) for r in rows_a),
                     failed_b=sum(bool(r.get("failure")) for r in rows_b), level=level)
    for m in names:
        spec = get_metric(m)
        va = [(ia[s].get("metrics") or {}).get(m) for s in common]
        vb = [(ib[s].get("metrics") or {}).get(m) for s in common]
        ok = [i for i in range(len(common)) if is_finite_number(va[i]) and is_finite_number(vb[i])]
        a = np.array([va[i] for i in ok], dtype=np.float64)
        b = np.array([vb[i] for i in ok], dtype=np.float64)
        miss_a = sum(not is_finite_number(v) for v in va)
        miss_b = sum(not is_finite_number(v) for v in vb)
        if not ok:
            out.metrics.append(MetricComparison(m, spec.higher_is_better, 0, miss_a, miss_b, None, None, None, None,
                                                None, 0, 0, 0, None, "no pairs"))
            continue
        diff, lo, hi = paired_bootstrap_ci(a, b, n_boot=n_boot, seed=seed, level=level)
        signed = (a - b) if spec.higher_is_better else (b - a)  # > 0: A better on that sample
        wins_a = int(np.sum(signed > TIE_TOL))
        wins_b = int(np.sum(signed < -TIE_TOL))
        better_lo, better_hi = (lo, hi) if spec.higher_is_better else (-hi, -lo)
        if better_lo > 0:
            verdict = "A better"
        elif better_hi < 0:
            verdict = "B better"
        else:
            verdict = "no clear difference"
        out.metrics.append(MetricComparison(
            m, spec.higher_is_better, len(ok), miss_a, miss_b, float(a.mean()), float(b.mean()), diff, lo, hi,
            wins_a, len(ok) - wins_a - wins_b, wins_b, _wilcoxon(a - b), verdict))
    return out


def _f(v: float | None, d: int = 4) -> str:
    return "—" if v is None else f"{v:.{d}f}"


def to_markdown(c: Comparison) -> str:
    """The comparison as a Markdown table with a header naming the runs and the counts."""
    data = f"{c.dataset}" + (" (synthetic)" if c.synthetic else "")
    pct = int(round(c.level * 100))
    lines = [
        f"Paired comparison on {data}, split {c.split}: A = {c.label_a}, B = {c.label_b}",
        f"samples: A {c.n_a}, B {c.n_b}, paired {c.n_common}; only in A {c.only_a}, only in B {c.only_b}; "
        f"failed: A {c.failed_a}, B {c.failed_b}",
        "",
        f"| metric | n | A | B | A − B [{pct}% CI] | A wins / ties / B wins | Wilcoxon p | verdict |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m in c.metrics:
        arrow = "↑" if m.higher_is_better else "↓"
        miss = f" (no value: A {m.n_missing_a}, B {m.n_missing_b})" if (m.n_missing_a or m.n_missing_b) else ""
        ci = "—" if m.diff is None else f"{m.diff:+.4f} [{m.diff_low:+.4f}, {m.diff_high:+.4f}]"
        p = "—" if m.wilcoxon_p is None else f"{m.wilcoxon_p:.3g}"
        lines.append(f"| {m.metric} {arrow} | {m.n_pairs}{miss} | {_f(m.mean_a)} | {_f(m.mean_b)} | {ci} | "
                     f"{m.wins_a} / {m.ties} / {m.wins_b} | {p} | {m.verdict} |")
    return "\n".join(lines) + "\n"


def plot_pairs(rows_a: Sequence[dict[str, Any]], rows_b: Sequence[dict[str, Any]], c: Comparison,
               path: str, *, metrics: Sequence[str] | None = None) -> None:
    """One scatter panel per metric, A against B per sample, with the diagonal (PNG/PDF/SVG).

    Points above the diagonal are samples where A has the larger value. The title says
    "synthetic" when the data is.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .atomic import atomic_write

    ia, ib = _index(rows_a, "A"), _index(rows_b, "B")
    names = list(metrics) if metrics else [m.metric for m in c.metrics if m.n_pairs]
    if not names:
        raise ValueError("nothing to plot: no metric has pairs")
    ncol = min(4, len(names))
    nrow = -(-len(names) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.3 * ncol, 3.3 * nrow), squeeze=False)
    for ax in axes.flat[len(names):]:
        ax.set_visible(False)
    common = sorted(set(ia) & set(ib))
    for ax, m in zip(axes.flat, names):
        pts = [((ia[s].get("metrics") or {}).get(m), (ib[s].get("metrics") or {}).get(m)) for s in common]
        pts = [(x, y) for x, y in pts if is_finite_number(x) and is_finite_number(y)]
        xs, ys = np.array([p[1] for p in pts]), np.array([p[0] for p in pts])
        ax.scatter(xs, ys, s=10, alpha=0.7)
        lo, hi = float(min(xs.min(), ys.min())), float(max(xs.max(), ys.max()))
        pad = 0.02 * (hi - lo or 1.0)
        ax.plot([lo - pad, hi + pad], [lo - pad, hi + pad], color="0.5", lw=0.8)
        ax.set_xlabel(f"B: {c.label_b}")
        ax.set_ylabel(f"A: {c.label_a}")
        ax.set_title(m, fontsize=10)
    syn = " — synthetic data" if c.synthetic else ""
    fig.suptitle(f"{c.dataset} / {c.split}{syn}", fontsize=10)
    fig.tight_layout()
    fmt = str(path).rsplit(".", 1)[-1].lower()
    if fmt not in ("png", "pdf", "svg"):
        raise ValueError(f"{path}: plot format must be .png, .pdf or .svg")
    with atomic_write(path, "wb") as fh:
        fig.savefig(fh, format=fmt, dpi=110, metadata={"Software": None} if fmt == "png" else None)
    plt.close(fig)


#: Image metrics compared against the reference in the leaderboard's comparison page.
REFERENCE_METRICS = ("iou", "cldice", "psnr", "enc")


def _family(protocol: Any) -> str:
    p = str(protocol)
    return "forward" if p.startswith("forward") else ("robot" if p == "robot" else "ink")


def reference_comparisons(rows: Sequence[dict[str, Any]], *, n_boot: int = 2000, seed: int = 0,
                          metrics: Sequence[str] = REFERENCE_METRICS) -> str:
    """Markdown: every method line paired against every reference line of the same
    (dataset, split) and family (ink lines /m and /s against reference /s lines; robot lines
    against reference robot lines). Each cell is the mean difference method − reference with
    its paired bootstrap 95% interval, marked ▲ (method better), ▼ (reference better) or
    ≈ (the interval contains 0) in the metric's direction. Forward-model rows are skipped.
    Deterministic: the same rows give the same bytes. Empty string when nothing pairs.
    """
    from .metrics.registry import get_metric

    by: dict[tuple, dict[tuple, list[dict[str, Any]]]] = {}
    for r in rows:
        if _family(r.get("protocol")) == "forward":
            continue
        by.setdefault((r.get("dataset"), r.get("split")), {}).setdefault(line_key(r), []).append(r)
    out: list[str] = []
    for (ds, split), lines in sorted(by.items(), key=lambda kv: (str(kv[0][0]), str(kv[0][1]))):
        refs = [k for k, v in lines.items() if v[0].get("is_reference")]
        meths = [k for k, v in lines.items() if not v[0].get("is_reference")]
        table: list[str] = []
        for rk in sorted(refs, key=str):
            for mk in sorted(meths, key=str):
                ra, rb = lines[mk], lines[rk]
                if _family(ra[0].get("protocol")) != _family(rb[0].get("protocol")):
                    continue
                if _family(ra[0].get("protocol")) == "ink" and rb[0].get("protocol") != "s":
                    continue
                c = compare_rows(ra, rb, metrics=[m for m in metrics if m in (ra[0].get("metric_versions") or {})],
                                 n_boot=n_boot, seed=seed)
                cells = []
                for m in c.metrics:
                    if m.diff is None:
                        cells.append("—")
                        continue
                    mark = {"A better": "▲", "B better": "▼"}.get(m.verdict, "≈")
                    cells.append(f"{m.diff:+.4f} [{m.diff_low:+.4f}, {m.diff_high:+.4f}] {mark}")
                names = [m.metric for m in c.metrics]
                if not table:
                    arrows = [f"{METRIC_TITLES.get(n, n)}{' (' + get_metric(n).unit + ')' if get_metric(n).unit else ''} "
                              f"{'↑' if get_metric(n).higher_is_better else '↓'}" for n in names]
                    table += ["| line | reference | pairs (failed: line, ref) | " + " | ".join(f"Δ {a}" for a in arrows) + " |",
                              "|---|---|---|" + "---|" * len(names)]
                table.append(f"| {c.label_a} | {c.label_b} | {c.n_common} ({c.failed_a}, {c.failed_b}) | "
                             + " | ".join(cells) + " |")
        if table:
            syn = " (synthetic)" if lines[next(iter(lines))][0].get("synthetic") else ""
            out += [f"### {ds}{syn}, split {split}", ""] + table + [""]
    if not out:
        return ""
    head = ["# Paired comparisons against the references", "",
            "Each cell: mean per-sample difference line − reference over the samples both scored, with a "
            f"paired percentile-bootstrap 95% interval ({n_boot} resamples, seed {seed}); ▲ the line is better, "
            "▼ the reference is better, ≈ the interval contains 0 (no clear difference). Made by "
            "`callibench leaderboard --write`; one pair in detail: `callibench compare A.jsonl B.jsonl`.", ""]
    return "\n".join(head + out)
