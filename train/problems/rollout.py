"""Closed-loop rollouts on the hybrid simulator, as modules (so ``functional_call`` can swap parameters).

A :class:`Rollout` is what a :class:`~train.problems.problem.RolloutProblem` runs: a module
holding the tuned controller, which simulates a batch of starts and scores a population of
the controller's parameter sets. :class:`ClosedLoop` is the rollout of a sampled controller
(a :class:`torchfield.Controller`) on any plant without events: the controller reads the
plant's state at each grid time and picks the input held over the step, on one simulator
(:func:`plants.hybrid.simulate`). A plant that meets its controller otherwise (the walker's
gain law in its hip) brings its own rollout (:class:`train.walker.walk.Walk`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint

from plants import compiled as compiled_chunks
from plants.chunked import simulate_chunked
from plants.hybrid import HybridSystem, grid_steps, simulate
from plants.plant import Plant
from torchfield.controller import Controller
from torchfield.integrators import Derivative
from torchfield.lattice import holding
from torchfield.validation import check_dt, check_positive

from .population import PopulationController

Score = Callable[[tuple, int], torch.Tensor]  # (a rollout's outputs for n starts, n) -> (n,) fitness


@runtime_checkable
class Rollout(Protocol):
    """What a :class:`~train.problems.problem.RolloutProblem` asks of a rollout.

    * ``controller``: the tuned module, a submodule of the rollout (so that
      ``torch.func.functional_call`` of the rollout can swap its parameters);
    * ``dt`` and ``steps``: the grid, handed to the fitness as ``dt``;
    * ``start_width``: S, the width of the ``(K, S)`` starts;
    * ``forward(starts)``: the rollouts of the module's own parameters, a tuple of outputs
      (differentiable where the plant is), which the fitness reads as ``fitness(*outputs, dt)``;
    * ``population(params, starts, score)``: ``(P, K)``, each of the P parameter sets
      ``params`` (``name -> (P, ...)``, named as in ``controller``) scored by
      ``score(outputs, n)`` on its rollouts from the K starts, without gradient.
    """

    controller: nn.Module
    dt: float
    steps: int
    start_width: int

    def __call__(self, starts: torch.Tensor) -> tuple: ...

    def population(self, params: dict[str, torch.Tensor], starts: torch.Tensor, score: Score) -> torch.Tensor: ...


def prefixed(rollout: nn.Module, params: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``params`` named as in ``rollout.controller``, renamed as in ``rollout`` (for ``functional_call``)."""
    prefix = next(name for name, m in rollout.named_modules() if m is rollout.controller)
    return {f"{prefix}.{k}": v for k, v in params.items()}


def mapped(rollout: nn.Module, params: dict[str, torch.Tensor], starts: torch.Tensor, score: Score) -> torch.Tensor:
    """``(P, K)``: ``rollout`` mapped over the P parameter sets with ``torch.func.vmap`` of
    ``functional_call``, each call simulating the K starts as one batch."""
    def one(p: dict[str, torch.Tensor]) -> torch.Tensor:
        return score(torch.func.functional_call(rollout, p, (starts,)), starts.shape[0])

    return torch.func.vmap(one, randomness="same")(prefixed(rollout, params))


def one_by_one(rollout: nn.Module, params: dict[str, torch.Tensor], starts: torch.Tensor,
               score: Score) -> torch.Tensor:
    """``(P, K)``: ``rollout`` run for one parameter set after another (``functional_call``)."""
    renamed = prefixed(rollout, params)
    count = next(iter(renamed.values())).shape[0]
    return torch.stack([score(torch.func.functional_call(rollout, {k: v[i] for k, v in renamed.items()},
                                                         (starts,)), starts.shape[0]) for i in range(count)])


def rollout_steps(t_end: float, dt: float) -> int:
    """The grid steps of a rollout of ``t_end`` in steps of ``dt``, both checked."""
    check_dt(dt)
    check_positive(t_end, "t_end")
    return grid_steps(t_end, dt)


