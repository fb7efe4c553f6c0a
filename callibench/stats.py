"""The one bootstrap of the package: leaderboard cells, run summaries, ``compare``, scale
cards and the metric accumulators (:mod:`callibench.metrics.accumulate`) all take their
intervals from :func:`bootstrap_ci`, so the same values give the same interval everywhere.

Kept apart from the leaderboard so that :mod:`callibench.metrics` can use it without
importing the evaluation and table code.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["bootstrap_ci", "paired_differences"]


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


def paired_differences(a: Sequence[float], b: Sequence[float], *, n_boot: int = 10_000, seed: int = 0) -> dict:
    """Paired summary of ``b - a`` over the same samples: both means, the mean difference with
    its percentile-bootstrap 95% interval (``n_boot`` resamples of the per-sample differences,
    ``numpy.random.default_rng(seed)``), and wins / ties / losses of ``b`` over ``a`` (a tie is
    |difference| <= 1e-9). For the methods' own held-out checks; ``callibench compare`` is the
    command for result files.
    """
    d = np.asarray(b, float) - np.asarray(a, float)
    if d.size == 0:
        raise ValueError("paired_differences needs at least one pair")
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, len(d), size=(n_boot, len(d)))].mean(axis=1)
    return {"n": int(len(d)), "mean_a": float(np.mean(a)), "mean_b": float(np.mean(b)), "mean_diff": float(d.mean()),
            "ci95": [float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))],
            "wins": int((d > 1e-9).sum()), "ties": int((np.abs(d) <= 1e-9).sum()), "losses": int((d < -1e-9).sum())}
