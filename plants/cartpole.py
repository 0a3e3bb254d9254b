"""The cart-pole of the thesis (eqs. 3-8, 3-9), batched and differentiable."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from torchfield.integrators import Integrator
from torchfield.validation import (
    check_choice,
    check_finite,
    check_positive,
    check_positive_in,
    check_tensor,
    in_transform,
)

from .plant import Plant

DT = 0.025  # s, the thesis's control period (400 steps: its 10 s run)
TRACK = 2.4  # m, the half-length of Gymnasium's track


class CartPole(Plant):
    r"""A pole on a cart driven by a horizontal force ``F``.

    State ``(x, theta, x_dot, theta_dot)``: ``theta`` is measured from upright and is positive
    toward +x, the side a positive force pushes. With ``pole="point"`` (the thesis's model)
    a point mass ``m`` sits at the end of a massless rod of length ``l``:

    .. math::
        \ddot x = \frac{F + m l \dot\theta^2 \sin\theta - m g \sin\theta\cos\theta}{M + m \sin^2\theta},
        \qquad
        \ddot\theta = \frac{g \sin\theta - \ddot x \cos\theta}{l} + \frac{\tau}{m l^2}

    which is eq. 3-8 (its ``theta^2`` read as ``theta_dot^2``) and eq. 3-9 at ``tau = 0``. The
    pole torque ``tau`` (default 0) acts between cart and pole, so it also pushes the cart
    back (Lagrange's equations); eq. 3-9 adds ``tau / (m l^2)`` to ``theta_dd`` alone, which
    is the same only at ``tau = 0``, the only value the thesis uses.

    With ``pole="rod"`` the pole is a uniform rod of half-length ``l`` (moment of inertia
    ``m l^2 / 3`` about its centre): Gymnasium's CartPole physics, its 4/3 factor included.

    Args:
        M: cart mass (kg). The defaults of ``M``, ``m`` and ``l`` are Gymnasium's, with
            ``g = 9.81`` (the thesis gives none).
        m: pole mass (kg).
        l: pole length, or half-length for a rod (m).
        g: gravity (m/s^2).
        force_limit: ``|F|`` is clipped to this (N).
        pole: ``"point"`` or ``"rod"``.
        wrap: if set, ``x`` is wrapped into ``[-wrap, wrap)`` after each step (thesis fig. 3-9
            uses 5); ``None`` (default) leaves the track unbounded.
        tau: constant pole torque (N m).
        method: the integrator (default ``"rk4"``, the thesis's).

    Shape: state ``(B, 4)``; action (force) ``(B,)``, ``(B, 1)`` or a scalar.
    """

    state_names = ("x", "theta", "x_dot", "theta_dot")

    def __init__(
        self,
        M: float = 1.0,
        m: float = 0.1,
        l: float = 0.5,
        g: float = 9.81,
        *,
        force_limit: float = 10.0,
        pole: str = "point",
        wrap: float | None = None,
        tau: float = 0.0,
        method: str | Integrator = "rk4",
    ) -> None:
        super().__init__(method=method)
        for name, value in (("M", M), ("m", m), ("l", l), ("g", g), ("force_limit", force_limit)):
            check_positive(value, name)
        self.pole = check_choice(pole, "pole", ("point", "rod"))
        if wrap is not None:
            check_positive(wrap, "wrap")
        self.wrap = None if wrap is None else float(wrap)
        if not isinstance(tau, (int, float)) or isinstance(tau, bool) or not math.isfinite(tau):
            raise ValueError(f"`tau` (pole torque) must be a finite number, got {tau!r}")
        for name, value in (("M", M), ("m", m), ("l", l), ("g", g), ("force_limit", force_limit), ("tau", tau)):
            self.register_buffer(name, torch.tensor(float(value)))
        # as stored: M=1e39 is inf and l=1e-300 is 0 in float32; the rates divide by l, so 1/l must be finite too
        for name in ("M", "m", "l", "g", "force_limit"):
            check_positive_in(float(locals()[name]), name, self.M.dtype, inverse=name == "l")
        check_finite(self.tau, "tau", always=True, fix=f"it overflows {self.tau.dtype}; pass a smaller pole torque")

    def force(self, action: torch.Tensor | None, batch: int) -> torch.Tensor:
        """The applied force, ``(B,)``, clipped to ``[-force_limit, force_limit]``."""
        if action is None:
            return torch.zeros((), dtype=self.M.dtype, device=self.M.device)
        if not isinstance(action, torch.Tensor):
            action = torch.as_tensor(action, dtype=self.M.dtype, device=self.M.device)
        check_tensor(action, "action", self.M)
        if action.ndim > 2 or (action.ndim == 2 and action.shape[1] != 1):
            raise ValueError(f"`action` must have shape (B,) or (B, 1) with B={batch}, got {tuple(action.shape)}")
        a = action.reshape(-1) if action.ndim == 2 else action
        if a.ndim == 1 and a.shape[0] not in (1, batch):
            raise ValueError(f"`action` must have shape (B,) or (B, 1) with B={batch}, got {tuple(action.shape)}")
        check_finite(a, "action")
        return torch.clamp(a, -self.force_limit, self.force_limit)

    def derivative(self, state: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        return self.with_input(action, state.shape[0])(state)

    def with_input(self, action: torch.Tensor | None, batch: int) -> Callable[[torch.Tensor], torch.Tensor]:
        """The equations of motion under a held force: the force is checked and clipped, and the
        constant coefficients formed, once per step rather than at each integrator stage.

        When no constant needs a gradient (and no ``torch.func`` transform or compilation is
        tracing), the coefficients are Python numbers and each stage fuses its arithmetic into
        about a dozen kernels; otherwise the same formulas run on the buffers as tensors.
        """
        force = self.force(action, batch)
        consts = (self.M, self.m, self.l, self.g, self.tau)
        if in_transform(*consts) or any(c.requires_grad for c in consts):
            return self._rates_tensor(force)
        M, m, l, g, tau = (float(c) for c in consts)
        if self.pole == "point":
            # Lagrange: (M+m) x_dd + m l cos th_dd - m l th_d^2 sin = F ;  m l^2 th_dd + m l cos x_dd - m g l sin = tau
            ml, mg, tau_l, inv_l, tau_ml2 = m * l, m * g, tau / l, 1.0 / l, tau / (m * l * l)

            def rates(state: torch.Tensor) -> torch.Tensor:
                theta, x_dot, theta_dot = state[:, 1], state[:, 2], state[:, 3]
                sin, cos = torch.sin(theta), torch.cos(theta)
                lean = torch.addcmul(force, theta_dot * theta_dot, sin, value=ml)  # F + m l th_d^2 sin
                lean = torch.addcmul(lean, torch.add(sin, tau_l / mg, alpha=1.0) if tau else sin, cos, value=-mg)
                x_dd = lean / torch.add(sin * sin, M / m, alpha=1.0).mul_(m)  # / (M + m sin^2)
                theta_dd = torch.addcmul(sin * (g * inv_l), x_dd, cos, value=-inv_l)
                if tau:
                    theta_dd = theta_dd + tau_ml2
                return torch.stack([x_dot, theta_dot, x_dd, theta_dd], dim=1)

            return rates
        # uniform rod, centre of mass at l, inertia (4/3) m l^2 about the pivot (Gymnasium's model)
        total = M + m
        ml_total, tau_ml, f_total = m * l / total, tau / (m * l), force / total

        def rates_rod(state: torch.Tensor) -> torch.Tensor:
            theta, x_dot, theta_dot = state[:, 1], state[:, 2], state[:, 3]
            sin, cos = torch.sin(theta), torch.cos(theta)
            temp = torch.addcmul(f_total, theta_dot * theta_dot, sin, value=ml_total)
            numerator = torch.addcmul(sin * g, cos, temp, value=-1.0)
            if tau_ml:
                numerator = numerator + tau_ml
            theta_dd = numerator / (cos * cos).mul_(-l * m / total).add_(l * 4.0 / 3.0)
            x_dd = torch.addcmul(temp, theta_dd, cos, value=-ml_total)
            return torch.stack([x_dot, theta_dot, x_dd, theta_dd], dim=1)

        return rates_rod

    def _rates_tensor(self, force: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
        """The equations on the constant buffers as tensors (gradients with respect to them, transforms)."""
        M, m, l, g, tau = self.M, self.m, self.l, self.g, self.tau
        if self.pole == "point":
            def rates(state: torch.Tensor) -> torch.Tensor:
                theta, x_dot, theta_dot = state[:, 1], state[:, 2], state[:, 3]
                sin, cos = torch.sin(theta), torch.cos(theta)
                x_dd = ((force + m * l * (theta_dot * theta_dot) * sin - m * g * sin * cos - tau * cos / l)
                        / (M + m * (sin * sin)))
                theta_dd = (g * sin - x_dd * cos) / l + tau / (m * (l * l))
                return torch.stack([x_dot, theta_dot, x_dd, theta_dd], dim=1)

            return rates

        def rates_rod(state: torch.Tensor) -> torch.Tensor:
            theta, x_dot, theta_dot = state[:, 1], state[:, 2], state[:, 3]
            sin, cos = torch.sin(theta), torch.cos(theta)
            total = M + m
            temp = (force + m * l * (theta_dot * theta_dot) * sin) / total
            theta_dd = (g * sin - cos * temp + tau / (m * l)) / (l * (4.0 / 3.0 - m * (cos * cos) / total))
            x_dd = temp - m * l * theta_dd * cos / total
            return torch.stack([x_dot, theta_dot, x_dd, theta_dd], dim=1)

        return rates_rod

    def energy(self, state: torch.Tensor) -> torch.Tensor:
        """Total mechanical energy ``(B,)``; conserved when ``F = tau = 0``."""
        x_dot, theta, theta_dot = state[:, 2], state[:, 1], state[:, 3]
        M, m, l, g = self.M, self.m, self.l, self.g
        inertia = m * l**2 * (4.0 / 3.0 if self.pole == "rod" else 1.0)
        kinetic = 0.5 * (M + m) * x_dot**2 + m * l * x_dot * theta_dot * torch.cos(theta) + 0.5 * inertia * theta_dot**2
        return kinetic + m * g * l * torch.cos(theta)

    def post_step(self, state: torch.Tensor) -> torch.Tensor:
        if self.wrap is None:
            return state
        x = torch.remainder(state[:, :1] + self.wrap, 2 * self.wrap) - self.wrap
        x = torch.where(x >= self.wrap, x - 2 * self.wrap, x)  # remainder can round up to the period
        return torch.cat([x, state[:, 1:]], dim=1)

    def extra_repr(self) -> str:
        return (f"M={self.M.item():g}, m={self.m.item():g}, l={self.l.item():g}, g={self.g.item():g}, "
                f"force_limit={self.force_limit.item():g}, pole={self.pole!r}, wrap={self.wrap}, "
                f"tau={self.tau.item():g}")


def wrap_angle(theta: torch.Tensor) -> torch.Tensor:
    """``theta`` wrapped into ``(-pi, pi]``."""
    wrapped = math.pi - torch.remainder(math.pi - theta, 2 * math.pi)
    return torch.where(wrapped <= -math.pi, wrapped + 2 * math.pi, wrapped)  # remainder can round up to 2 pi