class Sampled(HybridSystem):
    """``plant`` under a sampled ``controller``: ``q = (controller state, action)``; at every grid
    time the controller reads the plant state and picks the action held over the next step."""

    def __init__(self, controller: nn.Module, plant: Plant) -> None:
        self.controller, self.plant = controller, plant
        # a population's step maps its controller with vmap, which a traced scan cannot hold
        self.scannable = not isinstance(controller, PopulationController)

    def sample(self, y: torch.Tensor, q: tuple[Any, Any]) -> tuple[Any, torch.Tensor]:
        out = self.controller.act(q[0], y)
        return out.state, out.action.reshape(y.shape[0])

    def flow(self, q: tuple[Any, Any]) -> Derivative:
        rates = self.plant.with_input(q[1], q[1].shape[0])
        return lambda t, y: rates(y)

    def post_step(self, y: torch.Tensor) -> torch.Tensor:
        return self.plant.post_step(y)


def _with_action(y: torch.Tensor, q: tuple[Any, Any]) -> torch.Tensor:
    """A sampled rollout's record at a grid time: the state and the action just chosen (0 before any)."""
    action = torch.zeros_like(y[:, 0]) if q[1] is None else q[1]
    return torch.cat([y, action[:, None]], dim=1)


POPULATION_CHUNK = 8  # grid steps a compiled call; the chunk is unrolled, so compiling grows with it


class _Stack(nn.Module):
    """A population's controllers and the plant: what a compiled chunk reads, handed in at each call."""

    def __init__(self, population: PopulationController, plant: Plant) -> None:
        super().__init__()
        self.population, self.plant = population, plant


