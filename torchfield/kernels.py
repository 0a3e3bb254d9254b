"""Lateral and inter-field kernels ``w(d)`` as modules that emit convolution weights.

Every kernel is isotropic: it is a function of the distance ``d`` between two cells,
cut off beyond ``radius`` cells. :meth:`Kernel.weight` samples it on a ``(2r + 1)`` or
``(2r + 1) x (2r + 1)`` grid of cell offsets, ready for ``conv1d`` / ``conv2d``, so one
kernel serves 1D and 2D fields. Parametric kernels read ``d`` in physical units
(cells times ``spacing``); :class:`ArrayKernel` indexes its values by distance in cells.

Kernels form a vector space (thesis eqs. 3-2, 3-3): ``k1 + k2``, ``k1 - k2``, ``c * k``
and ``-k`` are kernels whose parameters are those of their parts.

Example::

    >>> w = WizardHat(k=2.0, delta=2.0, h0=0.1, radius=10)
    >>> w.weight(ndim=1).shape
    torch.Size([21])
    >>> (w + 0.5 * Gaussian(1.0, 1.0, radius=3)).weight(ndim=2).shape
    torch.Size([21, 21])
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .validation import check_positive


def _scalar(value: float | torch.Tensor, name: str) -> nn.Parameter:
    if isinstance(value, torch.Tensor):
        if value.numel() != 1:
            raise ValueError(f"`{name}` must be a scalar, got shape {tuple(value.shape)}")
        tensor = value.detach().clone().reshape(())
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        if not math.isfinite(value):
            raise ValueError(f"`{name}` must be finite, got {value}")
        tensor = torch.tensor(float(value))
    else:
        raise TypeError(f"`{name}` must be a float, got {type(value).__name__}")
    if not torch.is_floating_point(tensor):
        tensor = tensor.to(torch.get_default_dtype())
    return nn.Parameter(tensor)


def _check_radius(radius: int | None) -> int | None:
    if radius is None:
        return None
    if not isinstance(radius, int) or isinstance(radius, bool) or radius < 0:
        raise ValueError(f"`radius` must be a non-negative int (in cells) or None, got {radius!r}")
    return radius


def offsets(radius: int, ndim: int, *, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """Euclidean distance, in cells, of each offset in the ``(2r+1,)*ndim`` stencil."""
    axis = torch.arange(-radius, radius + 1, dtype=dtype, device=device)
    if ndim == 1:
        return axis.abs()
    if ndim == 2:
        return torch.sqrt(axis[:, None] ** 2 + axis[None, :] ** 2)
    raise ValueError(f"`ndim` must be 1 or 2, got {ndim!r}")


class Kernel(nn.Module):
    """Base class of isotropic kernels.

    Subclasses implement :meth:`profile`, the kernel value at distance ``d`` (in cells)
    for a grid of the given ``spacing``. ``radius`` (cells) is the cut-off; ``None``
    lets the field that uses the kernel choose the widest one it allows.
    """

    radius: int | None

    def __init__(self, radius: int | None = None) -> None:
        super().__init__()
        self.radius = _check_radius(radius)

    def profile(self, d: torch.Tensor, spacing: float) -> torch.Tensor:
        raise NotImplementedError

    def support(self, d: torch.Tensor, radius: int) -> torch.Tensor:
        """Cells inside the cut-off: the closed ball of ``radius`` cells."""
        return d <= radius + 1e-9

    def _reference(self) -> torch.Tensor:
        for tensor in self.parameters():
            return tensor
        for tensor in self.buffers():
            return tensor
        return torch.empty(0)

    def weight(self, ndim: int = 1, spacing: float = 1.0, radius: int | None = None) -> torch.Tensor:
        """Sample the kernel on its stencil.

        Args:
            ndim: 1 or 2, the dimension of the field.
            spacing: cell length, converting cell offsets to physical distance.
            radius: cut-off in cells; defaults to the kernel's own ``radius``.

        Returns:
            ``w`` of shape ``(2r + 1,)`` or ``(2r + 1, 2r + 1)``, centred on offset 0.
        """
        r = self.radius if radius is None else _check_radius(radius)
        if r is None:
            raise ValueError(f"{type(self).__name__} has radius=None; pass `radius` (in cells)")
        ref = self._reference()
        d = offsets(r, ndim, dtype=ref.dtype, device=ref.device)
        return torch.where(self.support(d, r), self.profile(d, spacing), torch.zeros((), dtype=d.dtype))

    # kernel algebra -----------------------------------------------------------------
    def __add__(self, other: Kernel) -> Kernel:
        if not isinstance(other, Kernel):
            return NotImplemented
        return SumKernel(self, other)

    def __sub__(self, other: Kernel) -> Kernel:
        if not isinstance(other, Kernel):
            return NotImplemented
        return SumKernel(self, ScaledKernel(-1.0, other))

    def __mul__(self, scale: float) -> Kernel:
        if isinstance(scale, Kernel) or not isinstance(scale, (int, float, torch.Tensor)):
            return NotImplemented
        return ScaledKernel(scale, self)

    __rmul__ = __mul__

    def __neg__(self) -> Kernel:
        return ScaledKernel(-1.0, self)


class WizardHat(Kernel):
    """``w(d) = k exp(-d^2 / delta^2) - h0`` (thesis eq. 3-5): excitation near, inhibition far."""

    def __init__(self, k: float, delta: float, h0: float, radius: int | None = None) -> None:
        super().__init__(radius)
        check_positive(delta, "delta")
        self.k = _scalar(k, "k")
        self.delta = _scalar(delta, "delta")
        self.h0 = _scalar(h0, "h0")

    def profile(self, d: torch.Tensor, spacing: float) -> torch.Tensor:
        x = d * spacing
        return self.k * torch.exp(-((x / self.delta) ** 2)) - self.h0

    def extra_repr(self) -> str:
        return f"k={self.k.item():.4g}, delta={self.delta.item():.4g}, h0={self.h0.item():.4g}, radius={self.radius}"


class Gaussian(Kernel):
    """``w(d) = amplitude * exp(-d^2 / (2 sigma^2))``."""

    def __init__(self, amplitude: float, sigma: float, radius: int | None = None) -> None:
        super().__init__(radius)
        check_positive(sigma, "sigma")
        self.amplitude = _scalar(amplitude, "amplitude")
        self.sigma = _scalar(sigma, "sigma")

    def profile(self, d: torch.Tensor, spacing: float) -> torch.Tensor:
        x = d * spacing
        return self.amplitude * torch.exp(-0.5 * (x / self.sigma) ** 2)

    def extra_repr(self) -> str:
        return f"amplitude={self.amplitude.item():.4g}, sigma={self.sigma.item():.4g}, radius={self.radius}"


class MexicanHat(Kernel):
    """Difference of Gaussians ``a_exc exp(-d^2/(2 s_exc^2)) - a_inh exp(-d^2/(2 s_inh^2))``."""

    def __init__(
        self, a_exc: float, s_exc: float, a_inh: float, s_inh: float, radius: int | None = None
    ) -> None:
        super().__init__(radius)
        check_positive(s_exc, "s_exc")
        check_positive(s_inh, "s_inh")
        self.a_exc = _scalar(a_exc, "a_exc")
        self.s_exc = _scalar(s_exc, "s_exc")
        self.a_inh = _scalar(a_inh, "a_inh")
        self.s_inh = _scalar(s_inh, "s_inh")

    def profile(self, d: torch.Tensor, spacing: float) -> torch.Tensor:
        x = d * spacing
        exc = self.a_exc * torch.exp(-0.5 * (x / self.s_exc) ** 2)
        return exc - self.a_inh * torch.exp(-0.5 * (x / self.s_inh) ** 2)

    def extra_repr(self) -> str:
        return (
            f"a_exc={self.a_exc.item():.4g}, s_exc={self.s_exc.item():.4g}, "
            f"a_inh={self.a_inh.item():.4g}, s_inh={self.s_inh.item():.4g}, radius={self.radius}"
        )


class ArrayKernel(Kernel):
    """Free symmetric kernel ``w(d) = values[|d|]`` (thesis eq. 3-6).

    One parameter per distance, so ``radius = len(values) - 1`` and the parameter count
    does not grow with the field. In 2D the value for offset ``(i, j)`` is
    ``values[round(sqrt(i^2 + j^2))]``: radial bins of one cell width, cut off beyond the
    last bin. Distances are in cells whatever the spacing.
    """

    def __init__(self, values: torch.Tensor | list[float]) -> None:
        values = torch.as_tensor(values)
        if values.ndim != 1 or values.numel() == 0:
            raise ValueError(f"`values` must be a non-empty 1D array of w(0..radius), got shape {tuple(values.shape)}")
        if not torch.is_floating_point(values):
            values = values.to(torch.get_default_dtype())
        super().__init__(values.numel() - 1)
        self.values = nn.Parameter(values.detach().clone())

    def support(self, d: torch.Tensor, radius: int) -> torch.Tensor:
        return torch.round(d) <= min(radius, self.values.numel() - 1)

    def profile(self, d: torch.Tensor, spacing: float) -> torch.Tensor:
        index = torch.round(d).long().clamp(max=self.values.numel() - 1)
        return self.values[index]

    def extra_repr(self) -> str:
        return f"radius={self.radius}"


class SumKernel(Kernel):
    """``(k1 + k2)(d) = k1(d) + k2(d)`` (eq. 3-2), each part cut off at its own radius."""

    def __init__(self, first: Kernel, second: Kernel) -> None:
        radii = (first.radius, second.radius)
        super().__init__(None if None in radii else max(radii))
        self.first = first
        self.second = second

    def weight(self, ndim: int = 1, spacing: float = 1.0, radius: int | None = None) -> torch.Tensor:
        r = self.radius if radius is None else _check_radius(radius)
        if r is None:
            raise ValueError("a sum of kernels with radius=None needs `radius` (in cells)")
        parts = []
        for part in (self.first, self.second):
            own = r if part.radius is None else min(part.radius, r)
            w = part.weight(ndim, spacing, own)
            pad = r - own
            parts.append(nn.functional.pad(w, (pad, pad) * ndim) if pad else w)
        return parts[0] + parts[1]


class ScaledKernel(Kernel):
    """``(c k)(d) = c k(d)`` (eq. 3-3). ``scale`` is a fixed buffer, not a parameter."""

    def __init__(self, scale: float | torch.Tensor, kernel: Kernel) -> None:
        super().__init__(kernel.radius)
        self.kernel = kernel
        self.register_buffer("scale", torch.as_tensor(scale, dtype=kernel._reference().dtype).clone())

    def weight(self, ndim: int = 1, spacing: float = 1.0, radius: int | None = None) -> torch.Tensor:
        return self.scale * self.kernel.weight(ndim, spacing, radius)

    def extra_repr(self) -> str:
        return f"scale={self.scale.item():.4g}"
