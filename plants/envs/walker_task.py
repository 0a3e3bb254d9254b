r"""The simplest walker under a hip torque held per control step, batched: what the torque-mode
walker env and the walker vector env both step.

The task state is ``(theta, phi, theta_dot, phi_dot, s)``, the walker's state and ``s``, the time
since the last heel strike. One step holds the torque ``T`` for ``dt`` with heel strikes located
inside it; the reward is ``(1 - w T^2) dt``, and a walker has fallen when ``|theta| > fall_angle``,
its state is not finite, or ``s > max_step_time``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from torchfield.validation import check_number, check_positive

from ..hybrid import step as hybrid_step
from ..plant import ZeroOrderHold
from ..walker import V0, SimplestWalker
from .rendering import draw_walker


class WalkerTorqueTask:
    """The batched torque-mode walker (see the module docstring).

    Args:
        gamma: slope (rad); dt: control period (s); max_torque: the Box's bound; effort_weight: ``w``;
        spread: starts are drawn from ``v0 + U(-spread, spread)``, ``v0 = (0.02, -0.39)``.
        device: where the state lives (float64).
    """

    def __init__(self, *, gamma: float = 0.009, dt: float = 0.01, max_torque: float = 100.0,
                 effort_weight: float = 1e-3, spread: float = 0.01, device: str | torch.device = "cpu") -> None:
        self.dt = float(check_positive(dt, "dt", maximum=0.1))
        self.max_torque = float(check_positive(max_torque, "max_torque"))
        self.effort_weight = float(check_number(effort_weight, "effort_weight", minimum=0.0))
        self.spread = float(check_number(spread, "spread", minimum=0.0, maximum=0.1))
        gamma = float(check_number(gamma, "gamma", minimum=-0.0999, maximum=0.0999))
        self.walker = SimplestWalker(gamma).to(device=device, dtype=torch.float64)
        self.dtype, self.device = torch.float64, torch.device(device)

    def spaces(self) -> tuple[gym.spaces.Box, gym.spaces.Box]:
        obs = gym.spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32)
        return obs, gym.spaces.Box(-self.max_torque, self.max_torque, shape=(1,), dtype=np.float32)

    def draw(self, state: np.ndarray) -> np.ndarray:
        """A ``(400, 600, 3)`` uint8 picture of one walker state ``(4,)`` or task state ``(5,)``
        (:func:`~plants.envs.rendering.draw_walker`)."""
        return draw_walker(float(state[0]), float(state[1]), gamma=float(self.walker.gamma))

    def from_poincare(self, v: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Task states ``(B, 5)`` just after a heel strike at Poincare points ``v`` ``(B, 2)``."""
        v = torch.as_tensor(v, dtype=self.dtype, device=self.device)
        return self.given(SimplestWalker.from_poincare(v))

    def given(self, states: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Task states ``(B, 5)`` from walker states ``(B, 4)``, the strike clock at zero."""
        s = torch.as_tensor(states, dtype=self.dtype, device=self.device)
        return torch.cat([s, s.new_zeros(s.shape[0], 1)], dim=1)

    def start(self, rng: np.random.Generator, batch: int) -> torch.Tensor:
        return self.from_poincare(np.asarray(V0) + rng.uniform(-self.spread, self.spread, size=(batch, 2)))

    def observe(self, state: torch.Tensor) -> torch.Tensor:
        return state[:, :4]

    def step(self, state: torch.Tensor, torque: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(next_state (B, 5), reward (B,), fallen (B,) bool)`` under torques ``(B,)``;
        ``self.struck`` holds which samples struck their heel in the step."""
        walker = self.walker
        with torch.no_grad():
            out = hybrid_step(ZeroOrderHold(walker, state.shape[0]), state[:, :4], torque, self.dt, walker.integrator)
        struck = out.hit if out.hit is not None else torch.zeros(state.shape[0], dtype=torch.bool,
                                                                 device=state.device)
        since = torch.where(struck, torch.zeros_like(state[:, 4]), state[:, 4] + self.dt)
        fallen = walker.fallen(out.y) | (since > walker.max_step_time)
        reward = (1.0 - self.effort_weight * torque * torque) * self.dt
        self.struck = struck
        return torch.cat([out.y, since[:, None]], dim=1), reward, fallen
