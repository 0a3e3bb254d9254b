"""The thesis's simple evolutionary algorithm (section 3.4.2): elitism, culling, rank-biased parents."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ..problems.params import ParameterSpace
from .algorithm import PopulationSearch, check_scale
from .around import first_population, mutations, searched


class SimpleEA(PopulationSearch):
    """A generational EA with elitism and culling.

    Each generation: the best ``elite`` fraction passes unchanged; the worst ``cull``
    fraction cannot breed; the other places go to offspring, each made from a parent (and,
    for a binary operator, a mate) drawn from the rest with probability falling linearly
    with rank, by an operator drawn at random (the thesis uses Gaussian mutations of the
    input and recurrence arrays and no crossover).

    Args:
        population: initial ``(P, D)``.
        operators: unary operators (``GaussianMutation``) or binary ones (``BlendCrossover``).
        elite: the fraction kept unchanged (thesis: 0.05); at least one individual.
        cull: the fraction replaced (thesis: 0.05); at least one individual.
        seed: seeds the generator.
    """

    min_population = 4  # an elite, a culled one and two parents

    @classmethod
    def around(cls, space: ParameterSpace, *, population: int = 32, sigma: float = 0.3, seed: int = 0,
               start: torch.Tensor | None = None, operators: Sequence | None = None) -> SimpleEA:
        """The EA over ``space`` from its module's parameters (:mod:`train.search.around`): the
        population ``start`` or ``population`` individuals around them (noise seeded with
        ``seed``), varied by a mutation of each tuned parameter unless ``operators`` are
        given, clipped to the space's bounds; its own draws seeded ``seed + 1``."""
        space = searched(space)
        sigma = check_scale(sigma, "sigma")
        first = first_population(space, population, sigma, seed, cls.min_population, start)
        ops = operators if operators is not None else mutations(space, sigma)
        return cls(first, ops, seed=seed + 1, bounds=(space.low, space.high))

    def __init__(self, population: torch.Tensor, operators: Sequence, *, elite: float = 0.05,
                 cull: float = 0.05, seed: int = 0, bounds: tuple[torch.Tensor, torch.Tensor] | None = None) -> None:
        for name, value in (("elite", elite), ("cull", cull)):
            if not 0 <= value < 0.5:
                raise ValueError(f"`{name}` must be a fraction in [0, 0.5), got {value!r}")
        self._setup(population, operators, seed, min_size=4)
        p = population.shape[0]
        self.n_elite = max(1, round(elite * p))
        self.n_cull = max(1, round(cull * p))
        self.bounds = bounds
        self._offspring: torch.Tensor | None = None

    def ask(self) -> torch.Tensor:
        if self.fitness is None:
            return self.population.clone()
        p = self.population.shape[0]
        order = torch.argsort(self.fitness, descending=True)
        pool = order[: p - self.n_cull]
        weights = torch.arange(pool.numel(), 0, -1, dtype=torch.float64)  # rank-linear: best gets most
        n_children = p - self.n_elite
        parents = pool[torch.multinomial(weights, n_children, replacement=True, generator=self.gen)]
        mates = pool[torch.multinomial(weights, n_children, replacement=True, generator=self.gen)]
        ops = torch.randint(len(self.operators), (n_children,), generator=self.gen)
        children = self._clip(self._vary(self.population[parents], self.population[mates], ops))
        self._elite = order[: self.n_elite]
        self._offspring = children
        return children.clone()

    def tell(self, fitness: torch.Tensor) -> None:
        if self.fitness is None:
            self.fitness = self._check_fitness(fitness, self.population.shape[0])
            self._track_best(self.population, self.fitness)
            return
        if self._offspring is None:
            raise RuntimeError("`tell` must follow `ask`")
        fitness = self._check_fitness(fitness, self._offspring.shape[0])
        self.population = torch.cat([self.population[self._elite], self._offspring])
        self.fitness = torch.cat([self.fitness[self._elite], fitness])
        self._offspring = None
        self._next_generation()

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self._offspring = None
