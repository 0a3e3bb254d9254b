r"""The hybrid simulator without per-step Python: branch-free steps, run ``K`` at a time.

:func:`plants.hybrid.simulate` is the reference: one Python call per grid step, with the
event located on the samples that hit it (``nonzero``, ``any``). This module computes the
same discrete solution with masked arithmetic only, so that a chunk of ``K`` steps is one
traced function (``torch.compile`` fuses it) and the Python loop runs once per chunk:

* **events**: where a sample's condition crosses zero over a step, its event offset ``s`` is
  the root of ``g(Phi_s(y0))`` on the integrator's own step map: a cubic Hermite guess, then
  a fixed number of Newton steps safeguarded by bisection of the bracket, all samples at
  once; the jump is applied with ``where``. A step in which no sample hits skips the work
  (``torch.cond`` when traced).
* **gradients**: the located offset carries the implicit-function gradient
  ``ds/dp = -(dg/dp at fixed s) / (dg/ds)``, ``dg/ds`` the map's own rate (a forward-mode
  derivative of the step in ``s``); the state at the event is ``Phi_s(y0) + dPhi/ds (s - s*)``,
  whose value is ``Phi_{s*}(y0)`` and whose gradient is the total derivative.
* **stops**: ``terminal`` and ``max_gap`` are masks; a stopped sample is frozen, and it (or
  any sample whose state is not finite) is stepped from a zeroed copy of its state, so that
  its non-finite values never meet the shared parameters' gradients. A state that turns
  non-finite *inside* a step would still send NaN into them (the reference steps again
  without it): walks that record gradients run on the reference.

Rows never mix: a sample's values depend on its own state only, whatever the others do.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch
from torch.utils import _pytree as pytree

from torchfield.integrators import Integrator

from .events import attach_time, hermite_root, newton_root
from .hybrid import MAX_STEPS, NARROW, HybridSystem, Trajectory, _pack, finite_rows

NEWTON_STEPS = 2  # from the Hermite guess, Newton's error squares each step: 1e-4 -> 1e-8 -> 1e-16 of the step;
# a third is taken only in a step where some row's last update was not yet at the level of rounding
LOW_ORDER_NEWTON_STEPS = 12  # below order 4 the flow's rate is a looser stand-in for the map's: linear convergence
DEFAULT_CHUNK = 32
FIRST_EVENT_CHUNK = 8  # a run to the first event ends within a few chunks: short ones waste fewer masked steps
FIRST_EVENT_SPAN = 2.4  # seconds a chunk of a run to the first event spans at most (strides last 3.4 to 4.4 s near the gait)


def first_event_chunk(dt: float) -> int:
    """Grid steps a chunk of a run to the first event takes at step ``dt``: :data:`FIRST_EVENT_CHUNK`,
    fewer where they would span more than :data:`FIRST_EVENT_SPAN` (strides of nine to eleven
    steps of 0.4 s run in two chunks of six rather than two of eight)."""
    return max(1, min(FIRST_EVENT_CHUNK, math.ceil(FIRST_EVENT_SPAN / dt - 1e-9)))


def _rows(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """``mask`` ``(B,)`` shaped to broadcast against ``like`` ``(B, ...)``."""
    return mask.reshape(mask.shape + (1,) * (like.ndim - 1))


def _where(mask: torch.Tensor, a: Any, b: Any) -> Any:
    """Row-wise ``where`` over tensors and tuples of them (``None`` stays ``None``)."""
    if a is None:
        return None
    if isinstance(a, tuple):
        return tuple(_where(mask, x, y) for x, y in zip(a, b))
    return torch.where(_rows(mask, a), a, b)


def _safe(mask: torch.Tensor, x: Any) -> Any:
    """``x`` where ``mask``, elsewhere a detached copy with non-finite entries zeroed: what a row
    that is not computed for real is computed from, so it cannot send NaN into gradients."""
    if x is None:
        return None
    if isinstance(x, tuple):
        return tuple(_safe(mask, v) for v in x)
    return torch.where(_rows(mask, x), x, torch.nan_to_num(x.detach(), nan=0.0, posinf=0.0, neginf=0.0))


def _dense(x: Any) -> Any:
    """A copy of ``x`` (a tensor, or a tuple of them) with row-major strides (an expanded
    context has stride 0); a scan's carry keeps its layout."""
    if isinstance(x, tuple):
        return tuple(_dense(v) for v in x)
    if not isinstance(x, torch.Tensor):
        return x
    return torch.empty(x.shape, dtype=x.dtype, device=x.device).copy_(x)


