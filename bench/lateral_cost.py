"""The cost model behind ``conv="auto"`` (``torchfield.convolution.COST``) against measured times.

One lateral sum (:class:`torchfield.Lateral`) per algorithm, ``"matrix"``, ``"direct"`` and
``"fft"``, timed in turn for each (field shape, kernel radius, batch), next to what ``auto``
picks: how often its pick is within 5% of the fastest, and how much slower it is when not.
Before timing, the algorithms must give the same sum, to 1e-5 of its largest value. The
constants in ``COST`` were fitted to these measurements.
"""

from __future__ import annotations

import math
import statistics

import torch

from torchfield import Lateral
from torchfield.convolution import MATRIX_MAX_CELLS

from .timing import medians

ALGORITHMS = ("matrix", "direct", "fft")
CASES = (((21,), 10), ((64,), 8), ((256,), 4), ((256,), 16), ((256,), 64), ((1024,), 2), ((1024,), 16),
         ((1024,), 128), ((4096,), 4), ((4096,), 32), ((4096,), 512), ((17, 17), 8), ((17, 17), 3),
         ((32, 32), 4), ((32, 32), 12), ((64, 64), 2), ((64, 64), 8), ((64, 64), 24), ((128, 128), 4),
         ((128, 128), 16))
QUICK_CASES = (((21,), 10), ((256,), 16), ((1024,), 128), ((17, 17), 8), ((64, 64), 8))
BATCHES, QUICK_BATCHES = (1, 16, 256, 4096), (1, 256)
MAX_FLOATS = 2**24  # largest state timed
MAX_PREDICTED_US = 3e5  # an algorithm the model puts above 0.3 s a call is not timed


def run(quick: bool = False) -> dict:
    repeats, target = (3, 0.01) if quick else (5, 0.03)
    g = torch.Generator().manual_seed(0)
    rows, disagreement = [], 0.0
    with torch.no_grad():
        for shape, r in QUICK_CASES if quick else CASES:
            weight = torch.rand((2 * r + 1,) * len(shape), generator=g)
            ops = {m: Lateral(weight, shape, "zero", m) for m in ALGORITHMS
                   if m != "matrix" or math.prod(shape) <= MATRIX_MAX_CELLS}
            for batch in QUICK_BATCHES if quick else BATCHES:
                if batch * math.prod(shape) > MAX_FLOATS:
                    continue
                a = torch.rand((batch, *shape), generator=g)
                timed = [m for m, op in ops.items() if op.cost(m, batch) <= MAX_PREDICTED_US]
                sums = [ops[m](a) for m in timed]
                scale = float(sums[0].abs().max())
                disagreement = max(disagreement, *(float((x - sums[0]).abs().max()) / scale for x in sums))
                seconds = medians([lambda op=ops[m], a=a: op(a) for m in timed], repeats=repeats, target=target)
                us = dict(zip(timed, (s * 1e6 for s in seconds)))
                auto = Lateral(weight, shape, "zero", "auto").choose(batch)
                best = min(us, key=us.get)
                rows.append({"case": f"{'x'.join(map(str, shape))} r={r} B={batch}",
                             **{f"{m}_us": us.get(m) for m in ALGORITHMS},
                             **{f"{m}_predicted_us": ops[m].cost(m, batch) if m in ops else None for m in ALGORITHMS},
                             "auto": auto, "best": best, "auto_over_best": us.get(auto, math.inf) / us[best]})
    ratios = [row["auto_over_best"] for row in rows]
    notes = [f"auto within 5% of the fastest in {sum(x <= 1.05 for x in ratios)} of {len(rows)} cases; median "
             f"auto/best {statistics.median(ratios):.2f}, worst {max(ratios):.2f}"]
    check = {"max_rel_diff_between_algorithms": disagreement, "passed": disagreement < 1e-5}
    return {"name": "lateral sum: the conv='auto' cost model against measured times", "check": check, "rows": rows,
            "notes": notes}
