r"""The hybrid-system simulator every plant runs on: flows, per-sample events and jumps, on a fixed grid.

A hybrid system has a continuous state ``y`` ``(B, D)`` and a discrete state ``q`` (a
``(B, C)`` tensor, ``None``, or, for systems without events, anything) held between updates:

.. math::
    \dot y = f_q(y) \text{ between events}, \qquad
    (y, q) \leftarrow \mathrm{jump}(y, q) \text{ when } g(y) \text{ crosses zero}, \qquad
    q \leftarrow \mathrm{sample}(y, q) \text{ at each grid time } t_n = n\,dt.

``sample`` is a sampled controller's zero-order hold (the cart-pole's field controller);
``jump`` a state reset such as a heel strike, which may also re-read the discrete state
(a gain chosen per stride). Each fixed step uses any :class:`torchfield.integrators.Integrator`.
Inside a step, the samples whose condition crosses zero (in the event's direction, with its
guard) are located per sample on the integrator's own discrete solution, jumped, and
integrated over the rest of the step. The event time carries its implicit-function gradient
(:func:`plants.events.attach_time`) with the rate of the integrator's own step map, so event
gradients are those of the discrete solution under every integrator. One event per sample
per step is handled.

A sample *stops* where ``terminal(y)`` holds at a step's end, or where no event has come
within ``max_gap`` of the last (or of the start): it is frozen and flagged, the rest go on.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from torchfield.integrators import Derivative, Integrator
from torchfield.validation import whole_steps

from .compiled import warn_eager
from .events import Event, attach_time, hermite_root, newton_root

MAX_STEPS = 10**8  # beyond this a run is a typo in dt or t_end, not an experiment


NARROW = 8  # states up to this wide are kept column by column (:func:`columns`); wider ones (a field's) by row


def columns(parts: list[torch.Tensor]) -> torch.Tensor:
    """``(B,)`` tensors as the columns of a ``(B, D)`` tensor stored column by column (strides
    ``(1, B)``): each component of a batch is then contiguous, which compiled loops vectorize (a
    compiled Dormand-Prince step of the passive walker alone, batch 1024: 87 us against 207 us
    with the ``D`` components of a row interleaved)."""
    return torch.stack(parts, dim=0).t()


def finite_rows(y: torch.Tensor) -> torch.Tensor:
    """``(B,)`` bool: the rows of ``y`` ``(B, D)`` whose entries are all finite, as ``(0 y).sum(1) == 0``
    (an infinite or NaN entry makes the sum NaN): the value of ``isfinite(y).all(1)`` in plain
    arithmetic, which a compiled loop vectorizes without converting masks."""
    return (y * 0.0).sum(dim=1) == 0.0


def grid_steps(t_end: float, dt: float) -> int:
    """The number of grid steps ``t_end / dt`` of a run, at least 1 and at most :data:`MAX_STEPS`.
    ``t_end`` must be a whole number of steps (to :data:`torchfield.validation.WHOLE_STEPS_RTOL`),
    so that the grid ends at ``t_end``, as :func:`torchfield.schedule.run`'s does."""
    steps = t_end / dt
    if not steps < MAX_STEPS + 0.5:
        raise ValueError(f"`t_end`={t_end} / `dt`={dt} is {steps:.3g} steps, more than {MAX_STEPS:.0e}; "
                         "pass a larger `dt` or a shorter `t_end`")
    return whole_steps(t_end, dt)


