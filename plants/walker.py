"""Garcia's simplest walking model with Wisse's hip torque, batched, with heel strikes per sample."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from torchfield.integrators import Integrator, get_integrator
from torchfield.validation import check_dt, check_finite, check_positive, check_tensor

from .events import Event, attach_time, hermite_root, newton_root
from .hip import SwingLegPD, safe_sqrt
from .plant import Plant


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

    Args:
        gamma: slope (rad), in (-0.1, 0.1). A buffer; ``walker.gamma.requires_grad_()`` to
            differentiate with respect to it.
        hip: a hip torque law such as :class:`SwingLegPD`, or ``None`` for the passive walker.
        fall_angle: stance-angle bound (default pi/2).
        max_step_time: longest step before the walker is declared fallen (default 10).
    """

    state_names = ("theta", "phi", "theta_dot", "phi_dot")

    def __init__(
        self,
        gamma: float = 0.009,
        hip: SwingLegPD | None = None,
        *,
        fall_angle: float = math.pi / 2,
        max_step_time: float = 10.0,
        method: str | Integrator = "rk4",
    ) -> None:
        super().__init__()
        if isinstance(gamma, torch.Tensor) and gamma.requires_grad:
            raise ValueError("`gamma` must be a number; to differentiate with respect to the slope, "
                             "call `walker.gamma.requires_grad_()` on the walker's buffer")
        g = float(gamma)
        if not (-0.1 < g < 0.1) or not math.isfinite(g):
            raise ValueError(f"`gamma` must lie in (-0.1, 0.1) rad, got {g}")
        self.register_buffer("gamma", torch.tensor(g))
        self.hip = hip
        self.fall_angle = float(check_positive(fall_angle, "fall_angle"))
        self.max_step_time = float(check_positive(max_step_time, "max_step_time"))
        self.integrator = get_integrator(method)
        self.heel_strike = Event(self.strike_condition, direction=1, guard=lambda y: y[:, 0] < 0)

    # -- physics -------------------------------------------------------------------
    def derivative(self, state: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """``d/dt (theta, phi, theta_dot, phi_dot)`` under hip torque ``action`` ``(B,)`` (0 if None)."""
        theta, phi, theta_dot, phi_dot = state[:, :4].unbind(1)
        return torch.stack(self._rates(theta, phi, theta_dot, phi_dot, action), dim=1)

    def _rates(self, theta, phi, theta_dot, phi_dot, torque):
        a = theta - self.gamma
        s = torch.sin(a)
        # phi_dd = sin(a) + sin(phi) (theta_dot^2 - cos(a)) + T, with as few kernels as it takes
        phi_dd = torch.addcmul(s, torch.sin(phi), theta_dot * theta_dot - torch.cos(a))
        if torque is not None:
            phi_dd = phi_dd + torque
        return [theta_dot, phi_dot, s, phi_dd]

    @staticmethod
    def strike_condition(state: torch.Tensor) -> torch.Tensor:
        return state[:, 1] - 2 * state[:, 0]

    @staticmethod
    def transition(state: torch.Tensor) -> torch.Tensor:
        """The heel-strike map (eq. 4-2); the integral of T^2, if carried, passes unchanged."""
        theta, theta_dot = state[:, 0], state[:, 2]
        c = torch.cos(2 * theta)
        new = torch.stack([-theta, -2 * theta, c * theta_dot, c * (1 - c) * theta_dot], dim=1)
        return torch.cat([new, state[:, 4:]], dim=1)

    @staticmethod
    def from_poincare(v: torch.Tensor) -> torch.Tensor:
        """The full post-impact state of a Poincare point ``v = (theta+, theta_dot+)``: it lies
        on the strike surface, ``phi = 2 theta``, ``phi_dot = (1 - cos 2 theta) theta_dot``."""
        theta, theta_dot = v[:, 0], v[:, 1]
        return torch.stack([theta, 2 * theta, theta_dot, (1 - torch.cos(2 * theta)) * theta_dot], dim=1)

    def _closed_loop(self, c: torch.Tensor | None) -> Callable[[float, torch.Tensor], torch.Tensor]:
        """Derivative of the simulated state: ``(theta, phi, theta_dot, phi_dot)``, plus the
        running integral of ``T^2`` as a fifth component when there is a hip law, plus the
        state of its gain schedule, if any. ``c`` is the hip law's context (see :class:`SwingLegPD`)."""
        if self.hip is None:
            return lambda t, y: self.derivative(y)
        hip = self.hip
        if hip.schedule is None:
            sqrt_k = safe_sqrt(c)

            def f(t: float, y: torch.Tensor) -> torch.Tensor:
                theta, phi, theta_dot, phi_dot, _ = y.unbind(1)
                torque = hip.torque_from(phi, phi_dot, c, sqrt_k)
                return torch.stack([*self._rates(theta, phi, theta_dot, phi_dot, torque), torque * torque], dim=1)

            return f

        def g(t: float, y: torch.Tensor) -> torch.Tensor:
            theta, phi, theta_dot, phi_dot = y[:, :4].unbind(1)
            z = y[:, 5:]
            k = hip.current_gain(z, c)
            torque = hip.torque_from(phi, phi_dot, k, safe_sqrt(k))
            body = torch.stack([*self._rates(theta, phi, theta_dot, phi_dot, torque), torque * torque], dim=1)
            return torch.cat([body, hip.rate(z, c)], dim=1)

        return g

    def _check_v(self, v: torch.Tensor) -> None:
        check_tensor(v, "v", self.gamma)
        if v.ndim != 2 or v.shape[1] != 2:
            raise ValueError(f"`v` must have shape (B, 2) for (theta+, theta_dot+), got {tuple(v.shape)}")
        check_finite(v, "v")

    # -- one step with per-sample events --------------------------------------------
    def _advance(self, y: torch.Tensor, c: torch.Tensor | None, dt: float, live: torch.Tensor,
                 *, finish: bool = True):
        """One RK4 step of every live sample, with heel strikes located and applied per sample.

        Returns ``(y_next, struck, s, y_plus, update)`` where ``struck`` marks samples that hit
        the ground inside the step, ``s`` ``(B,)`` their event offsets and ``y_plus`` ``(B, D)``
        their full post-impact states (NaN elsewhere), and ``update`` the new context of the
        struck samples for :meth:`_update_context`. With ``finish=False`` (the stride map, which
        stops at the strike) the struck samples' ``y_next`` is not advanced past it.
        """
        f = self._closed_loop(c)
        y1 = self.integrator.step(f, 0.0, y, dt)
        g0, g1 = self.strike_condition(y), self.strike_condition(y1)
        struck = live & self.heel_strike.crossed(g0, g1, y1)
        s_all = torch.full_like(g0, float("nan"))
        y_plus_all = torch.full_like(y, float("nan"))
        if not bool(struck.any()):
            return y1, struck, s_all, y_plus_all, None
        idx = struck.nonzero().flatten()
        y0_e = y[idx]
        c_e = None if c is None else c[idx]
        f_e = self._closed_loop(c_e)

        def rate(y_: torch.Tensor) -> torch.Tensor:  # dg/dt along the flow, g = phi - 2 theta
            v = f_e(0.0, y_)
            return v[:, 1] - 2 * v[:, 0]

        with torch.no_grad():
            y0_d = y0_e.detach()
            g_lo = g0[idx].detach()
            guess = hermite_root(g_lo, g1[idx].detach(), rate(y0_d) * dt, rate(y1[idx].detach()) * dt) * dt

            def g_and_rate(s: torch.Tensor):
                y_s = self.integrator.step(f_e, 0.0, y0_d, s[:, None])
                return self.strike_condition(y_s), rate(y_s)

            s_star = newton_root(g_and_rate, guess, g_lo, dt, xtol=self.heel_strike.xtol)
        y_at = self.integrator.step(f_e, 0.0, y0_e, s_star[:, None])  # graph to y0 and parameters at fixed s
        velocity = f_e(0.0, y_at.detach())
        s = attach_time(s_star, self.strike_condition(y_at), velocity[:, 1] - 2 * velocity[:, 0])
        # y(s) = y(s*) + f (s - s*): the value is y(s*), the gradient adds dy/ds ds/dp
        y_minus = y_at + velocity * (s - s_star)[:, None]
        y_plus = self.transition(y_minus)
        v_new = y_plus[:, [0, 2]]
        c_new = None if c is None else (self.hip.context(v_new) if self.hip.rereads else c_e)
        if finish:
            y_rest = self.integrator.step(self._closed_loop(c_new), 0.0, y_plus, (dt - s)[:, None])
            y1 = y1.index_put((idx,), y_rest)
        s_all = s_all.index_put((idx,), s)
        y_plus_all = y_plus_all.index_put((idx,), y_plus)
        return y1, struck, s_all, y_plus_all, (idx, c_new)

    def _start(self, v: torch.Tensor, hip_state: torch.Tensor | None = None):
        self._check_v(v)
        y = self.from_poincare(v)
        if self.hip is None:
            return y, None
        c = self.hip.context(v)
        z = self.hip.initial_state(v, c) if hip_state is None else hip_state
        if z.shape != (v.shape[0], self.hip.state_size):
            raise ValueError(f"`hip_state` must have shape ({v.shape[0]}, {self.hip.state_size}), got {tuple(z.shape)}")
        return torch.cat([y, torch.zeros_like(v[:, :1]), z], dim=1), c

    @staticmethod
    def _update_context(c: torch.Tensor | None, update) -> torch.Tensor | None:
        if c is None or update is None:
            return c
        idx, c_new = update
        return c.index_put((idx,), c_new)

    def _fell(self, y: torch.Tensor) -> torch.Tensor:
        return (y[:, 0].abs() > self.fall_angle) | ~torch.isfinite(y).all(dim=1)

    def _gain(self, y: torch.Tensor, c: torch.Tensor | None) -> torch.Tensor:
        return torch.zeros_like(y[:, 0]) if self.hip is None else self.hip.current_gain(y[:, 5:], c)

    # -- public API ---------------------------------------------------------------------
    def stride(self, v: torch.Tensor, *, dt: float = 0.01) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The stride (Poincare) map ``v_n -> v_{n+1}`` per sample.

        A gain schedule starts each stride from its :meth:`~GainSchedule.initial_state`; use
        :meth:`return_map` to carry its state from stride to stride.

        Args:
            v: post-impact points ``(theta+, theta_dot+)``, ``(B, 2)``.
            dt: RK4 step.

        Returns:
            ``(v_next, step_time, fallen)``: ``(B, 2)``, ``(B,)`` and ``(B,)`` bool. Fallen samples
            have NaN ``v_next`` and ``step_time``. Differentiable in ``v``, ``gamma`` and the gains.
        """
        v_next, _, step_time, fallen = self.return_map(v, dt=dt)
        return v_next, step_time, fallen

    def return_map(self, v: torch.Tensor, hip_state: torch.Tensor | None = None, *, dt: float = 0.01):
        """The full return map from one heel strike to the next, ``(v, z) -> (v', z')``, with ``z``
        the gain schedule's state ``(B, S)`` (``S = 0`` without a schedule; ``None`` starts it
        from its initial state).

        Returns ``(v_next, z_next, step_time, fallen)``; NaN where a sample fell.
        """
        check_dt(dt)
        y, c = self._start(v, hip_state)
        batch = v.shape[0]
        done = torch.zeros(batch, dtype=torch.bool, device=v.device)
        fallen = torch.zeros_like(done)
        y_next = torch.full_like(y, float("nan"))
        step_time = torch.full_like(v[:, 0], float("nan"))
        steps = math.ceil(self.max_step_time / dt)
        for n in range(steps):
            live = ~(done | fallen)
            y1, struck, s, y_plus, _ = self._advance(y, c, dt, live, finish=False)
            y_next = torch.where(struck[:, None], y_plus, y_next)
            step_time = torch.where(struck, n * dt + s, step_time)
            fell = live & ~struck & self._fell(y1)
            done = done | struck
            fallen = fallen | fell
            y = torch.where((live & ~struck & ~fell)[:, None], y1, y)
            if not bool((~(done | fallen)).any()):
                break
        fallen = fallen | ~done
        return y_next[:, [0, 2]], y_next[:, 5:], step_time, fallen

    def rollout(self, v0: torch.Tensor, t_end: float, *, dt: float = 0.01, record_hip: bool = False) -> WalkRecord:
        """Walk from Poincare points ``v0`` ``(B, 2)`` for ``t_end``, recording everything (see
        :class:`WalkRecord`); ``record_hip`` also keeps a gain schedule's state on the grid."""
        check_dt(dt)
        check_positive(t_end, "t_end")
        y, c = self._start(v0)
        batch = v0.shape[0]
        fallen = torch.zeros(batch, dtype=torch.bool, device=v0.device)
        fall_time = torch.full_like(v0[:, 0], float("nan"))
        last_strike = torch.zeros_like(v0[:, 0])
        gain = self._gain(y, c)
        states, gains, torques = [y[:, :4]], [gain], [self._torque(y, gain)]
        hip_states = [y[:, 5:]] if record_hip else None
        times: list[torch.Tensor] = []
        points: list[torch.Tensor] = []
        steps = round(t_end / dt)
        for n in range(steps):
            live = ~fallen
            y1, struck, s, y_plus, update = self._advance(y, c, dt, live)
            c = self._update_context(c, update)
            if bool(struck.any()):
                times.append(torch.where(struck, n * dt + s, torch.full_like(s, float("nan"))))
                points.append(y_plus[:, [0, 2]])
                last_strike = torch.where(struck, n * dt + s, last_strike)
            t1 = (n + 1) * dt
            fell = live & (self._fell(y1) | (t1 - last_strike > self.max_step_time))
            fall_time = torch.where(fell, torch.full_like(fall_time, t1), fall_time)
            fallen = fallen | fell
            y = torch.where((live & ~fell)[:, None], y1, y)
            states.append(y[:, :4])
            gain = torch.where(fallen, torch.zeros_like(s), self._gain(y, c))
            gains.append(gain)
            torques.append(torch.where(fallen, torch.zeros_like(s), self._torque(y, gain)))
            if hip_states is not None:
                hip_states.append(y[:, 5:])
        strike_times, poincare, counts = _pack(times, points, batch, v0)
        return WalkRecord(
            t=torch.arange(steps + 1, dtype=v0.dtype, device=v0.device) * dt,
            states=torch.stack(states), torque=torch.stack(torques), gain=torch.stack(gains),
            effort=y[:, 4] if y.shape[1] > 4 else torch.zeros_like(y[:, 0]),
            strike_times=strike_times, poincare=poincare, strikes=counts, fallen=fallen, fall_time=fall_time,
            hip_states=None if hip_states is None else torch.stack(hip_states),
        )

    def _torque(self, y: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(y[:, 0]) if self.hip is None else self.hip.torque(y[:, :4], k)

    def extra_repr(self) -> str:
        return f"gamma={self.gamma.item():g}, fall_angle={self.fall_angle:.4g}, max_step_time={self.max_step_time:g}"


def _pack(times, points, batch, like):
    """Per-sample, left-aligned strike times and Poincare points from per-step, sparse lists."""
    if not times:
        empty = like.new_full((batch, 0), float("nan"))
        counts = torch.zeros(batch, dtype=torch.long, device=like.device)
        return empty, like.new_full((batch, 0, 2), float("nan")), counts
    t = torch.stack(times, dim=1)  # (B, E) NaN where no strike at that event step
    p = torch.stack(points, dim=1)  # (B, E, 2)
    hit = ~torch.isnan(t)
    counts = hit.sum(dim=1)  # on the strike times' device
    width = int(counts.max())
    order = torch.argsort((~hit).to(torch.int8), dim=1, stable=True)[:, :width]  # strikes first, in time order
    t = torch.gather(t, 1, order)
    p = torch.gather(p, 1, order[:, :, None].expand(-1, -1, 2))
    return t, p, counts
