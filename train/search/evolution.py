"""Evolution: a search algorithm driven on a problem, one generation a step."""

from __future__ import annotations

import math

import torch

from ..problems.problem import Problem
from .algorithm import SearchAlgorithm


class Evolution:
    """A trainer: each :meth:`step` is one generation, ``ask``, evaluate the population in one
    batched simulation, ``tell``.

    Args:
        problem: what is optimised (:class:`~train.problems.problem.Problem`).
        search: the algorithm, e.g. ``HAEA.around(problem.space, population=32)`` or
            ``CMAES.around(problem.space, sigma=0.3)``.

    ``step()`` returns the generation's ``best`` (the best fitness seen so far), ``mean``
    (of the finite fitnesses, ``-inf`` if none) and ``diverged`` (how many diverged).
    """

    def __init__(self, problem: Problem, search: SearchAlgorithm) -> None:
        if not callable(getattr(problem, "evaluate", None)):
            raise TypeError(f"`problem` must be a Problem, with evaluate(population); got {type(problem).__name__}")
        if not isinstance(search, SearchAlgorithm):
            raise TypeError(f"`search` must be a search algorithm (HAEA, SimpleEA, CMAES, ...), "
                            f"got {type(search).__name__}")
        self.problem, self.algorithm = problem, search

    def step(self) -> dict:
        x = self.algorithm.ask()
        result = self.problem.evaluate(x)
        self.algorithm.tell(result.fitness)
        finite = result.fitness[torch.isfinite(result.fitness)]
        return {"best": self.algorithm.best_fitness, "mean": float(finite.mean()) if finite.numel() else -math.inf,
                "diverged": int(result.diverged.sum())}

    @property
    def best(self) -> torch.Tensor | None:
        return self.algorithm.best

    @property
    def best_fitness(self) -> float:
        return self.algorithm.best_fitness

    def state_dict(self) -> dict:
        return self.algorithm.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.algorithm.load_state_dict(state)
