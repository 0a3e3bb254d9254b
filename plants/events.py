"""State events located per sample inside a fixed integrator step, with gradients through the event time.

An :class:`Event` is a real condition ``g(state)`` with a direction, an optional guard and
its rate ``dg/dt`` along a vector field (a JVP of the condition, never derived by hand).
Within a step ``y0 -> y1 = Phi_h(y0)``, each sample whose ``g`` crosses zero in the event's
direction (and whose guard holds) gets its own event time: the root ``s`` in ``(0, h]`` of
``g(Phi_s(y0)) = 0``, where ``Phi_s`` is the integrator's own step of length ``s``, so the
located state lies exactly on the same discrete solution the step produced.

Gradients: the root is found without a graph, then re-attached by the implicit function
theorem. With ``g(Phi(y0, s, p)) = 0``,
``ds/dp = -(dg/dp at fixed s) / gdot``, ``gdot = dg/ds``. :func:`attach_time` returns ``s``
with exactly that gradient (and the located value), so everything computed from the event
state sees the sensitivity of the event time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

Condition = Callable[[torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class Event:
    """A zero crossing of ``condition(state)`` (shape ``(B,)``).

    Args:
        condition: ``g(state) -> (B,)``.
        direction: ``+1`` counts crossings from below (``g`` rising), ``-1`` from above, ``0`` both.
        guard: ``state -> (B,) bool``; a crossing counts only where it holds at the step's end.
        xtol: tolerance on the event time.
        affine: the condition is affine in the state (a plane such as the heel-strike surface):
            its rate is then ``g(velocity) - g(0)``, exact and far cheaper than a JVP.
    """

    condition: Condition
    direction: int = 1
    guard: Callable[[torch.Tensor], torch.Tensor] | None = None
    xtol: float = 1e-12
    affine: bool = False

    def __post_init__(self) -> None:
        if self.direction not in (-1, 0, 1):
            raise ValueError(f"`direction` must be -1, 0 or +1, got {self.direction!r}")

    def rate(self, state: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
        """``dg/dt = grad g(state) . velocity`` along the flow, ``(B,)``: the condition's derivative
        in the direction of the vector field, by forward-mode differentiation of ``condition``
        (or, for an affine condition, as ``g(velocity) - g(0)``)."""
        velocity = velocity.detach()
        if self.affine:
            return self.condition(velocity) - self.condition(torch.zeros_like(velocity))
        return torch.func.jvp(self.condition, (state.detach(),), (velocity,))[1]

    def crossed(self, g0: torch.Tensor, g1: torch.Tensor, y1: torch.Tensor) -> torch.Tensor:
        """Samples whose condition crossed zero over the step, in the event's direction."""
        rising = (g0 < 0) & (g1 >= 0)
        falling = (g0 > 0) & (g1 <= 0)
        hit = rising if self.direction > 0 else falling if self.direction < 0 else rising | falling
        if self.guard is not None:
            hit = hit & self.guard(y1)
        return hit


def locate(
    g: Callable[[torch.Tensor], torch.Tensor],
    g_lo: torch.Tensor,
    g_hi: torch.Tensor,
    h: float,
    *,
    xtol: float = 1e-12,
    max_iter: int = 60,
) -> torch.Tensor:
    """Per-sample root ``s`` in ``[0, h]`` of ``g(s)``, bracketed by ``g(0) = g_lo``, ``g(h) = g_hi``.

    Illinois-modified regula falsi (superlinear, always bracketed); ``g`` maps a ``(n,)``
    tensor of step lengths to ``(n,)`` condition values. Runs without a graph.
    """
    with torch.no_grad():
        lo = torch.zeros_like(g_lo)
        hi = torch.full_like(g_lo, h)
        f_lo, f_hi = g_lo.clone(), g_hi.clone()
        side = torch.zeros_like(g_lo)
        s = hi.clone()
        for _ in range(max_iter):
            denom = f_hi - f_lo
            s = torch.where(denom != 0, hi - f_hi * (hi - lo) / denom, 0.5 * (lo + hi))
            s = torch.minimum(torch.maximum(s, lo), hi)
            f = g(s)
            same_as_lo = torch.sign(f) == torch.sign(f_lo)
            # move the bracket end on f's side; halve the stale end's value when a side repeats
            lo = torch.where(same_as_lo, s, lo)
            f_lo = torch.where(same_as_lo, f, torch.where(side < 0, 0.5 * f_lo, f_lo))
            hi = torch.where(same_as_lo, hi, s)
            f_hi = torch.where(same_as_lo, torch.where(side > 0, 0.5 * f_hi, f_hi), f)
            side = torch.where(same_as_lo, torch.ones_like(side), -torch.ones_like(side))
            if bool(((hi - lo) <= xtol).all() | (f == 0).all()):
                break
        return torch.where(f == 0, s, 0.5 * (lo + hi))


