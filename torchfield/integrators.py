"""Fixed-step explicit integrators shared by neural fields and plants.

An integrator is its order plus one step rule ``y(t + dt) ~ step(f, t, y, dt)`` for the
ODE ``dy/dt = f(t, y)``. Integrators are stateless, so one instance serves any number of
systems; ``y`` is any tensor, batched or not, and gradients flow through every stage.

Example::

    >>> rk4 = get_integrator("rk4")
    >>> y = torch.ones(3)
    >>> y1 = rk4.step(lambda t, y: -y, 0.0, y, 0.1)   # one step of exponential decay
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from .validation import check_dt, in_transform

Derivative = Callable[[float, torch.Tensor], torch.Tensor]


class Integrator:
    """Base class: subclasses set ``order`` and ``stages`` (evaluations of ``f`` a step) and
    implement :meth:`step`."""

    order: int = 0
    stages: int = 0
    name: str = ""

    def step(self, f: Derivative, t: float, y: torch.Tensor, dt: float) -> torch.Tensor:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(order={self.order})"


class Euler(Integrator):
    """Forward Euler, order 1: ``y + dt f(t, y)``."""

    order = 1
    stages = 1
    name = "euler"

    def step(self, f: Derivative, t: float, y: torch.Tensor, dt: float) -> torch.Tensor:
        return axpy(y, f(t, y), dt)


class Midpoint(Integrator):
    """Explicit midpoint, order 2: ``y + dt f(t + dt/2, y + dt/2 f(t, y))``."""

    order = 2
    stages = 2
    name = "midpoint"

    def step(self, f: Derivative, t: float, y: torch.Tensor, dt: float) -> torch.Tensor:
        half = 0.5 * dt
        return axpy(y, f(t + half, axpy(y, f(t, y), half)), dt)


class RK4(Integrator):
    """Classical Runge-Kutta, order 4 (the thesis integrates with it at h = 0.025 s).

    ``y + dt/6 (k1 + 2 k2 + 2 k3 + k4)`` with ``k1 = f(t, y)``, ``k2 = f(t + dt/2, y + dt/2 k1)``,
    ``k3 = f(t + dt/2, y + dt/2 k2)``, ``k4 = f(t + dt, y + dt k3)``.
    """

    order = 4
    stages = 4
    name = "rk4"

    def step(self, f: Derivative, t: float, y: torch.Tensor, dt: float) -> torch.Tensor:
        half = 0.5 * dt
        k1 = f(t, y)
        k2 = f(t + half, axpy(y, k1, half))
        k3 = f(t + half, axpy(y, k2, half))
        k4 = f(t + dt, axpy(y, k3, dt))
        # k1 + 2 k2 + 2 k3 + k4 with fused multiply-adds; in place on a fresh tensor is safe
        # for autograd since add's backward needs none of its inputs
        acc = torch.add(k1, k4)
        if isinstance(acc, torch.Tensor) and not in_transform(acc):
            acc.add_(k2, alpha=2.0).add_(k3, alpha=2.0)
        else:
            acc = acc + 2.0 * (k2 + k3)
        return axpy(y, acc, dt / 6.0)


class ExplicitRK(Integrator):
    r"""An explicit Runge-Kutta method given by its Butcher tableau ``(a, b, c)``:

    .. math::
        k_i = f\Big(t + c_i\,dt,\; y + dt \sum_{j<i} a_{ij} k_j\Big), \qquad
        y(t + dt) \approx y + dt \sum_i b_i k_i .

    Zero coefficients cost nothing. ``dt`` may be a tensor that broadcasts against ``y``
    (per-sample steps, as event location takes them).
    """

    def __init__(self, name: str, order: int, a: list[list[float]], b: list[float], c: list[float]) -> None:
        if not (len(a) == len(b) == len(c)) or any(len(row) != i for i, row in enumerate(a)):
            raise ValueError("a Butcher tableau has rows a_i of length i, and as many b and c as rows")
        self.name, self.order = name, order
        self.a, self.b, self.c = a, b, c
        self.stages = len(b)

    def step(self, f: Derivative, t: float, y: torch.Tensor, dt: float) -> torch.Tensor:
        ks: list[torch.Tensor] = []
        for row, c in zip(self.a, self.c):
            ks.append(f(t + c * dt, _combine(y, row, ks, dt)))
        return _combine(y, self.b, ks, dt)


def _combine(y: torch.Tensor, weights: list[float], ks: list[torch.Tensor], dt: float | torch.Tensor) -> torch.Tensor:
    """``y + dt sum_j w_j k_j`` over the nonzero weights."""
    out = y
    for w, k in zip(weights, ks):
        if w != 0.0:
            out = axpy(out, k, w * dt)
    return out


# Dormand and Prince (1980), the fifth-order solution of their 5(4) pair, used at a fixed step
DOPRI5 = ExplicitRK(
    "dopri5", 5,
    a=[[], [1 / 5], [3 / 40, 9 / 40], [44 / 45, -56 / 15, 32 / 9],
       [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
       [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656]],
    b=[35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84],
    c=[0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0],
)


class DOP853(ExplicitRK):
    """Dormand and Prince's explicit method of order 8 (Hairer, Norsett and Wanner, *Solving
    Ordinary Differential Equations I*, 1993), its eighth-order solution at a fixed step: 12
    stages. Its tableau is scipy's (``scipy.integrate.DOP853``); ``get_integrator("dop853")``
    builds it on first use, so that importing torchfield does not import scipy."""

    def __init__(self) -> None:
        from scipy.integrate._ivp import dop853_coefficients as tableau

        n = tableau.N_STAGES
        super().__init__("dop853", 8, a=[[float(x) for x in tableau.A[i, :i]] for i in range(n)],
                         b=[float(x) for x in tableau.B], c=[float(x) for x in tableau.C[:n]])


def axpy(y: torch.Tensor, k: torch.Tensor, a: float | torch.Tensor) -> torch.Tensor:
    """``y + a k`` as one fused kernel when ``a`` is a Python number."""
    if isinstance(a, (int, float)):
        return torch.add(y, k, alpha=a)
    return y + a * k


INTEGRATORS: dict[str, Integrator] = {**{cls.name: cls() for cls in (Euler, Midpoint, RK4)}, "dopri5": DOPRI5}
_BUILT_ON_USE: dict[str, type[Integrator]] = {"dop853": DOP853}  # their tableaux import scipy


def get_integrator(method: str | Integrator) -> Integrator:
    """Resolve ``"euler"``, ``"midpoint"``, ``"rk4"``, ``"dopri5"``, ``"dop853"`` or an :class:`Integrator` instance."""
    if isinstance(method, Integrator):
        return method
    if isinstance(method, str) and method in _BUILT_ON_USE and method not in INTEGRATORS:
        INTEGRATORS[method] = _BUILT_ON_USE[method]()
    if isinstance(method, str) and method in INTEGRATORS:
        return INTEGRATORS[method]
    names = ", ".join(map(repr, {**INTEGRATORS, **_BUILT_ON_USE}))
    raise ValueError(f"`method` must be one of {names} or an Integrator instance; got {method!r}")


def integrate(
    f: Derivative,
    y0: torch.Tensor,
    *,
    dt: float,
    steps: int,
    method: str | Integrator = "rk4",
    t0: float = 0.0,
) -> torch.Tensor:
    """Take ``steps`` fixed steps from ``y0``; returns the trajectory ``(steps + 1, *y0.shape)``."""
    check_dt(dt)
    if not isinstance(steps, int) or steps < 0:
        raise ValueError(f"`steps` must be a non-negative int, got {steps!r}")
    integrator = get_integrator(method)
    ys = [y0]
    y = y0
    for i in range(steps):
        y = integrator.step(f, t0 + i * dt, y, dt)
        ys.append(y)
    return torch.stack(ys)
