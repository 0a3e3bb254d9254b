"""Firing-rate functions ``f(u)`` of a neural field.

``Heaviside`` is the thesis's firing function. Its forward pass is the exact step
``f(u) = 1 if u > threshold else 0``; its backward pass uses the derivative of the
sigmoid ``1 / (1 + exp(-beta (u - threshold)))`` instead of the step's zero/infinite
derivative (a surrogate gradient), so a Heaviside field trains by backprop.

Each takes ``device=`` and ``dtype=`` for its parameters and buffers, which follow later
dtype casts exactly (see :mod:`torchfield.exact`).
"""

from __future__ import annotations

import torch
from torch import nn

from .exact import ExactValues, constant
from .validation import check_positive, in_transform, shown


class _SurrogateStep(torch.autograd.Function):
    """Exact step forward, sigmoid-derivative backward. Works under torch.func (vmap, grad)."""

    generate_vmap_rule = True

    @staticmethod
    def forward(u: torch.Tensor, threshold: torch.Tensor, beta: float) -> torch.Tensor:
        if in_transform(u, threshold):
            return (u > threshold).to(u.dtype)
        # writing the comparison straight into a float tensor is one pass; bool-then-cast is
        # several times slower on CPU
        return torch.gt(u, threshold, out=torch.empty_like(u))

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        u, threshold, beta = inputs
        ctx.save_for_backward(u, threshold)
        ctx.beta = beta

    @staticmethod
    def backward(ctx, grad_output: torch.Tensor):
        u, threshold = ctx.saved_tensors
        s = torch.sigmoid(ctx.beta * (u - threshold))
        slope = ctx.beta * s * (1 - s)
        # the threshold is a fixed buffer, so it gets no gradient
        return grad_output * slope, None, None


class Heaviside(ExactValues):
    """``f(u) = 1[u > threshold]`` with a sigmoid surrogate gradient of steepness ``beta``.

    Args:
        threshold: firing threshold (a fixed buffer).
        beta: steepness of the surrogate sigmoid used in the backward pass only.

    Shape: any; elementwise.
    """

    def __init__(self, threshold: float = 0.0, beta: float = 10.0, *, device=None, dtype=None) -> None:
        super().__init__()
        self.beta = float(check_positive(beta, "beta"))
        self.exact_buffer("threshold", constant, float(threshold), device=device, dtype=dtype)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        transformed = in_transform(u)
        if torch.is_grad_enabled() and (u.requires_grad or transformed):
            return _SurrogateStep.apply(u, self.threshold, self.beta)
        # no gradient wanted: skip the autograd.Function machinery (most of the cost at small
        # sizes, and more under vmap); out= has no batching rule, so not inside transforms
        if transformed:
            return (u > self.threshold).to(u.dtype)
        return torch.gt(u, self.threshold, out=torch.empty_like(u))

    def extra_repr(self) -> str:
        return f"threshold={shown(self.threshold)}, beta={self.beta:.4g}"


class Sigmoid(ExactValues):
    """``f(u) = 1 / (1 + exp(-beta (u - threshold)))``; ``beta`` and ``threshold`` are parameters."""

    def __init__(self, beta: float = 1.0, threshold: float = 0.0, *, device=None, dtype=None) -> None:
        super().__init__()
        check_positive(beta, "beta")
        self.exact_parameter("beta", constant, float(beta), device=device, dtype=dtype)
        self.exact_parameter("threshold", constant, float(threshold), device=device, dtype=dtype)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.beta * (u - self.threshold))

    def extra_repr(self) -> str:
        return f"beta={shown(self.beta)}, threshold={shown(self.threshold)}"


class TanhRate(ExactValues):
    """``f(u) = (1 + tanh(mu u)) / 2``, the rate function of the CPG literature; ``mu`` is a parameter."""

    def __init__(self, mu: float = 1.0, *, device=None, dtype=None) -> None:
        super().__init__()
        check_positive(mu, "mu")
        self.exact_parameter("mu", constant, float(mu), device=device, dtype=dtype)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        return 0.5 * (1 + torch.tanh(self.mu * u))

    def extra_repr(self) -> str:
        return f"mu={shown(self.mu)}"


class Identity(nn.Module):
    """``f(u) = u``: a linear field, or a connection that passes an input layer through unchanged."""

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        return u
