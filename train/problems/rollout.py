"""Closed-loop rollouts on the hybrid simulator, as modules (so ``functional_call`` can swap parameters).

Two ways a controller meets a plant, one simulator (:func:`plants.hybrid.simulate`):

* :class:`ClosedLoop`: a sampled controller (the cart-pole's field controller) chooses the
  plant's input at each grid time and holds it over the step;
* :class:`Walk`: a gain law inside the walker's hip (the SMNF, a gain map) acts continuously
  and is re-read at heel strikes.

:func:`closed_loop` picks the right one for a plant, and :class:`~train.problems.problem.RolloutProblem`
evaluates populations through either.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint

from plants import SimplestWalker, WalkRecord
from plants import compiled as compiled_chunks
from plants.chunked import simulate_chunked
from plants.hybrid import HybridSystem, simulate
from plants.plant import Plant
from torchfield.controller import Controller
from torchfield.integrators import Derivative
from torchfield.lattice import holding


class Sampled(HybridSystem):
    """``plant`` under a sampled ``controller``: ``q = (controller state, action)``; at every grid
    time the controller reads the plant state and picks the action held over the next step."""

    def __init__(self, controller: nn.Module, plant: Plant) -> None:
        self.controller, self.plant = controller, plant

    def sample(self, y: torch.Tensor, q: tuple[Any, Any]) -> tuple[Any, torch.Tensor]:
        out = self.controller.act(q[0], y)
        return out.state, out.action.reshape(y.shape[0])

    def flow(self, q: tuple[Any, Any]) -> Derivative:
        rates = self.plant.held(q[1], q[1].shape[0])
        return lambda t, y: rates(y)

    def post_step(self, y: torch.Tensor) -> torch.Tensor:
        return self.plant.post_step(y)


def _with_action(y: torch.Tensor, q: tuple[Any, Any]) -> torch.Tensor:
    """A sampled rollout's record at a grid time: the state and the action just chosen (0 before any)."""
    action = torch.zeros_like(y[:, 0]) if q[1] is None else q[1]
    return torch.cat([y, action[:, None]], dim=1)


class _Act(nn.Module):
    """``controller.act`` as a module's forward, so ``functional_call`` can swap its parameters."""

    def __init__(self, controller: nn.Module) -> None:
        super().__init__()
        self.controller = controller

    def forward(self, state: Any, observation: torch.Tensor) -> tuple[Any, torch.Tensor]:
        out = self.controller.act(state, observation)
        return out.state, out.action.reshape(observation.shape[0])


class _Initial(nn.Module):
    """``controller.initial_state`` as a module's forward (it may read tuned parameters, a resting level)."""

    def __init__(self, controller: nn.Module) -> None:
        super().__init__()
        self.controller = controller

    def forward(self, batch: int) -> Any:
        return self.controller.initial_state(batch)


POPULATION_CHUNK = 8  # grid steps a compiled call; the chunk is unrolled, so compiling grows with it


class _Stack(nn.Module):
    """The controller, the plant and a population's parameter sets (buffers ``p0``, ``p1``, ...
    for :attr:`names`): what a compiled chunk reads, handed in at each call."""

    def __init__(self, controller: nn.Module, plant: Plant) -> None:
        super().__init__()
        self.controller, self.plant = controller, plant
        self.names: tuple[str, ...] = ()

    def set(self, params: dict[str, torch.Tensor]) -> None:
        for i in range(len(self.names)):
            delattr(self, f"p{i}")
        self.names = tuple(params)
        for i, value in enumerate(params.values()):
            self.register_buffer(f"p{i}", value)

    def params(self) -> dict[str, torch.Tensor]:
        return {name: getattr(self, f"p{i}") for i, name in enumerate(self.names)}