class HybridSystem:
    """What the simulator integrates. Subclasses implement :meth:`flow`; the rest is optional."""

    event: Event | None = None
    max_gap: float | None = None
    groups: int = 1  # the batch is this many equal blocks of rows (a population's individuals): the
    # chunked simulator calls such a system on rows taken as equal blocks, one a group, in order
    scannable: bool = True  # a traced chunk loops over its steps with ``scan``; a system whose step
    # runs under ``torch.func.vmap`` cannot (functorch's batching does not cross it): its chunk is unrolled

    def flow(self, q: Any) -> Derivative:
        """The vector field ``(t, y) -> dy/dt`` with the discrete state ``q`` held."""
        raise NotImplementedError

    def jump(self, y: torch.Tensor, q: Any) -> tuple[torch.Tensor, Any]:
        """``(y+, q+)`` from the pre-event state of the samples whose event fired."""
        raise NotImplementedError(f"{type(self).__name__} has an event but no jump map")

    def event_rate(self, q: Any, y: torch.Tensor) -> torch.Tensor:
        """The event condition's rate along the flow, ``dg/dt = grad g(y) . f_q(y)``, ``(B,)``, no graph.
        A system whose condition reads only components whose rates are themselves components
        of the state (positions, whose rates are velocities) overrides it without evaluating the flow."""
        return self.event.rate(y, self.flow(q)(0.0, y))

    def sample(self, y: torch.Tensor, q: Any) -> Any:
        """The discrete state after sampling at a grid time (identity: nothing is sampled)."""
        return q

    def post_step(self, y: torch.Tensor) -> torch.Tensor:
        """A map applied after every step, outside the dynamics (e.g. wrapping a position)."""
        return y

    def terminal(self, y: torch.Tensor) -> torch.Tensor | None:
        """``(B,)`` bool: samples that stop here; ``None`` if the system never stops."""
        return None


@dataclass
class Step:
    """One step of :func:`step`. ``s`` and ``y_plus`` are ``(B,)`` and ``(B, D)``, NaN except where ``hit``."""

    y: torch.Tensor
    q: Any
    hit: torch.Tensor | None = None  # (B,) bool; None for a system without an event
    s: torch.Tensor | None = None  # event offsets in the step; None when nothing hit
    y_plus: torch.Tensor | None = None  # post-jump states; None when nothing hit


def _advance(system: HybridSystem, integrator: Integrator, dt: float):
    """``(y, q) -> (y1, g0, g1, hit)``: a whole batch's step with the event detected but not applied,
    the part of every step that runs the flow; fused by ``torch.compile`` where ``system.compiled``."""

    def advance(y: torch.Tensor, q: Any):
        y1 = integrator.step(system.flow(q), 0.0, y, dt)
        event = system.event
        if event is None:
            return y1, None, None, None
        g0, g1 = event.condition(y), event.condition(y1)
        return y1, g0, g1, event.crossed(g0, g1, y1)

    return _compiled(system, ("advance", integrator), advance, dt)


def _settle(system: HybridSystem, observe: Callable[[torch.Tensor, Any], torch.Tensor], dt: float):
    """``(y, y1, q, stopped, last_event, t_next) -> (fell, y_next, observed)``: the end of a step of a
    system that stops (``terminal`` or ``max_gap``), fused by ``torch.compile`` where ``system.compiled``."""

    def settle(y, y1, q, stopped, last_event, t_next):
        y1 = system.post_step(y1)
        end = system.terminal(y1)
        if system.max_gap is not None:
            gap = t_next - last_event > system.max_gap + 1e-6 * dt  # 7 * 0.1 - 0 is not past 0.7
            end = gap if end is None else end | gap
        fell = ~stopped & end
        y_next = torch.where((stopped | fell)[:, None], y, y1)
        return fell, y_next, observe(y_next, q)

    return _compiled(system, ("settle", observe), settle, dt)


def _compiled(system: HybridSystem, name: tuple, fn: Callable, dt: float) -> Callable:
    """``fn`` itself, or where ``system.compiled`` its ``torch.compile``, made once per system, part
    (with what it closes over: the integrator, the recording) and step."""
    if not getattr(system, "compiled", False):
        return fn
    cache = system.__dict__.setdefault("_compiled_parts", {})
    key = (name, float(dt))
    if key not in cache:
        cache[key] = _or_eager(torch.compile(fn), fn, cache, key)
    return cache[key]


