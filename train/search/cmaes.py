"""CMA-ES through the ``cma`` package (pycma), behind the shared ask/tell interface."""

from __future__ import annotations

import numpy as np
import torch

from torchfield.validation import check_count, check_finite

from ..problems.params import ParameterSpace
from .algorithm import SearchAlgorithm, check_scale
from .around import MAX_POPULATION, searched


class StandardNormal:
    """``randn(*shape)``: standard normal draws from its own seeded numpy generator. A class, not a
    closure, so that the strategy holding it pickles (and deep-copies) with its generator's state."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, *shape: int) -> np.ndarray:
        return self.rng.standard_normal(shape)


class CMAES(SearchAlgorithm):
    """Covariance-matrix adaptation (Hansen), maximising fitness (``cma`` minimises ``-fitness``).

    Args:
        x0: start mean ``(D,)``, finite.
        sigma0: initial step size, positive and finite.
        popsize: candidates per generation, a whole number >= 2 (``cma``'s default ``4 + 3 ln D`` if None).
        seed: ``cma``'s seed (must be positive).
        bounds: optional ``(low, high)`` floats or ``(D,)`` tensors.
    """

    min_population = 2

    @classmethod
    def around(cls, space: ParameterSpace, *, population: int = 32, sigma: float = 0.3, seed: int = 0) -> CMAES:
        """CMA-ES over ``space`` from its module's parameters, ``population`` candidates a
        generation, step ``sigma``, bounded where the space is; ``cma`` seeded ``seed + 1``."""
        space = searched(space)
        population = check_count(population, "population", cls.min_population, MAX_POPULATION)
        sigma = check_scale(sigma, "sigma")
        bounded = bool(torch.isfinite(space.low).any() or torch.isfinite(space.high).any())
        bounds = (space.low.numpy(), space.high.numpy()) if bounded else None
        return cls(space.get().to(torch.float64), sigma, popsize=population, seed=seed + 1, bounds=bounds)

    def __init__(self, x0: torch.Tensor, sigma0: float, *, popsize: int | None = None, seed: int = 1,
                 bounds: tuple | None = None) -> None:
        import cma

        if not isinstance(x0, torch.Tensor):
            raise TypeError(f"`x0` must be a (D,) tensor, got {type(x0).__name__}")
        if x0.ndim != 1:
            raise ValueError(f"`x0` must have shape (D,), got {tuple(x0.shape)}")
        check_finite(x0, "x0", always=True, fix="start the search from a finite mean")
        sigma0 = check_scale(sigma0, "sigma0")
        if popsize is not None:
            popsize = check_count(popsize, "popsize", 2)
        seed = int(seed) if seed > 0 else 1
        # cma samples from numpy's global RNG by default; its own generator keeps a run (and its
        # replayed resume) independent of anything else that draws random numbers
        opts = {"seed": seed, "verbose": -9, "randn": StandardNormal(seed)}
        if popsize is not None:
            opts["popsize"] = popsize
        if bounds is not None:
            opts["bounds"] = [np.asarray(b, dtype=float).tolist() for b in bounds]
        self.es = cma.CMAEvolutionStrategy(x0.detach().double().numpy(), sigma0, opts)
        self.dtype = torch.float64
        self._asked: list | None = None
        self._history: list[torch.Tensor] = []  # every told fitness: the state, replayable
        self._asked_history: list[torch.Tensor] = []

    def ask(self) -> torch.Tensor:
        self._asked = self.es.ask()
        return torch.tensor(np.array(self._asked), dtype=self.dtype)

    def tell(self, fitness: torch.Tensor) -> None:
        if self._asked is None:
            raise RuntimeError("`tell` must follow `ask`")
        fitness = self._check_fitness(fitness, len(self._asked))
        x = torch.tensor(np.array(self._asked), dtype=self.dtype)
        # cma minimises; a diverged candidate (-inf fitness) gets a large finite cost
        cost = torch.where(torch.isfinite(fitness), -fitness, torch.full_like(fitness, 1e300))
        self.es.tell(self._asked, cost.tolist())
        self._track_best(x, fitness)
        self._asked = None
        self.generation += 1
        self._history.append(fitness.clone())
        self._asked_history.append(x)

    def state_dict(self) -> dict:
        """The told fitness of every generation. ``cma``'s strategy object is not a plain tensor
        structure, so a resumed run rebuilds it by replaying ask/tell from the same seed: the
        restored state is exactly the uninterrupted one, and the file loads with ``weights_only``."""
        return {"history": list(self._history), "asked": list(self._asked_history), "generation": self.generation}

    def load_state_dict(self, state: dict) -> None:
        if self.generation:
            raise RuntimeError("load a CMAES state into a freshly constructed CMAES (same x0, sigma0, seed)")
        for g, fitness in enumerate(state["history"]):
            x = self.ask()
            if "asked" in state and not torch.equal(x, state["asked"][g]):
                raise ValueError(f"replaying the CMA-ES state diverged at generation {g}: was it built with the "
                                 "same x0, sigma0, popsize, seed and bounds?")
            self.tell(fitness)
        if self.generation != state["generation"]:
            raise ValueError(f"replayed {self.generation} generations, checkpoint has {state['generation']}")

    @property
    def mean(self) -> torch.Tensor:
        return torch.tensor(self.es.mean, dtype=self.dtype)