def _by_column(x: torch.Tensor) -> torch.Tensor:
    """A narrow state ``(B, D)`` stored column by column inside a chunk (see
    :func:`plants.hybrid.columns`); the chunk hands it back by row. A wide one stays by row."""
    return x.t().contiguous().t() if _narrow(x) else x


def _layout(system: HybridSystem) -> Callable[[torch.Tensor], torch.Tensor]:
    """How a chunk keeps its narrow states from step to step: column by column across the steps
    of a ``scan`` (:func:`_by_column`); by row in an unrolled chunk, where AOTInductor
    miscompiled the reshapes of a column-major state (all but the first block of rows wrong)."""
    return _by_column if system.scannable else (lambda x: x)


def _map_rate(system: HybridSystem, integrator: Integrator, q: Any, y0: torch.Tensor,
              s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(dPhi_s(y0)/ds, d g(Phi_s(y0))/ds)`` at offsets ``s`` ``(B,)``, by forward-mode
    differentiation of the step in its length (no graph: they scale the implicit gradient)."""
    f = system.flow(None if q is None else q.detach())
    event = system.event

    def phi(length: torch.Tensor) -> torch.Tensor:
        return integrator.step(f, 0.0, y0.detach(), length[:, None])

    y_s, velocity = torch.func.jvp(phi, (s.detach(),), (torch.ones_like(s),))
    velocity = velocity.detach()
    return velocity, event.rate(y_s.detach(), velocity)


def newton_steps(integrator: Integrator) -> int:
    """Newton steps per event for ``integrator`` before the checked last one (:func:`_state_at`):
    the rate Newton divides by is the flow's, which matches the step map's to the method's
    order, so low orders need more steps."""
    return NEWTON_STEPS if integrator.order >= 4 else LOW_ORDER_NEWTON_STEPS


def _events(system: HybridSystem, integrator: Integrator, dt: float, y: torch.Tensor, y1: torch.Tensor, q: Any,
            g0: torch.Tensor, g1: torch.Tensor, hit: torch.Tensor, finish: bool, newton: int | None):
    """The event part of a step for the rows that ``hit``; the others' values are junk, masked by the caller.
    Returns ``(y_end, q_plus, s, y_plus)``."""
    event = system.event
    y0 = _safe(hit, y)
    q0 = _safe(hit, q)
    one = torch.ones_like(g0)
    g_lo = torch.where(hit, g0, -one).detach()
    g_hi = torch.where(hit, g1, one).detach()
    f0 = system.flow(None if q0 is None else q0.detach())
    with torch.no_grad():
        y0_d = y0.detach()
        y1_d = _safe(hit, y1).detach()
        q0_d = None if q0 is None else q0.detach()
        d0 = system.event_rate(q0_d, y0_d) * dt
        d1 = system.event_rate(q0_d, y1_d) * dt
        guess = hermite_root(g_lo, g_hi, d0, d1) * dt

        last: dict[str, torch.Tensor] = {}

        def g_and_rate(length: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            y_s = integrator.step(f0, 0.0, y0_d, length[:, None])
            last["s"], last["y"] = length, y_s  # the last point evaluated, for _state_at
            return event.condition(y_s), system.event_rate(q0_d, y_s)

        # Newton on the step map itself, bracketed in [0, dt], a fixed number of steps
        s = newton_root(g_and_rate, guess, g_lo, dt, fixed=newton_steps(integrator) if newton is None else newton)
    graph = torch.is_grad_enabled() and (y0.requires_grad or (q0 is not None and q0.requires_grad))
    if graph:  # one more step, then the state on the step map with its graph
        with torch.no_grad():
            s = newton_root(g_and_rate, s, g_lo, dt, fixed=1)
        y_at = integrator.step(f0 if q0 is None or not q0.requires_grad else system.flow(q0), 0.0, y0, s[:, None])
    else:
        y_at, s = _state_at(system, integrator, dt, y0_d, q0_d, s, last["s"], last["y"], hit)
    if y_at.requires_grad:
        velocity, rate = _map_rate(system, integrator, q0, y0_d, s)
        rate = torch.where(hit, rate, one)
        s_attached = attach_time(s, event.condition(y_at), rate)
        y_minus = y_at + velocity * (s_attached - s.detach())[:, None]
        s = s_attached
    else:
        y_minus = y_at
    # the rows that did not hit go into the jump as a copy of a hitting row's pre-event state, so a
    # law that checks its input (theta >= 0 after a strike, say) sees real event states; dropped after
    first = torch.argmax(hit.to(torch.int64)).reshape(1)  # a tensor index: traced code holds no number
    y_minus = torch.where(_rows(hit, y_minus), y_minus, y_minus.detach().index_select(0, first).expand_as(y_minus))
    y_plus, q_plus = system.jump(y_minus, q0)
    if finish:
        y_end = integrator.step(system.flow(q_plus), 0.0, y_plus, (dt - s)[:, None])
    else:
        y_end = y1.clone()  # a traced branch may not return its input
    return y_end, q_plus, s, y_plus


CONVERGED = 1e-8  # a last Newton update below this share of the step: the iteration has converged


def _state_at(system: HybridSystem, integrator: Integrator, dt: float, y0: torch.Tensor, q0: Any, s: torch.Tensor,
              s_last: torch.Tensor, y_last: torch.Tensor, hit: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The located offset and the state there, ``(Phi_s(y0), s)``, without a graph, after Newton's
    fixed steps (the last evaluated at ``s_last``, giving ``y_last = Phi_{s_last}(y0)``).

    Where the last update ``s - s_last`` is below :data:`CONVERGED` of the step for every
    hitting row, ``s`` is converged (the next update would be of the order of its square) and
    the state is ``y_last`` moved along the flow, ``y_last + f(y_last) (s - s_last)``, exact to
    that order: one evaluation of the flow instead of a step. Otherwise (a step in which some
    row has not converged) one more Newton step is taken from ``s`` (kept where it would leave
    the step) and the state moved the same way from there."""

    def along(s, s_last, y_last, y0, q0):
        return y_last + system.flow(q0)(0.0, y_last) * (s - s_last)[:, None], s.clone()

    def again(s, s_last, y_last, y0, q0):
        y_s = integrator.step(system.flow(q0), 0.0, y0, s[:, None])
        g, rate = system.event.condition(y_s), system.event_rate(q0, y_s)
        step = s - g / rate
        s_next = torch.where((g != 0) & (step >= 0) & (step <= dt) & torch.isfinite(step), step, s)
        return along(s_next, s, y_s, y0, q0)

    far = (((s - s_last).abs() > CONVERGED * dt) & hit).any()
    operands = (s, s_last, y_last, y0, q0)
    if torch.compiler.is_compiling():  # every tensor a branch reads is an operand (see masked_step)
        return _cond(far, again, along, operands, tuple(_narrow(x) for x in operands), (_narrow(y_last), False))
    return (again if bool(far) else along)(*operands)


# the fewest rows of a group that a step's event work is compacted to: a block of 32 walkers at
# dt 0.02 has about 0.6 strikes a step, more than three in 0.5% of steps (then the whole block)
EVENT_SLOTS_LEAST = 3
EVENT_SLOTS_SHARE = 16  # ... or one in this many: a walker strikes about once in 50 to 130 steps


def event_slots(rows: int) -> int:
    """Rows of a group of ``rows`` that a step's event work runs on: the hitting ones, gathered.
    A step in which more hit runs the event work over the whole batch instead."""
    return min(rows, max(EVENT_SLOTS_LEAST, rows // EVENT_SLOTS_SHARE))


def _slots(system: HybridSystem, y: torch.Tensor) -> int:
    """:func:`event_slots` for each of the system's groups of rows of ``y`` (read where the batch
    size is a number: inside a traced loop it is a symbol)."""
    return event_slots(y.shape[0] // system.groups)


def _compaction(hit: torch.Tensor, groups: int, slots: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Where the hitting rows go: ``(index (G S,), used (G S,), dest (G S,))``. Slot ``j`` of group
    ``g`` holds the ``j``-th hitting row of the group (``index``; a free slot repeats the group's
    first row), ``used`` marks the filled slots, and ``dest`` is where each slot's result is
    written back (the spare row ``B`` for a free slot). Fixed shapes; rows keep their order."""
    batch = hit.shape[0]
    rows = batch // groups
    h = hit.reshape(groups, rows)
    slot = torch.cumsum(h.to(torch.int64), dim=1) - 1
    first = torch.arange(groups, device=hit.device)[:, None] * rows
    row = first + torch.arange(rows, device=hit.device)[None, :]
    index = first.expand(groups, slots + 1).scatter(1, torch.where(h & (slot < slots), slot, slots), row)[:, :slots]
    used = torch.arange(slots, device=hit.device)[None, :] < h.sum(dim=1, keepdim=True)
    dest = torch.where(used, index, batch)
    return index.reshape(-1), used.reshape(-1), dest.reshape(-1)


def _put(base: Any, dest: torch.Tensor, values: Any) -> Any:
    """``base`` with rows ``dest`` replaced by ``values`` (a ``dest`` of ``B`` writes nowhere)."""
    if base is None:
        return None
    spare = torch.cat([base, base[:1]])
    out = spare.index_copy(0, dest, values.to(base.dtype))[:base.shape[0]]
    return torch.empty_like(base).copy_(out)  # in base's layout, as the other branch returns it


def masked_step(system: HybridSystem, y: torch.Tensor, q: Any, dt: float, integrator: Integrator,
                live: torch.Tensor, *, finish: bool = True, newton: int | None = None, slots: int | None = None
                ) -> tuple[torch.Tensor, Any, torch.Tensor | None, torch.Tensor | None, torch.Tensor | None]:
    """One step of ``dt`` from ``(y, q)`` with the event located and applied per sample, branch-free.

    The event work runs on the hitting rows only, gathered into :func:`event_slots` rows per
    group of ``system.groups`` (fixed shapes; each group keeps its own slots, so a system
    whose rows come in blocks, such as a population's individuals, sees equal blocks in
    order), or over the whole batch in a step where some group has more hitting rows than slots.

    Args:
        live: ``(B,)`` bool; only these samples may fire the event.
        finish: integrate the samples that fired over the rest of the step (``False`` leaves
            their ``y`` at the step's end without the event).
        newton: Newton steps on the step map after the Hermite guess (default :func:`newton_steps`).
        slots: event rows per group (default :func:`event_slots`); pass it from outside a traced
            loop, whose body sees the batch size as a symbol.

    Returns:
        ``(y_next (B, D), q_next, hit (B,) bool, s (B,), y_plus (B, D))``; ``s`` and ``y_plus``
        are NaN except where ``hit``. ``hit`` is ``None`` for a system without an event.
    """
    y1 = integrator.step(system.flow(q), 0.0, y, dt)
    event = system.event
    if event is None:
        return y1, q, None, None, None
    g0, g1 = event.condition(y), event.condition(y1)
    hit = event.crossed(g0, g1, y1) & live
    groups = system.groups
    slots = _slots(system, y) if slots is None else slots
    # every tensor a branch reads is an operand: export fails on a nested branch's free tensors

    def with_events(y, y1, q, g0, g1, hit, nan_s, nan_y):
        y_end, q_plus, s, y_plus = _events(system, integrator, dt, y, y1, q, g0, g1, hit, finish, newton)
        return (_where(hit, y_end, y1), _where(hit, q_plus, q) if q is not None else None,
                torch.where(hit, s, nan_s), _where(hit, y_plus, nan_y))

    def compacted(y, y1, q, g0, g1, hit, nan_s, nan_y):
        index, used, dest = _compaction(hit, groups, slots)
        y_end, q_plus, s, y_plus = _events(system, integrator, dt, *(
            None if x is None else x.index_select(0, index) for x in (y, y1, q, g0, g1)), used, finish, newton)
        return _put(y1, dest, y_end), _put(q, dest, q_plus), _put(nan_s, dest, s), _put(nan_y, dest, y_plus)

    def without(y, y1, q, g0, g1, hit, nan_s, nan_y):
        return y1.clone(), None if q is None else q.clone(), nan_s.clone(), nan_y.clone()

    operands = (y, y1, q, g0, g1, hit, torch.full_like(g0, math.nan), torch.full_like(y, math.nan))
    flags = tuple(_narrow(x) for x in operands)
    out_flags = (flags[0], flags[2], False, flags[7])

    def gathered(*operands):  # the hitting rows in slots, or all rows where some group has too many
        crowded = (operands[5].reshape(groups, -1).sum(dim=1) > slots).any()
        if torch.compiler.is_compiling():
            return _cond(crowded, with_events, compacted, operands, flags, out_flags)
        return (with_events if bool(crowded) else compacted)(*operands)

    events = gathered if slots < y.shape[0] // groups else with_events
    if torch.compiler.is_compiling() and not torch.is_grad_enabled():
        y_next, q_next, s, y_plus = _cond(hit.any(), events, without, operands, flags, out_flags)
    elif torch.compiler.is_compiling() or bool(hit.any()):
        y_next, q_next, s, y_plus = events(*operands)
    else:
        y_next, q_next, s, y_plus = y1, q, operands[-2], operands[-1]
    return y_next, q_next, hit, s, y_plus


def _narrow(x: Any) -> bool:
    """Whether ``x`` is a narrow state ``(B, D)``, ``D <= NARROW``, kept column by column. A single
    row is not: both layouts are one order in memory, and ``torch.cond`` refused branches whose
    ``(1, D)`` outputs have the two layouts' different strides (the chunk then ran eagerly)."""
    return isinstance(x, torch.Tensor) and x.ndim == 2 and 0 < x.shape[1] <= NARROW and x.shape[0] > 1


def _single_row(x: Any) -> bool:
    return isinstance(x, torch.Tensor) and x.ndim == 2 and x.shape[0] == 1


def _cond(pred: torch.Tensor, on_true: Callable, on_false: Callable, operands: tuple, flags: tuple,
          out_flags: tuple) -> tuple:
    """``torch.cond`` whose branches hand the narrow states (``out_flags``) back column by column
    (:func:`_by_column`), both in the same layout, so that a state stays column by column from
    step to step (with one branch's copy by row, a Dormand-Prince stride at batch 1024 compiled
    ran at 33k strides/s against 53k). A single row comes back by row: its strides are
    ambiguous, and ``cond`` refuses branches whose outputs' strides differ."""

    def across(branch: Callable) -> Callable:
        def run(*ops):
            return tuple(_by_column(o) if f else _dense(o) if _single_row(o) else o
                         for o, f in zip(branch(*ops), out_flags))
        return run

    return torch.cond(pred, across(on_true), across(on_false), operands)


def _scan(step: Callable, carry: tuple, steps: int, like: torch.Tensor, *, unrolled: bool = False
          ) -> tuple[tuple, list[torch.Tensor]]:
    """``steps`` applications of ``step(carry) -> (carry, outputs)``, the outputs stacked ``(steps, ...)``.

    Traced (``torch.compile``, ``torch.export``), it is one ``scan``, so the step is traced once
    whatever ``steps`` is; eagerly, or ``unrolled``, a loop (traced, ``steps`` copies of the step).
    """
    if torch.compiler.is_compiling() and not unrolled:
        from torch._higher_order_ops import scan

        def body(carry, x):
            carry, outs = step(carry)  # a traced body may not return its inputs: copies
            return tuple(c.clone() for c in carry), tuple(o.clone() for o in outs)

        carry, outs = scan(body, carry, like.new_zeros(steps, 0))
        return carry, list(outs)
    per_step = []
    for _ in range(steps):
        carry, outs = step(carry)
        per_step.append(outs)
    if torch.compiler.is_compiling():  # a compiled program hands back no input as an output: copies
        carry = pytree.tree_map(torch.clone, carry)
    return carry, [torch.stack(column) for column in zip(*per_step)]


def _walk_fn(system: HybridSystem, integrator: Integrator, dt: float, observe: Callable, project: Callable,
             stops: bool, newton: int | None) -> Callable:
    """The chunk of :func:`simulate_chunked`: ``(y, q, stopped, stop_step, last_event, n0, total, K) ->
    (y, q, stopped, stop_step, last_event, observed (K, B, ...), hit (K, B), t_hit (K, B), points (K, B, P))``,
    ``K`` grid steps from step index ``n0``; steps at or past ``total`` change nothing."""
    events = system.event is not None
    layout = _layout(system)

    def one(carry, total, slots):
        y, q, stopped, stop_step, last_event, n = carry
        q = system.sample(y, q)
        live = ~stopped
        if stops:  # a stopped or non-finite row steps from zeros and keeps its own values
            bad = ~finite_rows(y)
            live = live & ~bad
            y_in, q_in = _safe(live, y), _safe(live, q)
        else:
            y_in, q_in = y, q
        y1, q1, hit, s, y_plus = masked_step(system, y_in, q_in, dt, integrator, live, newton=newton, slots=slots)
        if stops:
            y1 = _where(bad, y, y1)
        valid = n < total  # the last chunk's tail
        if events:
            hit = hit & valid
            t_hit = n.to(y.dtype) * dt + s
            last_event = torch.where(hit, t_hit, last_event)
        y1 = system.post_step(y1)
        if stops:
            end = system.terminal(y1)
            if system.max_gap is not None:
                t_next = (n + 1).to(y.dtype) * dt
                gap = t_next - last_event > system.max_gap + 1e-6 * dt  # 7 * 0.1 - 0 is not past 0.7
                end = gap if end is None else end | gap
            fell = ~stopped & end & valid
            frozen = stopped | fell
            y1 = _where(frozen, y, y1)
            q1 = _where(stopped, q, q1)  # a sample that falls keeps its last step's jump, as the reference does
            stop_step = torch.where(fell, n + 1, stop_step)
            stopped = frozen
        y1 = _where(valid.expand(stopped.shape), y1, y)
        q1 = _where(valid.expand(stopped.shape), q1, q)
        seen = observe(y1, q1)
        outs = (seen, hit, t_hit, project(y_plus)) if events else (seen,)
        return (layout(y1), q1, stopped, stop_step, last_event, n + 1), outs

    def chunk(y, q, stopped, stop_step, last_event, n0, total, steps: int):
        slots = _slots(system, y)
        carry, outs = _scan(lambda c: one(c, total, slots), (layout(y), q, stopped, stop_step, last_event, n0),
                            steps, y, unrolled=not system.scannable)
        if not events:
            outs = outs + [None, None, None]
        return (carry[0].contiguous(), *carry[1:5], *outs)

    return chunk


def _checked_steps(steps: object, chunk: object) -> None:
    if isinstance(steps, bool) or not isinstance(steps, int) or not 0 <= steps <= MAX_STEPS:
        raise ValueError(f"`steps` must be a whole number in [0, {MAX_STEPS:.0e}], got {steps!r}")
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"`chunk` must be a whole number of steps >= 1, got {chunk!r}")


def simulate_chunked(system: HybridSystem, y: torch.Tensor, q: Any, *, dt: float, steps: int,
                     integrator: Integrator, observe: Callable[[torch.Tensor, Any], torch.Tensor] | None = None,
                     project: Callable[[torch.Tensor], torch.Tensor] | None = None, chunk: int = DEFAULT_CHUNK,
                     newton: int | None = None, runner: Callable[[Callable], Callable] | None = None,
                     block: int | None = None, alone: int = 0) -> Trajectory:
    """:func:`plants.hybrid.simulate` with branch-free steps, ``chunk`` grid steps per call.

    Agrees with the reference to rounding. Every chunk has ``chunk`` steps (the last one's
    tail is masked off), so a compiled chunk serves the whole run.

    With ``block``, a larger batch of a system that stops runs ``block`` rows per call: before
    each chunk its live rows are packed in order into as few blocks as they fill (the last one
    padded with a stopped copy of a row), and a stopped row leaves them for good, its values
    frozen as the whole-batch chunk would keep them. A batch of walkers most of which fall
    costs only what its live rows cost, and one compiled chunk serves every batch size. Rows
    never mix, so the values are the whole-batch run's. Where the rows left over after the full
    blocks are at most ``alone``, they run one by one instead of in a padded block.

    Args:
        project: what is kept of each post-jump state, ``(B, D) -> (B, P)`` (default all of it).
        chunk: grid steps per call; stops are checked once per chunk, and the run ends early
            once every sample has stopped.
        newton: Newton steps on the step map per event (default :func:`newton_steps`).
        runner: ``runner(chunk_fn, calls)`` wraps the chunk function for a run of ``calls`` chunks,
            e.g. :func:`plants.compiled.chunk_runner`'s compiled copy.
        block: rows per call for a batch larger than it (default: the whole batch); applies to
            systems that stop and whose rows are not grouped (``system.groups == 1``).
        alone: with ``block``, the most rows left over that run one by one (a single row costs
            a tenth of a block of 32 walkers with a field, so a few are cheaper alone).

    Returns:
        a :class:`~plants.hybrid.Trajectory`; its ``event_states`` are the projected states.
    """
    _checked_steps(steps, chunk)
    if block is not None and (isinstance(block, bool) or not isinstance(block, int) or block < 1):
        raise ValueError(f"`block` must be a whole number of rows >= 1 or None, got {block!r}")
    if isinstance(alone, bool) or not isinstance(alone, int) or alone < 0:
        raise ValueError(f"`alone` must be a whole number of rows >= 0, got {alone!r}")
    observe = observe or (lambda y_, q_: y_)
    project = project or (lambda y_: y_)
    batch = y.shape[0]
    stops = system.max_gap is not None or system.terminal(y) is not None
    stopped = torch.zeros(batch, dtype=torch.bool, device=y.device)
    stop_step = torch.full((batch,), steps + 1, dtype=torch.long, device=y.device)
    last_event = y.new_zeros(batch)
    first = observe(y, q)
    y = _dense(y)
    q = _dense(q)
    fn = _walk_fn(system, integrator, dt, observe, project, stops, newton)
    blocked = block is not None and batch > block and stops and system.groups == 1
    calls = math.ceil(steps / chunk) * (math.ceil(batch / block) if blocked else 1)
    run = fn if runner is None else runner(fn, calls)
    observed = first.new_empty((steps + 1,) + tuple(first.shape))
    observed[0] = first
    times: list[torch.Tensor] = []
    points: list[torch.Tensor] = []
    total = torch.tensor(steps, device=y.device)
    starts = torch.arange(0, steps, chunk, device=y.device).unbind(0)  # each chunk's first step, made at once
    if blocked:
        y, q = _run_blocks(run, block, alone, chunk, steps, starts, total, y, q, stopped, stop_step, last_event,
                           observed, times, points)
        event_times, event_states, counts = _pack(times, points, project(y))
        return Trajectory(t=torch.arange(steps + 1, dtype=y.dtype, device=y.device) * dt, observed=observed,
                          y=y, q=q, event_times=event_times, event_states=event_states, events=counts,
                          stopped=stopped, stop_step=stop_step)
    n = 0
    while n < steps:
        k = min(chunk, steps - n)
        y, q, stopped, stop_step, last_event, seen, hits, t_hit, point = run(
            y, q, stopped, stop_step, last_event, starts[n // chunk], total, chunk)
        observed[n + 1:n + 1 + k] = seen[:k]
        struck = None if hits is None else hits[:k].any(dim=1)
        if struck is not None and bool(struck.any()):
            keep = struck.nonzero().flatten()
            times.extend(t_hit[keep].unbind(0))
            points.extend(point[keep].unbind(0))
        n += k
        if stops and n < steps and bool(stopped.all()):
            observed[n + 1:] = seen[k - 1]
            break
    event_times, event_states, counts = _pack(times, points, project(y))
    return Trajectory(t=torch.arange(steps + 1, dtype=y.dtype, device=y.device) * dt, observed=observed,
                      y=y, q=q, event_times=event_times, event_states=event_states, events=counts,
                      stopped=stopped, stop_step=stop_step)


def _take(x: Any, rows: torch.Tensor) -> Any:
    """Rows ``rows`` of ``x`` (a tensor, a tuple of them, or ``None``), row-major."""
    if x is None:
        return None
    if isinstance(x, tuple):
        return tuple(_take(v, rows) for v in x)
    return x.index_select(0, rows)


def _give(x: Any, rows: torch.Tensor, values: Any) -> None:
    """Write ``values`` into rows ``rows`` of ``x`` in place."""
    if x is None:
        return
    if isinstance(x, tuple):
        for v, w in zip(x, values):
            _give(v, rows, w)
        return
    x.index_copy_(0, rows, values.to(x.dtype))


def _parts(live: torch.Tensor, block: int, alone: int) -> list[torch.Tensor]:
    """``live`` rows in blocks of ``block``, in order; a last part of at most ``alone`` rows
    split into single rows."""
    parts = list(live.split(block))
    if parts and parts[-1].numel() < block and parts[-1].numel() <= alone:
        parts[-1:] = list(parts[-1].split(1))
    return parts


def _run_blocks(run: Callable, block: int, alone: int, chunk: int, steps: int, starts: tuple[torch.Tensor, ...],
                total: torch.Tensor, y: torch.Tensor, q: Any, stopped: torch.Tensor, stop_step: torch.Tensor,
                last_event: torch.Tensor, observed: torch.Tensor, times: list, points: list
                ) -> tuple[torch.Tensor, Any]:
    """The chunks of :func:`simulate_chunked` on its live rows, ``block`` at a time, or one at a
    time for at most ``alone`` left over (see there).
    Writes ``y``, ``q``, ``stopped``, ``stop_step``, ``last_event``, ``observed``, ``times`` and
    ``points`` in place; returns the final ``(y, q)``."""
    n = 0  # y and q are the caller's own copies: written in place
    while n < steps:
        k = min(chunk, steps - n)
        live = (~stopped).nonzero().flatten()
        if live.numel() == 0:
            break
        hits = torch.zeros((k, y.shape[0]), dtype=torch.bool, device=y.device)
        t_hits, at = None, None
        for part in _parts(live, block, alone):
            m = part.numel()
            size = 1 if m == 1 and alone else block
            rows = part if m == size else torch.cat([part, part[:1].expand(size - m)])
            pad = torch.arange(size, device=y.device) >= m  # the padding steps as a stopped row
            out = run(_take(y, rows), _take(q, rows), stopped.index_select(0, rows) | pad,
                      stop_step.index_select(0, rows), last_event.index_select(0, rows),
                      starts[n // chunk], total, chunk)
            y_b, q_b, stopped_b, stop_step_b, last_b, seen, hit, t_hit, point = out
            _give(y, part, y_b[:m])
            _give(q, part, _take(q_b, torch.arange(m, device=y.device)))
            stopped.index_copy_(0, part, stopped_b[:m])
            stop_step.index_copy_(0, part, stop_step_b[:m])
            last_event.index_copy_(0, part, last_b[:m])
            observed[n + 1:n + 1 + k, part] = seen[:k, :m]
            if hit is not None:
                if t_hits is None:
                    t_hits = t_hit.new_full((k, y.shape[0]), math.nan)
                    at = point.new_full((k, y.shape[0]) + tuple(point.shape[2:]), math.nan)
                hits[:, part] = hit[:k, :m]
                t_hits[:, part] = t_hit[:k, :m]
                at[:, part] = point[:k, :m]
        if t_hits is not None:
            keep = hits.any(dim=1).nonzero().flatten()
            times.extend(t_hits[keep].unbind(0))
            points.extend(at[keep].unbind(0))
        n += k
        fell = live[stopped.index_select(0, live)]  # frozen from here on: their last values stay
        if n < steps and fell.numel():
            observed[n + 1:, fell] = observed[n, fell]
    return y, q


def _first_event_fn(system: HybridSystem, integrator: Integrator, dt: float, newton: int | None) -> Callable:
    """The chunk of :func:`first_event_chunked`: ``(y, q, done, stopped, y_next, event_time, n0, total, K)
    -> (y, q, done, stopped, y_next, event_time, finished (K,))``."""
    layout = _layout(system)

    def one(carry, total, slots):
        y, q, done, stopped, y_next, event_time, n = carry
        valid = n < total
        live = ~(done | stopped) & valid
        q = system.sample(y, q)
        bad = ~finite_rows(y)
        y_in, q_in = _safe(live & ~bad, y), _safe(live & ~bad, q)
        y1, _, hit, s, y_plus = masked_step(system, y_in, q_in, dt, integrator, live & ~bad, finish=False,
                                            newton=newton, slots=slots)
        y1 = _where(bad, y, y1)
        y_next = _where(hit, y_plus, y_next)
        event_time = torch.where(hit, n.to(y.dtype) * dt + s, event_time)
        end = system.terminal(y1)
        fell = live & ~hit & (end if end is not None else torch.zeros_like(hit))
        y = _where(live & ~hit & ~fell, y1, y)
        done, stopped = done | hit, stopped | fell
        return (layout(y), q, done, stopped, layout(y_next), event_time, n + 1), ((done | stopped).all(),)

    def chunk(y, q, done, stopped, y_next, event_time, n0, total, steps: int):
        slots = _slots(system, y)
        carry, (finished,) = _scan(lambda c: one(c, total, slots),
                                   (layout(y), q, done, stopped, layout(y_next), event_time, n0), steps, y,
                                   unrolled=not system.scannable)
        return (carry[0].contiguous(), *carry[1:4], carry[4].contiguous(), carry[5], finished)

    return chunk


def first_event_chunked(system: HybridSystem, y: torch.Tensor, q: Any, *, dt: float, max_time: float,
                        integrator: Integrator, chunk: int = FIRST_EVENT_CHUNK, newton: int | None = None,
                        runner: Callable[[Callable], Callable] | None = None
                        ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`plants.hybrid.first_event` with branch-free steps, ``chunk`` grid steps per call.

    Returns ``(y_plus, event_time, stopped)`` as the reference does: NaN where a sample
    stopped (``terminal``) or met no event within ``max_time``.
    """
    steps = math.ceil(max_time / dt - 1e-9)  # 1.1 / 0.1 is 11.000000000000002
    _checked_steps(steps, chunk)
    batch = y.shape[0]
    done = torch.zeros(batch, dtype=torch.bool, device=y.device)
    y = _dense(y)
    q = _dense(q)
    fn = _first_event_fn(system, integrator, dt, newton)
    run = fn if runner is None else runner(fn, math.ceil(steps / chunk))
    stopped, y_next, event_time = done.clone(), torch.full_like(y, math.nan), y.new_full((batch,), math.nan)
    total = torch.tensor(steps, device=y.device)
    n = 0
    while n < steps:
        y, q, done, stopped, y_next, event_time, finished = run(
            y, q, done, stopped, y_next, event_time, torch.tensor(n, device=y.device), total, chunk)
        n += chunk
        if bool(finished[-1]):
            break
    return y_next, event_time, stopped | ~done