class PopulationSampled(Sampled):
    r"""P sampled controllers, one per parameter set, each driving its own K copies of ``plant``.

    The continuous state is the ``(P K, S)`` stack of all rollouts, and the controllers' states
    are stacked the same way, so the simulator's loop runs once for the whole population; at
    each grid time ``torch.func.vmap`` maps the controller's ``act`` over the P parameter sets,
    each on its ``(K, S)`` slice. With ``compiled``, :meth:`ClosedLoop.population` runs it on
    the branch-free simulator (:func:`plants.chunked.simulate_chunked`), whose chunks of
    :data:`POPULATION_CHUNK` steps are compiled ahead of time and kept in the persistent cache
    (:mod:`plants.compiled`): one compiled chunk serves every population of one size, since the
    parameter sets are among its inputs.

    Set :attr:`params` (``name -> (P, ...)``, named as in ``controller``) before each simulation.
    """

    scannable = False  # the step maps the controller with vmap: a traced chunk is unrolled

    def __init__(self, controller: nn.Module, plant: Plant, *, compiled: bool = False) -> None:
        super().__init__(controller, plant)
        self.compiled = compiled
        self.stack = _Stack(controller, plant)
        act = _Act(controller)

        def mapped(params: dict[str, torch.Tensor], state: Any, observation: torch.Tensor):
            def one(p: dict[str, torch.Tensor], c: Any, x: torch.Tensor):
                return torch.func.functional_call(act, p, (c, x))

            dim = None if state is None else 0  # a stateless controller has no state to map
            return torch.func.vmap(one, in_dims=(0, dim, 0), out_dims=(dim, 0), randomness="same")(
                params, state, observation)

        self._mapped = mapped

    @property
    def params(self) -> dict[str, torch.Tensor]:
        """The parameter sets, ``name -> (P, ...)``."""
        return self.stack.params()

    @params.setter
    def params(self, values: dict[str, torch.Tensor]) -> None:
        self.stack.set(values)

    @property
    def size(self) -> int:
        """P, the number of parameter sets in :attr:`params`."""
        return next(iter(self.params.values())).shape[0]

    def initial(self, x0: torch.Tensor) -> tuple[torch.Tensor, Any]:
        """The stacked start ``(P K, S)`` (every individual from the K starts ``x0``) and the
        controllers' initial states ``(P K, ...)``, each from its own parameters."""
        k = x0.shape[0]
        c = None
        if self.controller.initial_state(k) is not None:  # each individual's own, from its parameters
            initial = _Initial(self.controller)
            c = torch.func.vmap(lambda p: torch.func.functional_call(initial, p, (k,)), randomness="same")(
                self._prefixed())
            c = c.reshape(self.size * k, *c.shape[2:])
        return x0.repeat(self.size, 1), c

    def _prefixed(self) -> dict[str, torch.Tensor]:
        return {f"controller.{name}": value for name, value in self.params.items()}

    def sample(self, y: torch.Tensor, q: tuple[Any, Any]) -> tuple[Any, torch.Tensor]:
        p, state = self.size, q[0]
        if state is not None:
            state = state.reshape(p, -1, *state.shape[1:])
        state, action = self._mapped(self._prefixed(), state, y.reshape(p, -1, y.shape[1]))
        if state is not None:
            state = state.reshape(y.shape[0], *state.shape[2:])
        return state, action.reshape(y.shape[0])

    def runner(self, dt: float) -> Callable | None:
        """The compiled chunk runner for this population's shapes, or ``None`` where chunks run
        eagerly (``TORCHFIELD_COMPILE=0``). A missing chunk is compiled at once: a population's
        evaluations are many runs of one shape."""
        if not compiled_chunks.enabled():
            return None
        describe = f"population|{compiled_chunks.structure(self.stack)}|dt={dt!r}|{self.plant.integrator!r}"
        return compiled_chunks.chunk_runner(self.stack, describe, lambda *inputs: None, payoff=0.0)


