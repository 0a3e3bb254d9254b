"""Timing shared by the benchmarks: a median over repeats after a warm-up, and side-by-side pairs.

Absolute times drift on a shared machine, so comparisons are made from samples taken in the
same run, interleaved (A, B, A, B, ...), and reported as ratios of medians.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable


def _calibrate(fn: Callable[[], object], target: float) -> int:
    """Calls per sample so that one sample lasts about ``target`` seconds."""
    inner = 1
    while True:
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        took = time.perf_counter() - start
        if took >= target or inner >= 1 << 20:
            return max(1, round(inner * target / max(took, 1e-9))) if took < target else inner
        inner *= 4 if took < target / 10 else 2


def _sample(fn: Callable[[], object], inner: int) -> float:
    start = time.perf_counter()
    for _ in range(inner):
        fn()
    return (time.perf_counter() - start) / inner


def median_time(fn: Callable[[], object], *, repeats: int = 7, target: float = 0.05, warmup: int = 2) -> float:
    """Median seconds per call of ``fn`` over ``repeats`` samples of about ``target`` seconds each."""
    for _ in range(warmup):
        fn()
    inner = _calibrate(fn, target)
    return statistics.median(_sample(fn, inner) for _ in range(repeats))


def median_pair(a: Callable[[], object], b: Callable[[], object], *, repeats: int = 7, target: float = 0.05,
                warmup: int = 2) -> tuple[float, float]:
    """Median seconds per call of ``a`` and of ``b``, sampled alternately in the same run."""
    for _ in range(warmup):
        a()
        b()
    ia, ib = _calibrate(a, target), _calibrate(b, target)
    sa, sb = [], []
    for _ in range(repeats):
        sa.append(_sample(a, ia))
        sb.append(_sample(b, ib))
    return statistics.median(sa), statistics.median(sb)
