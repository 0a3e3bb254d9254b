"""The comparison recurrent network of thesis section 3.6 (the stability expert).

A fully connected network of order ``Q``: ``x(n+1) = tanh((A o W_a) x(n) + W_b [mu(v); 1])``,
output ``F = force_limit * x_1(n+1)`` (the first neuron). ``A`` is the bit mask that switches
recurrent connections on or off; it is evolved as real numbers read as bits by their sign,
so one real-valued evolutionary algorithm tunes mask and weights together. The input
``v = theta + 0.5 omega`` is preprocessed into 3 fuzzy sets, negative, zero and positive
(triangular memberships over ``[-width, width]``).
"""

from __future__ import annotations

import torch
from torch import nn

from torchfield.controller import ControllerStep
from torchfield.validation import check_positive


def fuzzy3(v: torch.Tensor, width: float) -> torch.Tensor:
    """Memberships ``(B, 3)`` of ``v`` ``(B,)`` in negative, zero and positive; they sum to 1."""
    r = (v / width).clamp(-1.0, 1.0)
    return torch.stack([(-r).clamp(min=0), 1 - r.abs(), r.clamp(min=0)], dim=1)


class FuzzyRNN(nn.Module):
    """An expert: ``Q`` tanh neurons, fuzzy inputs, first neuron out.

    The stability expert sees the 3 fuzzy sets of ``v``; the positioning expert
    (``error_width`` set) also sees 3 fuzzy sets of the position error ``x_goal - x``, and
    with ``velocity_width`` set 3 more of the cart's velocity toward the goal, ``-x_dot``
    (without them it can tell how fast the cart closes in only through its own recurrence).

    Args:
        order: ``Q``, the number of neurons.
        force_limit: output scale (N).
        width: fuzzy-set width for ``v = theta + 0.5 omega`` (rad).
        error_width: fuzzy-set width for the position error (m); ``None`` for the stability expert.
        velocity_width: fuzzy-set width for the cart's velocity (m/s); needs ``error_width``.
        seed: initial weights ~ N(0, 0.5^2), the mask ~ N(0, 1) (about half the links on).
    """

    def __init__(self, order: int = 4, force_limit: float = 10.0, width: float = 0.5, seed: int = 0,
                 error_width: float | None = None, velocity_width: float | None = None) -> None:
        super().__init__()
        if isinstance(order, bool) or not isinstance(order, int) or order < 1:
            raise ValueError(f"`order` must be a positive int, got {order!r}")
        if velocity_width is not None and error_width is None:
            raise ValueError("`velocity_width` needs `error_width`: only the positioning expert sees the cart")
        g = torch.Generator().manual_seed(seed)
        self.order, self.force_limit, self.width = order, float(force_limit), float(width)
        self.error_width = None if error_width is None else float(check_positive(error_width, "error_width"))
        self.velocity_width = None if velocity_width is None else float(check_positive(velocity_width,
                                                                                         "velocity_width"))
        self.x_goal = 0.0
        inputs = 1 + 3 * (1 + (error_width is not None) + (velocity_width is not None))  # fuzzy sets + bias
        self.mask = nn.Parameter(torch.randn(order, order, generator=g))
        self.w_rec = nn.Parameter(0.5 * torch.randn(order, order, generator=g))
        self.w_in = nn.Parameter(0.5 * torch.randn(order, inputs, generator=g))

    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.zeros(batch, self.order, dtype=self.w_rec.dtype, device=self.w_rec.device)

    def act(self, state: torch.Tensor, observation: torch.Tensor) -> ControllerStep:
        v = observation[:, 1] + 0.5 * observation[:, 3]
        parts = [fuzzy3(v, self.width)]
        if self.error_width is not None:
            parts.append(fuzzy3(self.x_goal - observation[:, 0], self.error_width))
        if self.velocity_width is not None:
            parts.append(fuzzy3(-observation[:, 2], self.velocity_width))
        u = torch.cat([*parts, torch.ones_like(v)[:, None]], dim=1)
        links = self.w_rec * (self.mask > 0).to(self.w_rec.dtype)
        new = torch.tanh(state @ links.T + u @ self.w_in.T)
        return ControllerStep(self.force_limit * new[:, 0], new, u, new)


class TwoExperts(nn.Module):
    """Stability and positioning experts acting together: ``F = F_stability + F_positioning``."""

    def __init__(self, stability: FuzzyRNN, positioning: FuzzyRNN, x_goal: float = 0.0) -> None:
        super().__init__()
        self.stability, self.positioning = stability, positioning
        self.positioning.x_goal = float(x_goal)

    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.cat([self.stability.initial_state(batch), self.positioning.initial_state(batch)], dim=1)

    def act(self, state: torch.Tensor, observation: torch.Tensor) -> ControllerStep:
        q = self.stability.order
        a = self.stability.act(state[:, :q], observation)
        b = self.positioning.act(state[:, q:], observation)
        new = torch.cat([a.state, b.state], dim=1)
        return ControllerStep(a.action + b.action, new, torch.cat([a.input, b.input], dim=1), new)
