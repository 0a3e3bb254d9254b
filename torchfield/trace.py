"""A memory trace (preshape): a slow field that remembers where a neural field was active.

.. math::
    \\dot P_i = \\begin{cases}
        (a_i - P_i) / \\tau_{build} & a_i > \\theta \\quad \\text{(the cell is active: the trace builds toward it)} \\\\
        -P_i / \\tau_{decay} & a_i \\le \\theta \\text{ and some cell is active \\quad (it decays)} \\\\
        0 & \\text{no cell is active \\quad (the trace is held)}
    \\end{cases}

with ``a = f(u)`` the field's output. Held while the field is silent, the trace keeps what it
learned between trials, as dynamic field theory's memory traces do. It feeds back into the
field as an input, ``amplitude * (K * P)`` with an optional kernel ``K``, so a region that was
active before is pre-activated: learning, habituation and the priming of a choice.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .convolution import BOUNDARIES
from .integrators import Integrator, get_integrator
from .kernels import Kernel
from .lattice import Lattice, normalise_shape
from .validation import check_choice, check_dt, check_number, check_positive, check_tensor, readable


class MemoryTrace(nn.Module):
    """A memory trace over a field's grid (see the module docs for the equation).

    Args:
        shape: the field's grid, ``n`` or ``(h, w)``.
        tau_build: time constant where the field is active (s), > 0.
        tau_decay: time constant of the decay elsewhere (s), > 0; usually much longer.
        threshold: the output above which a cell counts as active (default 0.5, for firing in [0, 1]).
        amplitude: the strength of the trace's input to the field.
        kernel: optional kernel ``K`` spreading that input (``None``: cell for cell); its
            weights are used without the cell measure, and its ``radius=None`` spans the grid.
        boundary: the field's boundary, for ``kernel``: ``"zero"`` or ``"periodic"``.
        device: where the trace's states are made (and the kernel is moved).
        dtype: likewise.

    Shape: trace ``P`` and activity ``a``: ``(B, *shape)``.
    """

    def __init__(self, shape: int | tuple[int, int], tau_build: float, tau_decay: float, *, threshold: float = 0.5,
                 amplitude: float = 1.0, kernel: Kernel | None = None, boundary: str = "zero",
                 device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> None:
        super().__init__()
        self.shape = normalise_shape(shape)
        self.tau_build = float(_time_constant(tau_build, "tau_build"))
        self.tau_decay = float(_time_constant(tau_decay, "tau_decay"))
        self.threshold = float(check_number(threshold, "threshold"))
        self.amplitude = float(check_number(amplitude, "amplitude"))
        if kernel is not None and not isinstance(kernel, Kernel):
            raise TypeError(f"`kernel` must be a torchfield.kernels.Kernel or None, got {type(kernel).__name__}")
        self.boundary = check_choice(boundary, "boundary", BOUNDARIES)
        # the spreading sum is a lattice of unit cells, so its operator is built once and
        # reused while the kernel is unchanged (Lattice.memoized), and its radius is checked
        self.spread = None if kernel is None else Lattice(self.shape, kernel, boundary=self.boundary, spacing=1.0,
                                                          device=device, dtype=dtype)
        self.register_buffer("_ref", torch.zeros((), device=device, dtype=dtype), persistent=False)

    def initial_state(self, batch_size: int) -> torch.Tensor:
        """An empty trace, ``(batch_size, *shape)``."""
        if not isinstance(batch_size, int) or isinstance(batch_size, bool) or batch_size < 1:
            raise ValueError(f"`batch_size` must be a positive int, got {batch_size!r}")
        return self._ref.new_zeros((batch_size, *self.shape))

    def rate(self, p: torch.Tensor, activity: torch.Tensor) -> torch.Tensor:
        """``dP/dt`` for trace ``p`` under the field's output ``activity``."""
        self._check(p, "p")
        self._check(activity, "activity")
        dims = tuple(range(1, p.ndim))
        active = activity > self.threshold
        anywhere = active.flatten(1).any(dim=1).reshape((-1,) + (1,) * len(dims))
        build = (activity - p) / self.tau_build
        decay = -p / self.tau_decay
        rate = torch.where(active, build, torch.where(anywhere, decay, torch.zeros_like(p)))
        # a sample whose activity is not finite has no defined active set: its whole rate is NaN,
        # so that the trace shows it rather than decaying as if the cell were silent
        sound = torch.isfinite(activity).flatten(1).all(dim=1).reshape(anywhere.shape)
        return torch.where(sound, rate, torch.full_like(rate, math.nan))

    def step(self, p: torch.Tensor, activity: torch.Tensor, *, dt: float,
             method: str | Integrator = "euler") -> torch.Tensor:
        """One step of length ``dt`` with ``activity`` held over it (default Euler, as DFT tools step).
        ``dt`` may not exceed the shorter time constant: a longer explicit step passes the value it
        relaxes towards (an Euler step of ``20 tau_build`` takes a trace from 0 to 20 times the activity)."""
        check_dt(dt, dtype=p.dtype)
        shortest, name = min((self.tau_build, "tau_build"), (self.tau_decay, "tau_decay"))
        # a dt that cannot be read (under vmap) goes unchecked
        if (not isinstance(dt, torch.Tensor) or readable(dt)) and float(dt) > shortest:
            raise ValueError(f"`dt`={float(dt)!r} is longer than the trace's `{name}`={shortest!r}: an explicit step "
                             f"that long overshoots; pass dt <= {shortest!r} or a longer `{name}`")
        integrator = get_integrator(method)
        self._check(activity, "activity")
        return integrator.step(lambda t, y: self.rate(y, activity), 0.0, p, dt)

    def input(self, p: torch.Tensor) -> torch.Tensor:
        """The trace's input to the field, ``amplitude * (K * P)``, shaped like ``p``."""
        self._check(p, "p")
        if self.spread is None:
            return self.amplitude * p
        operator = self.spread.memoized("spread", self.spread.lateral_operator)
        return self.amplitude * operator(p.to(self._ref.dtype)).to(p.dtype)

    def _check(self, x: torch.Tensor, name: str) -> None:
        check_tensor(x, name, self._ref)
        if x.ndim != len(self.shape) + 1 or tuple(x.shape[1:]) != self.shape:
            raise ValueError(f"`{name}` must have shape (B, {', '.join(map(str, self.shape))}), got {tuple(x.shape)}")

    @property
    def kernel(self) -> Kernel | None:
        """The kernel ``K`` that spreads the trace's input, or ``None``."""
        return None if self.spread is None else self.spread.kernel

    def extra_repr(self) -> str:
        return (f"shape={self.shape}, tau_build={self.tau_build:g}, tau_decay={self.tau_decay:g}, "
                f"threshold={self.threshold:g}, amplitude={self.amplitude:g}")


def _time_constant(value: float, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ValueError(f"`{name}` must be a time constant > 0 (s), got {value!r}")
    return check_positive(value, name)
