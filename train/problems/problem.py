"""Problems: what trainers optimise. Fitness is maximised; a loss is its negative."""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import torch
from torch import nn

from torchfield.validation import check_dt, check_finite, no_validation

from .params import ParameterSpace
from .rollout import Rollout


@dataclass
class Evaluation:
    """Fitness of a population: ``(P,)``, worst value where a sample diverged."""

    fitness: torch.Tensor
    diverged: torch.Tensor  # (P,) bool: some rollout of that individual went NaN / infinite


@runtime_checkable
class Problem(Protocol):
    """What a trainer and the run loop read of a problem.

    ``evaluate(population (P, dim))`` scores each row (fitness, maximised); ``space`` maps a
    row to the parameters of ``controller`` and back (None for a plain function of the
    vector); ``controller`` is the module a run saves in its checkpoints and restores on resume
    (None: a run keeps only the trainer's state). A problem trained by backprop also has a
    differentiable ``loss()``. The problems here subclass it; any object with these members is one.
    """

    dim: int
    space: ParameterSpace | None = None
    controller: nn.Module | None = None

    def evaluate(self, population: torch.Tensor) -> Evaluation: ...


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


def _check_population(population: torch.Tensor, dim: int) -> None:
    if not isinstance(population, torch.Tensor):
        raise TypeError(f"`population` must be a (P, {dim}) tensor, got {type(population).__name__}")
    if population.ndim != 2 or population.shape[1] != dim or population.shape[0] == 0:
        raise ValueError(f"`population` must have shape (P, {dim}) with P >= 1 individuals, "
                         f"got {tuple(population.shape)}")


def _combine(per_rollout: torch.Tensor, reduce: str = "mean", population: torch.Tensor | None = None) -> Evaluation:
    """``(P, K)`` rollout fitness -> the mean (or sum) per individual, worst (``-inf``) where any
    rollout diverged or the individual's own parameters are not finite."""
    bad = ~torch.isfinite(per_rollout).all(dim=1)
    if population is not None:
        bad = bad | ~torch.isfinite(population).all(dim=1).to(bad.device)
    value = per_rollout.mean(dim=1) if reduce == "mean" else per_rollout.sum(dim=1)
    fitness = torch.where(bad, torch.full_like(bad, -math.inf, dtype=per_rollout.dtype), value)
    return Evaluation(fitness, bad)


class RolloutProblem(Problem):
    """Tune a rollout's controller for ``fitness`` over its rollouts from K ``starts``.

    The rollout is an object the caller builds (a :class:`~train.problems.rollout.Rollout`):
    a sampled controller's :class:`~train.problems.rollout.ClosedLoop` on the cart-pole, the
    walker's :class:`~train.walker.walk.Walk`, or any module with the same members. It knows
    its starts' width, what it outputs and how a population of parameter sets runs
    (:meth:`~train.problems.rollout.Rollout.population`): a closed loop maps itself over the
    P stacked parameter sets with ``torch.func.vmap`` (or runs them as one compiled stack),
    each call simulating the K starts as a batch.

    An individual's fitness reduces its K rollouts' fitness (``reduce``: their mean or sum); a
    rollout that diverges (NaN or inf) gives that individual the worst fitness, ``-inf``, and
    is reported in :attr:`Evaluation.diverged`, without stopping the generation.

    Args:
        rollout: the closed loop, holding the controller to tune.
        starts: ``(K, rollout.start_width)`` initial states.
        fitness: higher is better, ``(K,)`` from the rollout's outputs and its ``dt``:
            ``fitness(*rollout(starts), dt)``; a closed loop's outputs are ``(states, actions)``,
            a walk's its :class:`plants.WalkRecord`.
        space: which parameters of ``rollout.controller`` are tuned (default: all that require grad).
        reduce: ``"mean"`` (default) or ``"sum"`` over an individual's K rollouts.
    """

    def __init__(self, rollout: Rollout, starts: torch.Tensor, fitness: Callable[..., torch.Tensor], *,
                 space: ParameterSpace | None = None, reduce: str = "mean") -> None:
        if not isinstance(rollout, nn.Module) or not isinstance(rollout, Rollout):
            raise TypeError("`rollout` must be a rollout module (train.problems.rollout.ClosedLoop(controller, "
                            "plant, t_end=, dt=), train.walker.walk.Walk(walker, t_end=, dt=), or a module with the "
                            f"members of train.problems.rollout.Rollout), got {type(rollout).__name__}")
        if not callable(fitness):
            raise TypeError(f"`fitness` must be a function of the rollouts and dt, got {type(fitness).__name__}")
        width = rollout.start_width
        if not isinstance(starts, torch.Tensor):
            raise TypeError(f"`starts` must be a (K, {width}) tensor, got {type(starts).__name__}")
        if starts.ndim != 2 or starts.shape[1] != width or starts.shape[0] == 0:
            raise ValueError(f"`starts` must have shape (K, {width}) with K >= 1, got {tuple(starts.shape)}")
        # a NaN start would be scored (as diverged, -inf) every generation instead of fixed once
        check_finite(starts, "starts", always=True, fix="pass finite starts")
        check_dt(rollout.dt, dtype=starts.dtype if starts.is_floating_point() else None)
        if reduce not in ("mean", "sum"):
            raise ValueError(f"`reduce` must be 'mean' or 'sum', got {reduce!r}")
        self.rollout, self.starts, self.fitness, self.reduce = rollout, starts, fitness, reduce
        self.controller = rollout.controller
        self.space = space or ParameterSpace(self.controller)
        self.dim = self.space.dim

    def _score(self, outputs: tuple, rollouts: int) -> torch.Tensor:
        value = self.fitness(*outputs, self.rollout.dt)
        if not isinstance(value, torch.Tensor) or not value.is_floating_point() or value.shape != (rollouts,):
            got = (f"a {value.dtype} tensor of shape {tuple(value.shape)}" if isinstance(value, torch.Tensor)
                   else type(value).__name__)
            raise ValueError(f"`fitness` must return one floating value per rollout, a ({rollouts},) tensor; "
                             f"got {got}")
        return value

    def evaluate(self, population: torch.Tensor) -> Evaluation:
        """Fitness of ``(P, D)`` parameter vectors, the rollout's way of running a population
        (see the class docstring). An individual with a NaN or inf parameter is diverged,
        whatever its rollouts give."""
        _check_population(population, self.dim)
        with torch.no_grad(), no_validation():
            per_rollout = self.rollout.population(self.space.stacked(population), self.starts, self._score)
        return _combine(per_rollout, self.reduce, population)

    def evaluate_loop(self, population: torch.Tensor) -> Evaluation:
        """The same, one individual at a time through the module itself (the reference the
        population path must equal)."""
        _check_population(population, self.dim)
        out = []
        saved = self.space.get()
        try:
            with torch.no_grad(), no_validation():
                for x in population:
                    if not bool(torch.isfinite(x).all()):  # never written into the module: diverged
                        out.append(torch.full(self.starts.shape[:1], float("nan"), dtype=x.dtype))
                        continue
                    self.space.set(x)
                    out.append(self._score(self.rollout(self.starts), self.starts.shape[0]))
        finally:
            self.space.set(saved)
        return _combine(torch.stack(out), self.reduce, population)

    def loss(self) -> torch.Tensor:
        """``-fitness`` of the module's current parameters, reduced over the K rollouts as
        :meth:`evaluate` reduces them, differentiable (for BPTT)."""
        fitness = self._score(self.rollout(self.starts), self.starts.shape[0])
        return -(fitness.sum() if self.reduce == "sum" else fitness.mean())


