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


