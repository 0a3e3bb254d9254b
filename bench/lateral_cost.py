#!/usr/bin/env python
"""Check the cost model behind ``conv="auto"`` (``torchfield.convolution.COST``).

Times one lateral sum (``Lateral.__call__``) per algorithm over a grid of field shapes,
kernel radii and batch sizes, next to the model's prediction, and reports how often
``auto`` picks the fastest algorithm and how much slower its pick is when it does not.
The constants in ``COST`` were fitted to this script's measurements.

    python bench/lateral_cost.py --out bench/results/lateral_cost.json
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from pathlib import Path

import torch

from torchfield.convolution import COST, MATRIX_MAX_CELLS, Lateral

METHODS = ("matrix", "direct", "fft")

CASES = [((21,), 10), ((64,), 8), ((256,), 4), ((256,), 16), ((256,), 64), ((1024,), 2), ((1024,), 16),
         ((1024,), 128), ((4096,), 4), ((4096,), 32), ((4096,), 512), ((17, 17), 8), ((17, 17), 3),
         ((32, 32), 4), ((32, 32), 12), ((64, 64), 2), ((64, 64), 8), ((64, 64), 24), ((128, 128), 4),
         ((128, 128), 16)]
BATCHES = (1, 16, 256, 4096)
MAX_FLOATS = 2**24


def seconds(fn, budget: float = 0.08) -> float:
    fn()
    t0, n = time.perf_counter(), 0
    while time.perf_counter() - t0 < budget:
        fn()
        n += 1
    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(max(1, n // 3)):
            fn()
        runs.append((time.perf_counter() - t0) / max(1, n // 3))
    return statistics.median(runs)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("bench/results/lateral_cost.json"))
    args = p.parse_args(argv)
    torch.manual_seed(0)
    rows = []
    with torch.no_grad():
        for shape, r in CASES:
            weight = torch.rand((2 * r + 1,) * len(shape))
            for batch in BATCHES:
                if batch * math.prod(shape) > MAX_FLOATS:
                    continue
                a = torch.rand((batch,) + shape)
                row = {"shape": list(shape), "radius": r, "batch": batch, "us": {}, "predicted_us": {}}
                for method in METHODS:
                    if method == "matrix" and math.prod(shape) > MATRIX_MAX_CELLS:
                        continue
                    op = Lateral(weight, shape, "zero", method)
                    est = op.cost(method, batch)
                    if est > 3e5:  # > 0.3 s by the current model: skip
                        continue
                    row["us"][method] = seconds(lambda op=op, a=a: op(a)) * 1e6
                    row["predicted_us"][method] = est
                row["auto"] = Lateral(weight, shape, "zero", "auto").choose(batch)
                rows.append(row)
                print(row["shape"], r, batch, {k: round(v, 1) for k, v in row["us"].items()}, "auto:", row["auto"],
                      flush=True)
    hits, worst, ratios = 0, 1.0, []
    for row in rows:
        best = min(row["us"], key=row["us"].get)
        ratio = row["us"].get(row["auto"], float("inf")) / row["us"][best]
        ratios.append(ratio)
        hits += ratio <= 1.05
        worst = max(worst, ratio)
    summary = {"cost_model": COST, "auto_within_5pct_of_best": f"{hits}/{len(rows)}",
               "auto_worst_ratio": worst, "auto_median_ratio": statistics.median(ratios)}
    print(json.dumps(summary, indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"summary": summary, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
