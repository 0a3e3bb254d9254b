"""The goal task (thesis sections 3.5, 3.6): a planning layer perturbs the stabiliser so the cart
travels to ``x_goal`` while the pole stays up.

The stabilisers code ``theta + 0.5 omega`` and drive it to zero. The planner shifts the angle
they see by a reference lean ``theta_ref = clip(kp (x_goal - x) - kd x_dot, +-lean)``: holding
the pole at ``theta_ref > 0`` accelerates the cart toward +x, and the reference falls to zero
as the cart arrives and slows. The stabiliser itself is unchanged.

The clip bounds what the cart can ask of the pole: however far or fast the cart is, the
stabiliser never sees more than ``lean`` of shift, so the pole's own error decides the force
whenever it exceeds ``lean``. A linear code of the whole state has no such bound, and once the
cart's terms saturate the code the force drives the cart further out.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from torchfield.controller import ControllerStep
from torchfield.validation import check_number, check_positive


class GoalSeeking(nn.Module):
    """Wrap any cart-pole stabiliser (``initial_state`` / ``act``) with the planning layer.

    Args:
        stabiliser: the controller whose pole angle is shifted.
        x_goal: where the cart should come to rest (m).
        kp, kd, lean: the reference's gains (rad/m, rad s/m) and its bound (rad), each positive.
        learn_gains: hold ``kp``, ``kd`` and ``lean`` as parameters, to be tuned with the
            stabiliser's (their magnitudes are used, so any sign a search gives them is safe).
    """

    def __init__(self, stabiliser: nn.Module, x_goal: float, *, kp: float = 0.1, kd: float = 0.2,
                 lean: float = 0.1, learn_gains: bool = False) -> None:
        super().__init__()
        self.stabiliser = stabiliser
        self.x_goal = float(check_number(x_goal, "x_goal"))
        gains = {n: float(check_positive(v, n)) for n, v in (("kp", kp), ("kd", kd), ("lean", lean))}
        if not isinstance(learn_gains, bool):
            raise TypeError(f"`learn_gains` must be True or False, got {learn_gains!r}")
        self.learn_gains = learn_gains
        for name, value in gains.items():
            if learn_gains:
                setattr(self, name, nn.Parameter(torch.tensor(value)))
            else:
                setattr(self, name, value)

    def initial_state(self, batch: int) -> Any:
        return self.stabiliser.initial_state(batch)

    def reference(self, observation: torch.Tensor) -> torch.Tensor:
        """``theta_ref`` ``(B,)`` of observations ``(B, 4)``."""
        x, x_dot = observation[:, 0], observation[:, 2]
        lean = abs(self.lean)  # learned gains may take either sign; their magnitudes are used
        ref = abs(self.kp) * (self.x_goal - x) - abs(self.kd) * x_dot
        return torch.where(ref > lean, lean, torch.where(ref < -lean, -lean, ref))

    def act(self, state: Any, observation: torch.Tensor) -> ControllerStep:
        theta = observation[:, 1] - self.reference(observation)
        return self.stabiliser.act(state, with_angle(observation, theta))

    def extra_repr(self) -> str:
        return f"x_goal={self.x_goal}, learn_gains={self.learn_gains}"


def with_angle(observation: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
    """``observation`` ``(B, 4)`` with its pole angle replaced by ``theta`` ``(B,)``, out of place
    (so that it traces under ``torch.func`` and ``torch.compile``)."""
    return torch.cat([observation[:, :1], theta[:, None], observation[:, 2:]], dim=1)