class ClosedLoop(nn.Module):
    """``controller`` (a :class:`torchfield.Controller`: a :class:`torchfield.LayeredController`
    or any module with ``initial_state(n)`` and ``act(state, observation)``) driving ``plant``
    for ``steps`` steps of ``dt``, with the plant's integrator.

    Args:
        truncate: for BPTT, detach the controller and plant states every ``truncate`` steps
            (truncated backprop through time); ``None`` keeps the whole graph.
        checkpoint_every: recompute the graph of each chunk of this many steps in the
            backward pass instead of storing it (gradient checkpointing); ``None`` stores it.

    Returns from ``forward(x0)``: ``(states (steps + 1, N, S), actions (steps, N))``.
    """

    def __init__(self, controller: Controller, plant: Plant, *, dt: float, steps: int,
                 truncate: int | None = None, checkpoint_every: int | None = None) -> None:
        super().__init__()
        if not isinstance(controller, nn.Module) or not isinstance(controller, Controller):
            raise TypeError("`controller` must be a module with initial_state(batch_size) and "
                            "act(state, observation) (a torchfield.Controller, such as a LayeredController), "
                            f"got {type(controller).__name__}")
        for name, value in (("steps", steps), ("truncate", truncate), ("checkpoint_every", checkpoint_every)):
            if value is not None and (not isinstance(value, int) or value < 1):
                raise ValueError(f"`{name}` must be a positive int, got {value!r}")
        if plant.event is not None:
            raise ValueError(f"{type(plant).__name__} has events; run it with `Walk` or `closed_loop`")
        self.controller, self.plant = controller, plant
        self.dt, self.steps = float(dt), steps
        self.truncate, self.checkpoint_every = truncate, checkpoint_every

    def _chunk(self, x: torch.Tensor, c: Any, n: int, system: Sampled | None = None):
        traj = simulate(system or Sampled(self.controller, self.plant), x, (c, None), dt=self.dt, steps=n,
                        integrator=self.plant.integrator, observe=_with_action)
        return traj.y, traj.q[0], traj.observed[1:, :, :-1], traj.observed[1:, :, -1]

    def population(self, system: PopulationSampled, x0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Every individual of ``system.params`` from each of the K starts ``x0``, in one simulation
        (no gradient): ``(states (steps + 1, P K, S), actions (steps, P K))``, individual-major.
        A ``compiled`` system runs in compiled chunks; the others step by step."""
        self.plant.check_state(x0, "x0")
        y, c = system.initial(x0)
        if not system.compiled:
            _, _, xs, actions = self._chunk(y, c, self.steps, system)
            return torch.cat([y[None], xs]), actions
        traj = simulate_chunked(system, y, (c, y.new_zeros(y.shape[0])), dt=self.dt, steps=self.steps,
                                integrator=self.plant.integrator, observe=_with_action, chunk=POPULATION_CHUNK,
                                runner=system.runner(self.dt))
        return traj.observed[:, :, :-1], traj.observed[1:, :, -1]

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


class Walk(nn.Module):
    """The walker with its hip's gain law for ``steps`` steps of ``dt``: ``forward(v0 (N, 2))``
    returns a :class:`plants.WalkRecord`. The law's kernels are built once per walk."""

    def __init__(self, walker: SimplestWalker, *, dt: float, steps: int) -> None:
        super().__init__()
        if walker.hip is None:
            raise ValueError("the walker has no hip law to tune; pass SimplestWalker(hip=SwingLegPD(law))")
        self.walker, self.dt, self.steps = walker, float(dt), steps

    @property
    def controller(self) -> nn.Module:
        """The gain law (registered once, under ``walker.hip.law``)."""
        return self.walker.hip.law

    def forward(self, v0: torch.Tensor) -> tuple[WalkRecord]:
        return (self.walker.rollout(v0, self.steps * self.dt, dt=self.dt),)


def closed_loop(controller: nn.Module, plant: Plant, *, dt: float, steps: int, truncate: int | None = None,
                checkpoint_every: int | None = None) -> nn.Module:
    """The rollout module of ``controller`` on ``plant``: :class:`Walk` for the walker, whose
    controller is its hip's gain law (or the policy module a :class:`plants.StrikePolicy` wraps),
    :class:`ClosedLoop` for a sampled controller otherwise."""
    if isinstance(plant, SimplestWalker):
        law = None if plant.hip is None else plant.hip.law
        if law is None or (law is not controller and getattr(law, "policy", None) is not controller):
            raise ValueError("on the walker the controller is its hip's gain law: pass "
                             "plant=SimplestWalker(hip=SwingLegPD(controller)) and the same controller")
        if truncate or checkpoint_every:
            raise ValueError("`truncate` and `checkpoint_every` apply to sampled controllers, not the walker")
        return Walk(plant, dt=dt, steps=steps)
    return ClosedLoop(controller, plant, dt=dt, steps=steps, truncate=truncate, checkpoint_every=checkpoint_every)
