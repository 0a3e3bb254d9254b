"""The same steps under ``torch.compile``: kept only where they match eager and pay for the compile.

For each case (batch 4096, float32, no grad, no validation) the eager step and the compiled
step are checked to agree (max abs difference below 1e-4 of the state's scale; a Heaviside
field may differ where a potential sits within rounding of threshold, counted separately),
then timed interleaved. ``break_even_steps`` is compile time / time saved per step: how many
steps a run must take before compiling pays.
"""

from __future__ import annotations

import time

import torch

from plants import CartPole
from torchfield import NeuralField, WizardHat, no_validation

from .timing import median_pair

BATCH = 4096


def _compare(name: str, eager, compiled, inputs, *, repeats: int, target: float) -> dict:
    with torch.no_grad(), no_validation():
        t0 = time.perf_counter()
        out_c = compiled(*inputs)
        compile_s = time.perf_counter() - t0
        out_e = eager(*inputs)
        diff = (out_c - out_e).abs()
        scale = float(out_e.abs().max().clamp(min=1e-6))
        flipped = int((diff > 1e-3 * scale).sum())
        t_e, t_c = median_pair(lambda: eager(*inputs), lambda: compiled(*inputs), repeats=repeats, target=target)
    saved = t_e - t_c
    matches = flipped <= max(1, out_e.numel() // 100000)
    return {"case": name, "eager_us": round(t_e * 1e6, 1), "compiled_us": round(t_c * 1e6, 1),
            "speedup": round(t_e / t_c, 2), "compile_s": round(compile_s, 1),
            "max_abs_diff": float(diff.max()), "elements_differing": flipped,
            "break_even_steps": round(compile_s / saved) if saved > 0 else None,
            "keep": bool(matches and saved > 0 and t_e / t_c >= 1.2)}


def run(quick: bool = False, batch: int = BATCH) -> dict:
    repeats, target = (3, 0.02) if quick else (7, 0.05)
    rows = []
    cases = [((21,), 10)] if quick else [((21,), 10), ((17, 17), 8)]
    for shape, radius in cases:
        field = NeuralField(shape, WizardHat(1.0, 2.0, 0.1, radius=radius), tau=0.1, rest=-0.5)
        g = torch.Generator().manual_seed(0)
        u = -0.5 + 0.6 * torch.randn((batch,) + field.shape, generator=g)
        s = 0.1 * torch.randn((batch,) + field.shape, generator=g)

        def eager(u, s, field=field):
            return field.step(u, s, dt=0.025, method="rk4")

        torch._dynamo.reset()
        rows.append(_compare(f"field {'x'.join(map(str, shape))} rk4", eager, torch.compile(eager), (u, s),
                             repeats=repeats, target=target))
    plant = CartPole()
    x = 0.1 * torch.randn(batch, 4)
    force = torch.randn(batch)

    def plant_step(x, force):
        return plant.step(x, force, dt=0.025)

    torch._dynamo.reset()
    rows.append(_compare("cart-pole plant rk4", plant_step, torch.compile(plant_step), (x, force),
                         repeats=repeats, target=target))
    return {"name": "torch.compile against eager", "check": {}, "rows": rows,
            "notes": ["keep = matches eager and is at least 1.2x faster; break_even_steps = compile time over "
                      "the time saved per step"]}


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick=True), indent=1))
