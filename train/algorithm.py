"""The ask/tell interface every search algorithm shares (fitness is maximised)."""

from __future__ import annotations

import torch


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
        if not isinstance(fitness, torch.Tensor) or fitness.shape != (expected,):
            shape = tuple(fitness.shape) if isinstance(fitness, torch.Tensor) else type(fitness).__name__
            raise ValueError(f"`fitness` must be a tensor of shape ({expected},) for the asked batch, got {shape}")
        # NaN is the worst fitness: never selected, never the best
        return torch.nan_to_num(fitness.detach().to(torch.float64), nan=-float("inf"))

    def _track_best(self, x: torch.Tensor, fitness: torch.Tensor) -> None:
        i = int(torch.argmax(fitness))
        if float(fitness[i]) > self.best_fitness:
            self.best_fitness = float(fitness[i])
            self.best = x[i].detach().clone()

    @property
    def mean_fitness(self) -> float:
        return float("nan")




class PopulationSearch(SearchAlgorithm):
    """What HAEA and the simple EA share: a population with fitness, a seeded generator,
    operators applied to the rows that drew them, and a plain-tensor state."""

    population: torch.Tensor
    fitness: torch.Tensor | None
    gen: torch.Generator
    operators: list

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

    @property
    def mean_fitness(self) -> float:
        return float("nan") if self.fitness is None else float(self.fitness[torch.isfinite(self.fitness)].mean())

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