def hermite_root(g0: torch.Tensor, g1: torch.Tensor, d0: torch.Tensor, d1: torch.Tensor) -> torch.Tensor:
    """Root in ``[0, 1]`` of the cubic Hermite interpolant with values ``g0, g1`` and slopes
    ``d0, d1`` (per unit of the interval) at its ends; ``g0`` and ``g1`` bracket zero."""
    with torch.no_grad():
        lo, hi = torch.zeros_like(g0), torch.ones_like(g0)
        x = (g0 / (g0 - g1)).clamp(0, 1)  # secant start
        for _ in range(3):  # a starting guess for newton_root: three Newton steps on the cubic suffice
            x2, x3 = x * x, x * x * x
            p = (2 * x3 - 3 * x2 + 1) * g0 + (x3 - 2 * x2 + x) * d0 + (-2 * x3 + 3 * x2) * g1 + (x3 - x2) * d1
            dp = (6 * x2 - 6 * x) * (g0 - g1) + (3 * x2 - 4 * x + 1) * d0 + (3 * x2 - 2 * x) * d1
            before = torch.sign(p) == torch.sign(g0)
            lo, hi = torch.where(before, x, lo), torch.where(before, hi, x)
            step = x - p / dp
            x = torch.where((step > lo) & (step < hi), step, 0.5 * (lo + hi))
        return x


def newton_root(
    g_and_rate: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]],
    guess: torch.Tensor,
    g_lo: torch.Tensor,
    h: float,
    *,
    xtol: float = 1e-12,
    max_iter: int = 30,
    fixed: int | None = None,
) -> torch.Tensor:
    """Per-sample root in ``[0, h]`` by Newton's method, safeguarded by bisection of the bracket.

    ``g_and_rate(s)`` returns the condition and its time derivative at step lengths ``s``;
    ``g_lo`` is the condition at ``s = 0`` (its sign marks the side before the root).
    Quadratic convergence from a good ``guess`` (e.g. :func:`hermite_root`): two or three
    evaluations reach ``xtol``. With ``fixed``, exactly that many steps, with no test of
    convergence (branch-free: no value is read back, as traced code needs).
    """
    with torch.no_grad():
        lo, hi = torch.zeros_like(guess), torch.full_like(guess, h)
        s = guess.clamp(0, h)
        for _ in range(max_iter if fixed is None else fixed):
            g, rate = g_and_rate(s)
            before = torch.sign(g) == torch.sign(g_lo)
            lo, hi = torch.where(before, s, lo), torch.where(before, hi, s)
            step = s - g / rate
            ok = (step >= lo) & (step <= hi) & torch.isfinite(step)
            new = torch.where(ok, step, 0.5 * (lo + hi))
            s_old, s = s, torch.where(g == 0, s, new)
            if fixed is None and bool((((new - s_old).abs() <= xtol) | (g == 0)).all()):
                break
        return s


def attach_time(s: torch.Tensor, g_at_s: torch.Tensor, g_dot: torch.Tensor) -> torch.Tensor:
    """The located time ``s`` (value unchanged) with the implicit-function gradient.

    ``g_at_s`` is the condition evaluated at the event state with the graph to the initial
    state and parameters (at fixed ``s``); ``g_dot`` the condition's time derivative there.
    The result's gradient is ``-grad(g_at_s) / g_dot``.
    """
    return s.detach() - (g_at_s - g_at_s.detach()) / g_dot.detach()
