r"""Garcia's simplest walking model with Wisse's hip torque, batched: the physics, and the walks it runs.

:class:`SimplestWalker` is the plant. With its hip law it is one hybrid system
(:class:`Walking`): the simulated state is ``y = (theta, phi, theta_dot, phi_dot, E, z)``, the
walker's state, the running effort ``E = \int T^2 dt`` (when there is a hip law) and the gain
law's own state ``z`` ``(S,)``; the discrete state is the law's context ``c``, held between heel
strikes and re-read from the new Poincare point at each one when the law ``rereads``.
:func:`walk` and :func:`return_map` run it.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass

import torch

from torchfield.integrators import Derivative, Integrator
from torchfield.lattice import holding
from torchfield.validation import WHOLE_STEPS_RTOL, check_dt, check_finite, check_positive, check_tensor

from . import compiled
from .accuracy import resolve_step
from .chunked import first_event_chunk, first_event_chunked, simulate_chunked
from .events import Event
from .hip import SwingLegPD, safe_sqrt
from .hybrid import NARROW, HybridSystem, columns, finite_rows, first_event, grid_steps, simulate
from .plant import Plant

V0 = (0.02, -0.39)  # the thesis's start Poincare point (theta+, theta_dot+), just after a heel strike


def _past_vertical(y: torch.Tensor) -> torch.Tensor:
    """Where the stance leg has passed the vertical (``theta < 0``): a heel strike counts only there.
    A named function, so that a walker, and an environment holding one, pickles."""
    return y[:, 0] < 0


class SimplestWalker(Plant):
    r"""The simplest walker (Garcia et al. 1998; Wisse's hip torque), ``M = g = l = 1``, ``beta -> 0``.

    .. math::
        \ddot\theta = \sin(\theta - \gamma), \qquad
        \ddot\phi = \sin(\theta - \gamma) + \sin\phi\,(\dot\theta^2 - \cos(\theta - \gamma)) + T

    State ``(theta, phi, theta_dot, phi_dot)``: ``theta`` the stance-leg angle from the slope
    normal, ``phi`` the angle between the legs, ``T`` the hip torque from ``hip``.

    Heel strike is the event ``phi - 2 theta = 0`` rising, counted only with the swing foot
    ahead (``theta < 0``): the mid-stance crossing (foot scuffing) is ignored, and the
    post-impact state, which lies on the surface with ``theta > 0``, does not re-trigger. The
    transition (eq. 4-2) is ``theta+ = -theta-``, ``phi+ = -2 theta-``,
    ``theta_dot+ = cos(2 theta-) theta_dot-``, ``phi_dot+ = cos(2 theta-) (1 - cos(2 theta-)) theta_dot-``.

    A walker falls when ``|theta| > fall_angle`` or when no heel strike comes within
    ``max_step_time`` of the last; fallen samples are frozen and flagged, the rest go on.
    :meth:`rollout`, :meth:`stride` and :meth:`return_map` run the walker and its hip law on
    the shared hybrid simulator (:mod:`plants.hybrid`); :meth:`step` handles heel strikes too.

    Args:
        gamma: slope (rad), in (-0.1, 0.1). A buffer; ``walker.gamma.requires_grad_()`` to
            differentiate with respect to it.
        hip: a hip torque law such as :class:`SwingLegPD`, or ``None`` for the passive walker.
        fall_angle: stance-angle bound (default pi/2).
        max_step_time: longest step before the walker is declared fallen (default 10).
        method: the integrator, ``"euler"``, ``"midpoint"``, ``"rk4"``, ``"dopri5"``, ``"dop853"`` or an
            ``Integrator``. ``None`` (the default): RK4 on a given grid step (:meth:`step`, and
            walks at ``dt``); where a tolerance sets the step (:meth:`stride` and
            :meth:`return_map` by default), the cheapest of RK4, Dormand-Prince 5 and DOP853 that
            meets it (:func:`plants.accuracy.choose`).
        compiled: fuse each grid step of :meth:`rollout` with ``torch.compile`` (the flow with the
            event test, and the stop checks with the recording). The first walk of each batch
            size compiles for some seconds; later walks reuse it. Worth it for long walks with a
            stateful hip law such as a neural field. Results agree with the eager step to
            rounding (5e-15 over a 5 s SMNF walk). Where chunks compile
            (``plants.compiled.enabled``), walks without autograd run on compiled chunks
            whatever this is, and a recorded walk of a field of at least
            ``plants.walker.FUSED_GRAPH_STEPS`` steps fuses its steps anyway.
    """

    state_names = ("theta", "phi", "theta_dot", "phi_dot")

    def __init__(
        self,
        gamma: float = 0.009,
        hip: SwingLegPD | None = None,
        *,
        fall_angle: float = math.pi / 2,
        max_step_time: float = 10.0,
        method: str | Integrator | None = None,
        compiled: bool = False,
    ) -> None:
        super().__init__(method="rk4" if method is None else method)
        self.method = method  # None: chosen with the step where a tolerance sets it
        if not isinstance(compiled, bool):
            raise TypeError(f"`compiled` must be True or False, got {compiled!r}")
        self.compiled = compiled
        if isinstance(gamma, torch.Tensor) and gamma.requires_grad:
            raise ValueError("`gamma` must be a number; to differentiate with respect to the slope, "
                             "call `walker.gamma.requires_grad_()` on the walker's buffer")
        if isinstance(gamma, (bool, str)) or not isinstance(gamma, (int, float, torch.Tensor)):
            raise TypeError(f"`gamma` must be a slope angle in radians, got {type(gamma).__name__}")
        g = float(gamma)
        if not (-0.1 < g < 0.1) or not math.isfinite(g):
            raise ValueError(f"`gamma` must lie in (-0.1, 0.1) rad, got {g}")
        if hip is not None and not isinstance(hip, SwingLegPD):
            raise TypeError(f"`hip` must be a SwingLegPD or None, got {type(hip).__name__}")
        self.register_buffer("gamma", torch.tensor(g))
        self.hip = hip
        self.fall_angle = float(check_positive(fall_angle, "fall_angle"))
        self.max_step_time = float(check_positive(max_step_time, "max_step_time"))
        self.event = Event(self.strike_condition, direction=1, guard=_past_vertical, affine=True)

    @property
    def heel_strike(self) -> Event:
        return self.event

    def derivative(self, state: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """``d/dt (theta, phi, theta_dot, phi_dot)`` under hip torque ``action`` ``(B,)`` (0 if None)."""
        theta, phi, theta_dot, phi_dot = state[:, :4].unbind(1)
        return columns(self.rates(theta, phi, theta_dot, phi_dot, action))

    def rates(self, theta: torch.Tensor, phi: torch.Tensor, theta_dot: torch.Tensor, phi_dot: torch.Tensor,
              torque: torch.Tensor | None) -> list[torch.Tensor]:
        """The four rates from the state's components, with as few kernels as it takes."""
        a = theta - self.gamma
        s = torch.sin(a)
        phi_dd = torch.addcmul(s, torch.sin(phi), theta_dot * theta_dot - torch.cos(a))
        if torque is not None:
            phi_dd = phi_dd + torque
        return [theta_dot, phi_dot, s, phi_dd]

    @staticmethod
    def strike_condition(state: torch.Tensor) -> torch.Tensor:
        return state[:, 1] - 2 * state[:, 0]

    @staticmethod
    def strike_rate(state: torch.Tensor) -> torch.Tensor:
        """``d/dt (phi - 2 theta) = phi_dot - 2 theta_dot``: the strike condition's rate along the flow."""
        return state[:, 3] - 2 * state[:, 2]

    @staticmethod
    def transition(state: torch.Tensor) -> torch.Tensor:
        """The heel-strike map (eq. 4-2); components past the fourth pass unchanged."""
        theta, theta_dot = state[:, 0], state[:, 2]
        c = torch.cos(2 * theta)
        new = [-theta, -2 * theta, c * theta_dot, c * (1 - c) * theta_dot]
        if state.shape[1] <= NARROW:
            return columns(new + list(state[:, 4:].unbind(1)))
        return torch.cat([torch.stack(new, dim=1), state[:, 4:]], dim=1)

    jump = transition

    @staticmethod
    def from_poincare(v: torch.Tensor) -> torch.Tensor:
        """The full post-impact state of a Poincare point ``v = (theta+, theta_dot+)``: it lies
        on the strike surface, ``phi = 2 theta``, ``phi_dot = (1 - cos 2 theta) theta_dot``."""
        theta, theta_dot = v[:, 0], v[:, 1]
        return columns([theta, 2 * theta, theta_dot, (1 - torch.cos(2 * theta)) * theta_dot])

    def fallen(self, state: torch.Tensor) -> torch.Tensor:
        """``(B,)`` bool: the stance leg is past ``fall_angle`` or the state is not finite."""
        return (state[:, 0].abs() > self.fall_angle) | ~finite_rows(state)

    def check_v(self, v: torch.Tensor) -> torch.Tensor:
        check_tensor(v, "v", self.gamma)
        if v.ndim != 2 or v.shape[1] != 2:
            raise ValueError(f"`v` must have shape (B, 2) for (theta+, theta_dot+), got {tuple(v.shape)}")
        check_finite(v, "v")
        return v

    def stride(self, v: torch.Tensor, *, dt: float | None = None, tol: float | None = None
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The stride (Poincare) map ``v_n -> v_{n+1}`` per sample; a gain schedule starts from its
        initial state (see :meth:`return_map` to carry it).

        Args:
            v: Poincare points ``(B, 2)``, ``(theta+, theta_dot+)``.
            dt: the grid step of the walker's integrator, taken as given.
            tol: the error bound of ``v_next``, from which the step (and, for a walker built
                without a ``method``, the integrator) is chosen by step halving on a few of the
                states, once per walker and parameter values: see :func:`plants.accuracy.choose`.
                With neither, ``tol`` is :data:`plants.accuracy.DEFAULT_TOL` (1e-8).

        Returns ``(v_next (B, 2), step_time (B,), fallen (B,) bool)``; NaN where a sample fell.
        Differentiable in ``v``, ``gamma`` and the gains.

        Step size and error, passive walker on Garcia's gait (gamma 0.009, float64), as the
        fixed-point error ``|P(v*) - v*|``: RK4 at ``dt=0.01`` gives 1.5e-12; ``dt=0.05`` (what
        the default ``tol`` picks on RK4, where ``dt=0.1`` errs by up to 2.9e-8 on states near
        the gait) 4.3e-10; ``dt=0.1`` 4.4e-9; ``dt=0.2`` 4.6e-7; ``method="dopri5"`` at
        ``dt=0.2`` gives 4.0e-8 and at ``dt=0.1`` 1.0e-9; ``"dop853"`` at ``dt=0.4`` (what the
        default picks without a ``method``) 3.1e-11.
        """
        v_next, _, step_time, fallen = return_map(self, v, dt=dt, tol=tol)
        return v_next, step_time, fallen

    def return_map(self, v: torch.Tensor, hip_state: torch.Tensor | None = None, *, dt: float | None = None,
                   tol: float | None = None):
        """The full return map ``(v, z) -> (v', z')`` from one heel strike to the next, ``z`` the gain
        schedule's state ``(B, S)`` (``None``: its initial state). Returns ``(v_next, z_next, step_time,
        fallen)``; NaN where a sample fell. ``dt`` and ``tol`` as in :meth:`stride`."""
        return return_map(self, v, hip_state, dt=dt, tol=tol)

    def rollout(self, v0: torch.Tensor, t_end: float, *, dt: float | None = None, tol: float | None = None,
                record_hip: bool = False) -> WalkRecord:
        """Walk from Poincare points ``v0`` ``(B, 2)`` for ``t_end``, recording everything (see
        :class:`WalkRecord`); ``record_hip`` also keeps a gain schedule's state on the grid.

        The grid step is ``dt`` (default 0.01), or the step whose stride error is within ``tol``
        (chosen as in :meth:`stride`; each stride's error, not the walk's, which a stable gait
        keeps from growing).

        The default grid step, RK4 at ``dt=0.01``, against ``dt=0.0025`` over 10 s from
        ``(0.02, -0.39)`` on the chapter's slope: with a constant gain (the SF walker) the effort
        is within 1.9e-6 relative and the heel-strike times within 4e-7 s, and the error falls as
        ``dt**4``. A Heaviside field in the hip law (the SMNF) makes the flow jump where cells
        cross threshold inside a step, which RK4 does not locate: effort within 4.7e-6, strike
        times within 1.4e-4 s, falling about as ``dt**2``.
        """
        return walk(self, v0, t_end, dt=dt, tol=tol, record_hip=record_hip)

    def extra_repr(self) -> str:
        gamma = "?" if self.gamma.is_meta else f"{self.gamma.item():g}"
        return f"gamma={gamma}, fall_angle={self.fall_angle:.4g}, max_step_time={self.max_step_time:g}"


# -- the walker with its hip law as a hybrid system, and its walks ---------------------------------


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
