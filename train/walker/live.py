"""The simplest walker under one of the chapter-4 controllers, for the explorer's ``walker`` view.

``python -m torchfield.explore --walker smnf-tuned`` shows it (registered in the entry-point
group ``torchfield.explore``). A walk is a hybrid simulation with heel strikes located inside
the steps, so the view walks the whole of it when it starts (:meth:`plants.SimplestWalker.rollout`,
``T_WALK`` seconds on the grid ``DT``, a few seconds of computing) and then steps through the
recorded grid, one grid step per step: the walker drawn by the environment's renderer, the
SMNF's representation layer (for the SMNF controllers) as an image, the start's sliders (the
Poincare point just after a heel strike), the controller menu, the running effort (``T^2``
summed over the grid so far by the trapezoid rule; heel strikes inside grid steps put it 1-2%
above the simulation's own integral, which the readout gives for the whole walk).
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch

from plants.envs.rendering import draw_walker
from plants.walker import V0
from torchfield.explore.live import StartSettings

from .controllers import NAMES, walker

T_WALK = 10.0  # s walked from each start
DT = 0.01  # the walk's grid step (the rollout's default)
PICTURE = (240, 360)  # (height, width) of the drawing sent each frame
RANGES = {"theta": (0.0, 0.6), "theta_dot": (-0.6, 0.0)}  # the basin grid's region


class WalkerLive(StartSettings):
    """The walk of controller ``controller`` from the Poincare point ``start`` ``(theta+, theta_dot+)``
    (a :class:`torchfield.explore.Live`).

    Raises:
        ValueError: an unknown controller (one of ``NAMES``) or a start that is not two finite numbers.
    """

    def __init__(self, controller: str = "smnf-tuned", start: tuple[float, float] = V0) -> None:
        if controller not in NAMES:
            raise ValueError(f"unknown walker controller {controller!r}; choose one of {', '.join(NAMES)}")
        start = tuple(float(v) for v in start)
        if len(start) != 2 or not all(math.isfinite(v) for v in start):
            raise ValueError(f"`start` must be two finite numbers (theta+, theta_dot+), got {start!r}")
        self.choice, self.choices = controller, list(NAMES)
        self.title = f"walker: {controller}"
        self.walker = walker(controller)
        self.ranges = RANGES
        self.start = {"theta": start[0], "theta_dot": start[1]}
        self.steps_per_second = math.nan
        self.reset()

    @property
    def time(self) -> int:
        """Grid steps since the start."""
        return self.steps

    def reset(self) -> None:
        """Walk from the start again (the whole walk is simulated here) and show its first instant."""
        v0 = torch.tensor([[self.start["theta"], self.start["theta_dot"]]], dtype=self.walker.gamma.dtype)
        with torch.no_grad():
            self.record = self.walker.rollout(v0, T_WALK, dt=DT, record_hip=True)
        torque = self.record.torque[:, 0].double()
        squared = torque**2
        self.effort = torch.cat([squared.new_zeros(1), torch.cumsum((squared[1:] + squared[:-1]) * DT / 2, 0)]).numpy()
        self.steps = 0

    @property
    def last(self) -> int:
        """The last grid step of the walk (the fall, where it fell)."""
        fall = float(self.record.fall_time[0])
        end = self.record.t.shape[0] - 1
        return end if math.isnan(fall) else min(end, int(math.ceil(fall / DT)))

    def step(self, steps: int = 1) -> None:
        """``steps`` grid steps further along the walk (it stays at its end once there)."""
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ValueError(f"`steps` must be a whole number >= 1, got {steps!r}")
        began = time.perf_counter()
        self.steps = min(self.steps + steps, self.last)
        self.steps_per_second = steps / max(time.perf_counter() - began, 1e-9)

    def fields(self) -> dict[str, dict[str, np.ndarray]]:
        """The SMNF's representation layer now, ``(n, n)``; none for a controller without a field."""
        z = self.record.hip_states
        if z is None or z.shape[-1] == 0:
            return {}
        n = math.isqrt(z.shape[-1])
        return {"SMNF field": {"activation": z[self.steps, 0].double().reshape(n, n).numpy().copy()}}

    def picture(self) -> np.ndarray:
        theta, phi = (float(v) for v in self.record.states[self.steps, 0, :2])
        return draw_walker(theta, phi, gamma=float(self.walker.gamma), height=PICTURE[0], width=PICTURE[1])

    def readout(self) -> dict[str, float]:
        t = float(self.record.t[self.steps])
        strikes = self.record.strike_times[0]
        return {"t (s)": t, "heel strikes": float((strikes <= t + 1e-12).sum()),
                "k_phi": float(self.record.gain[self.steps, 0]), "effort so far": float(self.effort[self.steps]),
                "effort of the walk": float(self.record.effort[0]),
                "fallen": float(bool(self.record.fallen[0]) and self.steps == self.last)}

    def choose(self, name: str) -> WalkerLive:
        """Controller ``name`` from the same start."""
        return WalkerLive(name, (self.start["theta"], self.start["theta_dot"]))


def view(choice: str | None = None) -> WalkerLive:
    """The explorer's ``walker`` view: controller ``choice`` (default ``smnf-tuned``)."""
    return WalkerLive("smnf-tuned" if choice is None else choice)
