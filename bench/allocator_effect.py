"""Before and after ``torchfield.reuse_freed_memory``: RK4 field steps at batch 4096, each setting in a
fresh process (glibc's mmap threshold only ever rises within a process, so both cannot share one).

    python -m bench.allocator_effect
"""

from __future__ import annotations

import json
import subprocess
import sys

CHILD = r"""
import json, sys, time, torch
from torchfield import NeuralField, WizardHat, no_validation, reuse_freed_memory
if sys.argv[1] == "reuse":
    reuse_freed_memory()
out = {}
for shape, r in (((21,), 10), ((256,), 20), ((17, 17), 8)):
    field = NeuralField(shape, WizardHat(1.0, 2.0, 0.1, radius=r), tau=0.1, rest=-0.5)
    u = -0.5 + 0.6 * torch.randn((4096,) + field.shape)
    s = 0.1 * torch.randn((4096,) + field.shape)
    n = 100 if shape == (21,) else 8
    with torch.no_grad(), no_validation():
        field.step(u, s, dt=0.025, method="rk4")
        times = []
        for _ in range(5):
            t = time.perf_counter()
            for _ in range(n):
                field.step(u, s, dt=0.025, method="rk4")
            times.append((time.perf_counter() - t) / n)
    out["x".join(map(str, shape))] = sorted(times)[2] * 1e6
print(json.dumps(out))
"""


def run(quick: bool = False) -> dict:
    result = {}
    for mode in ("default", "reuse"):
        proc = subprocess.run([sys.executable, "-c", CHILD, mode], capture_output=True, text=True, check=True)
        result[mode] = json.loads(proc.stdout.strip().splitlines()[-1])
    rows = [{"case": f"field {k} rk4, batch 4096", "default_us": round(result["default"][k], 1),
             "reuse_us": round(result["reuse"][k], 1), "speedup": round(result["default"][k] / result["reuse"][k], 2)}
            for k in result["default"]]
    return {"name": "allocator: default glibc against reuse_freed_memory", "check": {}, "rows": rows,
            "notes": ["each setting runs in its own fresh process; medians of 5 samples"]}


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
