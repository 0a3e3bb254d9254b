"""Lateral and inter-field kernels ``w(d)`` as modules that emit convolution weights.

Every kernel is isotropic: it is a function of the distance ``d`` between two cells,
cut off beyond ``radius`` cells. :meth:`Kernel.weight` samples it on a ``(2r + 1)`` or
``(2r + 1) x (2r + 1)`` grid of cell offsets, ready for ``conv1d`` / ``conv2d``, so one
kernel serves 1D and 2D fields. Parametric kernels read ``d`` in physical units
(cells times ``spacing``); :class:`ArrayKernel` indexes its values by distance in cells.

Kernels form a vector space (thesis eqs. 3-2, 3-3): ``k1 + k2``, ``k1 - k2``, ``c * k``
and ``-k`` are kernels whose parameters are those of their parts.

Every kernel takes ``device=`` and ``dtype=`` (as ``nn.Linear`` does) and makes its parameters
there directly. Parameters given as Python numbers follow the module's dtype exactly: a
kernel built in float32 and cast with ``.double()`` has the float64 values of one built with
``dtype=torch.float64`` (see :mod:`torchfield.exact`), as long as the parameter has not been
changed since construction; a trained parameter is cast as it stands.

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

from .convolution import reached_once
from .exact import ExactValues, constant, given_values
from .validation import check_finite, check_positive, readable, shown


def _check_radius(radius: int | None) -> int | None:
    if radius is None:
        return None
    if not isinstance(radius, int) or isinstance(radius, bool) or radius < 0:
        raise ValueError(f"`radius` must be a non-negative int (in cells) or None, got {radius!r}")
    return radius


def given_numbers(values, name: str):
    """:func:`~torchfield.exact.given_values` of a user's argument, with a TypeError naming it
    where the data are not numbers (strings, ``None``, ragged lists, a bool)."""
    if isinstance(values, bool):
        raise TypeError(f"`{name}` must be a number, a tensor or a list of numbers, got {values!r}")
    try:
        given = given_values(values)
    except (TypeError, ValueError, RuntimeError) as error:
        raise TypeError(f"`{name}` must be a tensor or a list of numbers, got {values!r} ({error})") from None
    if given[0].dtype == torch.bool or given[0].is_complex():
        raise TypeError(f"`{name}` must hold real numbers, got dtype {given[0].dtype}")
    return given


def _check_stored(tensor: torch.Tensor, name: str, given, positive: bool = False) -> None:
    """A kernel value must stay finite in the dtype it is stored in (``1e39`` is inf in float32),
    and a width positive (``1e-300`` is 0 in float32, and ``d / 0`` NaN)."""
    if not readable(tensor):
        return
    t = tensor.detach()
    if positive and bool((t <= 0).any()):
        raise ValueError(
            f"`{name}`={given!r} is stored as 0 in {t.dtype}; pass `{name}` of at least "
            f"{torch.finfo(t.dtype).tiny:.3g}, or build in a wider dtype"
        )
    if not bool(torch.isfinite(t).all()):
        raise ValueError(
            f"`{name}` is not finite in {tensor.dtype} (got {given!r}, stored as {tensor.detach().tolist()}); "
            f"pass finite values within +-{torch.finfo(tensor.dtype).max:.3g}, or build in a wider dtype"
        )


def offsets(radius: int, ndim: int, *, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """Euclidean distance, in cells, of each offset in the ``(2r+1,)*ndim`` stencil."""
    axis = torch.arange(-radius, radius + 1, dtype=dtype, device=device)
    if ndim == 1:
        return axis.abs()
    if ndim == 2:
        return torch.sqrt(axis[:, None] ** 2 + axis[None, :] ** 2)
    raise ValueError(f"`ndim` must be 1 or 2, got {ndim!r}")


def _reached_once(radius: int, ndim: int, ring: tuple[int, ...] | None, device: torch.device) -> torch.Tensor:
    """Which stencil entries stand for a cell of their own: all, except on a periodic axis of
    even length ``n = 2 radius``, whose ``+n/2`` entry is the ``-n/2`` cell again."""
    if ring is None:
        return torch.ones((2 * radius + 1,) * ndim, dtype=torch.bool, device=device)
    if (not isinstance(ring, (tuple, list)) or len(ring) != ndim
            or any(isinstance(n, bool) or not isinstance(n, int) or n < 1 for n in ring)):
        raise ValueError(f"`ring` must be the periodic grid's shape, {ndim} whole number(s) >= 1 "
                         f"such as {(2 * radius,) * ndim}, got {ring!r}")
    if 2 * radius > min(ring):
        # each cell beyond n/2 would be the cell at the opposite offset again, counted twice
        raise ValueError(f"a stencil of radius {radius} wraps onto itself on a ring of {min(ring)} cells "
                         f"(`ring`={tuple(ring)}): use radius <= {min(ring) // 2}")
    return reached_once(radius, tuple(ring), device)


class Kernel(ExactValues):
    """Base class of isotropic kernels.

    Subclasses implement :meth:`profile`, the kernel value at distance ``d`` (in cells)
    for a grid of the given ``spacing``. ``radius`` (cells) is the cut-off; ``None``
    lets the field that uses the kernel choose the widest one it allows. Parameters made
    with :meth:`scalar_parameter` follow dtype casts exactly while untouched (see the module doc).
    """

    radius: int | None

    def __init__(self, radius: int | None = None) -> None:
        super().__init__()
        self.radius = _check_radius(radius)

    def profile(self, d: torch.Tensor, spacing: float) -> torch.Tensor:
        raise NotImplementedError

    def scalar_parameter(self, name: str, value: float | torch.Tensor, *, device=None, dtype=None) -> nn.Parameter:
        """Register the scalar parameter ``name``, on ``device`` in ``dtype`` (default: the
        tensor's own, else the default ones), remembered exactly (see :mod:`torchfield.exact`)."""
        if isinstance(value, torch.Tensor):
            if value.numel() != 1:
                raise ValueError(f"`{name}` must be a scalar, got shape {tuple(value.shape)}")
            value = value.detach().reshape(())
            check_finite(value, name, always=True, fix=f"pass a finite `{name}`")
            device = value.device if device is None else device
            dtype = dtype or (value.dtype if torch.is_floating_point(value) else torch.get_default_dtype())
            held = self.store(name, value, parameter=True, device=device, dtype=dtype)
        else:
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise TypeError(f"`{name}` must be a float, got {type(value).__name__}")
            if not math.isfinite(value):
                raise ValueError(f"`{name}` must be finite, got {value}")
            held = self.exact_parameter(name, constant, float(value), device=device, dtype=dtype)
        _check_stored(held, name, value)
        return held

    def support(self, d: torch.Tensor, radius: int) -> torch.Tensor:
        """Cells inside the cut-off: the closed ball of ``radius`` cells."""
        return d <= radius + 1e-9

    def _reference(self) -> torch.Tensor:
        for tensor in self.parameters():
            return tensor
        for tensor in self.buffers():
            return tensor
        return torch.empty(0)

    def weight(self, ndim: int = 1, spacing: float = 1.0, radius: int | None = None, *,
               ring: tuple[int, ...] | None = None) -> torch.Tensor:
        """Sample the kernel on its stencil.

        Args:
            ndim: 1 or 2, the dimension of the field.
            spacing: cell length, converting cell offsets to physical distance.
            radius: cut-off in cells; defaults to the kernel's own ``radius``.
            ring: the grid's shape when it is periodic. On an axis of even length ``n`` a
                stencil of radius ``n / 2`` reaches the opposite cell at offsets ``-n/2`` and
                ``+n/2``, one cell; the ``+n/2`` entry is then left out, so the cell counts once
                (in a normalized kernel's sum too, as dynamic field theory's tools count it).

        Returns:
            ``w`` of shape ``(2r + 1,)`` or ``(2r + 1, 2r + 1)``, centred on offset 0.
        """
        d, inside = self.stencil(ndim, spacing, radius, ring=ring)
        return torch.where(inside, self.profile(d, spacing), d.new_zeros(()))

    def stencil(self, ndim: int = 1, spacing: float = 1.0, radius: int | None = None, *,
                ring: tuple[int, ...] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """The distances (cells) of the stencil's offsets and which lie within the cut-off,
        both ``(2r + 1,)`` or ``(2r + 1, 2r + 1)`` (see :meth:`weight`)."""
        r = self.radius if radius is None else _check_radius(radius)
        if r is None:
            raise ValueError(f"{type(self).__name__} has radius=None; pass `radius` (in cells)")
        check_positive(spacing, "spacing")  # a zero or NaN cell length scales every distance to 0 or NaN
        ref = self._reference()
        d = offsets(r, ndim, dtype=ref.dtype, device=ref.device)
        return d, self.support(d, r) & _reached_once(r, ndim, ring, d.device)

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

    def __init__(
        self, k: float, delta: float, h0: float, radius: int | None = None, *, device=None, dtype=None
    ) -> None:
        super().__init__(radius)
        check_positive(delta, "delta")
        factory = {"device": device, "dtype": dtype}
        self.scalar_parameter("k", k, **factory)
        _check_stored(self.scalar_parameter("delta", delta, **factory), "delta", delta, positive=True)
        self.scalar_parameter("h0", h0, **factory)

    def profile(self, d: torch.Tensor, spacing: float) -> torch.Tensor:
        x = d * spacing
        return self.k * torch.exp(-((x / self.delta) ** 2)) - self.h0

    def extra_repr(self) -> str:
        return f"k={shown(self.k)}, delta={shown(self.delta)}, h0={shown(self.h0)}, radius={self.radius}"


class Gaussian(Kernel):
    """``w(d) = amplitude * exp(-d^2 / (2 sigma^2))``.

    With ``normalized=True`` the Gaussian is divided by its sum over the stencil (the cells
    within the cut-off), so the weights sum to ``amplitude`` on every grid, 1D or 2D, as
    dynamic field theory's tools scale their kernels. The lateral sum then multiplies them by
    the cell measure, which is 1 at ``spacing=1``.
    """

    def __init__(self, amplitude: float, sigma: float, radius: int | None = None, *, normalized: bool = False,
                 device=None, dtype=None) -> None:
        super().__init__(radius)
        check_positive(sigma, "sigma")
        self.normalized = _check_flag(normalized, "normalized")
        self.scalar_parameter("amplitude", amplitude, device=device, dtype=dtype)
        _check_stored(self.scalar_parameter("sigma", sigma, device=device, dtype=dtype), "sigma", sigma, positive=True)

    def profile(self, d: torch.Tensor, spacing: float) -> torch.Tensor:
        x = d * spacing
        return self.amplitude * torch.exp(-0.5 * (x / self.sigma) ** 2)

    def weight(self, ndim: int = 1, spacing: float = 1.0, radius: int | None = None, *,
               ring: tuple[int, ...] | None = None) -> torch.Tensor:
        if not self.normalized:
            return super().weight(ndim, spacing, radius, ring=ring)
        d, inside = self.stencil(ndim, spacing, radius, ring=ring)
        return self.amplitude * _unit_sum(d, inside, spacing, self.sigma)

    def extra_repr(self) -> str:
        norm = ", normalized=True" if self.normalized else ""
        return f"amplitude={shown(self.amplitude)}, sigma={shown(self.sigma)}, radius={self.radius}{norm}"


class MexicanHat(Kernel):
    """Difference of Gaussians ``a_exc exp(-d^2/(2 s_exc^2)) - a_inh exp(-d^2/(2 s_inh^2))``.

    With ``normalized=True`` each Gaussian is divided by its sum over the stencil first (see
    :class:`Gaussian`), so the excitatory weights sum to ``a_exc`` and the inhibitory ones to
    ``a_inh``.
    """

    def __init__(
        self, a_exc: float, s_exc: float, a_inh: float, s_inh: float, radius: int | None = None, *,
        normalized: bool = False, device=None, dtype=None,
    ) -> None:
        super().__init__(radius)
        check_positive(s_exc, "s_exc")
        check_positive(s_inh, "s_inh")
        self.normalized = _check_flag(normalized, "normalized")
        for name, value in (("a_exc", a_exc), ("s_exc", s_exc), ("a_inh", a_inh), ("s_inh", s_inh)):
            held = self.scalar_parameter(name, value, device=device, dtype=dtype)
            _check_stored(held, name, value, positive=name.startswith("s_"))

    def profile(self, d: torch.Tensor, spacing: float) -> torch.Tensor:
        x = d * spacing
        exc = self.a_exc * torch.exp(-0.5 * (x / self.s_exc) ** 2)
        return exc - self.a_inh * torch.exp(-0.5 * (x / self.s_inh) ** 2)

    def weight(self, ndim: int = 1, spacing: float = 1.0, radius: int | None = None, *,
               ring: tuple[int, ...] | None = None) -> torch.Tensor:
        if not self.normalized:
            return super().weight(ndim, spacing, radius, ring=ring)
        d, inside = self.stencil(ndim, spacing, radius, ring=ring)
        exc = self.a_exc * _unit_sum(d, inside, spacing, self.s_exc)
        return exc - self.a_inh * _unit_sum(d, inside, spacing, self.s_inh)

    def extra_repr(self) -> str:
        norm = ", normalized=True" if self.normalized else ""
        return (
            f"a_exc={shown(self.a_exc)}, s_exc={shown(self.s_exc)}, "
            f"a_inh={shown(self.a_inh)}, s_inh={shown(self.s_inh)}, radius={self.radius}{norm}"
        )


def _unit_sum(d: torch.Tensor, inside: torch.Tensor, spacing: float, sigma: torch.Tensor) -> torch.Tensor:
    """``exp(-x^2 / (2 sigma^2))`` on the stencil, zero outside the cut-off, divided by its sum."""
    g = torch.where(inside, torch.exp(-0.5 * (d * spacing / sigma) ** 2), d.new_zeros(()))
    return g / g.sum()


def _check_flag(value: object, name: str) -> bool:
    if not isinstance(value, bool):
        raise TypeError(f"`{name}` must be True or False, got {value!r}")
    return value


class ArrayKernel(Kernel):
    """Free symmetric kernel ``w(d) = values[|d|]`` (thesis eq. 3-6).

    One parameter per distance, so ``radius = len(values) - 1`` and the parameter count
    does not grow with the field. In 2D the value for offset ``(i, j)`` is
    ``values[round(sqrt(i^2 + j^2))]``: radial bins of one cell width, cut off beyond the
    last bin. Distances are in cells whatever the spacing.

    ``values`` keeps the floating dtype and device of a tensor it is given, unless ``dtype`` or
    ``device`` say otherwise.
    """

    def __init__(self, values: torch.Tensor | list[float], *, device=None, dtype=None) -> None:
        given, natural, own_device = given_numbers(values, "values")
        if given.ndim != 1 or given.numel() == 0:
            raise ValueError(f"`values` must be a non-empty 1D array of w(0..radius), got shape {tuple(given.shape)}")
        check_finite(given, "values", always=True, fix="pass finite kernel values")
        super().__init__(given.numel() - 1)
        dtype = dtype or natural
        self.store("values", given, parameter=True, device=own_device if device is None else device, dtype=dtype)
        _check_stored(self.values, "values", values)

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

    def weight(self, ndim: int = 1, spacing: float = 1.0, radius: int | None = None, *,
               ring: tuple[int, ...] | None = None) -> torch.Tensor:
        r = self.radius if radius is None else _check_radius(radius)
        if r is None:
            raise ValueError("a sum of kernels with radius=None needs `radius` (in cells)")
        parts = []
        for part in (self.first, self.second):
            own = r if part.radius is None else min(part.radius, r)
            w = part.weight(ndim, spacing, own, ring=ring)
            pad = r - own
            parts.append(nn.functional.pad(w, (pad, pad) * ndim) if pad else w)
        return parts[0] + parts[1]


class ScaledKernel(Kernel):
    """``(c k)(d) = c k(d)`` (eq. 3-3). ``scale`` is a fixed buffer, not a parameter."""

    def __init__(self, scale: float | torch.Tensor, kernel: Kernel) -> None:
        super().__init__(kernel.radius)
        self.kernel = kernel
        ref = kernel._reference()
        given = given_numbers(scale, "scale")[0]
        if given.numel() != 1:
            raise ValueError(f"`scale` must be a single number, got a tensor of shape {tuple(given.shape)}")
        check_finite(given, "scale", always=True, fix="pass a finite scale")
        self.store("scale", given, device=ref.device, dtype=ref.dtype)
        _check_stored(self.scale, "scale", scale)

    def weight(self, ndim: int = 1, spacing: float = 1.0, radius: int | None = None, *,
               ring: tuple[int, ...] | None = None) -> torch.Tensor:
        return self.scale * self.kernel.weight(ndim, spacing, radius, ring=ring)

    def extra_repr(self) -> str:
        return f"scale={shown(self.scale)}"
