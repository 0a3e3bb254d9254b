"""Fitting an architecture's parameters to recorded activations by gradient descent.

The loss is the mean squared difference between the run's recorded fields and the data,

    L(theta) = mean over fields, steps and cells of (u_theta - u_data)^2,

over the parameters named ``"label.parameter"``, each optimised as a factor of its starting
value (so that resting levels near -5 and amplitudes near 20 move at one rate). The gradient
comes from autograd through the run (:func:`autograd_gradient`) or from central differences,
two runs per parameter (:func:`difference_gradient`); Adam takes the steps.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import torch

from .architecture import Architecture

Loss = Callable[[torch.Tensor], torch.Tensor]  # factors (P,) -> loss ()
Gradient = Callable[[Loss, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def autograd_gradient(loss: Loss, factors: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(L, dL/dfactors)`` by backpropagation through the run."""
    x = factors.detach().requires_grad_()
    value = loss(x)
    (grad,) = torch.autograd.grad(value, x)
    return value.detach(), grad


def difference_gradient(loss: Loss, factors: torch.Tensor, h: float = 1e-6) -> tuple[torch.Tensor, torch.Tensor]:
    """``(L, dL/dfactors)`` by central differences of step ``h``: ``2 P + 1`` runs."""
    with torch.no_grad():
        value = loss(factors)
        grad = torch.empty_like(factors)
        for i in range(factors.numel()):
            step = torch.zeros_like(factors)
            step[i] = h
            grad[i] = (loss(factors + step) - loss(factors - step)) / (2 * h)
    return value, grad


@dataclass
class Fit:
    """What :func:`fit` found: the values by name, the loss after each iteration, and the time."""

    values: dict[str, float]
    losses: list[float] = field(default_factory=list)
    seconds: float = 0.0


def fit(arch: Architecture, data: Mapping[str, torch.Tensor], names: Sequence[str], *, steps: int,
        start: Mapping[str, float] | None = None, iterations: int = 100, lr: float = 0.02,
        gradient: Gradient = autograd_gradient, tol: float = 0.0) -> Fit:
    """Fit the parameters ``names`` so that ``arch.run(steps)`` reproduces ``data``.

    Args:
        arch: the architecture (its own parameters are left as they are).
        data: ``{label: (steps, rows, cols)}``, the activations to reproduce.
        names: the parameters fitted, ``"label.parameter"``.
        steps: the run's length.
        start: the starting values (default: the architecture's own).
        iterations: Adam steps at most.
        lr: Adam's rate, on the factors of the starting values.
        gradient: :func:`autograd_gradient` or :func:`difference_gradient`.
        tol: stop once the loss is at most this.

    Returns:
        the values found, the loss history and the seconds taken.

    Raises:
        ValueError: a name that is not ``label.parameter`` of the architecture, a label of
            ``data`` it does not record, or data of the wrong shape.
    """
    initial = {}
    for name in names:
        label, _, parameter = str(name).rpartition(".")
        if label not in arch.index or parameter not in arch[label].numbers:
            raise ValueError(f"`names`: {name!r} is no 'label.parameter' of the architecture")
        initial[name] = float(start[name]) if start and name in start else float(getattr(arch[label], parameter))
        if initial[name] == 0.0:
            raise ValueError(f"`start`: {name!r} starts at 0, which a factor cannot move; start it elsewhere")
    labels = list(data)
    scale = torch.tensor([initial[n] for n in names], dtype=torch.float64)

    def loss(factors: torch.Tensor) -> torch.Tensor:
        overrides = {n: (factors[i] * scale[i]).to(getattr(arch[n.rpartition(".")[0]], n.rpartition(".")[2]).dtype)
                     for i, n in enumerate(names)}
        out = arch.run(steps, record=labels, overrides=overrides)
        return torch.stack([((out[k] - data[k].to(out[k])) ** 2).mean() for k in labels]).mean()

    factors = torch.ones(len(names), dtype=torch.float64)
    moment, square = torch.zeros_like(factors), torch.zeros_like(factors)
    beta1, beta2, eps = 0.9, 0.999, 1e-12
    result = Fit({})
    began = time.perf_counter()
    for k in range(1, iterations + 1):
        value, grad = gradient(loss, factors)
        result.losses.append(float(value))
        if float(value) <= tol:
            break
        moment = beta1 * moment + (1 - beta1) * grad
        square = beta2 * square + (1 - beta2) * grad**2
        factors = factors - lr * (moment / (1 - beta1**k)) / ((square / (1 - beta2**k)).sqrt() + eps)
    result.seconds = time.perf_counter() - began
    result.values = {n: float(factors[i] * scale[i]) for i, n in enumerate(names)}
    return result
