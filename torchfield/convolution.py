"""The lateral sum ``(w * a)_i = sum_j w(x_i - x_j) a_j`` over a 1D or 2D grid.

One functional core for both dimensions and both boundaries:

* ``boundary="zero"``: cells outside the field are silent (a finite field, as in the thesis);
* ``boundary="periodic"``: the field is a ring (1D) or a torus (2D).

Three equivalent algorithms, all built from the same convolution weight:

* ``"direct"``: ``conv1d`` / ``conv2d`` (depthwise over the batch), cost ~ B n K^d;
* ``"fft"``: a product of spectra, cost ~ B L log L with L the padded grid;
* ``"matrix"``: the dense Toeplitz (or circulant) matrix of the weight, one GEMM, cost ~ B n^2.
  On CPU it is the fastest for the small fields of the thesis (21 cells, 17 x 17).

:class:`Lateral` prepares the operator once (so an RK4 step or a whole trajectory builds the
kernel once) and, with ``method="auto"``, picks the cheapest algorithm for the batch size it
is called with from a cost model calibrated by ``bench/field_step.py``.
"""

from __future__ import annotations

import functools
import math

import torch
import torch.nn.functional as F

from .validation import check_choice

BOUNDARIES = ("zero", "periodic")
METHODS = ("auto", "direct", "fft", "matrix")

# Cost model of ``method="auto"``, in microseconds, fitted on a 2-core AVX-512 CPU with
# bench/lateral_cost.py: ``overhead + per_unit * work`` where work is
#   matrix: n^2 (B + 12)       (a GEMM, plus streaming the matrix once at small batches)
#   direct: B n K^d            (multiply-adds; 2D stencils of K <= 9 run a much faster kernel)
#   fft:    B L log2 L         (L: cells of the padded grid)
COST = {
    "matrix": (6.9e-6, 5.5),
    "direct": (2.4e-4, 11.5),
    "direct2d_small": (2.2e-5, 30.0),
    "direct2d": (3.0e-4, 30.0),
    "fft": (1.1e-4, 40.0),
    "fft2d": (3.4e-4, 40.0),
}
MATRIX_MAX_CELLS = 2048  # the dense matrix stays under 16 MB in float32


def fast_length(n: int) -> int:
    """The smallest 5-smooth integer >= n (a fast FFT size)."""
    while True:
        m = n
        for p in (2, 3, 5):
            while m % p == 0:
                m //= p
        if m == 1:
            return n
        n += 1