REMEMBERED = 1024  # vectors whose part fitnesses a ProblemSum keeps


class ProblemSum(Problem):
    """Several problems over one module and space, their fitnesses added: an objective made of
    rollouts of different lengths or starts (say, effort over a long walk plus a penalty for
    each start of a shorter check that falls).

    Each part evaluates the population its own way; an individual diverges where any part that
    evaluated it does. The parts run in order, and an individual whose fitness is already
    ``-inf`` (a part's worst value: a fall, a divergence) is left out of the later parts, whose
    values cannot raise it (each part's fitness is finite or ``-inf``). Each part's fitness of
    the last :data:`REMEMBERED` vectors evaluated is kept (:meth:`part_fitness`), so that a run's
    report of its best vector does not walk it again; the module's settings outside the search
    space are taken to stay as they are meanwhile.
    """

    def __init__(self, *parts: RolloutProblem) -> None:
        if not parts:
            raise ValueError("`ProblemSum` needs at least one problem")
        first = parts[0]
        for p in parts[1:]:
            if p.controller is not first.controller or p.space is not first.space:
                raise ValueError("every part of a ProblemSum must tune the same controller through one "
                                 "ParameterSpace object: pass space=the same space to each part")
        self.parts = parts
        self.controller, self.space, self.dim = first.controller, first.space, first.dim
        self._remembered: OrderedDict[bytes, list[float | None]] = OrderedDict()

    def evaluate(self, population: torch.Tensor) -> Evaluation:
        first = self.parts[0].evaluate(population)
        fitness, diverged = first.fitness.clone(), first.diverged.clone()
        values = [first.fitness.tolist()] + [[None] * len(fitness) for _ in self.parts[1:]]
        for j, part in enumerate(self.parts[1:], 1):
            open_ = (fitness > -math.inf).nonzero().flatten()  # NaN is not open: it stays NaN
            if open_.numel() == 0:
                break
            result = part.evaluate(population if open_.numel() == fitness.numel() else population[open_.cpu()])
            fitness = fitness.to(torch.promote_types(fitness.dtype, result.fitness.dtype))  # as `a + b` would
            fitness[open_] += result.fitness.to(fitness.device, fitness.dtype)
            diverged[open_] |= result.diverged.to(diverged.device)
            for i, value in zip(open_.tolist(), result.fitness.tolist()):
                values[j][i] = value
        for i, x in enumerate(population):
            self._remember(x, [v[i] for v in values])
        return Evaluation(fitness, diverged)

    @staticmethod
    def _key(x: torch.Tensor) -> bytes:
        return x.detach().to("cpu", torch.float64).contiguous().numpy().tobytes()

    def _remember(self, x: torch.Tensor, values: list[float | None]) -> None:
        key = self._key(x)
        self._remembered[key] = values
        self._remembered.move_to_end(key)
        while len(self._remembered) > REMEMBERED:
            self._remembered.popitem(last=False)

    def part_fitness(self, x: torch.Tensor) -> list[float]:
        """Each part's fitness of the vector ``x`` ``(D,)``: as the last evaluation of it gave them
        (a generation's, say), or evaluated now for the parts it was left out of, or all of them
        for a vector not evaluated lately."""
        if not isinstance(x, torch.Tensor) or x.shape != (self.dim,):
            raise ValueError(f"`x` must be one vector of shape ({self.dim},), got "
                             f"{tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__}")
        known = self._remembered.get(self._key(x), [None] * len(self.parts))
        values = [float(part.evaluate(x[None]).fitness[0]) if value is None else value
                  for part, value in zip(self.parts, known)]
        self._remember(x, values)
        return values

    def loss(self) -> torch.Tensor:
        return sum(p.loss() for p in self.parts)
