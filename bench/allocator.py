"""RK4 field steps at batch 4096 before and after ``train.runs.allocator.reuse_freed_memory``.

glibc's mmap threshold only ever rises within a process, so each setting runs in a fresh
Python process (:func:`child`), which times its steps with :mod:`bench.timing` and prints JSON.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import torch

from torchfield import NeuralField, WizardHat, no_validation
from train.runs.allocator import reuse_freed_memory

from .timing import median_time

FIELDS = (((21,), 10), ((256,), 20), ((17, 17), 8))


def child(mode: str, quick: bool, threads: int) -> None:
    """Print ``{field: microseconds per RK4 step}`` as JSON; ``mode`` is ``"default"`` or ``"reuse"``."""
    torch.set_num_threads(threads)
    if mode == "reuse":
        reuse_freed_memory()
    out = {}
    for shape, radius in FIELDS:
        field = NeuralField(shape, WizardHat(1.0, 2.0, 0.1, radius=radius), tau=0.1, rest=-0.5)
        u = -0.5 + 0.6 * torch.randn((4096, *field.shape))
        s = 0.1 * torch.randn((4096, *field.shape))
        with torch.no_grad(), no_validation():
            seconds = median_time(lambda f=field, u=u, s=s: f.step(u, s, dt=0.025, method="rk4"),
                                  repeats=3 if quick else 5, target=0.02 if quick else 0.1)
        out["x".join(map(str, shape))] = seconds * 1e6
    print(json.dumps(out))


def run(quick: bool = False) -> dict:
    times = {}
    for mode in ("default", "reuse"):
        code = f"from bench.allocator import child; child({mode!r}, {quick!r}, {torch.get_num_threads()})"
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).resolve().parents[1])  # where `bench` is importable
        times[mode] = json.loads(proc.stdout.strip().splitlines()[-1])
    rows = [{"case": f"field {key} rk4, batch 4096", "default_us": us, "reuse_us": times["reuse"][key],
             "speedup": us / times["reuse"][key]} for key, us in times["default"].items()]
    notes = [f"each setting runs in its own fresh process (torch threads: {torch.get_num_threads()})"]
    return {"name": "allocator: default glibc against reuse_freed_memory", "rows": rows, "notes": notes}
