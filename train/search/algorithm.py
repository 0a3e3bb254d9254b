"""The ask/tell interface every search algorithm shares (fitness is maximised)."""

from __future__ import annotations

import torch

from torchfield.validation import check_finite, check_positive


def check_scale(value: object, name: str) -> float:
    """``value`` (a number or a one-element tensor) must be positive and finite; returned as a float."""
    return float(check_positive(value, name))


class SearchAlgorithm:
    """``ask() -> (P, D)`` candidates to evaluate; ``tell(fitness (P,))`` with their fitness.

    Drive it from any loop::

        for _ in range(generations):
            x = algo.ask()
            algo.tell(problem.evaluate(x).fitness)

    ``best`` and ``best_fitness`` hold the best candidate seen; ``state_dict()`` returns plain
    tensors and numbers only, so checkpoints load with ``torch.load(..., weights_only=True)``.
    """

    best: torch.Tensor | None = None
    best_fitness: float = -float("inf")
    generation: int = 0

    def ask(self) -> torch.Tensor:
        raise NotImplementedError

    def tell(self, fitness: torch.Tensor) -> None:
        raise NotImplementedError

    def _check_fitness(self, fitness: torch.Tensor, expected: int) -> torch.Tensor:
        """``fitness`` (a tensor, numpy array or list of numbers) as float64 ``(expected,)``, NaN as -inf.

        ``-inf`` stays ``-inf`` (not the most negative float): a generation where every candidate
        diverged has best fitness ``-inf``, and :meth:`_track_best` never takes such a candidate.
        """
        if not isinstance(fitness, torch.Tensor):
            try:
                fitness = torch.as_tensor(fitness, dtype=torch.float64)
            except (TypeError, ValueError, RuntimeError):
                raise TypeError(f"`fitness` must be a tensor, numpy array or list of numbers, "
                                f"got {type(fitness).__name__}") from None
        if fitness.shape != (expected,):
            raise ValueError(f"`fitness` must have shape ({expected},) for the asked batch, got {tuple(fitness.shape)}")
        if fitness.is_complex() or fitness.dtype == torch.bool:
            raise TypeError(f"`fitness` must be real numbers, got {fitness.dtype}")
        fitness = fitness.detach().to("cpu", torch.float64)
        if bool((fitness == float("inf")).any()):
            raise ValueError("`fitness` holds +inf, which would be the best forever; score a diverged "
                             "candidate NaN or -inf")
        # NaN is the worst fitness: never selected, never the best
        return torch.where(torch.isnan(fitness), torch.full_like(fitness, -float("inf")), fitness)

    def _track_best(self, x: torch.Tensor, fitness: torch.Tensor) -> None:
        # only a finite fitness can be the best: with every candidate at -inf, `best` stays None
        i = int(torch.argmax(fitness))
        if float(fitness[i]) > self.best_fitness:
            self.best_fitness = float(fitness[i])
            self.best = x[i].detach().clone()




class PopulationSearch(SearchAlgorithm):
    """What HAEA and the simple EA share: a population with fitness, a seeded generator,
    operators applied to the rows that drew them, and a plain-tensor state."""

    population: torch.Tensor
    fitness: torch.Tensor | None
    gen: torch.Generator
    operators: list

    def _setup(self, population: torch.Tensor, operators, seed: int, min_size: int) -> None:
        if not isinstance(population, torch.Tensor):
            raise TypeError(f"`population` must be a (P, D) tensor with P >= {min_size}, "
                            f"got {type(population).__name__}")
        if population.ndim != 2 or population.shape[0] < min_size:
            raise ValueError(f"`population` must be a (P, D) tensor with P >= {min_size}, "
                             f"got {tuple(population.shape)}")
        check_finite(population, "population", always=True,
                     fix="every individual must be a finite parameter vector")
        if not operators:
            raise ValueError("`operators` must name at least one operator")
        self.gen = torch.Generator().manual_seed(seed)
        self.population = population.detach().clone().to(torch.float64)
        self.operators = list(operators)
        self.fitness = None

    def _vary(self, parents: torch.Tensor, mates: torch.Tensor, ops: torch.Tensor) -> torch.Tensor:
        """Children: row ``i`` is ``operators[ops[i]](parents[i], mates[i])``."""
        children = parents.clone()
        for j, op in enumerate(self.operators):
            chosen = (ops == j).nonzero().flatten()
            if chosen.numel():
                children[chosen] = op(parents[chosen], mates[chosen], self.gen)
        return children

    def _clip(self, x: torch.Tensor) -> torch.Tensor:
        bounds = getattr(self, "bounds", None)
        if bounds is None:
            return x
        return torch.minimum(torch.maximum(x, bounds[0].to(x)), bounds[1].to(x))

    def _next_generation(self) -> None:
        self.generation += 1
        self._track_best(self.population, self.fitness)

    def state_dict(self) -> dict:
        return {"population": self.population, "fitness": self.fitness, "generation": self.generation,
                "best": self.best, "best_fitness": self.best_fitness, "rng": self.gen.get_state()}

    def load_state_dict(self, state: dict) -> None:
        if state["population"].shape != self.population.shape:
            raise ValueError(f"checkpoint population {tuple(state['population'].shape)} does not match "
                             f"this run's {tuple(self.population.shape)}")
        self.population, self.fitness = state["population"], state["fitness"]
        self.generation, self.best, self.best_fitness = state["generation"], state["best"], state["best_fitness"]
        self.gen.set_state(state["rng"])
