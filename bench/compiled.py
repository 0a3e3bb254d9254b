"""The same steps under ``torch.compile``: worth it only where they match eager and pay for the compile.

For each case (float32, no grad, no validation) the compiled step is first checked against
eager: elements differing by more than 1e-3 of the state's scale are counted (a Heaviside field
may flip a cell whose potential sits within rounding of the threshold). Then both are timed in
turn. ``break_even_steps`` is the compile time over the time saved per step.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import torch

from plants import CartPole
from torchfield import NeuralField, WizardHat, no_validation

from .timing import medians

BATCH = 4096


def compare(case: str, eager: Callable[..., torch.Tensor], inputs: tuple[torch.Tensor, ...], *, backend: str,
            repeats: int, target: float) -> dict:
    """Compile ``eager``, check it on ``inputs``, then time both."""
    torch._dynamo.reset()  # each case compiles from scratch, so compile_s is its own
    compiled = torch.compile(eager, backend=backend)
    with torch.no_grad(), no_validation():
        start = time.perf_counter()
        out_c = compiled(*inputs)
        compile_s = time.perf_counter() - start
        out_e = eager(*inputs)
        diff = (out_c - out_e).abs()
        differing = int((diff > 1e-3 * float(out_e.abs().max().clamp(min=1e-6))).sum())
        t_e, t_c = medians([lambda: eager(*inputs), lambda: compiled(*inputs)], repeats=repeats, target=target)
    saved = t_e - t_c
    return {"case": case, "eager_us": t_e * 1e6, "compiled_us": t_c * 1e6, "speedup": t_e / t_c,
            "compile_s": compile_s, "max_abs_diff": float(diff.max()), "elements_differing": differing,
            "break_even_steps": round(compile_s / saved) if saved > 0 else None,
            "keep": differing <= out_e.numel() // 100000 and t_e / t_c >= 1.2}


def run(quick: bool = False, batch: int = BATCH, backend: str = "inductor") -> dict:
    """``backend`` is ``torch.compile``'s (``"aot_eager"`` traces the same graphs without generating code)."""
    timing = {"backend": backend, "repeats": 3, "target": 0.02} if quick else \
        {"backend": backend, "repeats": 7, "target": 0.05}
    g = torch.Generator().manual_seed(0)
    rows = []
    for shape, radius in (((21,), 10),) if quick else (((21,), 10), ((17, 17), 8)):
        field = NeuralField(shape, WizardHat(1.0, 2.0, 0.1, radius=radius), tau=0.1, rest=-0.5)
        u = -0.5 + 0.6 * torch.randn((batch, *field.shape), generator=g)
        s = 0.1 * torch.randn((batch, *field.shape), generator=g)
        rows.append(compare(f"field {'x'.join(map(str, shape))} rk4",
                            lambda u, s, field=field: field.step(u, s, dt=0.025, method="rk4"), (u, s), **timing))
    plant = CartPole()
    x, force = 0.1 * torch.randn(batch, 4, generator=g), torch.randn(batch, generator=g)
    rows.append(compare("cart-pole plant rk4", lambda x, f: plant.step(x, f, dt=0.025), (x, force), **timing))
    torch._dynamo.reset()
    notes = ["keep = matches eager and is at least 1.2x faster"]
    return {"name": f"torch.compile ({backend}) against eager", "rows": rows, "notes": notes}
