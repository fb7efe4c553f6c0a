"""The one timing loop of the benchmarks here: best wall seconds of a call, after untimed warm-ups.

Imported by the scripts beside it (``python benchmarks/<name>.py`` puts this folder on sys.path).
"""
from __future__ import annotations

import time
from typing import Callable


def best_seconds(fn: Callable[[], object], repeat: int, *, warmup: int = 0) -> float:
    """Run ``fn`` ``warmup`` times untimed, then ``repeat`` times; the fastest of those, in s."""
    for _ in range(warmup):
        fn()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best
