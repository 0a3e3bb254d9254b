"""Variation operators on flat parameter vectors (thesis section 3.4.3)."""

from __future__ import annotations

import torch

from .algorithm import check_scale


class GaussianMutation:
    """``child = parent + sigma * N(0, I)`` on the entries ``indices`` (all by default).

    With ``indices`` set to a parameter's slice of the :class:`~train.problems.params.ParameterSpace`,
    this is the thesis's "parametric mutation of the input array" or "... recurrence array";
    adding a random kernel is the kernel-space sum of eq. 3-2.
    """

    arity = 1

    def __init__(self, sigma: float = 0.3, indices: slice | torch.Tensor | None = None, name: str = "gaussian"):
        self.sigma, self.indices, self.name = check_scale(sigma, "sigma"), indices, name

    def __call__(self, parents: torch.Tensor, mates: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        noise = torch.randn(parents.shape, generator=gen, dtype=parents.dtype) * self.sigma
        if self.indices is not None:
            mask = torch.zeros(parents.shape[-1], dtype=torch.bool)
            mask[self.indices] = True
            noise = noise * mask
        return parents + noise


class BlendCrossover:
    """``child = a * parent + (1 - a) * mate``, ``a ~ U(0, 1)`` per child: a convex combination
    in kernel space (the sum and scalar product of eqs. 3-2 and 3-3)."""

    arity = 2
    name = "blend"

    def __call__(self, parents: torch.Tensor, mates: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        a = torch.rand(parents.shape[0], 1, generator=gen, dtype=parents.dtype)
        return a * parents + (1 - a) * mates
