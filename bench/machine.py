"""Shared by the benchmarks: what machine ran them, and how much CPU *other* processes used meanwhile.

The benchmark machine may be shared (tests running beside it); with OpenMP threads a
co-tenant on one core can stall every parallel region, so samples taken while others were
busy are discarded and retried.
"""

from __future__ import annotations

import os
import platform
import sys
import time

import torch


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


def machine_info(**versions: str) -> dict:
    """CPU model, cores, torch threads and versions, for a benchmark's JSON (``versions`` adds more)."""
    import torchfield

    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")), cpu)
    except OSError:
        pass
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = None
    return {
        "torch": torch.__version__, "torchfield": torchfield.__version__, **versions,
        "python": sys.version.split()[0], "platform": platform.platform(), "cpu": cpu,
        "cpu_count": os.cpu_count(), "cpu_affinity": affinity, "threads": torch.get_num_threads(),
        "interop_threads": torch.get_num_interop_threads(), "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "mkldnn": torch.backends.mkldnn.is_available(), "mkl": torch.backends.mkl.is_available(),
        "loadavg_at_start": os.getloadavg() if hasattr(os, "getloadavg") else None,
    }
