"""Problems: what trainers optimise. Fitness is maximised; a loss is its negative."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from plants.plant import Plant
from torchfield.validation import no_validation

from .params import ParameterSpace
from .rollout import ClosedLoop


@dataclass
class Evaluation:
    """Fitness of a population: ``(P,)``, worst value where a sample diverged."""

    fitness: torch.Tensor
    diverged: torch.Tensor  # (P,) bool: some rollout of that individual went NaN / infinite


class Problem:
    """Base: ``evaluate(population (P, D)) -> Evaluation`` and a differentiable ``loss()``."""

    space: ParameterSpace | None = None
    dim: int

    def evaluate(self, population: torch.Tensor) -> Evaluation:
        raise NotImplementedError


class FunctionProblem(Problem):
    """A plain test function of the vector, ``fitness = -fn(x)`` (so minimising ``fn``).

    ``fn`` maps ``(P, D)`` to ``(P,)``.
    """

    def __init__(self, fn: Callable[[torch.Tensor], torch.Tensor], dim: int) -> None:
        self.fn, self.dim = fn, dim

    def evaluate(self, population: torch.Tensor) -> Evaluation:
        values = -self.fn(population)
        return _sanitise(values)


def _sanitise(fitness: torch.Tensor) -> Evaluation:
    bad = ~torch.isfinite(fitness)
    return Evaluation(torch.where(bad, torch.full_like(fitness, -math.inf), fitness), bad)


def _combine(per_rollout: torch.Tensor) -> Evaluation:
    """``(P, K)`` rollout fitness -> the mean per individual, worst (``-inf``) where any rollout diverged."""
    bad = ~torch.isfinite(per_rollout).all(dim=1)
    fitness = torch.where(bad, torch.full_like(bad, -math.inf, dtype=per_rollout.dtype), per_rollout.mean(dim=1))
    return Evaluation(fitness, bad)


class RolloutProblem(Problem):
    """Tune ``controller`` on ``plant`` from K initial states.

    The population is evaluated in one batched simulation: the P parameter sets are stacked
    (``ParameterSpace.stacked``) and ``torch.func.vmap`` maps ``functional_call`` of the
    closed loop over them, each call simulating the K initial states as a batch, so P x K
    rollouts run as one. An individual's fitness is the mean over its K rollouts; a rollout
    that diverges (NaN or inf) gives that individual the worst fitness, ``-inf``, and is
    reported in :attr:`Evaluation.diverged`, without stopping the generation.

    Args:
        controller: the module to tune.
        plant: the plant.
        initial_states: ``(K, S)``.
        t_end, dt: rollout length and step.
        fitness: ``(states (T+1, N, S), actions (T, N), dt) -> (N,)``, higher is better.
        space: which parameters are tuned (default: all that require grad).
    """

    def __init__(
        self,
        controller: nn.Module,
        plant: Plant,
        initial_states: torch.Tensor,
        *,
        t_end: float,
        dt: float,
        fitness: Callable[[torch.Tensor, torch.Tensor, float], torch.Tensor],
        space: ParameterSpace | None = None,
        truncate: int | None = None,
        checkpoint_every: int | None = None,
    ) -> None:
        if initial_states.ndim != 2 or initial_states.shape[1] != plant.state_dim:
            raise ValueError(
                f"`initial_states` must have shape (K, {plant.state_dim}), got {tuple(initial_states.shape)}"
            )
        steps = round(t_end / dt)
        if steps < 1:
            raise ValueError(f"`t_end`={t_end} is shorter than one step of `dt`={dt}")
        self.loop = ClosedLoop(controller, plant, dt=dt, steps=steps, truncate=truncate,
                               checkpoint_every=checkpoint_every)
        self.controller, self.plant = controller, plant
        self.initial_states = initial_states
        self.dt, self.fitness_fn = dt, fitness
        self.space = space or ParameterSpace(controller)
        self.dim = self.space.dim

    def _fitness(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.fitness_fn(states, actions, self.dt)

    def evaluate(self, population: torch.Tensor) -> Evaluation:
        """Fitness of ``(P, D)`` parameter vectors, all P x K rollouts in one batched simulation."""
        params = {f"controller.{k}": v for k, v in self.space.stacked(population).items()}
        x0 = self.initial_states

        def one(p: dict[str, torch.Tensor]) -> torch.Tensor:
            states, actions = torch.func.functional_call(self.loop, p, (x0,))
            return self._fitness(states, actions)

        with torch.no_grad(), no_validation():
            per_rollout = torch.func.vmap(one, randomness="same")(params)  # (P, K)
        return _combine(per_rollout)

    def evaluate_loop(self, population: torch.Tensor) -> Evaluation:
        """The same, one individual at a time (the reference the batched path must equal)."""
        out = []
        saved = self.space.get()
        try:
            with torch.no_grad(), no_validation():
                for x in population:
                    self.space.set(x)
                    states, actions = self.loop(self.initial_states)
                    out.append(self._fitness(states, actions))
        finally:
            self.space.set(saved)
        per_rollout = torch.stack(out)
        return _combine(per_rollout)

    def loss(self) -> torch.Tensor:
        """``-mean fitness`` of the module's current parameters, differentiable (for BPTT)."""
        states, actions = self.loop(self.initial_states)
        return -self._fitness(states, actions).mean()
