"""HAEA, the Hybrid Adaptive Evolutionary Algorithm (J. Gomez, "Self adaptation of operator rates in
evolutionary algorithms", GECCO 2004), as used by the thesis."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ..problems.params import ParameterSpace
from .algorithm import PopulationSearch, check_scale
from .around import first_population, mutations, searched
from .operators import BlendCrossover


class HAEA(PopulationSearch):
    """Each individual carries its own operator rates and learns which operator serves it.

    Per generation and per individual ``x_i``:

    1. pick an operator by roulette on ``r_i``; apply it to ``x_i`` (and, for a binary
       operator, to a mate chosen by a tournament of two) to make one child;
    2. draw ``d ~ U(0, 1)``: multiply the chosen rate by ``1 + d`` if the child is strictly
       better than ``x_i``, else by ``1 - d``; normalise ``r_i``;
    3. keep the better of ``x_i`` and the child (ties go to the child), with ``r_i``.

    ``ask`` returns the initial population first (to be evaluated), then one child per
    individual each generation; ``tell`` takes their fitness.

    Args:
        population: initial ``(P, D)`` individuals.
        operators: e.g. ``[GaussianMutation(0.3, input_slice), GaussianMutation(0.3, recurrent_slice),
            BlendCrossover()]``.
        seed: seeds the algorithm's own generator (runs are reproducible bit for bit on CPU).
        bounds: optional ``(low, high)`` tensors; children are clipped to them.
    """

    min_population = 2  # an individual and a mate

    @classmethod
    def around(cls, space: ParameterSpace, *, population: int = 32, sigma: float = 0.3, seed: int = 0,
               start: torch.Tensor | None = None, operators: Sequence | None = None) -> HAEA:
        """HAEA over ``space`` from its module's parameters (:mod:`train.search.around`): the
        population ``start`` or ``population`` individuals around them (noise seeded with
        ``seed``), varied by a mutation of each tuned parameter and the blend crossover unless
        ``operators`` are given, clipped to the space's bounds; its own draws seeded ``seed + 1``."""
        space = searched(space)
        sigma = check_scale(sigma, "sigma")
        first = first_population(space, population, sigma, seed, cls.min_population, start)
        ops = operators if operators is not None else mutations(space, sigma) + [BlendCrossover()]
        return cls(first, ops, seed=seed + 1, bounds=(space.low, space.high))

    def __init__(self, population: torch.Tensor, operators: Sequence, *, seed: int = 0,
                 bounds: tuple[torch.Tensor, torch.Tensor] | None = None, random_rates: bool = False) -> None:
        self._setup(population, operators, seed, min_size=2)
        p, n = population.shape[0], len(self.operators)
        rates = torch.rand(p, n, generator=self.gen, dtype=torch.float64) if random_rates else torch.ones(p, n)
        self.rates = (rates / rates.sum(dim=1, keepdim=True)).to(torch.float64)
        self.bounds = bounds
        self._children: torch.Tensor | None = None
        self._ops: torch.Tensor | None = None
        self.last: dict[str, torch.Tensor] = {}

    def _tournament(self, size: int) -> torch.Tensor:
        p = self.population.shape[0]
        a = torch.randint(p, (size,), generator=self.gen)
        b = torch.randint(p, (size,), generator=self.gen)
        return torch.where(self.fitness[a] >= self.fitness[b], a, b)

    def ask(self) -> torch.Tensor:
        if self.fitness is None:
            return self.population.clone()
        p = self.population.shape[0]
        ops = torch.multinomial(self.rates, 1, generator=self.gen)[:, 0]
        children = self._vary(self.population, self.population[self._tournament(p)], ops)
        children = self._clip(children)
        self._children, self._ops = children, ops
        return children.clone()

    def tell(self, fitness: torch.Tensor) -> None:
        fitness = self._check_fitness(fitness, self.population.shape[0])
        if self.fitness is None:
            self.fitness = fitness
            self._track_best(self.population, fitness)
            return
        if self._children is None:
            raise RuntimeError("`tell` must follow `ask`")
        d = torch.rand(fitness.shape[0], generator=self.gen, dtype=torch.float64)
        improved = fitness > self.fitness
        rows = torch.arange(fitness.shape[0])
        factor = torch.where(improved, 1 + d, 1 - d)
        self.rates[rows, self._ops] *= factor
        self.rates /= self.rates.sum(dim=1, keepdim=True)
        keep_child = fitness >= self.fitness
        self.population = torch.where(keep_child[:, None], self._children, self.population)
        self.fitness = torch.where(keep_child, fitness, self.fitness)
        self.last = {"ops": self._ops, "d": d, "improved": improved}
        self._children = None
        self._next_generation()

    def state_dict(self) -> dict:
        return {**super().state_dict(), "rates": self.rates}

    def load_state_dict(self, state: dict) -> None:
        if state["rates"].shape != self.rates.shape:
            raise ValueError(f"checkpoint rates {tuple(state['rates'].shape)} do not match this run's "
                             f"{tuple(self.rates.shape)} (population x operators)")
        super().load_state_dict(state)
        self.rates = state["rates"]
        self._children = None
