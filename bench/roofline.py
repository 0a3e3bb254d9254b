"""How far a step sits from the memory-bandwidth limit: its time in elementwise passes.

A *pass* is one out-of-place ``torch.add(a, b)`` over tensors of the step's state size, timed
in turn with the step. An RK4 field step must read and write its state a few times per stage,
so a handful of passes is the floor; per-op overhead and extra temporaries push it up. A *cold*
pass rotates its operands through 8 buffer pairs, so that, like a step's stage tensors, they
are not all resident in L2. Target: an RK4 field step of at most 20 passes at batch 4096.

Cases (float32, no grad, no validation): RK4 steps of the cart-pole controller's 21-cell field
(radius 10), a 256-cell field (radius 20) and the walker's 17 x 17 field (radius 8), an Euler
step of the first, the cart-pole plant's RK4 step (state ``(B, 4)``), and the closed loop
(controller ``act`` plus plant step) in passes over the controller's field state.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import torch

from plants import CartPole
from torchfield import NeuralField, WizardHat, no_validation

from .timing import medians

BATCH = 4096
FIELDS = (((21,), 10, "rk4"), ((256,), 20, "rk4"), ((17, 17), 8, "rk4"), ((21,), 10, "euler"))
TARGET = 20.0


def passes(case: str, step: Callable[[], object], shape: tuple[int, ...], *, repeats: int, target: float,
           graded: bool = False) -> dict:
    """``step`` timed in turn with a warm and a cold ``torch.add`` over ``shape``."""
    pairs = [(torch.randn(shape), torch.randn(shape)) for _ in range(8)]
    rotation = itertools.cycle(pairs)

    def cold() -> torch.Tensor:
        return torch.add(*next(rotation))

    with torch.no_grad(), no_validation():
        t_step, t_add, t_cold = medians([step, lambda: torch.add(*pairs[0]), cold], repeats=repeats, target=target)
    return {"case": case, "batch": shape[0], "step_us": t_step * 1e6, "pass_us": t_add * 1e6,
            "passes": t_step / t_add, "cold_pass_us": t_cold * 1e6, "cold_passes": t_step / t_cold,
            "target": f"<= {TARGET:g}" if graded else None, "met": t_step / t_add <= TARGET if graded else None}


def run(quick: bool = False, batch: int | None = None) -> dict:
    from train.cartpole.controllers import evolvable

    batch = batch or BATCH
    timing = {"repeats": 3, "target": 0.02} if quick else {"repeats": 7, "target": 0.05}
    g = torch.Generator().manual_seed(0)
    rows = []
    for shape, radius, method in FIELDS:
        field = NeuralField(shape, WizardHat(1.0, 2.0, 0.1, radius=radius), tau=0.1, rest=-0.5)
        u = -0.5 + 0.6 * torch.randn((batch, *field.shape), generator=g)
        s = 0.1 * torch.randn((batch, *field.shape), generator=g)
        rows.append(passes(f"field {'x'.join(map(str, shape))} r={radius} {method}",
                           lambda f=field, u=u, s=s, m=method: f.step(u, s, dt=0.025, method=m),
                           (batch, *field.shape), graded=method == "rk4", **timing))
    plant, controller = CartPole(), evolvable()
    x, force = 0.1 * torch.randn(batch, 4, generator=g), torch.randn(batch, generator=g)
    state = controller.initial_state(batch)
    rows.append(passes("cart-pole plant rk4", lambda: plant.step(x, force, dt=0.025), (batch, 4), **timing))
    rows.append(passes("closed loop (controller act + plant rk4)",
                       lambda: plant.step(x, controller.act(state, x).action, dt=0.025), tuple(state.shape), **timing))
    notes = ["the plant's state is 4 floats per sample, so its passes count per-op overhead, not memory traffic"]
    return {"name": "roofline: steps in elementwise passes", "rows": rows, "notes": notes}
