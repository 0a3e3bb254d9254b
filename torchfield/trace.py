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

import torch
from torch import nn

from .convolution import BOUNDARIES, Lateral
from .integrators import Integrator, get_integrator
from .kernels import Kernel
from .lattice import moved, normalise_shape
from .validation import check_choice, check_dt, check_number, check_positive, check_tensor


class MemoryTrace(nn.Module):
    """A memory trace over a field's grid (see the module docs for the equation).

    Args:
        shape: the field's grid, ``n`` or ``(h, w)``.
        tau_build: time constant where the field is active (s), > 0.
        tau_decay: time constant of the decay elsewhere (s), > 0; usually much longer.
        threshold: the output above which a cell counts as active (default 0.5, for firing in [0, 1]).
        amplitude: the strength of the trace's input to the field.
        kernel: optional kernel ``K`` spreading that input (``None``: cell for cell); its
            weights are used without the cell measure.
        boundary: the field's boundary, for ``kernel``: ``"zero"`` or ``"periodic"``.

    Shape: trace ``P`` and activity ``a``: ``(B, *shape)``.
    """

    def __init__(self, shape: int | tuple[int, int], tau_build: float, tau_decay: float, *, threshold: float = 0.5,
                 amplitude: float = 1.0, kernel: Kernel | None = None, boundary: str = "zero",
                 device=None, dtype=None) -> None:
        super().__init__()
        self.shape = normalise_shape(shape)
        self.tau_build = float(_time_constant(tau_build, "tau_build"))
        self.tau_decay = float(_time_constant(tau_decay, "tau_decay"))
        self.threshold = float(check_number(threshold, "threshold"))
        self.amplitude = float(check_number(amplitude, "amplitude"))
        if kernel is not None and not isinstance(kernel, Kernel):
            raise TypeError(f"`kernel` must be a torchfield.kernels.Kernel or None, got {type(kernel).__name__}")
        self.boundary = check_choice(boundary, "boundary", BOUNDARIES)
        self.kernel = None if kernel is None else moved(kernel, device, dtype)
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
        return torch.where(active, build, torch.where(anywhere, decay, torch.zeros_like(p)))

    def step(self, p: torch.Tensor, activity: torch.Tensor, *, dt: float,
             method: str | Integrator = "euler") -> torch.Tensor:
        """One step of length ``dt`` with ``activity`` held over it (default Euler, as DFT tools step)."""
        check_dt(dt, dtype=p.dtype)
        integrator = get_integrator(method)
        self._check(activity, "activity")
        return integrator.step(lambda t, y: self.rate(y, activity), 0.0, p, dt)

    def input(self, p: torch.Tensor) -> torch.Tensor:
        """The trace's input to the field, ``amplitude * (K * P)``, shaped like ``p``."""
        self._check(p, "p")
        if self.kernel is None:
            return self.amplitude * p
        weight = self.kernel.weight(len(self.shape), 1.0).to(p.dtype)
        return self.amplitude * Lateral(weight, self.shape, self.boundary, "auto")(p)

    def _check(self, x: torch.Tensor, name: str) -> None:
        check_tensor(x, name, self._ref)
        if x.ndim != len(self.shape) + 1 or tuple(x.shape[1:]) != self.shape:
            raise ValueError(f"`{name}` must have shape (B, {', '.join(map(str, self.shape))}), got {tuple(x.shape)}")

    def extra_repr(self) -> str:
        return (f"shape={self.shape}, tau_build={self.tau_build:g}, tau_decay={self.tau_decay:g}, "
                f"threshold={self.threshold:g}, amplitude={self.amplitude:g}")


def _time_constant(value: float, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ValueError(f"`{name}` must be a time constant > 0 (s), got {value!r}")
    return check_positive(value, name)
