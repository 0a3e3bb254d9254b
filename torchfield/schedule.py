"""Timed stimuli, a history recorder and a steady-state stop: a field run as DFT tools run one.

* :class:`Stimulus`: a pattern (a tensor of the field's shape, or a number for a homogeneous
  boost) switched on over given intervals ``[on, off)``;
* :class:`Schedule`: the sum of several stimuli at time ``t``;
* :func:`run`: steps a field from ``u0`` under a schedule, records the states at chosen times
  or every ``k``-th step, and stops each sample once ``max |du/dt|`` falls below ``tol``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from .field import NeuralField
from .validation import check_dt, whole_steps


class Stimulus:
    """``pattern`` during each interval ``[on, off)`` of ``intervals``, zero otherwise.

    Args:
        pattern: a tensor broadcastable to the field's state (its shape, or ``(B, *shape)``), or
            a number (a homogeneous boost).
        intervals: ``[(on, off), ...]`` in seconds, each ``on < off`` (``off = inf``: on to
            the end), in increasing order and not overlapping.
    """

    def __init__(self, pattern: torch.Tensor | float, intervals: Sequence[tuple[float, float]]) -> None:
        if isinstance(pattern, bool) or not isinstance(pattern, (torch.Tensor, int, float)):
            raise TypeError(f"`pattern` must be a tensor or a number, got {type(pattern).__name__}")
        if not isinstance(pattern, torch.Tensor) and not math.isfinite(pattern):
            raise ValueError(f"`pattern` must be finite, got {pattern!r}")
        self.pattern = pattern
        self.intervals = _check_intervals(intervals)

    def active(self, t: float) -> bool:
        return any(on <= t < off for on, off in self.intervals)

    def __call__(self, t: float) -> torch.Tensor | float:
        return self.pattern if self.active(t) else 0.0


class Schedule:
    """The sum of ``stimuli`` at time ``t`` (``0.0`` when none is on)."""

    def __init__(self, *stimuli: Stimulus) -> None:
        for i, s in enumerate(stimuli):
            if not isinstance(s, Stimulus):
                raise TypeError(f"stimulus {i} must be a Stimulus, got {type(s).__name__}")
        self.stimuli = stimuli

    def __call__(self, t: float) -> torch.Tensor | float:
        total: torch.Tensor | float = 0.0
        for s in self.stimuli:
            if s.active(t):
                total = total + s.pattern
        return total


@dataclass
class History:
    """What :func:`run` returns: the recorded ``times (K,)`` and ``states (K, B, *shape)``, the
    final state, and per sample the time it became steady (``inf`` if it did not)."""

    times: torch.Tensor
    states: torch.Tensor
    final: torch.Tensor
    steady_at: torch.Tensor


def run(field: NeuralField, u0: torch.Tensor, schedule: Schedule | Stimulus | None, *, t_end: float,
        dt: float | None = None, times: Sequence[float] | None = None, every: int | None = None,
        tol: float | None = None, method: str | None = None,
        generator: torch.Generator | None = None) -> History:
    """Step ``field`` from ``u0`` to ``t_end`` under ``schedule``, each step's stimulus the
    schedule's value at the step's start.

    Args:
        field: the field.
        u0: its starting state ``(B, *shape)``.
        schedule: a :class:`Schedule`, one :class:`Stimulus`, or ``None`` (no input).
        t_end: the run's length (s); ``dt``: its step (default the field's own).
        times: record the state at the first step ending at or after each of these times;
            ``every``: record every ``every``-th step (give at most one of the two; neither
            records only the final state).
        tol: stop a sample once ``max |du/dt| < tol`` over its cells at a step's start (the
            stimulus then held): its state is frozen from then on, and once every sample has
            stopped the run ends.
        method: as for :meth:`NeuralField.step`.
        generator: as for :meth:`NeuralField.step`.
    """
    if not isinstance(field, NeuralField):
        raise TypeError(f"`field` must be a NeuralField, got {type(field).__name__}")
    field._check_state(u0, "u0")
    dt = field._dt(dt)
    check_dt(dt, dtype=u0.dtype)
    if not (isinstance(t_end, (int, float)) and not isinstance(t_end, bool) and math.isfinite(t_end) and t_end >= dt):
        raise ValueError(f"`t_end` must be a finite time of at least one step dt={dt}, got {t_end!r}")
    if times is not None and every is not None:
        raise ValueError("give `times` or `every`, not both")
    if every is not None and (isinstance(every, bool) or not isinstance(every, int) or every < 1):
        raise ValueError(f"`every` must be a positive int (steps), got {every!r}")
    try:
        wanted = None if times is None else sorted(float(t) for t in times)
    except (TypeError, ValueError):
        raise ValueError(f"`times` must be a sequence of times in [0, t_end], got {times!r}") from None
    if wanted is not None and any(not math.isfinite(t) or t < 0 or t > t_end for t in wanted):
        raise ValueError(f"`times` must lie in [0, t_end={t_end}], got {times!r}")
    if tol is not None and not (isinstance(tol, (int, float)) and not isinstance(tol, bool) and math.isfinite(tol)
                                and tol > 0):
        raise ValueError(f"`tol` must be a positive number, got {tol!r}")
    schedule = Schedule(schedule) if isinstance(schedule, Stimulus) else schedule
    steps = whole_steps(t_end, dt)
    u = u0
    steady_at = torch.full((u0.shape[0],), math.inf, dtype=torch.float64)
    recorded_t, recorded = [], []
    if wanted is not None:
        while wanted and wanted[0] <= 0.0:
            recorded_t.append(0.0)
            recorded.append(u)
            wanted.pop(0)
    for k in range(steps):
        t = k * dt
        stimulus = None if schedule is None else schedule(t)
        if stimulus is not None and not isinstance(stimulus, torch.Tensor):  # a number: none on (0), or boosts
            stimulus = None if stimulus == 0 else torch.tensor(float(stimulus), dtype=u.dtype, device=u.device)
        if tol is not None:
            rate = field.derivative(u, stimulus).detach().abs().flatten(1).amax(dim=1)
            newly = (rate < tol).cpu() & torch.isinf(steady_at)
            steady_at[newly] = t
            if bool(torch.isfinite(steady_at).all()):
                break
        new = field.step(u, stimulus, dt=dt, method=method, generator=generator)
        if tol is not None:
            held = torch.isfinite(steady_at).to(u.device).reshape((-1,) + (1,) * (u.ndim - 1))
            new = torch.where(held, u, new)
        u = new
        t_next = (k + 1) * dt
        if every is not None and (k + 1) % every == 0:
            recorded_t.append(t_next)
            recorded.append(u)
        while wanted and wanted[0] <= t_next + 1e-9 * dt:
            recorded_t.append(t_next)
            recorded.append(u)
            wanted.pop(0)
    states = torch.stack(recorded) if recorded else u.new_empty((0,) + tuple(u.shape))
    return History(torch.tensor(recorded_t, dtype=torch.float64), states, u, steady_at)


def _check_intervals(intervals: Sequence[tuple[float, float]]) -> tuple[tuple[float, float], ...]:
    out: list[tuple[float, float]] = []
    try:
        pairs = [(float(on), float(off)) for on, off in intervals]
    except (TypeError, ValueError):
        raise ValueError(f"`intervals` must be a sequence of (on, off) pairs of times, got {intervals!r}") from None
    for on, off in pairs:
        if not math.isfinite(on) or math.isnan(off) or not on < off:
            raise ValueError(f"each interval of `intervals` must have a finite on < off (off may be inf), got "
                             f"({on}, {off})")
        if out and on < out[-1][1]:
            raise ValueError(f"`intervals` must be in increasing order and not overlap: ({on}, {off}) starts before "
                             f"{out[-1]} ends")
        out.append((on, off))
    return tuple(out)
