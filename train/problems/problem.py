"""Problems: what trainers optimise. Fitness is maximised; a loss is its negative."""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import torch
from torch import nn

from plants import compiled as compiled_chunks
from plants.hybrid import grid_steps
from plants.plant import Plant
from plants.population import NotMappable, population_walker
from plants.walking import CHUNKED_MAX_BATCH
from torchfield.validation import check_dt, check_finite, check_positive, no_validation

from .params import ParameterSpace
from .rollout import ClosedLoop, PopulationSampled, closed_loop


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
    """Tune ``controller`` on ``plant`` from K initial states, on either plant.

    The rollout module comes from :func:`~train.problems.rollout.closed_loop`: a sampled controller's
    :class:`~train.problems.rollout.ClosedLoop` (the cart-pole), or the walker's :class:`~train.problems.rollout.Walk`,
    whose controller is its hip's gain law. An individual's fitness reduces its K rollouts'
    fitness (``reduce``: their mean or sum); a rollout that diverges (NaN or inf) gives that
    individual the worst fitness, ``-inf``, and is reported in :attr:`Evaluation.diverged`,
    without stopping the generation.

    Without events, a population is evaluated in one batched simulation: the P parameter sets
    are stacked (``ParameterSpace.stacked``) and ``torch.func.vmap`` maps ``functional_call``
    of the loop over them, each call simulating the K initial states as a batch. On the walker,
    whose heel strikes are located per sample, each individual's K walks run as one batch, one
    individual after another, on compiled chunks; where chunks run eagerly, up to
    ``CHUNKED_MAX_BATCH`` walks in all run as one batch of walkers whose hip law holds the P
    parameter sets (:class:`plants.PopulationLaw`).

    Args:
        controller: the module to tune.
        plant: the plant.
        initial_states: ``(K, S)`` (the walker: Poincare points ``(K, 2)``).
        t_end: rollout length.
        dt: control and integration step.
        fitness: higher is better, ``(N,)`` from the loop's outputs and ``dt``:
            ``fitness(states (T+1, N, S), actions (T, N), dt)`` for a sampled controller,
            ``fitness(record, dt)`` for the walker (a :class:`plants.WalkRecord`).
        space: which parameters are tuned (default: all that require grad).
        truncate: see :class:`~train.problems.rollout.ClosedLoop`.
        checkpoint_every: see :class:`~train.problems.rollout.ClosedLoop`.
        reduce: ``"mean"`` (default) or ``"sum"`` over an individual's K rollouts.
        compiled: for a sampled controller, run the population's P x K rollouts as one stack
            in compiled chunks of steps (the controller mapped over the P parameter sets, and
            the plant's step; :class:`~train.problems.rollout.PopulationSampled`). The first run of a
            population size compiles its chunk once (about 40 s) into the persistent cache,
            which later runs and processes load; worth it for long runs. The fitness agrees
            with the eager path to rounding.
    """

    def __init__(
        self,
        controller: nn.Module,
        plant: Plant,
        initial_states: torch.Tensor,
        *,
        t_end: float,
        dt: float,
        fitness: Callable[..., torch.Tensor],
        space: ParameterSpace | None = None,
        truncate: int | None = None,
        checkpoint_every: int | None = None,
        reduce: str = "mean",
        compiled: bool = False,
    ) -> None:
        if not isinstance(compiled, bool):
            raise TypeError(f"`compiled` must be True or False, got {compiled!r}")
        if not isinstance(controller, nn.Module):
            raise TypeError(f"`controller` must be an nn.Module (a controller or a hip's gain law), "
                            f"got {type(controller).__name__}")
        if not isinstance(plant, Plant):
            raise TypeError(f"`plant` must be a plants.Plant such as CartPole() or SimplestWalker(...), "
                            f"got {type(plant).__name__}")
        if not callable(fitness):
            raise TypeError(f"`fitness` must be a function of the rollouts and dt, got {type(fitness).__name__}")
        width = 2 if plant.event is not None else plant.state_dim
        if not isinstance(initial_states, torch.Tensor):
            raise TypeError(f"`initial_states` must be a (K, {width}) tensor, got {type(initial_states).__name__}")
        if initial_states.ndim != 2 or initial_states.shape[1] != width or initial_states.shape[0] == 0:
            raise ValueError(f"`initial_states` must have shape (K, {width}) with K >= 1, "
                             f"got {tuple(initial_states.shape)}")
        # a NaN start would be scored (as diverged, -inf) every generation instead of fixed once
        check_finite(initial_states, "initial_states", always=True, fix="pass finite initial states")
        check_dt(dt, dtype=initial_states.dtype if initial_states.is_floating_point() else None)
        check_positive(t_end, "t_end")
        steps = grid_steps(t_end, dt)
        if reduce not in ("mean", "sum"):
            raise ValueError(f"`reduce` must be 'mean' or 'sum', got {reduce!r}")
        self.loop = closed_loop(controller, plant, dt=dt, steps=steps, truncate=truncate,
                                checkpoint_every=checkpoint_every)
        self.batched = isinstance(self.loop, ClosedLoop)
        if compiled and not self.batched:
            raise ValueError("`compiled` applies to sampled controllers; build a compiled walker instead "
                             "(SimplestWalker(..., compiled=True))")
        self.compiled = compiled
        self._population: PopulationSampled | None = None
        self._mappable = True  # False once the walker's law has refused vmap: generations one by one
        # where the controller's parameters sit in the loop, for functional_call
        self.prefix = next(name for name, m in self.loop.named_modules() if m is controller)
        self.controller, self.plant = controller, plant
        self.initial_states = initial_states
        self.dt, self.fitness_fn, self.reduce = dt, fitness, reduce
        self.space = space or ParameterSpace(controller)
        self.dim = self.space.dim

    def _fitness(self, outputs: tuple, rollouts: int) -> torch.Tensor:
        value = self.fitness_fn(*outputs, self.dt)
        if not isinstance(value, torch.Tensor) or not value.is_floating_point() or value.shape != (rollouts,):
            got = (f"a {value.dtype} tensor of shape {tuple(value.shape)}" if isinstance(value, torch.Tensor)
                   else type(value).__name__)
            raise ValueError(f"`fitness` must return one floating value per rollout, a ({rollouts},) tensor; "
                             f"got {got}")
        return value

    def evaluate(self, population: torch.Tensor) -> Evaluation:
        """Fitness of ``(P, D)`` parameter vectors: P x K rollouts in one batched simulation (on
        the walker, see the class docstring). An individual with a NaN or inf parameter is
        diverged, whatever its rollouts give."""
        _check_population(population, self.dim)
        params = {f"{self.prefix}.{k}": v for k, v in self.space.stacked(population).items()}
        x0 = self.initial_states

        def one(p: dict[str, torch.Tensor]) -> torch.Tensor:
            return self._fitness(torch.func.functional_call(self.loop, p, (x0,)), x0.shape[0])

        with torch.no_grad(), no_validation():
            if self.compiled:
                per_rollout = self._evaluate_stacked(population, x0)
            elif self.batched:
                per_rollout = torch.func.vmap(one, randomness="same")(params)  # (P, K)
            else:
                per_rollout = self._evaluate_walkers(population, x0) if self._as_population(population) else None
                if per_rollout is None:
                    per_rollout = torch.stack([one({k: v[i] for k, v in params.items()})
                                               for i in range(population.shape[0])])
        return _combine(per_rollout, self.reduce, population)

    def _as_population(self, population: torch.Tensor) -> bool:
        """Whether a walker generation runs as one population batch (see :meth:`_evaluate_walkers`)."""
        return (self._mappable and not compiled_chunks.enabled()
                and population.shape[0] * self.initial_states.shape[0] <= CHUNKED_MAX_BATCH)

    def _evaluate_walkers(self, population: torch.Tensor, x0: torch.Tensor) -> torch.Tensor | None:
        """``(P, K)`` fitness of the population's walks, all P x K in one batch
        (:func:`plants.population_walker`); each individual's fitness from its own K walks.
        ``None`` where the law cannot be mapped (:class:`plants.population.NotMappable`).
        Used where chunks run eagerly (``TORCHFIELD_COMPILE=0``), up to ``CHUNKED_MAX_BATCH``
        walkers in all: P = 8 individuals from K = 1 start, 1.25x faster than one by one; from
        K = 81, 2x slower, where the reference simulator's active-cell sums and live-row stepping
        win. Where chunks are compiled, one individual after another on the compiled chunk is
        faster still (about 20x at K = 1), and a population cannot be compiled (see
        :mod:`plants.population`)."""
        law = self.plant.hip.law
        prefix = "" if self.controller is law else "policy."  # a StrikePolicy's policy module is tuned
        try:
            walker = population_walker(self.plant, {prefix + k: v for k, v in self.space.stacked(population).items()})
        except NotMappable:
            self._mappable = False
            return None
        p, k = population.shape[0], x0.shape[0]
        record = walker.rollout(x0.repeat(p, 1), self.loop.steps * self.loop.dt, dt=self.loop.dt)
        return torch.stack([self._fitness((record.rows(i * k, (i + 1) * k),), k) for i in range(p)])

    def _evaluate_stacked(self, population: torch.Tensor, x0: torch.Tensor) -> torch.Tensor:
        """``(P, K)`` fitness of the population's rollouts run as one stack in compiled chunks."""
        if self._population is None:
            self._population = PopulationSampled(self.controller, self.plant, compiled=True)
        self._population.params = self.space.stacked(population)
        states, actions = self.loop.population(self._population, x0)
        rollouts = population.shape[0] * x0.shape[0]
        return self._fitness((states, actions), rollouts).reshape(population.shape[0], x0.shape[0])

    def evaluate_loop(self, population: torch.Tensor) -> Evaluation:
        """The same, one individual at a time through the module itself (the reference the
        batched path must equal)."""
        _check_population(population, self.dim)
        out = []
        saved = self.space.get()
        try:
            with torch.no_grad(), no_validation():
                for x in population:
                    if not bool(torch.isfinite(x).all()):  # never written into the module: diverged
                        out.append(torch.full(self.initial_states.shape[:1], float("nan"), dtype=x.dtype))
                        continue
                    self.space.set(x)
                    out.append(self._fitness(self.loop(self.initial_states), self.initial_states.shape[0]))
        finally:
            self.space.set(saved)
        return _combine(torch.stack(out), self.reduce, population)

    def loss(self) -> torch.Tensor:
        """``-fitness`` of the module's current parameters, reduced over the K rollouts as
        :meth:`evaluate` reduces them, differentiable (for BPTT)."""
        fitness = self._fitness(self.loop(self.initial_states), self.initial_states.shape[0])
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
