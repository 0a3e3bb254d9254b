r"""The simplest walker and its hip law as one hybrid system, and the walks it runs.

The simulated state is ``y = (theta, phi, theta_dot, phi_dot, E, z)``: the walker's state,
the running effort ``E = \int T^2 dt`` (when there is a hip law) and the gain law's own state
``z`` ``(S,)``. The discrete state is the law's context ``c``, held between heel strikes and
re-read from the new Poincare point at each one when the law ``rereads``.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from torchfield.integrators import Derivative, Integrator
from torchfield.lattice import holding
from torchfield.validation import WHOLE_STEPS_RTOL, check_dt, check_positive

from . import compiled
from .accuracy import resolve_step
from .chunked import first_event_chunk, first_event_chunked, simulate_chunked
from .hip import safe_sqrt
from .hybrid import HybridSystem, columns, first_event, grid_steps, simulate

if TYPE_CHECKING:
    from .walker import SimplestWalker


@dataclass
class WalkRecord:
    """What :meth:`SimplestWalker.rollout` returns. ``S`` is the most heel strikes of any sample."""

    t: torch.Tensor  # (T + 1,) grid times
    states: torch.Tensor  # (T + 1, B, 4) theta, phi, theta_dot, phi_dot on the grid
    torque: torch.Tensor  # (T + 1, B) hip torque on the grid
    gain: torch.Tensor  # (T + 1, B) swing-leg gain k_phi on the grid (0 for the passive walker)
    effort: torch.Tensor  # (B,) integral of T^2 dt up to t_end (or the fall)
    strike_times: torch.Tensor  # (B, S), NaN-padded
    poincare: torch.Tensor  # (B, S, 2) post-impact (theta, theta_dot), NaN-padded
    strikes: torch.Tensor  # (B,) heel strikes of each sample
    fallen: torch.Tensor  # (B,) bool
    fall_time: torch.Tensor  # (B,) time of the fall, NaN if none
    hip_states: torch.Tensor | None = None  # (T + 1, B, S) a gain schedule's state, if recorded

    def rows(self, start: int, stop: int) -> WalkRecord:
        """The record of samples ``start`` to ``stop - 1`` alone (its strikes padded to their own most)."""
        most = int(self.strikes[start:stop].max()) if stop > start else 0
        return WalkRecord(
            t=self.t, states=self.states[:, start:stop], torque=self.torque[:, start:stop],
            gain=self.gain[:, start:stop], effort=self.effort[start:stop],
            strike_times=self.strike_times[start:stop, :most], poincare=self.poincare[start:stop, :most],
            strikes=self.strikes[start:stop], fallen=self.fallen[start:stop], fall_time=self.fall_time[start:stop],
            hip_states=None if self.hip_states is None else self.hip_states[:, start:stop])


class Walking(HybridSystem):
    """``walker`` with its hip law as a :class:`~plants.hybrid.HybridSystem` (see the module docstring).

    The hip law, slope limits and ``compiled`` are read from the walker at each use, so one system
    serves a walker for its whole life (:func:`system_of`), and so does what it has compiled.
    """

    def __init__(self, walker: SimplestWalker) -> None:
        self.walker = walker
        self.event = walker.event
        self.fused = False  # set for the length of a walk whose steps are fused (see walk)

    @property
    def hip(self):
        return self.walker.hip

    @property
    def max_gap(self) -> float:
        return self.walker.max_step_time

    @property
    def compiled(self) -> bool:
        return self.walker.compiled or self.fused

    @property
    def groups(self) -> int:
        """The hip law's blocks of rows (a population law's individuals; 1 otherwise)."""
        return 1 if self.hip is None else self.hip.law.groups

    def flow(self, c: torch.Tensor | None) -> Derivative:
        walker, hip = self.walker, self.hip
        if hip is None:
            return lambda t, y: walker.derivative(y)
        law = hip.law
        if law.state_size == 0:  # a stateless law's gain is constant over the step: its square root once
            k = hip.current_gain(y_empty(c), c)
            sqrt_k = safe_sqrt(k)

            def stateless(t: float, y: torch.Tensor) -> torch.Tensor:
                theta, phi, theta_dot, phi_dot, _ = y.unbind(1)
                torque = hip.torque_from(phi, phi_dot, k, sqrt_k)
                return columns([*walker.rates(theta, phi, theta_dot, phi_dot, torque), torque * torque])

            return stateless

        def stateful(t: float, y: torch.Tensor) -> torch.Tensor:
            theta, phi, theta_dot, phi_dot = y[:, :4].unbind(1)
            z = y[:, 5:]
            k = hip.current_gain(z, c)
            torque = hip.torque_from(phi, phi_dot, k, safe_sqrt(k))
            body = torch.stack([*walker.rates(theta, phi, theta_dot, phi_dot, torque), torque * torque], dim=1)
            return torch.cat([body, law.rate(z, c)], dim=1)

        return stateful

    def jump(self, y: torch.Tensor, c: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        y_plus = self.walker.transition(y)
        if c is None or self.hip is None or not self.hip.law.rereads:
            return y_plus, c
        return y_plus, self.hip.context(poincare_point(y_plus))

    def terminal(self, y: torch.Tensor) -> torch.Tensor:
        return self.walker.fallen(y)

    def event_rate(self, c: torch.Tensor | None, y: torch.Tensor) -> torch.Tensor:
        """The heel-strike condition's rate, read from the state (the angles' rates are its velocities):
        the value :meth:`HybridSystem.event_rate` gets from the flow, without evaluating the hip law."""
        return self.walker.strike_rate(y)

    def start(self, v: torch.Tensor, z: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(y, c)`` at the Poincare points ``v`` ``(B, 2)``, the law's state ``z`` (default its initial one)."""
        y = self.walker.from_poincare(self.walker.check_v(v))
        if self.hip is None:
            return y, None
        c = self.hip.context(v)
        z = self.hip.law.initial_state(v, c) if z is None else z
        if z.shape != (v.shape[0], self.hip.state_size):
            raise ValueError(f"`hip_state` must have shape ({v.shape[0]}, {self.hip.state_size}), got {tuple(z.shape)}")
        return torch.cat([y, torch.zeros_like(v[:, :1]), z], dim=1), c

    def recorder(self, record_hip: bool):
        """What a walk records on the grid: ``(theta, phi, theta_dot, phi_dot, torque, gain[, z])``.
        One function per setting for the system's life, so a compiled step made for it is reused."""
        made = self.__dict__.setdefault("_recorders", {})
        if record_hip not in made:
            def observe(y_: torch.Tensor, c_: torch.Tensor | None) -> torch.Tensor:
                k = self.gain(y_, c_)
                parts = [y_[:, :4], self.torque(y_, k)[:, None], k[:, None]]
                return torch.cat(parts + [y_[:, 5:]] if record_hip else parts, dim=1)

            made[record_hip] = observe
        return made[record_hip]

    def gain(self, y: torch.Tensor, c: torch.Tensor | None) -> torch.Tensor:
        return torch.zeros_like(y[:, 0]) if self.hip is None else self.hip.current_gain(y[:, 5:], c)

    def torque(self, y: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(y[:, 0]) if self.hip is None else self.hip.torque(y[:, :4], k)


def poincare_point(y: torch.Tensor) -> torch.Tensor:
    """``(theta, theta_dot)`` ``(B, 2)`` of states ``(B, D)`` (no index tensor: traced code holds no constant)."""
    return torch.stack([y[:, 0], y[:, 2]], dim=1)


def y_empty(c: torch.Tensor) -> torch.Tensor:
    """The empty state ``(B, 0)`` of a stateless gain law."""
    return c.new_zeros(c.shape[0], 0)


def _held(walker: SimplestWalker):
    """The hip law's kernels built once for the whole walk (see :func:`torchfield.lattice.holding`)."""
    return nullcontext() if walker.hip is None else holding(walker.hip)


_SYSTEMS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def system_of(walker: SimplestWalker) -> Walking:
    """The walker's :class:`Walking` system, made once per walker (its compiled parts are kept with it)."""
    system = _SYSTEMS.get(walker)
    if system is None:
        system = _SYSTEMS[walker] = Walking(walker)
    return system


def _recorded(walker: SimplestWalker, *tensors: torch.Tensor) -> bool:
    """Whether autograd records a walk: then it runs on the reference simulator, one step per call."""
    if not torch.is_grad_enabled():
        return False
    return any(t.requires_grad for t in tensors) or any(p.requires_grad for p in walker.parameters()) or any(
        b.requires_grad for b in walker.buffers())


# above it, a stateful law's first strikes take the reference, and its walks run in blocks of this
# many live rows: the SMNF's compiled chunk on all 400 samples of a basin at once measured even with
# the reference (25 to 30 ms a step), most of it spent on samples that had fallen
CHUNKED_MAX_BATCH = 32
# rows left over after the full blocks that walk one by one: a single SMNF walker's chunk costs
# about a tenth of a block's (0.1 against 1 ms a step)
CHUNKED_ALONE = 8


def _population(walker: SimplestWalker) -> bool:
    """Whether the walker's hip law is a population's (:class:`plants.PopulationLaw`)."""
    from .population import PopulationLaw

    return walker.hip is not None and isinstance(walker.hip.law, PopulationLaw)


def _on_reference(walker: SimplestWalker, v: torch.Tensor, y: torch.Tensor, c: torch.Tensor | None, *,
                  blocks: bool = False) -> bool:
    """Whether a walk runs on the reference simulator: where autograd records it, and (unless the
    run goes in ``blocks`` of :data:`CHUNKED_MAX_BATCH` live rows) for batches above it with a
    stateful hip law; otherwise it runs in branch-free chunks. A population's law always runs
    in chunks, which call it on equal blocks of rows, and never under autograd."""
    recorded = _recorded(walker, *(t for t in (v, y, c) if t is not None))
    if _population(walker):
        if recorded:  # its kernels are built once, without a graph
            raise ValueError("a population's walk runs without autograd: call it under torch.no_grad(), "
                             "or walk each individual on its own to differentiate")
        return False
    return recorded or (not blocks and v.shape[0] > CHUNKED_MAX_BATCH and _stateful(walker))


FUSED_GRAPH_STEPS = 3000  # a recorded walk of a field this long fuses its steps: compiling them once
# (about 40 s cold, seconds once inductor's cache holds them) against about 10 ms a step of
# eager forward and backward at batch 1 (2.8 ms fused)


def _fuses(walker: SimplestWalker, v: torch.Tensor, y: torch.Tensor, c: torch.Tensor | None, steps: int) -> bool:
    """Whether a walk on the reference simulator fuses its steps with ``torch.compile`` though the
    walker was not built ``compiled``: a stateful hip law's walk that autograd records, of at
    least :data:`FUSED_GRAPH_STEPS` steps (any length with ``TORCHFIELD_COMPILE=always``), where
    :func:`plants.compiled.enabled`."""
    if not compiled.enabled() or not _stateful(walker) or _population(walker):
        return False
    recorded = _recorded(walker, *(t for t in (v, y, c) if t is not None))
    return recorded and (steps >= FUSED_GRAPH_STEPS or compiled.always())


@contextmanager
def _fused(system: Walking, on: bool) -> Iterator[None]:
    before, system.fused = system.fused, system.fused or on
    try:
        yield
    finally:
        system.fused = before


def _stateful(walker: SimplestWalker) -> bool:
    """Whether the hip law has a state of its own (a field): a passive walker's and a constant
    gain's chunks are faster than the reference at any batch, a field's only at small ones."""
    return walker.hip is not None and walker.hip.law.state_size > 0


def _runner(walker: SimplestWalker, system: Walking, what: str, dt: float, integrator: Integrator):
    """The compiled chunk runner for this walker (see :mod:`plants.compiled`), or ``None`` to run
    eagerly: a population's law maps over its parameter sets with ``vmap``, which the compiled
    chunk cannot hold (inductor fails on the batching it leaves in the exported graph)."""
    if not compiled.enabled() or _population(walker):
        return None

    def prepare(y, c, *rest):  # the hip law's kernels, built once a run and handed to the program
        if walker.hip is not None:  # a passive walker holds none
            system.flow(c)(0.0, y)
            system.jump(y, c)

    describe = f"{what}|{compiled.structure(walker)}|dt={dt!r}|{integrator!r}|{integrator.name}"
    return compiled.chunk_runner(walker, describe, prepare)


WALK_DT = 0.01  # a walk's grid step when neither a step nor a tolerance is given


def _context(c: torch.Tensor | None, y: torch.Tensor) -> torch.Tensor:
    """The discrete state as a tensor: a passive walker's is empty, ``(B, 0)``."""
    return y.new_zeros(y.shape[0], 0) if c is None else c


def walk(walker: SimplestWalker, v0: torch.Tensor, t_end: float, *, dt: float | None = None,
         tol: float | None = None, record_hip: bool = False) -> WalkRecord:
    """Walk from Poincare points ``v0`` ``(B, 2)`` for ``t_end`` on a grid of ``dt`` (default 0.01),
    or of the step :func:`plants.accuracy.choose_step` picks for the stride error ``tol``.

    The grid ends at ``t_end``: a given ``dt`` must divide it (``ValueError`` otherwise, naming
    the nearest ``t_end`` that fit), and a step chosen for ``tol`` shrinks to the next one that does.

    Without autograd, the walk runs in branch-free chunks (:func:`plants.chunked.simulate_chunked`),
    compiled where :func:`plants.compiled.enabled`, a stateful hip law's in blocks of
    :data:`CHUNKED_MAX_BATCH` live rows; where chunks run eagerly, a stateful law's batches over
    :data:`CHUNKED_MAX_BATCH`, and every walk under autograd, run on the reference simulator,
    whose steps a long recorded walk of a field fuses with ``torch.compile`` (see :func:`_fuses`).
    """
    if dt is None and tol is None:
        dt, integrator = WALK_DT, walker.integrator
    else:
        dt, integrator = resolve_step(walker, v0, None, dt, tol)
    check_dt(dt)
    check_positive(t_end, "t_end")
    if tol is not None:  # a chosen step shrinks to divide t_end, which keeps it within tol
        dt = t_end / math.ceil(t_end / dt * (1.0 - WHOLE_STEPS_RTOL))
    steps = grid_steps(t_end, dt)
    system = system_of(walker)
    y, c = system.start(v0)
    observe = system.recorder(record_hip)
    with _held(walker):
        blocks = compiled.enabled()  # eagerly, the reference's live-row stepping wins at large batches
        if _on_reference(walker, v0, y, c, blocks=blocks):
            with _fused(system, _fuses(walker, v0, y, c, steps)):
                traj = simulate(system, y, c, dt=dt, steps=steps, integrator=integrator, observe=observe)
            poincare = traj.event_states[:, :, [0, 2]]
        else:  # keeps only the Poincare points of its post-strike states
            traj = simulate_chunked(system, y, _context(c, y), dt=dt, steps=steps, integrator=integrator,
                                    observe=observe, project=poincare_point,
                                    runner=_runner(walker, system, f"walk|record_hip={record_hip}", dt, integrator),
                                    block=CHUNKED_MAX_BATCH if _stateful(walker) else None, alone=CHUNKED_ALONE)
            poincare = traj.event_states
    grid = torch.arange(traj.observed.shape[0], device=v0.device)[:, None]
    down = grid >= traj.stop_step[None, :]  # fallen from the step that saw the fall on: no torque, no gain
    torque = traj.observed[:, :, 4].masked_fill(down, 0.0)
    gain = traj.observed[:, :, 5].masked_fill(down, 0.0)
    stop_time = (traj.stop_step.double() * dt).to(v0.dtype)
    return WalkRecord(
        t=traj.t, states=traj.observed[:, :, :4], torque=torque, gain=gain,
        effort=traj.y[:, 4] if traj.y.shape[1] > 4 else torch.zeros_like(traj.y[:, 0]),
        strike_times=traj.event_times, poincare=poincare, strikes=traj.events,
        fallen=traj.stopped, fall_time=torch.where(traj.stopped, stop_time, torch.full_like(stop_time, float("nan"))),
        hip_states=traj.observed[:, :, 6:] if record_hip else None,
    )


def return_map(walker: SimplestWalker, v: torch.Tensor, hip_state: torch.Tensor | None = None, *,
               dt: float | None = None, tol: float | None = None, integrator: Integrator | None = None
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(v_next, z_next, step_time, fallen)`` from one heel strike to the next (NaN where fallen),
    on the grid step ``dt``, or on the step and integrator chosen for the stride error ``tol``
    (default :data:`plants.accuracy.DEFAULT_TOL`; see :func:`plants.accuracy.choose`).
    ``integrator`` (with ``dt``) stands in for the walker's own."""
    if integrator is not None and dt is None:
        raise ValueError("an `integrator` is given with its grid step `dt`")
    dt, chosen = resolve_step(walker, v, hip_state, dt, tol)
    integrator = chosen if integrator is None else integrator
    check_dt(dt)
    system = system_of(walker)
    y, c = system.start(v, hip_state)
    with _held(walker):
        if _on_reference(walker, v, y, c):
            y_next, step_time, fallen = first_event(system, y, c, dt=dt, max_time=walker.max_step_time,
                                                    integrator=integrator)
        else:
            y_next, step_time, fallen = first_event_chunked(
                system, y, _context(c, y), dt=dt, max_time=walker.max_step_time, integrator=integrator,
                runner=_runner(walker, system, "first_event", dt, integrator), chunk=first_event_chunk(dt))
    return y_next[:, [0, 2]], y_next[:, 5:], step_time, fallen