class ClosedLoop(nn.Module):
    """``controller`` (a :class:`torchfield.Controller`: a :class:`torchfield.LayeredController`
    or any module with ``initial_state(n)`` and ``act(state, observation)``) driving ``plant``
    for ``t_end`` in steps of ``dt``, with the plant's integrator: a :class:`Rollout`.

    Args:
        controller: the sampled controller.
        plant: a plant without events (:class:`plants.CartPole`, ...).
        t_end: rollout length, a whole number of steps.
        dt: control and integration step.
        truncate: for BPTT, detach the controller and plant states every ``truncate`` steps
            (truncated backprop through time); ``None`` keeps the whole graph.
        checkpoint_every: recompute the graph of each chunk of this many steps in the
            backward pass instead of storing it (gradient checkpointing); ``None`` stores it.
        compiled: run a population's P x K rollouts as one stack in compiled chunks of steps
            (:meth:`stack`); otherwise ``torch.func.vmap`` maps the loop over the parameter
            sets. The first run of a population size compiles its chunk once (about 40 s) into
            the persistent cache, which later runs and processes load; worth it for long runs.
            The fitness agrees with the mapped path to rounding.

    Returns from ``forward(x0 (N, S))``: ``(states (steps + 1, N, S), actions (steps, N))``.
    """

    def __init__(self, controller: Controller, plant: Plant, *, t_end: float, dt: float,
                 truncate: int | None = None, checkpoint_every: int | None = None, compiled: bool = False) -> None:
        super().__init__()
        if not isinstance(compiled, bool):
            raise TypeError(f"`compiled` must be True or False, got {compiled!r}")
        if not isinstance(controller, nn.Module) or not isinstance(controller, Controller):
            raise TypeError("`controller` must be a module with initial_state(batch_size) and "
                            "act(state, observation) (a torchfield.Controller, such as a LayeredController), "
                            f"got {type(controller).__name__}")
        if not isinstance(plant, Plant):
            raise TypeError(f"`plant` must be a plants.Plant such as CartPole(), got {type(plant).__name__}")
        if plant.event is not None:
            raise ValueError(f"{type(plant).__name__} has events, which a sampled controller does not see; "
                             "run it with the rollout its controller acts through (the walker: train.walker.walk.Walk)")
        for name, value in (("truncate", truncate), ("checkpoint_every", checkpoint_every)):
            if value is not None and (not isinstance(value, int) or value < 1):
                raise ValueError(f"`{name}` must be a positive int, got {value!r}")
        self.steps = rollout_steps(t_end, dt)
        self.t_end = float(t_end)
        self.controller, self.plant = controller, plant
        self.dt = float(dt)
        self.truncate, self.checkpoint_every, self.compiled = truncate, checkpoint_every, compiled
        self._stacks: list[_Stack] = []  # the stack's population and plant (a list: not a submodule of the loop)

    @property
    def start_width(self) -> int:
        """S: a start is one plant state."""
        return self.plant.state_dim

    def _chunk(self, x: torch.Tensor, c: Any, n: int, system: Sampled | None = None):
        traj = simulate(system or Sampled(self.controller, self.plant), x, (c, None), dt=self.dt, steps=n,
                        integrator=self.plant.integrator, observe=_with_action)
        return traj.y, traj.q[0], traj.observed[1:, :, :-1], traj.observed[1:, :, -1]

    def population(self, params: dict[str, torch.Tensor], starts: torch.Tensor, score: Score) -> torch.Tensor:
        """``(P, K)`` scores of the P parameter sets' rollouts from the K starts: mapped with
        ``vmap``, or (``compiled``) as one stack in compiled chunks."""
        if not self.compiled:
            return mapped(self, params, starts, score)
        states, actions = self.stack(params, starts)
        count = next(iter(params.values())).shape[0]
        return score((states, actions), count * starts.shape[0]).reshape(count, starts.shape[0])

    def stack(self, params: dict[str, torch.Tensor], x0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Every parameter set of ``params`` (``name -> (P, ...)``) from each of the K starts ``x0``,
        as one simulation of a :class:`~train.problems.population.PopulationController` (no
        gradient): ``(states (steps + 1, P K, S), actions (steps, P K))``, individual-major.
        A ``compiled`` loop runs it in compiled chunks; otherwise step by step."""
        self.plant.check_state(x0, "x0")
        if not self._stacks:
            self._stacks.append(_Stack(PopulationController(self.controller, params), self.plant))
        crowd = self._stacks[0].population
        crowd.params = params
        system = Sampled(crowd, self.plant)
        rows = crowd.size * x0.shape[0]
        y, c = x0.repeat(crowd.size, 1), crowd.initial_state(rows)
        if not self.compiled:
            _, _, xs, actions = self._chunk(y, c, self.steps, system)
            return torch.cat([y[None], xs]), actions
        traj = simulate_chunked(system, y, (c, y.new_zeros(rows)), dt=self.dt, steps=self.steps,
                                integrator=self.plant.integrator, observe=_with_action, chunk=POPULATION_CHUNK,
                                runner=self._runner())
        return traj.observed[:, :, :-1], traj.observed[1:, :, -1]

    def _runner(self) -> Callable | None:
        """The compiled chunk runner for the stack's shapes, or ``None`` where chunks run eagerly
        (``TORCHFIELD_COMPILE=0``). A missing chunk is compiled at once: a population's
        evaluations are many runs of one shape."""
        if not compiled_chunks.enabled():
            return None
        stack = self._stacks[0]
        describe = f"population|{compiled_chunks.structure(stack)}|dt={self.dt!r}|{self.plant.integrator!r}"
        return compiled_chunks.chunk_runner(stack, describe, lambda *inputs: None, payoff=0.0)

    def forward(self, x0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        self.plant.check_state(x0, "x0")
        if self.checkpoint_every and torch.is_grad_enabled():
            # recomputed chunks must rebuild exactly what the forward built: no held kernels
            return self._run(x0)
        with holding(self.controller):  # build each kernel once per rollout, not once per step
            return self._run(x0)

    def _run(self, x0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x, c = x0, self.controller.initial_state(x0.shape[0])
        chunk = self.checkpoint_every or self.truncate or self.steps
        xs, actions = [x0[None]], []
        done = 0
        while done < self.steps:
            n = min(chunk, self.steps - done)
            if self.truncate:  # chunks never straddle a truncation point
                n = min(n, self.truncate - done % self.truncate)
            if self.checkpoint_every and torch.is_grad_enabled():
                x, c, xc, ac = checkpoint(self._chunk, x, c, n, use_reentrant=False)
            else:
                x, c, xc, ac = self._chunk(x, c, n)
            xs.append(xc)
            actions.append(ac)
            done += n
            if self.truncate and done % self.truncate == 0:
                x = x.detach()
                c = None if c is None else c.detach()
        return torch.cat(xs), torch.cat(actions)


