"""The cart-pole under one of the shipped controllers, stepped live: the explorer's ``cartpole`` view.

``python -m torchfield.explore --cartpole handtuned`` shows it (registered in the entry-point
group ``torchfield.explore``). Each step holds the controller's force for the control period
``DT`` and integrates the thesis's cart-pole (:class:`~plants.envs.cartpole.CartPoleTask`, in
float64), as the Gymnasium environment does; the controller sees the state as its own dtype.
The page shows the cart-pole drawn by the environment's renderer, the controller's field (its
state, where it has one), the start state's sliders, the controller menu and the running F1
(thesis eq. 3-7 over the steps so far).
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch

from plants.cartpole import DT
from plants.envs.cartpole import CartPoleTask
from plants.envs.rendering import draw_cartpole
from torchfield.explore.live import StartSettings

from ..problems.fitness import F1_WORST, f1_cost
from .experiments import available, load_controller

START = (0.0, math.pi / 6, 0.0, 0.0)  # the thesis's first start: at rest, pi/6 from upright
NAMES = ("x", "theta", "x_dot", "theta_dot")
RANGES = {"x": (-2.0, 2.0), "theta": (-math.pi, math.pi), "x_dot": (-2.0, 2.0), "theta_dot": (-4.0, 4.0)}
PICTURE = (240, 360)  # (height, width) of the drawing sent each frame


class CartPoleLive(StartSettings):
    """The closed loop of controller ``controller`` from ``start`` ``(x, theta, x_dot, theta_dot)``
    (a :class:`torchfield.explore.Live`).

    Raises:
        ValueError: a controller not shipped (``available()`` lists them) or a start that is
            not four finite numbers.
    """

    def __init__(self, controller: str = "handtuned", start: tuple[float, ...] = START) -> None:
        names = available()
        if controller not in names:
            raise ValueError(f"unknown cart-pole controller {controller!r}; choose one of {', '.join(names)}")
        start = tuple(float(v) for v in start)
        if len(start) != 4 or not all(math.isfinite(v) for v in start):
            raise ValueError(f"`start` must be four finite numbers (x, theta, x_dot, theta_dot), got {start!r}")
        self.choice, self.choices = controller, names
        self.title = f"cart-pole: {controller}"
        self.controller = load_controller(controller)
        ref = next(iter(self.controller.parameters()), None)
        self.dtype = ref.dtype if ref is not None else torch.float32
        self.task = CartPoleTask()
        self.ranges = RANGES
        self.start = dict(zip(NAMES, start))
        self.steps_per_second = math.nan
        self.reset()

    @property
    def time(self) -> int:
        """Control steps since the start."""
        return self.steps

    def reset(self) -> None:
        """Back to the start state, the controller's state from its start."""
        self.state = torch.tensor([[self.start[n] for n in NAMES]], dtype=torch.float64)
        self.memory = self.controller.initial_state(1)
        self.steps, self.cost, self.force = 0, 0.0, 0.0

    def step(self, steps: int = 1) -> None:
        """``steps`` control periods of the closed loop."""
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ValueError(f"`steps` must be a whole number >= 1, got {steps!r}")
        began = time.perf_counter()
        limit = self.task.force_limit
        with torch.no_grad():
            for _ in range(steps):
                act = self.controller.act(self.memory, self.state.to(self.dtype))
                self.memory = act.state
                force = act.action.reshape(1).to(torch.float64).clamp(-limit, limit)
                self.state, _, _ = self.task.step(self.state, force)
                self.cost += float(f1_cost(self.state[0]))
                self.force = float(force[0])
                self.steps += 1
        self.steps_per_second = steps / max(time.perf_counter() - began, 1e-9)

    @property
    def f1(self) -> float:
        """F1 over the steps so far (NaN before the first): ``100 - 100 / (pi^4 + 2)`` times the
        mean of ``theta^4 + |x| / 10`` over the states after each step."""
        return math.nan if self.steps == 0 else 100.0 - 100.0 / F1_WORST * self.cost / self.steps

    def fields(self) -> dict[str, dict[str, np.ndarray]]:
        """The controller's state as a field: ``(1, cells)``; none for a controller without one."""
        if not isinstance(self.memory, torch.Tensor) or self.memory.ndim != 2:
            return {}
        return {"controller field": {"activation": self.memory.detach().double().numpy().copy()}}

    def picture(self) -> np.ndarray:
        plant = self.task.plant
        length = float(plant.l) * (2.0 if plant.pole == "rod" else 1.0)
        x, theta = (float(v) for v in self.state[0, :2])
        return draw_cartpole(x, theta, pole_length=length, height=PICTURE[0], width=PICTURE[1])

    def readout(self) -> dict[str, float]:
        x, theta, _, _ = (float(v) for v in self.state[0])
        return {"t (s)": self.steps * DT, "x (m)": x, "theta (rad)": theta, "force (N)": self.force,
                "F1": self.f1}

    def choose(self, name: str) -> CartPoleLive:
        """Controller ``name`` from the same start."""
        return CartPoleLive(name, tuple(self.start[n] for n in NAMES))


def view(choice: str | None = None) -> CartPoleLive:
    """The explorer's ``cartpole`` view: controller ``choice`` (default ``tracking``, which also
    keeps the cart near the middle of the track; the balancing controllers let it drift away)."""
    return CartPoleLive("tracking" if choice is None else choice)
