"""The Amari neural field as an ``nn.Module`` (thesis eqs. 2-2, 3-4)."""

from __future__ import annotations

import math

import torch
from torch import nn

from .activations import Heaviside
from .convolution import Lateral
from .exact import constant
from .integrators import Euler, Integrator, get_integrator
from .kernels import Kernel, given_numbers
from .lattice import Lattice, given_activation, moved
from .validation import (
    check_dt,
    check_finite,
    check_number,
    check_positive,
    check_positive_in,
    check_tensor,
    readable,
    shown,
)


def check_spacing(spacing: float, ndim: int, dtype: torch.dtype) -> None:
    """The cell length and the cell measure ``spacing**ndim`` must be positive and finite in the
    grid's ``dtype`` (``spacing=1e-30`` gives a 2D cell of 0 in float32: no lateral input)."""
    check_positive_in(spacing, "spacing", dtype, inverse=False)
    try:
        cell = spacing**ndim
    except OverflowError:
        cell = math.inf
    if not 0.0 < cell < math.inf:
        raise ValueError(f"`spacing`={spacing!r} gives a cell measure spacing**{ndim}={cell!r}; "
                         "pass a spacing nearer 1")
    try:
        check_positive_in(cell, "cell", dtype, inverse=False)
    except ValueError:
        raise ValueError(f"`spacing`={spacing!r} gives a cell measure spacing**{ndim}={cell:.3g}, which is 0 in "
                         f"{dtype}; pass a spacing nearer 1 or build in a wider dtype") from None


