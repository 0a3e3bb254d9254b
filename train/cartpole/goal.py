"""The goal task (thesis sections 3.5, 3.6): a planning layer perturbs the stabiliser so the cart
travels to ``x_goal`` while the pole stays up.

The stabilisers code ``theta + 0.5 omega`` and drive it to zero. The planner shifts the angle
they see by a reference lean ``theta_ref = clip(kp (x_goal - x) - kd x_dot, +-lean)``: holding
the pole at ``theta_ref > 0`` accelerates the cart toward +x, and the reference falls to zero
as the cart arrives and slows. The stabiliser itself is unchanged.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from torchfield.controller import ControllerStep


class GoalSeeking(nn.Module):
    """Wrap any cart-pole stabiliser (``initial_state`` / ``act``) with the planning layer."""

    def __init__(self, stabiliser: nn.Module, x_goal: float, *, kp: float = 0.1, kd: float = 0.2,
                 lean: float = 0.1) -> None:
        super().__init__()
        self.stabiliser = stabiliser
        self.x_goal, self.kp, self.kd, self.lean = float(x_goal), float(kp), float(kd), float(lean)

    def initial_state(self, batch: int) -> Any:
        return self.stabiliser.initial_state(batch)

    def reference(self, observation: torch.Tensor) -> torch.Tensor:
        x, x_dot = observation[:, 0], observation[:, 2]
        return (self.kp * (self.x_goal - x) - self.kd * x_dot).clamp(-self.lean, self.lean)

    def act(self, state: Any, observation: torch.Tensor) -> ControllerStep:
        shifted = observation.clone()
        shifted[:, 1] = observation[:, 1] - self.reference(observation)
        return self.stabiliser.act(state, shifted)

