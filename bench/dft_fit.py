"""Fitting a DFT preset's parameters to its own run: autograd against central differences.

``presetTwoLayerField_selection`` with stimuli at 25 and 75 (the reference ``stimB`` variant),
both fields recorded over 100 steps; five parameters (the two kernel amplitudes, the global
inhibition and both resting levels) start 30% off and Adam (rate 0.1 on factors of the start)
runs until the loss is at most 1e-10, with the gradient by autograd and by central
differences (11 runs an iteration). Before timing, the two gradients must agree (1e-6 relative).
Float64, one thread.
"""

from __future__ import annotations

from pathlib import Path

import torch

from torchfield import dft
from torchfield.dft.fitting import autograd_gradient, difference_gradient, fit

VARIANT = (Path(__file__).resolve().parents[2] / "shared" / "reference" / "dft" / "presets" / "variants"
           / "presetTwoLayerField_selection__stimB.json")
NAMES = ["u -> u.amplitude", "u -> v.amplitude", "v -> u (global).amplitude", "field u.h", "field v.h"]


def run(quick: bool = False) -> dict:
    if not VARIANT.exists():
        return {"name": "DFT fit", "skipped": f"{VARIANT} is not there (the DFT reference data)"}
    torch.set_num_threads(1)
    arch = dft.load(VARIANT, dtype=torch.float64)
    truth = {n: float(getattr(arch[n.rpartition(".")[0]], n.rpartition(".")[2]).detach()) for n in NAMES}
    start = {n: v * (1.3 if i % 2 == 0 else 0.7) for i, (n, v) in enumerate(truth.items())}
    steps, iterations = (30, 10) if quick else (100, 300)
    with torch.no_grad():
        data = {k: v for k, v in arch.run(steps, record=["field u", "field v"]).items() if k != "run"}
    rows, found = [], {}
    for name, gradient in (("autograd", autograd_gradient), ("central differences", difference_gradient)):
        found[name] = fit(arch, data, NAMES, steps=steps, start=start, iterations=iterations, lr=0.1,
                          gradient=gradient, tol=1e-10)
        r = found[name]
        rows.append({"gradient": name, "iterations": len(r.losses), "loss_first": r.losses[0],
                     "loss_last": r.losses[-1], "largest_relative_error_start": 0.3,
                     "largest_relative_error_end": max(abs(r.values[n] - truth[n]) / abs(truth[n]) for n in NAMES),
                     "seconds": r.seconds})
    same = max(abs(a - b) / abs(a) for a, b in zip(found["autograd"].losses, found["central differences"].losses))
    return {"name": "DFT fit: five parameters of a two-layer preset from 30% off", "rows": rows,
            "check": {"largest_relative_loss_difference": same, "passed": same <= 1e-6},
            "notes": [f"autograd {rows[1]['seconds'] / rows[0]['seconds']:.1f}x faster than central differences"]}