class NeuralField(Lattice):
    r"""Discrete Amari field on a 1D or 2D grid.

    .. math::
        \tau \dot u_i = -u_i + \sum_j w(x_i - x_j) f(u_j)\, \Delta - c \sum_j f(u_j)\, \Delta + h + s_i(t)

    with ``Delta = spacing**ndim`` the cell measure, ``c`` the global inhibition, ``h`` the
    resting level ``rest`` and ``s`` the stimulus, held constant over each integration step.
    The global term is part of the right-hand side, so every stage of every integrator sees
    it (dynamic field theory's global inhibition; a constant kernel on a finite field is the
    same sum only where the kernel reaches every cell). With ``spacing=1`` the
    sum is the thesis's plain sum over the kernel's ball; with a finer grid it converges to
    the integral of eq. 2-2.

    Args:
        shape: ``n`` for a 1D field of n cells, ``(h, w)`` for a 2D one.
        kernel: the lateral (recurrent) kernel, a :class:`torchfield.kernels.Kernel`.
            ``radius=None`` spans the whole field.
        tau: time constant, > 0 (a learnable parameter; freeze it with ``requires_grad_(False)``).
        global_inhibition: ``c >= 0``; ``0`` (the default) leaves the term out, any other value
            is a learnable parameter like ``tau``.
        noise: ``sigma >= 0``, the strength of additive noise ``sigma dW`` on ``du``; with
            ``sigma > 0`` the field steps by Euler-Maruyama,
            ``u + dt du/dt + sigma sqrt(dt) (K * xi)``, ``xi`` a standard normal per cell, so the
            noise's variance grows as ``dt`` (not ``dt^2``) and a run's statistics do not
            depend on the step.
        noise_kernel: ``K``, a kernel that correlates the noise across cells (its stencil
            weights, without the cell measure: a normalized Gaussian averages neighbouring
            draws); ``None`` for white noise.
        rest: resting level ``h``, a scalar or a tensor of ``shape`` (learnable).
        activation: firing function ``f``, an ``nn.Module`` (or a callable ``u -> f(u)``);
            defaults to :class:`Heaviside`.
        boundary: ``"zero"`` (finite field) or ``"periodic"`` (ring, torus).
        spacing: cell length.
        conv: the lateral-sum algorithm: ``"auto"`` (by a cost model, evaluated here once),
            ``"direct"``, ``"fft"``, ``"matrix"`` or ``"sparse"`` (see :mod:`torchfield.convolution`).
        dt: the default step of :meth:`step` and :meth:`forward` (``None``: each call passes ``dt=``).
        batch_first: :meth:`forward` takes stimuli and returns states as ``(B, T, *shape)``, as
            recurrent layers do with ``batch_first=True``, instead of ``(T, B, *shape)``.
        device: where ``tau``, ``rest`` and the default activation are made; a kernel or
            activation passed in is moved there (``.to``).
        dtype: likewise. Values given as Python numbers follow later dtype casts exactly (see
            :mod:`torchfield.exact`).

    Shape:
        state ``u``: ``(B, n)`` or ``(B, h, w)``; stimulus: broadcastable to ``u``
        (``(B, *shape)``, ``shape`` or scalar); ``forward`` stimuli: ``(T, B, *shape)``, or
        ``(B, T, *shape)`` with ``batch_first``.

    Example::

        >>> field = NeuralField(64, WizardHat(k=2.0, delta=3.0, h0=0.2, radius=20), rest=-0.5, dt=0.025)
        >>> u = field.initial_state(8)
        >>> u = field.step(u, stimulus)
        >>> states, last = field(stimuli, return_state=True)  # (T, 8, 64), (8, 64)
    """

    def __init__(
        self,
        shape: int | tuple[int, int],
        kernel: Kernel,
        *,
        tau: float = 1.0,
        rest: float | torch.Tensor = 0.0,
        global_inhibition: float = 0.0,
        noise: float = 0.0,
        noise_kernel: Kernel | None = None,
        activation: nn.Module | None = None,
        boundary: str = "zero",
        spacing: float = 1.0,
        conv: str = "auto",
        dt: float | None = None,
        batch_first: bool = False,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__(shape, kernel, boundary=boundary, spacing=spacing, conv=conv, device=device, dtype=dtype)
        factory = {"device": device, "dtype": dtype}
        self.dt = None if dt is None else float(check_dt(dt))
        c = float(check_number(global_inhibition, "global_inhibition"))
        if c < 0:
            raise ValueError(f"`global_inhibition` must be >= 0 (an inhibition; use a kernel for excitation), got {c}")
        if c > 0:
            self.exact_parameter("global_inhibition", constant, c, **factory)
        else:
            self.global_inhibition = None
        self.noise = float(check_number(noise, "noise"))
        if self.noise < 0:
            raise ValueError(f"`noise` must be >= 0 (the noise's standard deviation per sqrt(s)), got {self.noise}")
        if noise_kernel is not None and not isinstance(noise_kernel, Kernel):
            raise TypeError("`noise_kernel` must be a torchfield.kernels.Kernel or None, "
                            f"got {type(noise_kernel).__name__}")
        self.noise_kernel = None if noise_kernel is None else moved(noise_kernel, device, dtype)
        self._noise_radius = None if noise_kernel is None else self._resolve_radius(noise_kernel.radius)
        if not isinstance(batch_first, bool):
            raise TypeError(f"`batch_first` must be True or False, got {batch_first!r}")
        self.batch_first = batch_first
        self.activation = given_activation(activation, device, dtype, default=lambda: Heaviside(**factory))
        self.exact_parameter("tau", constant, float(check_positive(tau, "tau")), **factory)
        # in the field's dtype: tau=1e-300 is 0 in float32 (a NaN field), 1e39 is inf
        check_positive_in(tau, "tau", self.tau.dtype)
        check_spacing(self.spacing, self.ndim, self.tau.dtype)
        given, _, own_device = given_numbers(rest, "rest")
        if given.shape not in (torch.Size(()), torch.Size(self.shape)):
            raise ValueError(f"`rest` must be a scalar or of the field's shape {self.shape}, got {tuple(given.shape)}")
        check_finite(given, "rest", always=True, fix="pass a finite resting level")
        self.store("rest", given, parameter=True, device=own_device if device is None else device, dtype=dtype)
        check_finite(self.rest, "rest", always=True, fix=f"it overflows {self.rest.dtype}; pass a smaller `rest`")

    def check_cast(self, cast) -> None:
        """``tau`` and ``spacing`` must stay positive and finite in the dtype a cast moves to."""
        tau = self._parameters.get("tau")
        if tau is None or not readable(tau):
            return
        dtype = cast(tau.detach()[None]).dtype
        if dtype != tau.dtype and dtype.is_floating_point:
            check_positive_in(float(tau.detach()), "tau", dtype)
            check_spacing(self.spacing, self.ndim, dtype)

    # -- state and checks ------------------------------------------------------------
    def initial_state(self, batch_size: int) -> torch.Tensor:
        """The resting field ``u = h`` everywhere, ``(batch_size, *shape)``; with ``h < 0`` and
        no input nothing fires, so this is an equilibrium."""
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"`batch_size` must be a positive int, got {batch_size!r}")
        return self.rest.expand((batch_size,) + self.shape).clone()

    def _check_state(self, u: torch.Tensor, name: str = "u") -> None:
        check_tensor(u, name, self.tau)
        if u.ndim != self.ndim + 1 or tuple(u.shape[1:]) != self.shape:
            raise ValueError(
                f"`{name}` must have shape (B, {', '.join(map(str, self.shape))}), got {tuple(u.shape)}; "
                "add a batch dimension with u.unsqueeze(0)"
            )
        # a NaN or inf potential would be integrated on as if it were a state (skipped where values
        # cannot be read and under no_validation, where it propagates as NaN)
        check_finite(u, name, fix="the field diverged or was started from a non-finite state")

    def _check_stimulus(self, s: torch.Tensor | None, batch_shape: tuple[int, ...], name: str = "stimulus") -> None:
        if s is None:
            return
        check_tensor(s, name, self.tau)
        full = batch_shape + self.shape
        # broadcasts to `full` without growing it (torch.broadcast_shapes is slow per step)
        ok = s.ndim <= len(full) and all(a in (1, b) for a, b in zip(reversed(s.shape), reversed(full)))
        if not ok:
            raise ValueError(f"`{name}` of shape {tuple(s.shape)} does not broadcast to the state shape {full}")
        check_finite(s, name)

    # -- dynamics --------------------------------------------------------------------
    def prepare(self) -> tuple[Lateral, torch.Tensor]:
        """The lateral operator scaled by ``1/tau``, and ``1/tau``: built once per step or
        trajectory, and kept across calls while the parameters are unchanged and no gradient
        is needed (see :meth:`Lattice.memoized`)."""

        def build() -> tuple[Lateral, torch.Tensor]:
            inv_tau = 1.0 / self.tau
            return self.lateral_operator(scale=inv_tau), inv_tau

        return self.memoized("prepare", build)

    def _rhs(self, lateral: Lateral, inv_tau: torch.Tensor, drive: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        # (w * f(u) Delta - c sum f(u) Delta + h + s - u) / tau, with 1/tau folded into the weight and the drive
        rates = self.activation(u)
        if self.global_inhibition is not None:
            dims = tuple(range(-self.ndim, 0))
            total = rates.sum(dim=dims, keepdim=True)
            drive = drive - (self.global_inhibition * self.cell) * inv_tau * total
        return torch.addcmul(lateral(rates, add=drive), u, inv_tau, value=-1.0)

    def _drive(self, stimulus: torch.Tensor | None, inv_tau: torch.Tensor) -> torch.Tensor:
        drive = self.rest if stimulus is None else self.rest + stimulus
        return drive * inv_tau

    def derivative(self, u: torch.Tensor, stimulus: torch.Tensor | None = None) -> torch.Tensor:
        """``du/dt`` at state ``u`` under ``stimulus``; same shape as ``u``."""
        self._check_state(u)
        self._check_stimulus(stimulus, tuple(u.shape[:1]))
        lateral, inv_tau = self.prepare()
        return self._rhs(lateral, inv_tau, self._drive(stimulus, inv_tau), u)

    def _dt(self, dt: float | None) -> float:
        """The step of a call: ``dt`` if given, else the field's own."""
        if dt is None:
            if self.dt is None:
                raise ValueError("`dt` is None and the field has no default step: pass `dt=` or build the field with "
                                 "`NeuralField(..., dt=...)`")
            return self.dt
        return dt

    def step(
        self,
        u: torch.Tensor,
        stimulus: torch.Tensor | None = None,
        *,
        dt: float | None = None,
        method: str | Integrator | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """One fixed step of length ``dt`` (default the field's) with the stimulus held constant;
        returns the new ``u``. ``method`` defaults to ``"rk4"``, or to Euler-Maruyama for a
        noisy field, whose draws come from ``generator`` (default torch's global one)."""
        integrator = self._integrator(method)
        dt = self._dt(dt)
        self._check_state(u)
        check_dt(dt, dtype=u.dtype)
        self._check_stimulus(stimulus, tuple(u.shape[:1]))
        lateral, inv_tau = self.prepare()
        drive = self._drive(stimulus, inv_tau)
        return self._advance(integrator, lateral, inv_tau, drive, u, dt, generator)

    def _advance(self, integrator: Integrator, lateral: Lateral, inv_tau: torch.Tensor, drive: torch.Tensor,
                 u: torch.Tensor, dt: float, generator: torch.Generator | None) -> torch.Tensor:
        """One step of the prepared right-hand side, with the noise's increment for a noisy field."""
        new = integrator.step(lambda t, y: self._rhs(lateral, inv_tau, drive, y), 0.0, u, dt)
        return new if self.noise == 0 else new + self.noise_increment(u, dt, generator)

    def _integrator(self, method: str | Integrator | None) -> Integrator:
        if self.noise == 0:
            return get_integrator("rk4" if method is None else method)
        if method is not None and not isinstance(get_integrator(method), Euler):
            raise ValueError(f"a field with `noise` > 0 steps by Euler-Maruyama: pass method='euler' or leave "
                             f"`method` out, got {method!r}")
        return get_integrator("euler")

    def noise_increment(self, u: torch.Tensor, dt: float, generator: torch.Generator | None = None) -> torch.Tensor:
        """The noise of one Euler-Maruyama step, ``sigma sqrt(dt) (K * xi)``, shaped like ``u``."""
        xi = torch.randn(u.shape, generator=generator, dtype=u.dtype, device=u.device)
        if self.noise_kernel is not None:
            xi = self.memoized("noise", self._noise_operator)(xi.to(self.tau.dtype)).to(u.dtype)
        return (self.noise * math.sqrt(float(dt))) * xi

    def _noise_operator(self) -> Lateral:
        """The noise kernel's sum over the grid (its weights without the cell measure)."""
        weight = self.noise_kernel.weight(self.ndim, self.spacing, self._noise_radius, ring=self.ring)
        return Lateral(weight, self.shape, self.boundary, "auto")

    def forward(
        self,
        stimuli: torch.Tensor,
        u0: torch.Tensor | None = None,
        *,
        dt: float | None = None,
        method: str | Integrator | None = None,
        return_state: bool = False,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """Run a stimulus sequence ``(T, B, *shape)`` (``(B, T, *shape)`` with ``batch_first``);
        returns the states after each step in the same layout, and with ``return_state`` the
        pair ``(states, final_state)``, ``final_state`` of shape ``(B, *shape)`` (the last step's,
        or ``u0`` for an empty sequence).

        ``u0`` defaults to :meth:`initial_state`; ``dt`` to the field's own; ``method`` and
        ``generator`` are as for :meth:`step`. Gradients flow through the whole trajectory.
        """
        integrator = self._integrator(method)
        dt = self._dt(dt)
        check_tensor(stimuli, "stimuli", self.tau)
        check_dt(dt, dtype=stimuli.dtype)
        if stimuli.ndim != self.ndim + 2 or tuple(stimuli.shape[2:]) != self.shape:
            layout = "B, T" if self.batch_first else "T, B"
            raise ValueError(
                f"`stimuli` must have shape ({layout}, {', '.join(map(str, self.shape))}), got {tuple(stimuli.shape)}"
            )
        check_finite(stimuli, "stimuli")
        if self.batch_first:
            stimuli = stimuli.transpose(0, 1)
        u = self.initial_state(stimuli.shape[1]) if u0 is None else u0
        self._check_state(u, "u0")
        if u.shape[0] != stimuli.shape[1]:
            raise ValueError(f"`u0` has batch {u.shape[0]} but `stimuli` has batch {stimuli.shape[1]}")
        lateral, inv_tau = self.prepare()
        states = []
        for s in stimuli:
            drive = self._drive(s, inv_tau)
            u = self._advance(integrator, lateral, inv_tau, drive, u, dt, generator)
            states.append(u)
        trajectory = torch.stack(states) if states else u.new_empty((0,) + tuple(u.shape))
        if self.batch_first:
            trajectory = trajectory.transpose(0, 1)
        return (trajectory, u) if return_state else trajectory

    def extra_repr(self) -> str:
        extra = "" if self.global_inhibition is None else f", global_inhibition={shown(self.global_inhibition)}"
        extra += "" if self.noise == 0 else f", noise={self.noise:g}"
        extra += "" if self.dt is None else f", dt={self.dt:g}"
        extra += ", batch_first=True" if self.batch_first else ""
        return f"{super().extra_repr()}, tau={shown(self.tau)}{extra}"
