"""Garcia's simplest walking model with Wisse's hip torque: the physics, batched."""

from __future__ import annotations

import math

import torch

from torchfield.integrators import Integrator
from torchfield.validation import check_finite, check_positive, check_tensor

from .events import Event
from .hip import SwingLegPD
from .hybrid import NARROW, columns, finite_rows
from .plant import Plant
from .walking import WalkRecord, return_map, walk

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
            ``plants.walking.FUSED_GRAPH_STEPS`` steps fuses its steps anyway.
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
