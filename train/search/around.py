"""Where a search starts: a module's own parameters, and the operators that vary each of them.

Every search of a :class:`~train.problems.params.ParameterSpace` starts from the module's
current parameters ``x0``. A population starts as ``x0`` plus Gaussian noise of spread
``sigma``, its first individual ``x0`` itself (the hand-set parameters stay in the race), and
is varied by one Gaussian mutation per tuned parameter (the thesis's "input array" and
"recurrence array" mutations).
"""

from __future__ import annotations

import torch

from torchfield.validation import check_count, check_finite

from ..problems.params import ParameterSpace
from .algorithm import check_scale
from .operators import GaussianMutation

MAX_POPULATION = 2**20  # individuals a generation: more would not fit in memory before the first one ran


def searched(space: object) -> ParameterSpace:
    """``space``, which must be a :class:`~train.problems.params.ParameterSpace`."""
    if not isinstance(space, ParameterSpace):
        raise ValueError(f"`space` must be a ParameterSpace(module): the searches tune a module's parameters "
                         f"through it; got {type(space).__name__}")
    return space


def first_population(space: ParameterSpace, population: int, sigma: float, seed: int, minimum: int,
                     start: torch.Tensor | None = None) -> torch.Tensor:
    """``(P, D)``: ``start`` where given (checked), else ``x0 + sigma N(0, 1)`` drawn from a
    generator seeded with ``seed``, row 0 being ``x0``."""
    population = check_count(population, "population", minimum, MAX_POPULATION)
    sigma = check_scale(sigma, "sigma")
    if start is None:
        x0 = space.get().to(torch.float64)
        gen = torch.Generator().manual_seed(seed)
        start = x0 + sigma * torch.randn(population, space.dim, generator=gen, dtype=torch.float64)
        start[0] = x0  # keep the hand-set parameters in the population
        return start
    if not isinstance(start, torch.Tensor):
        raise TypeError(f"`start` must be a (P, {space.dim}) tensor, got {type(start).__name__}")
    if start.ndim != 2 or start.shape[1] != space.dim:
        raise ValueError(f"`start` must have shape (P, {space.dim}), got {tuple(start.shape)}")
    check_finite(start, "start", always=True, fix="every starting individual must be a finite parameter vector")
    return start


def mutations(space: ParameterSpace, sigma: float) -> list[GaussianMutation]:
    """One Gaussian mutation of spread ``sigma`` per tuned parameter, on its slice of the vector."""
    return [GaussianMutation(sigma, space.slice(n), name=f"mutate:{n}") for n in space.names]