class Lateral:
    """A prepared lateral-sum operator for a fixed weight, grid shape and boundary.

    Args:
        weight: ``(2r+1,)`` or ``(2r+1, 2r+1)`` stencil, centred on offset 0.
        shape: spatial shape of the field, ``(n,)`` or ``(h, w)``.
        boundary: ``"zero"`` or ``"periodic"``.
        method: ``"direct"``, ``"fft"``, ``"matrix"`` or ``"auto"``.

    Calling it on ``a`` of shape ``(*batch, *shape)`` returns the same shape. Gradients flow
    to ``a`` and to ``weight`` through every algorithm.
    """

    def __init__(self, weight: torch.Tensor, shape: tuple[int, ...], boundary: str, method: str = "auto") -> None:
        check_choice(boundary, "boundary", BOUNDARIES)
        check_choice(method, "method", METHODS)
        if weight.ndim != len(shape) or len(set(weight.shape)) != 1 or weight.shape[0] % 2 == 0:
            raise ValueError(
                f"`weight` must be a square stencil of odd side 2r + 1 with one axis per grid axis {tuple(shape)}, "
                f"got shape {tuple(weight.shape)}"
            )
        r = (weight.shape[0] - 1) // 2
        if boundary == "periodic" and 2 * r + 1 > min(shape):
            raise ValueError(f"a stencil of radius {r} wraps onto itself on a ring of {min(shape)} cells: "
                             f"use radius <= {(min(shape) - 1) // 2}")
        if boundary == "zero" and r > max(shape) - 1:
            raise ValueError(f"a stencil of radius {r} is wider than the field {tuple(shape)}: "
                             f"use radius <= {max(shape) - 1}")
        self.weight = weight
        self.ndim = len(shape)
        self.shape = tuple(shape)
        self.cells = math.prod(shape)
        self.boundary = boundary
        self.radius = (weight.shape[-1] - 1) // 2
        self.requested = method
        self._dims = tuple(range(-self.ndim, 0))
        self._cache: dict = {}

    @property
    def method(self) -> str:
        """The algorithm used for a batch of 1 (``auto`` may pick another for larger batches)."""
        return self.choose(1)

    def choose(self, batch: int) -> str:
        if self.requested != "auto":
            return self.requested
        key = ("choice", batch)
        if key not in self._cache:
            methods = ("direct", "fft") if self.cells > MATRIX_MAX_CELLS else ("matrix", "direct", "fft")
            self._cache[key] = min(methods, key=lambda m: self.cost(m, batch))
        return self._cache[key]

    def cost(self, method: str, batch: int) -> float:
        """Estimated microseconds of one call on ``batch`` samples (the ``auto`` cost model)."""
        k = 2 * self.radius + 1
        if method == "matrix":
            key, work = "matrix", self.cells**2 * (batch + 12)
        elif method == "direct":
            key = "direct" if self.ndim == 1 else "direct2d_small" if k <= 9 else "direct2d"
            work = batch * self.cells * k**self.ndim
        else:
            padded = math.prod(self._fft_size())
            key = "fft" if self.ndim == 1 else "fft2d"
            work = batch * padded * math.log2(max(padded, 2))
        per, overhead = COST[key]
        return overhead + per * work

    def __call__(self, a: torch.Tensor, add: torch.Tensor | None = None) -> torch.Tensor:
        """``add + sum_j w(x_i - x_j) a_j``; ``add`` (broadcastable to ``a``) is fused into the
        GEMM of the matrix path."""
        batch = a.numel() // self.cells if self.cells else 0
        method = self.choose(batch)
        if method == "matrix":
            return self._matrix_apply(a, add)
        out = self._fft(a) if method == "fft" else self._direct(a)
        return out if add is None else out + add

    # -- dense matrix ----------------------------------------------------------------
    def _matrix(self) -> torch.Tensor:
        if "matrix" not in self._cache:
            w = self.weight
            index, mask = _toeplitz_index(self.shape, self.radius, self.boundary, w.device)
            zero = torch.zeros((), dtype=w.dtype, device=w.device)
            gathered = w[index] if self.ndim == 1 else w[index[0], index[1]]
            self._cache["matrix"] = torch.where(mask, gathered, zero)
        return self._cache["matrix"]

    def _matrix_apply(self, a: torch.Tensor, add: torch.Tensor | None = None) -> torch.Tensor:
        flat = a.reshape(-1, self.cells)
        if add is None:
            return (flat @ self._matrix()).reshape(a.shape)
        if add.ndim == 0 or tuple(add.shape) == self.shape:
            bias = add.reshape(-1) if add.ndim else add
        elif add.shape == a.shape:
            bias = add.reshape(-1, self.cells)
        else:
            return (flat @ self._matrix()).reshape(a.shape) + add
        return torch.addmm(bias, flat, self._matrix()).reshape(a.shape)

    # -- direct convolution ------------------------------------------------------------
    def _direct(self, a: torch.Tensor) -> torch.Tensor:
        # depthwise layout (1, N, *shape) with one filter per sample: several times faster on
        # CPU than N single-channel images (N, 1, *shape)
        n = a.numel() // self.cells
        key = ("direct", n)
        if key not in self._cache:
            flipped = self.weight.flip(self._dims)  # conv is a cross-correlation
            self._cache[key] = flipped.expand((n, 1) + tuple(flipped.shape)).contiguous()
        x = a.reshape((1, n) + self.shape)
        r = self.radius
        conv = F.conv1d if self.ndim == 1 else F.conv2d
        if self.boundary == "zero":
            out = conv(x, self._cache[key], padding=r, groups=n)
        else:
            out = conv(F.pad(x, (r, r) * self.ndim, mode="circular"), self._cache[key], groups=n)
        return out.reshape(a.shape)

    # -- FFT ------------------------------------------------------------------------
    def _fft_size(self) -> tuple[int, ...]:
        if self.boundary == "periodic":
            return self.shape
        # a circular convolution of length >= n + r has no wrap-around into the n outputs
        return tuple(fast_length(n + self.radius) for n in self.shape)

    def _spectrum(self) -> torch.Tensor:
        if "fft" not in self._cache:
            size = self._fft_size()
            padded = F.pad(self.weight, _pad_to(self.weight.shape, size))
            centred = torch.roll(padded, shifts=(-self.radius,) * self.ndim, dims=self._dims)
            self._cache["fft"] = torch.fft.rfftn(centred, dim=self._dims)
        return self._cache["fft"]

    def _fft(self, a: torch.Tensor) -> torch.Tensor:
        size, dims = self._fft_size(), self._dims
        spectrum = torch.fft.rfftn(a, s=size, dim=dims) * self._spectrum()
        out = torch.fft.irfftn(spectrum, s=size, dim=dims)
        if size == self.shape:
            return out
        return out[(Ellipsis,) + tuple(slice(0, n) for n in self.shape)]


@functools.lru_cache(maxsize=64)
def _toeplitz_index(shape: tuple[int, ...], r: int, boundary: str, device: torch.device):
    """Stencil indices and mask of the dense operator ``M[j, i] = w(x_i - x_j)``, ``(cells, cells)``.

    Per axis the offset ``i - j`` (wrapped on a ring) indexes the stencil; outside the
    stencil the mask is False. Cached: it depends on the grid only, not on the weight.
    """
    index, inside = [], []
    for n in shape:
        i = torch.arange(n, device=device)
        d = i[None, :] - i[:, None]
        if boundary == "periodic":
            d = (d + n // 2) % n - n // 2
        inside.append(d.abs() <= r)
        index.append((d + r).clamp(0, 2 * r))
    if len(shape) == 1:
        return index[0], inside[0]
    cells = shape[0] * shape[1]
    (i0, i1), (m0, m1) = index, inside
    rows = i0[:, None, :, None].expand(shape[0], shape[1], shape[0], shape[1]).reshape(cells, cells)
    cols = i1[None, :, None, :].expand(shape[0], shape[1], shape[0], shape[1]).reshape(cells, cells)
    mask = (m0[:, None, :, None] & m1[None, :, None, :]).reshape(cells, cells)
    return (rows, cols), mask


def _pad_to(stencil: torch.Size, shape: tuple[int, ...]) -> tuple[int, ...]:
    """``F.pad`` widths (last dim first) that grow ``stencil`` to ``shape`` at the high end."""
    widths: list[int] = []
    for k, n in zip(reversed(stencil), reversed(shape)):
        widths += [0, n - k]
    return tuple(widths)


def lateral(a: torch.Tensor, weight: torch.Tensor, boundary: str = "zero", method: str = "auto") -> torch.Tensor:
    """Functional form: ``sum_j w(x_i - x_j) a_j`` for ``a`` of shape ``(*batch, *shape)``."""
    ndim = weight.ndim
    return Lateral(weight, tuple(a.shape[-ndim:]), boundary, method)(a)
