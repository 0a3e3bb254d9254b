"""Firing-rate functions ``f(u)`` of a neural field.

``Heaviside`` is the thesis's firing function. Its forward pass is the exact step
``f(u) = 1 if u > threshold else 0``; its backward pass uses the derivative of the
sigmoid ``1 / (1 + exp(-beta (u - threshold)))`` instead of the step's zero/infinite
derivative (a surrogate gradient), so a Heaviside field trains by backprop.

Each takes ``device=`` and ``dtype=`` for its parameters and buffers, which follow later
dtype casts exactly (see :mod:`torchfield.exact`).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .exact import ExactValues, constant
from .validation import check_finite, check_number, check_positive, check_positive_in, in_transform, shown


def _step(u: torch.Tensor, threshold: torch.Tensor, transformed: bool) -> torch.Tensor:
    """``1[u > threshold]`` in ``u``'s dtype, and NaN where ``u`` is NaN: a NaN potential must not
    pass for a cell at rest (``NaN > threshold`` is False), or a diverged field would fire nothing
    and a controller read out a believable action."""
    # u.clamp(0, 0) is 0 everywhere (+-inf included) but NaN at NaN, so adding it keeps every
    # finite and infinite step exact; one float pass, much cheaper than isnan + where on CPU
    if transformed:  # out= and in-place fast paths have no batching rule
        return (u > threshold).to(u.dtype) + u.clamp(0.0, 0.0)
    # writing the comparison straight into a float tensor is one pass; bool-then-cast is
    # several times slower on CPU. The NaN mask is a bool tensor, an eighth of a float64
    # temporary: a large float temporary per call cost a field step 20% at batch 400
    fired = torch.gt(u, threshold, out=torch.empty_like(u))
    return fired.masked_fill_(torch.isnan(u), math.nan)


class _SurrogateStep(torch.autograd.Function):
    """Exact step forward, sigmoid-derivative backward. Works under torch.func (vmap, grad)."""

    generate_vmap_rule = True

    @staticmethod
    def forward(u: torch.Tensor, threshold: torch.Tensor, beta: float) -> torch.Tensor:
        return _step(u, threshold, in_transform(u, threshold))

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
    """``f(u) = 1[u > threshold]`` with a sigmoid surrogate gradient of steepness ``beta``; a NaN
    potential gives NaN (never "not firing").

    Args:
        threshold: firing threshold (a fixed buffer).
        beta: steepness of the surrogate sigmoid used in the backward pass only.

    Shape: any; elementwise.
    """

    def __init__(self, threshold: float = 0.0, beta: float = 10.0, *, device=None, dtype=None) -> None:
        super().__init__()
        self.beta = float(check_positive(beta, "beta"))
        self.exact_buffer("threshold", constant, float(check_number(threshold, "threshold")), device=device,
                          dtype=dtype)
        check_finite(self.threshold, "threshold", always=True,
                     fix=f"it overflows {self.threshold.dtype}; pass a smaller `threshold`")
        # the surrogate slope is computed in the threshold's dtype: beta=1e39 is inf in float32
        check_positive_in(self.beta, "beta", self.threshold.dtype, inverse=False)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        transformed = in_transform(u)
        if torch.is_grad_enabled() and (u.requires_grad or transformed):
            return _SurrogateStep.apply(u, self.threshold, self.beta)
        # no gradient wanted: skip the autograd.Function machinery (most of the cost at small
        # sizes, and more under vmap)
        return _step(u, self.threshold, transformed)

    def extra_repr(self) -> str:
        return f"threshold={shown(self.threshold)}, beta={self.beta:.4g}"


class Sigmoid(ExactValues):
    """``f(u) = 1 / (1 + exp(-beta (u - threshold)))``; ``beta`` and ``threshold`` are parameters."""

    def __init__(self, beta: float = 1.0, threshold: float = 0.0, *, device=None, dtype=None) -> None:
        super().__init__()
        check_positive(beta, "beta")
        check_number(threshold, "threshold")
        self.exact_parameter("beta", constant, float(beta), device=device, dtype=dtype)
        check_positive_in(float(beta), "beta", self.beta.dtype, inverse=False)  # 1e39 is inf in float32
        self.exact_parameter("threshold", constant, float(threshold), device=device, dtype=dtype)
        check_finite(self.threshold, "threshold", always=True,
                     fix=f"it overflows {self.threshold.dtype}; pass a smaller `threshold`")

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
        check_positive_in(float(mu), "mu", self.mu.dtype, inverse=False)  # 1e39 is inf in float32

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        return 0.5 * (1 + torch.tanh(self.mu * u))

    def extra_repr(self) -> str:
        return f"mu={shown(self.mu)}"


class Identity(nn.Module):
    """``f(u) = u``: a linear field, or a connection that passes an input layer through unchanged."""

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        return u
