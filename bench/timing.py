"""Timing shared by every benchmark: interleaved medians after a warm-up.

Absolute times drift on a shared machine, so functions that are compared are sampled in turn
in one run (A, B, C, then C, B, A, ...) and compared as ratios of their medians. Each
function's inner loop is calibrated so that one sample lasts about ``target`` seconds.

    >>> fast, slow = medians([lambda: sum(range(10)), lambda: sum(range(1000))], repeats=3, target=0.001)
    >>> slow > fast
    True
"""

from __future__ import annotations

import gc
import statistics
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import torch


def calibrate(fn: Callable[[], object], target: float) -> int:
    """Calls per sample so that one sample of ``fn`` lasts about ``target`` seconds."""
    inner = 1
    while True:
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        took = time.perf_counter() - start
        if took >= target / 2 or inner >= 1 << 20:
            return max(1, round(inner * target / max(took, 1e-9)))
        inner *= 2 if took > target / 20 else 8


def medians(fns: Sequence[Callable[[], object]], *, repeats: int = 5, target: float = 0.05,
            warmup: int = 1) -> list[float]:
    """Median seconds per call of each of ``fns``, sampled in turn in the same run.

    Args:
        fns: functions of no argument; their results are discarded.
        repeats: samples per function (the median of these is returned).
        target: seconds one sample should last (sets each function's inner loop).
        warmup: untimed calls of each function first (allocations, kernel choice, compiling).

    Returns:
        one median per function, in seconds per call, in the order of ``fns``.
    """
    for _ in range(warmup):
        for fn in fns:
            fn()
    inner = [calibrate(fn, target) for fn in fns]
    samples: list[list[float]] = [[] for _ in fns]
    gc_was_enabled = gc.isenabled()
    gc.disable()  # a collection inside one sample would charge it to whichever function ran
    try:
        for r in range(repeats):
            order = range(len(fns)) if r % 2 == 0 else range(len(fns) - 1, -1, -1)
            for i in order:
                start = time.perf_counter()
                for _ in range(inner[i]):
                    fns[i]()
                samples[i].append((time.perf_counter() - start) / inner[i])
    finally:
        if gc_was_enabled:
            gc.enable()
    return [statistics.median(s) for s in samples]


def median_time(fn: Callable[[], object], **kwargs: float) -> float:
    """Median seconds per call of one function (:func:`medians` of one)."""
    return medians([fn], **kwargs)[0]


@contextmanager
def threads(n: int | None) -> Iterator[int]:
    """Run the block with ``n`` torch intra-op threads (``None``: as they are); yields the count."""
    previous = torch.get_num_threads()
    if n is not None:
        torch.set_num_threads(n)
    try:
        yield torch.get_num_threads()
    finally:
        torch.set_num_threads(previous)


def top_ops(fn: Callable[[], object], *, calls: int = 3, top: int = 4, kinds: tuple[str, ...] = ("aten::",)) -> str:
    """One line on where ``fn`` spends its time (torch.profiler over ``calls`` calls): op calls
    per call (nested ones included), and the ``top`` ops by self CPU time per call. ``kinds``:
    the event-name prefixes counted (add ``"## Call CompiledFxGraph"`` for compiled code)."""
    from torch.profiler import ProfilerActivity, profile

    fn()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(calls):
            fn()
    events = sorted((e for e in prof.key_averages() if e.key.startswith(kinds)),
                    key=lambda e: e.self_cpu_time_total, reverse=True)
    count = sum(e.count for e in events) / calls
    listed = ", ".join(f"{e.key} {e.self_cpu_time_total / calls:.0f} us" for e in events[:top])
    return f"{count:.0f} op calls per call; most self time: {listed}"
