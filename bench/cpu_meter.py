"""Shared by the benchmarks: how much CPU *other* processes used while we measured.

The benchmark machine may be shared (tests running beside it); with OpenMP threads a
co-tenant on one core can stall every parallel region, so samples taken while others were
busy are discarded and retried.
"""

from __future__ import annotations

import os
import time


class CpuMeter:
    """CPU used by other processes during a window: machine busy time (``/proc/stat``) minus our own."""

    def __init__(self) -> None:
        self.ok = os.path.exists("/proc/stat")
        self.tick = os.sysconf("SC_CLK_TCK") if self.ok else 100

    def _busy(self) -> float:
        with open("/proc/stat") as fh:
            fields = [int(x) for x in fh.readline().split()[1:]]
        idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
        return (sum(fields[:8]) - idle) / self.tick

    def start(self) -> tuple[float, float, float]:
        return (self._busy() if self.ok else 0.0, time.process_time(), time.perf_counter())

    def foreign_cores(self, mark: tuple[float, float, float]) -> float:
        """Average number of cores other processes kept busy since ``mark``."""
        if not self.ok:
            return 0.0
        busy0, own0, wall0 = mark
        wall = time.perf_counter() - wall0
        foreign = (self._busy() - busy0) - (time.process_time() - own0)
        return max(0.0, foreign) / max(wall, 1e-9)