def _or_eager(fused: Callable, fn: Callable, cache: dict, key: tuple) -> Callable:
    """``fused``, or ``fn`` from the first call on which ``fused`` fails where ``fn`` does not
    (a compiler missing or refusing the code: the step then runs eagerly, with a warning)."""

    def run(*args):
        try:
            return fused(*args)
        except Exception as err:  # noqa: BLE001 -- any failure of the compiler; fn's own errors raise below
            out = fn(*args)
            warn_eager("a fused step", err, stacklevel=2)
            cache[key] = fn
            return out

    return run


def _map_rate(event: Event, integrator: Integrator, f: Derivative, y0: torch.Tensor,
              s: torch.Tensor) -> torch.Tensor:
    """``d/ds g(Phi_s(y0))`` at the located offsets ``s`` ``(n,)``, by one backward pass (samples are
    independent, so the gradient of the sum is each sample's own rate)."""
    with torch.enable_grad():
        s_var = s.detach().clone().requires_grad_(True)
        g = event.condition(integrator.step(f, 0.0, y0.detach(), s_var[:, None]))
        (rate,) = torch.autograd.grad(g.sum(), s_var)
    return rate


def _take(q: Any, idx: torch.Tensor) -> Any:
    return None if q is None else q[idx]


def _put(q: Any, idx: torch.Tensor, value: Any) -> Any:
    return None if q is None else q.index_put((idx,), value)


