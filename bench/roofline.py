"""How far a step sits from the memory-bandwidth limit: its time in elementwise passes.

A *pass* is one out-of-place ``torch.add(a, b)`` over tensors of the step's state size,
timed in the same run (interleaved). An RK4 field step must at least read and write its
state a few times per stage, so a handful of passes is the floor; kernel-launch overhead and
extra temporaries push it up. Target (issue 7): an RK4 field step of at most 20 passes at
batch 4096.

Cases at batch 4096, float32, inside ``torch.no_grad()`` and ``no_validation()``:

* field steps (RK4, Heaviside, wizard-hat kernel, ``conv="auto"``): the cart-pole controller's
  21-cell field (radius 10), a 256-cell field (radius 20), and the walker's 17 x 17 field;
* the cart-pole plant's RK4 step (state ``(B, 4)``);
* the closed-loop cart-pole step (controller ``act`` + plant RK4 step), in passes over the
  controller's field state.
"""

from __future__ import annotations

import torch

from plants import CartPole
from torchfield import NeuralField, WizardHat, no_validation

from .timing import median_pair, median_time

BATCH = 4096
FIELDS = (((21,), 10), ((256,), 20), ((17, 17), 8))


def _passes(step, shape: tuple[int, ...], *, repeats: int, target: float) -> tuple[float, float, float]:
    a, b = torch.randn(shape), torch.randn(shape)
    t_step, t_add = median_pair(step, lambda: torch.add(a, b), repeats=repeats, target=target)
    return t_step, t_add, t_step / t_add


def cold_pass(shape: tuple[int, ...], *, repeats: int, target: float, buffers: int = 8) -> float:
    """Seconds of one ``torch.add`` whose operands rotate through ``buffers`` pairs, so that, like
    a step's stage tensors, they are not all resident in the L2 cache."""
    pairs = [(torch.randn(shape), torch.randn(shape)) for _ in range(buffers)]
    state = {"i": 0}

    def add():
        a, b = pairs[state["i"] % buffers]
        state["i"] += 1
        return torch.add(a, b)

    return median_time(add, repeats=repeats, target=target)


def field_case(shape, radius, batch: int, *, repeats: int, target: float, method: str = "rk4") -> dict:
    field = NeuralField(shape, WizardHat(1.0, 2.0, 0.1, radius=radius), tau=0.1, rest=-0.5)
    g = torch.Generator().manual_seed(0)
    u = -0.5 + 0.6 * torch.randn((batch,) + field.shape, generator=g)
    s = 0.1 * torch.randn((batch,) + field.shape, generator=g)

    def step():
        return field.step(u, s, dt=0.025, method=method)

    with torch.no_grad(), no_validation():
        t_step, t_add, passes = _passes(step, (batch,) + field.shape, repeats=repeats, target=target)
        t_cold = cold_pass((batch,) + field.shape, repeats=repeats, target=target)
    return {"case": f"field {'x'.join(map(str, shape))} r={radius} {method}", "batch": batch,
            "step_us": round(t_step * 1e6, 1), "pass_us": round(t_add * 1e6, 2), "passes": round(passes, 1),
            "cold_pass_us": round(t_cold * 1e6, 2), "cold_passes": round(t_step / t_cold, 1),
            "target": "<= 20" if method == "rk4" else None, "met": bool(passes <= 20) if method == "rk4" else None}


def plant_case(batch: int, *, repeats: int, target: float) -> dict:
    plant = CartPole()
    x = 0.1 * torch.randn(batch, 4)
    force = torch.randn(batch)
    with torch.no_grad(), no_validation():
        t_step, t_add, passes = _passes(lambda: plant.step(x, force, dt=0.025), (batch, 4),
                                        repeats=repeats, target=target)
    return {"case": "cart-pole plant rk4", "batch": batch, "step_us": round(t_step * 1e6, 1),
            "pass_us": round(t_add * 1e6, 2), "passes": round(passes, 1), "target": None, "met": None}


def closed_loop_case(batch: int, *, repeats: int, target: float) -> dict:
    from train.cartpole.controllers import evolvable

    controller = evolvable()
    plant = CartPole()
    x = 0.1 * torch.randn(batch, 4)
    state = controller.initial_state(batch)

    def step():
        out = controller.act(state, x)
        return plant.step(x, out.action, dt=0.025)

    with torch.no_grad(), no_validation():
        shape = tuple(state.shape) if isinstance(state, torch.Tensor) else (batch, 21)
        t_step, t_add, passes = _passes(step, shape, repeats=repeats, target=target)
    return {"case": "closed loop (controller act + plant rk4)", "batch": batch, "step_us": round(t_step * 1e6, 1),
            "pass_us": round(t_add * 1e6, 2), "passes": round(passes, 1), "target": None, "met": None}


def run(quick: bool = False, batch: int | None = None) -> dict:
    batch = BATCH if batch is None else batch
    repeats, target = (3, 0.02) if quick else (7, 0.05)
    rows = [field_case(shape, r, batch, repeats=repeats, target=target) for shape, r in FIELDS]
    rows.append(field_case((21,), 10, batch, repeats=repeats, target=target, method="euler"))
    rows.append(plant_case(batch, repeats=repeats, target=target))
    rows.append(closed_loop_case(batch, repeats=repeats, target=target))
    return {"name": "roofline: steps in elementwise passes", "check": {}, "rows": rows,
            "notes": ["a pass is one torch.add(a, b) over the step's state, timed interleaved with the step; "
                      "a cold pass rotates its operands through 8 buffer pairs, so they are not all in L2, as a "
                      "step's live stage tensors are not",
                      "the plant's state is tiny (4 floats per sample), so its passes count dispatch overhead, "
                      "not memory traffic"]}


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick=True), indent=1))
