"""The lateral sum ``(w * a)_i = sum_j w(x_i - x_j) a_j`` over a 1D or 2D grid.

One functional core for both dimensions and both boundaries:

* ``boundary="zero"``: cells outside the field are silent (a finite field, as in the thesis);
* ``boundary="periodic"``: the field is a ring (1D) or a torus (2D).

Two equivalent algorithms: a direct ``conv1d`` / ``conv2d`` (cost ~ cells x stencil) and
an FFT product (cost ~ cells x log cells). :class:`Lateral` picks one from the stencil
size when ``method="auto"`` and caches the kernel's spectrum, so an RK4 step or a whole
trajectory transforms the kernel once.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .validation import check_choice

BOUNDARIES = ("zero", "periodic")
METHODS = ("auto", "direct", "fft")

# Stencil sizes (cells in the stencil) from which the FFT beats the direct convolution on
# CPU; measured with bench/field_step.py (see README, "Performance").
FFT_FROM = {1: 65, 2: 225}


class Lateral:
    """A prepared convolution operator for a fixed weight, grid shape and boundary.

    Args:
        weight: ``(2r+1,)`` or ``(2r+1, 2r+1)`` stencil, centred on offset 0.
        shape: spatial shape of the field, ``(n,)`` or ``(h, w)``.
        boundary: ``"zero"`` or ``"periodic"``.
        method: ``"direct"``, ``"fft"`` or ``"auto"``.

    Calling it on ``a`` of shape ``(B, *shape)`` returns ``(B, *shape)``.
    """

    def __init__(self, weight: torch.Tensor, shape: tuple[int, ...], boundary: str, method: str = "auto") -> None:
        check_choice(boundary, "boundary", BOUNDARIES)
        check_choice(method, "conv", METHODS)
        self.ndim = len(shape)
        self.shape = tuple(shape)
        self.boundary = boundary
        self.radius = (weight.shape[-1] - 1) // 2
        if method == "auto":
            method = "fft" if weight.numel() >= FFT_FROM[self.ndim] else "direct"
        self.method = method
        dims = tuple(range(-self.ndim, 0))
        self._dims = dims
        if method == "direct":
            # conv is a cross-correlation; flipping makes it the convolution sum_j w(i - j) a_j
            self._weight = weight.flip(dims).reshape((1, 1) + tuple(weight.shape))
        elif boundary == "zero":
            self._size = tuple(n + 2 * self.radius for n in shape)
            self._spectrum = torch.fft.rfftn(weight, s=self._size, dim=dims)
        else:
            padded = F.pad(weight, _pad_to(weight.shape, shape))
            centred = torch.roll(padded, shifts=(-self.radius,) * self.ndim, dims=dims)
            self._spectrum = torch.fft.rfftn(centred, dim=dims)

    def __call__(self, a: torch.Tensor) -> torch.Tensor:
        if self.method == "direct":
            return self._direct(a)
        return self._fft(a)

    def _direct(self, a: torch.Tensor) -> torch.Tensor:
        x = a.reshape((-1, 1) + self.shape)  # any leading dims -> (N, 1, *shape)
        conv = F.conv1d if self.ndim == 1 else F.conv2d
        r = self.radius
        if self.boundary == "zero":
            out = conv(x, self._weight, padding=r)
        else:
            out = conv(F.pad(x, (r, r) * self.ndim, mode="circular"), self._weight)
        return out.reshape(a.shape)

    def _fft(self, a: torch.Tensor) -> torch.Tensor:
        dims = self._dims
        if self.boundary == "zero":
            full = torch.fft.irfftn(torch.fft.rfftn(a, s=self._size, dim=dims) * self._spectrum, s=self._size, dim=dims)
            r = self.radius
            index = (Ellipsis,) + tuple(slice(r, r + n) for n in self.shape)
            return full[index]
        return torch.fft.irfftn(torch.fft.rfftn(a, dim=dims) * self._spectrum, s=self.shape, dim=dims)


def _pad_to(stencil: torch.Size, shape: tuple[int, ...]) -> tuple[int, ...]:
    """``F.pad`` widths (last dim first) that grow ``stencil`` to ``shape`` at the high end."""
    widths: list[int] = []
    for k, n in zip(reversed(stencil), reversed(shape)):
        widths += [0, n - k]
    return tuple(widths)


def lateral(a: torch.Tensor, weight: torch.Tensor, boundary: str = "zero", method: str = "auto") -> torch.Tensor:
    """Functional form: ``sum_j w(x_i - x_j) a_j`` for ``a`` of shape ``(B, *shape)``."""
    ndim = weight.ndim
    return Lateral(weight, tuple(a.shape[-ndim:]), boundary, method)(a)