def step(system: HybridSystem, y: torch.Tensor, q: Any, dt: float, integrator: Integrator, *,
         live: torch.Tensor | None = None, finish: bool = True) -> Step:
    """One step of ``dt`` from ``(y, q)`` with the system's event located and applied per sample.

    Args:
        live: ``(B,)`` bool; only these samples may fire the event (default all).
        finish: integrate the samples that fired over the rest of the step (``False`` leaves
            their ``y`` at the step's end without the event; the return map stops at the event).
    """
    y1, g0, g1, hit = _advance(system, integrator, dt)(y, q)
    event = system.event
    if event is None:
        return Step(y1, q)
    if live is not None:
        hit = hit & live
    if not bool(hit.any()):
        return Step(y1, q, hit)
    idx = hit.nonzero().flatten()
    y0_e, q_e = y[idx], _take(q, idx)
    f_e = system.flow(q_e)

    def rate(x: torch.Tensor) -> torch.Tensor:
        return system.event_rate(q_e, x)

    with torch.no_grad():
        y0_d, g_lo = y0_e.detach(), g0[idx].detach()
        guess = hermite_root(g_lo, g1[idx].detach(), rate(y0_d) * dt, rate(y1[idx].detach()) * dt) * dt

        def g_and_rate(s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            y_s = integrator.step(f_e, 0.0, y0_d, s[:, None])
            return event.condition(y_s), rate(y_s)

        s_star = newton_root(g_and_rate, guess, g_lo, dt, xtol=event.xtol)
    y_at = integrator.step(f_e, 0.0, y0_e, s_star[:, None])  # graph to y0 and parameters at fixed s
    g_at = event.condition(y_at)
    if g_at.requires_grad:
        # the event state is Phi(y0, s) with s carrying ds/dp = -(dg/dp at fixed s) / (dg/ds), dg/ds
        # the discrete map's own rate: exact for every integrator (f at the event state is not, for Euler)
        s = attach_time(s_star, g_at, _map_rate(event, integrator, f_e, y0_d, s_star))
        y_minus = integrator.step(f_e, 0.0, y0_e, s[:, None])
    else:
        s, y_minus = s_star, y_at
    y_plus, q_plus = system.jump(y_minus, q_e)
    if finish:
        y_rest = integrator.step(system.flow(q_plus), 0.0, y_plus, (dt - s)[:, None])
        y1 = y1.index_put((idx,), y_rest)
    s_all = torch.full_like(g0, math.nan).index_put((idx,), s)
    y_plus_all = torch.full_like(y, math.nan).index_put((idx,), y_plus)
    return Step(y1, _put(q, idx, q_plus), hit, s_all, y_plus_all)


@dataclass
class Trajectory:
    """What :func:`simulate` returns. ``E`` is the most events of any sample."""

    t: torch.Tensor  # (T + 1,) grid times
    observed: torch.Tensor  # (T + 1, ...) observe(y, q) on the grid, q the state held over the step before
    y: torch.Tensor  # (B, D) final state
    q: Any  # final discrete state
    event_times: torch.Tensor  # (B, E), NaN-padded
    event_states: torch.Tensor  # (B, E, D) post-jump states, NaN-padded
    events: torch.Tensor  # (B,) long
    stopped: torch.Tensor  # (B,) bool
    stop_step: torch.Tensor  # (B,) long: grid index at which a sample stopped (steps + 1 if it did not)


def simulate(system: HybridSystem, y: torch.Tensor, q: Any, *, dt: float, steps: int, integrator: Integrator,
             observe: Callable[[torch.Tensor, Any], torch.Tensor] | None = None) -> Trajectory:
    """Run ``steps`` grid steps from ``(y, q)``: sample, step with events, post-step, stop checks.

    ``observe(y, q)`` (default ``y``) is recorded at every grid time, after the step that ends
    there; stopped samples stay frozen at their last state. A system without an event,
    ``terminal`` or ``max_gap`` runs without any data-dependent control flow, so the loop
    works under ``torch.func.vmap``.
    """
    if isinstance(steps, bool) or not isinstance(steps, int) or not 0 <= steps <= MAX_STEPS:
        raise ValueError(f"`steps` must be a whole number in [0, {MAX_STEPS:.0e}], got {steps!r}")
    observe = observe or (lambda y_, q_: y_)
    batch = y.shape[0]
    stopped = torch.zeros(batch, dtype=torch.bool, device=y.device)
    stop_step = torch.full((batch,), steps + 1, dtype=torch.long, device=y.device)
    last_event = torch.zeros_like(y[:, 0])
    times: list[torch.Tensor] = []
    points: list[torch.Tensor] = []
    observed = [observe(y, q)]
    stops = system.max_gap is not None or system.terminal(y) is not None
    settle = _settle(system, observe, dt) if stops else None
    compiled = getattr(system, "compiled", False)
    for n in range(steps):
        q = system.sample(y, q)
        st = _step_live(system, y, q, dt, integrator, stopped)
        q_held, q = q, st.q
        if st.s is not None:
            t_hit = n * dt + st.s
            times.append(t_hit)
            points.append(st.y_plus)
            last_event = torch.where(st.hit, t_hit, last_event)
        if settle is None:
            y = system.post_step(st.y)
            observed.append(observe(y, q))
            continue
        t_next = (n + 1) * dt
        if compiled:  # a tensor, so that the compiled settle is not specialised to each step's time
            t_next = torch.tensor(t_next, dtype=torch.float64, device=y.device)
        fell, y_next, seen = settle(y, st.y, q, stopped, last_event, t_next)
        if bool(fell.any()):
            # step again without them: their discarded step may be inf, and 0 * inf = NaN in shared gradients
            y1 = system.post_step(_step_live(system, y, q_held, dt, integrator, stopped | fell).y)
            stop_step = torch.where(fell, n + 1, stop_step)
            stopped = stopped | fell
            y_next = torch.where(stopped[:, None], y, y1)
            seen = observe(y_next, q)
        y = y_next
        observed.append(seen)
    event_times, event_states, counts = _pack(times, points, y)
    return Trajectory(t=torch.arange(steps + 1, dtype=y.dtype, device=y.device) * dt, observed=torch.stack(observed),
                      y=y, q=q, event_times=event_times, event_states=event_states, events=counts, stopped=stopped,
                      stop_step=stop_step)


def _step_live(system: HybridSystem, y: torch.Tensor, q: Any, dt: float, integrator: Integrator,
               stopped: torch.Tensor, finish: bool = True) -> Step:
    """:func:`step` of the samples that have not stopped; stopped ones keep ``(y, q)`` and never fire.

    Stopped samples are left out of the step rather than stepped and masked: a sample stopped at a
    non-finite state would otherwise send ``0 * inf = NaN`` into the shared parameters' gradients.
    """
    if not bool(stopped.any()) or not (q is None or isinstance(q, torch.Tensor)):
        return step(system, y, q, dt, integrator, live=None if system.event is None else ~stopped, finish=finish)
    idx = (~stopped).nonzero().flatten()
    if idx.numel() == 0:
        none = torch.zeros_like(stopped) if system.event is not None else None
        return Step(y, q, none)
    sub = step(system, y[idx], _take(q, idx), dt, integrator, finish=finish)
    hit = None if sub.hit is None else torch.zeros_like(stopped).index_put((idx,), sub.hit)
    if sub.s is None:
        return Step(y.index_put((idx,), sub.y), _put(q, idx, sub.q), hit)
    s = torch.full_like(y[:, 0], math.nan).index_put((idx,), sub.s)
    y_plus = torch.full_like(y, math.nan).index_put((idx,), sub.y_plus)
    return Step(y.index_put((idx,), sub.y), _put(q, idx, sub.q), hit, s, y_plus)


def first_event(system: HybridSystem, y: torch.Tensor, q: Any, *, dt: float, max_time: float,
                integrator: Integrator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Integrate each sample to its first event, for at most ``max_time``.

    Returns ``(y_plus, event_time, stopped)``: the post-jump state ``(B, D)`` and the event time
    ``(B,)``, both NaN where a sample stopped (``terminal``) or met no event in time.
    """
    batch = y.shape[0]
    done = torch.zeros(batch, dtype=torch.bool, device=y.device)
    stopped = torch.zeros_like(done)
    y_next = torch.full_like(y, math.nan)
    event_time = torch.full_like(y[:, 0], math.nan)
    for n in range(math.ceil(max_time / dt - 1e-9)):  # 1.1 / 0.1 is 11.000000000000002
        live = ~(done | stopped)
        q = system.sample(y, q)
        st = _step_live(system, y, q, dt, integrator, ~live, finish=False)
        hit = st.hit if st.s is not None else torch.zeros_like(done)
        if st.s is not None:
            y_next = torch.where(hit[:, None], st.y_plus, y_next)
            event_time = torch.where(hit, n * dt + st.s, event_time)
        end = system.terminal(st.y)
        fell = live & ~hit & (end if end is not None else torch.zeros_like(done))
        done, stopped = done | hit, stopped | fell
        y = torch.where((live & ~hit & ~fell)[:, None], st.y, y)
        if not bool((~(done | stopped)).any()):
            break
    return y_next, event_time, stopped | ~done


def _pack(times: list[torch.Tensor], points: list[torch.Tensor], like: torch.Tensor):
    """Per-sample, left-aligned event times and states from per-step lists (NaN where no event)."""
    batch, dim = like.shape
    if not times:
        counts = torch.zeros(batch, dtype=torch.long, device=like.device)
        return like.new_full((batch, 0), math.nan), like.new_full((batch, 0, dim), math.nan), counts
    t = torch.stack(times, dim=1)  # (B, E)
    p = torch.stack(points, dim=1)  # (B, E, D)
    hit = ~torch.isnan(t)
    counts = hit.sum(dim=1)
    width = int(counts.max())
    order = torch.argsort((~hit).to(torch.int8), dim=1, stable=True)[:, :width]  # events first, in time order
    return torch.gather(t, 1, order), torch.gather(p, 1, order[:, :, None].expand(-1, -1, dim)), counts
