"""The lateral sum ``(w * a)_i = sum_j w(x_i - x_j) a_j`` over a 1D or 2D grid.

One functional core for both dimensions and both boundaries:

* ``boundary="zero"``: cells outside the field are silent (a finite field, as in the thesis);
* ``boundary="periodic"``: the field is a ring (1D) or a torus (2D).

Three equivalent algorithms, all built from the same convolution weight:

* ``"direct"``: ``conv1d`` / ``conv2d`` (depthwise over the batch), cost ~ B n K^d;
* ``"fft"``: a product of spectra, cost ~ B L log L with L the padded grid;
* ``"matrix"``: the dense Toeplitz (or circulant) matrix of the weight, one GEMM, cost ~ B n^2.
  On CPU it is the fastest for the small fields of the thesis (21 cells, 17 x 17).
* ``"sparse"``: the same matrix, summed over the input's nonzero cells only (a compressed-row
  product), cost ~ B k n for k active cells a sample. A Heaviside field with a small bump
  (10 of the walker's 289 cells) is the case it is for. The result equals ``"matrix"`` up to
  the order of the additions. Under autograd it has its own backward (:class:`ActiveSum`):
  ``dL/da = g M^T`` (dense, and only where ``a`` needs it) and ``dL/dM = a^T g``, summed over
  the active cells only. Where a ``torch.func`` transform traces it, and below
  ``SPARSE_MIN_ROWS`` samples (``SPARSE_MIN_ROWS_RECORDED`` under autograd), where building the
  compressed rows costs more than the GEMM saves, it runs as ``"matrix"``. Traced by
  ``torch.compile`` or ``torch.export``, it gathers up to :func:`active_capacity` active cells
  a sample with fixed shapes; the few samples with more take the dense product one by one (all
  of them, where more than :func:`crowded_slots` do).

:class:`Lateral` prepares the operator once (so an RK4 step or a whole trajectory builds the
kernel once) and, with ``method="auto"``, picks the cheapest algorithm for the batch size it
is called with from the cost model of :mod:`torchfield.conv_choice` (``python -m bench --only lateral_cost``
checks it). The model is evaluated when the operator (or the field that owns it)
is built, never inside a traced call, and nothing is cached outside the operator.
"""

from __future__ import annotations

import math
import warnings

import torch
import torch.nn.functional as F

from .conv_choice import COST, MATRIX_MAX_CELLS, Plan, auto_plan, cost, fast_length, fft_size, planned
from .validation import check_choice, in_transform

__all__ = ["ACTIVE_CAPACITY", "BOUNDARIES", "COST", "CROWDED_LEAST", "CROWDED_SHARE", "MATRIX_MAX_CELLS", "METHODS",
           "SMALL_BATCH_CAPACITY", "SPARSE_MIN_ROWS", "SPARSE_MIN_ROWS_RECORDED", "ActiveSum", "Lateral",
           "active_capacity", "crowded_slots", "dense_operator", "fast_length", "lateral"]

BOUNDARIES = ("zero", "periodic")
METHODS = ("auto", "direct", "fft", "matrix", "sparse")
SPARSE_MIN_ROWS = 32  # measured on the walker's 17 x 17 field: sparse loses at batch 16, wins from 64
# with a backward too (the dense g M^T stays): even at 64, 1.3x faster at 128, 1.5x at 400 (3.5% active)
SPARSE_MIN_ROWS_RECORDED = 96
# active cells a sample sums by gathered rows in traced code (a bump of the SMNF's: 6 to 13; one
# in transit at a heel strike has more, up to about 25): 32 up to CROWDED_LEAST samples, where a
# crowded sample's dense product is the batch's; above, 16, the rare crowded samples mended
ACTIVE_CAPACITY = 16
SMALL_BATCH_CAPACITY = 32
CROWDED_SHARE = 16  # samples past the capacity that take the dense product one by one: one in this many
CROWDED_LEAST = 4  # ... or at least this many


class Lateral:
    """A prepared lateral-sum operator for a fixed weight, grid shape and boundary.

    Args:
        weight: ``(2r+1,)`` or ``(2r+1, 2r+1)`` stencil, centred on offset 0.
        shape: spatial shape of the field, ``(n,)`` or ``(h, w)``.
        boundary: ``"zero"`` or ``"periodic"``.
        method: ``"direct"``, ``"fft"``, ``"matrix"``, ``"sparse"`` or ``"auto"`` (which never picks
            ``"sparse"``: the cost model cannot see how many cells will be active).
        plan: for ``"auto"``, the batch plan of :func:`~torchfield.conv_choice.auto_plan` for
            this grid, radius and boundary, when the caller has it already (a field computes
            it once at construction); otherwise it is computed here.

    Calling it on ``a`` of shape ``(*batch, *shape)`` returns the same shape. Gradients flow
    to ``a`` and to ``weight`` through every algorithm.
    """

    def __init__(
        self, weight: torch.Tensor, shape: tuple[int, ...], boundary: str, method: str = "auto",
        plan: Plan | None = None,
    ) -> None:
        check_choice(boundary, "boundary", BOUNDARIES)
        check_choice(method, "method", METHODS)
        if weight.ndim != len(shape) or len(set(weight.shape)) != 1 or weight.shape[0] % 2 == 0:
            raise ValueError(
                f"`weight` must be a square stencil of odd side 2r + 1 with one axis per grid axis {tuple(shape)}, "
                f"got shape {tuple(weight.shape)}"
            )
        r = (weight.shape[0] - 1) // 2
        if boundary == "periodic" and 2 * r > min(shape):
            raise ValueError(f"a stencil of radius {r} wraps onto itself on a ring of {min(shape)} cells: "
                             f"use radius <= {min(shape) // 2}")
        if boundary == "periodic":
            weight = _opposite_once(weight, shape)
        if boundary == "zero" and r > max(shape) - 1:
            raise ValueError(f"a stencil of radius {r} is wider than the field {tuple(shape)}: "
                             f"use radius <= {max(shape) - 1}")
        self.weight = weight
        self.ndim = len(shape)
        self.shape = tuple(shape)
        self.cells = math.prod(shape)
        self.boundary = boundary
        self.radius = r
        self.requested = method
        if method != "auto":
            self.plan = None
        else:
            self.plan = auto_plan(self.shape, r, boundary) if plan is None else plan
        self._dims = tuple(range(-self.ndim, 0))
        self._cache: dict = {}

    @property
    def method(self) -> str:
        """The algorithm used for a batch of 1 (``auto`` may pick another for larger batches)."""
        return self.choose(1)

    def choose(self, batch: int) -> str:
        """The algorithm for ``batch`` samples: the requested one, or the plan's for ``auto``."""
        return self.requested if self.plan is None else planned(self.plan, batch)

    def cost(self, method: str, batch: int) -> float:
        """Estimated microseconds of one call on ``batch`` samples (the ``auto`` cost model)."""
        return cost(method, self.shape, self.radius, self.boundary, batch)

    def __call__(self, a: torch.Tensor, add: torch.Tensor | None = None) -> torch.Tensor:
        """``add + sum_j w(x_i - x_j) a_j``; ``add`` (broadcastable to ``a``) is fused into the
        GEMM of the matrix path."""
        batch = a.numel() // self.cells if self.cells else 0
        method = self.choose(batch)
        if method == "matrix":
            return self._matrix_apply(a, add)
        if method == "sparse":
            return self._sparse_apply(a, add)
        out = self._fft(a) if method == "fft" else self._direct(a)
        return out if add is None else out + add

    # -- dense matrix ----------------------------------------------------------------
    def _matrix(self) -> torch.Tensor:
        if "matrix" not in self._cache:
            self._cache["matrix"] = dense_operator(self.weight, self.shape, self.boundary)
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

    def _sparse_apply(self, a: torch.Tensor, add: torch.Tensor | None = None) -> torch.Tensor:
        matrix = self._matrix()
        recorded = torch.is_grad_enabled() and (a.requires_grad or matrix.requires_grad)
        rows = a.numel() // self.cells if self.cells else 0
        if torch.compiler.is_compiling() and not recorded and a.layout == torch.strided:
            return self._active_apply(a, add)
        least = SPARSE_MIN_ROWS_RECORDED if recorded else SPARSE_MIN_ROWS
        if rows < least or in_transform(a, matrix) or a.layout != torch.strided or torch.compiler.is_compiling():
            return self._matrix_apply(a, add)
        flat = a.reshape(rows, self.cells)
        out = (ActiveSum.apply(flat, matrix) if recorded else compressed(flat) @ matrix).reshape(a.shape)
        return out if add is None else out + add

    def _active_apply(self, a: torch.Tensor, add: torch.Tensor | None = None) -> torch.Tensor:
        """The sum over each sample's nonzero cells, in traced code, with fixed shapes: up to
        :func:`active_capacity` of them per sample are gathered (by a running count) and their
        rows of the operator summed. The samples with more (up to :func:`crowded_slots` of them)
        take the dense product on their own, gathered into slots; a batch with more crowded
        samples than that takes it for all."""
        matrix = self._matrix()
        cells = self.cells
        flat = a.reshape(-1, cells)
        rows = flat.shape[0]
        capacity = min(active_capacity(rows), cells)
        active = flat != 0
        crowded = active.sum(dim=1) > capacity
        slots = crowded_slots(rows)
        sparse = _gathered_sum(flat, active, matrix, capacity)  # the crowded rows' sums are cut: replaced

        index = _first_rows(crowded, slots)  # outside the branch: a scatter inside one did not export

        def mend(flat, index, out, matrix):  # the crowded rows, densely, written over their cut sums
            return out.index_copy(0, index, flat.index_select(0, index) @ matrix)

        def dense(flat, index, out, matrix):
            return flat @ matrix

        def keep(flat, index, out, matrix):
            return out.clone()

        # two conds one after the other (one inside another's branch did not export)
        out = torch.cond(crowded.any(), mend, keep, (flat, index, sparse, matrix))
        if slots < rows:  # more crowded rows than slots: all of them densely
            out = torch.cond(crowded.sum() > slots, dense, keep, (flat, index, out, matrix))
        out = out.reshape(a.shape)
        return out if add is None else out + add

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
        return fft_size(self.shape, self.radius, self.boundary)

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


def compressed(flat: torch.Tensor) -> torch.Tensor:
    """``flat`` ``(rows, cells)`` as compressed sparse rows of its nonzero entries (NaN counts as
    nonzero, so it reaches the product)."""
    rows, cells = flat.shape
    active = flat != 0
    crow = torch.zeros(rows + 1, dtype=torch.int64, device=flat.device)
    torch.cumsum(active.sum(1), 0, out=crow[1:])
    where = active.reshape(-1).nonzero().squeeze(1)
    with warnings.catch_warnings():  # torch calls its CSR support beta at every construction
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(crow, where % cells, flat.reshape(-1)[where], (rows, cells))


def active_capacity(rows: int) -> int:
    """Active cells a sample of a batch of ``rows`` sums by gathered rows in traced code."""
    return SMALL_BATCH_CAPACITY if rows <= CROWDED_LEAST else ACTIVE_CAPACITY


def crowded_slots(rows: int) -> int:
    """Samples of a batch of ``rows`` that the traced active-cell sum takes densely one by one
    when they have more than :func:`active_capacity` active cells: one in ``CROWDED_SHARE``, at least
    ``CROWDED_LEAST`` (all of a smaller batch)."""
    return min(rows, max(CROWDED_LEAST, rows // CROWDED_SHARE))


def _gathered_sum(flat: torch.Tensor, active: torch.Tensor, matrix: torch.Tensor, capacity: int) -> torch.Tensor:
    """``sum_k flat[b, j_k] M[j_k]`` over the first ``capacity`` active cells ``j_k`` of each row
    ``b`` (fixed shapes: unused slots weigh 0). ``(rows, cells)``."""
    rows, cells = flat.shape
    slot = torch.cumsum(active.to(torch.int64), dim=1) - 1  # each active cell's place in its row
    slot = torch.where(active & (slot < capacity), slot, capacity)  # the others go to a spare slot, dropped
    index = torch.zeros(rows, capacity + 1, dtype=torch.int64, device=flat.device)
    cell = torch.arange(cells, device=flat.device).expand_as(slot)
    index = index.scatter(1, slot, cell)[:, :capacity]
    weight = torch.zeros(rows, capacity + 1, dtype=flat.dtype, device=flat.device)
    weight = weight.scatter(1, slot, flat)[:, :capacity]  # 0 for the unused slots
    out = weight[:, 0, None] * matrix[index[:, 0]]  # one gathered row at a time: contiguous, vectorized
    for k in range(1, capacity):
        out = out + weight[:, k, None] * matrix[index[:, k]]
    return out


DIRECT_COUNT = 64  # masks up to this long are counted by comparisons, longer ones by a scan


def _running_count(mask: torch.Tensor) -> torch.Tensor:
    """``count[i] = sum_{j <= i} mask[j]`` of a 1-d ``mask``, ``int64``. In traced code a scan is
    a library call of its own at every use, so a short mask is counted by one fused reduction
    over the pairs ``j <= i`` instead."""
    n = mask.shape[0]
    if n > DIRECT_COUNT:
        return torch.cumsum(mask.to(torch.int64), dim=0)
    j = torch.arange(n, device=mask.device)
    return (mask[None, :] & (j[None, :] <= j[:, None])).sum(dim=1)


def _first_rows(mask: torch.Tensor, slots: int) -> torch.Tensor:
    """The first ``slots`` rows where ``mask`` holds, in order, ``(slots,)``; a free slot repeats
    the first of them (row 0 where there is none), so that writing a result for each slot
    writes each row's own. Fixed shapes."""
    rows = mask.shape[0]
    place = _running_count(mask) - 1
    place = torch.where(mask & (place < slots), place, slots)
    index = torch.zeros(slots + 1, dtype=torch.int64, device=mask.device)
    index = index.scatter(0, place, torch.arange(rows, device=mask.device))[:slots]
    used = torch.arange(slots, device=mask.device) < mask.sum()
    return torch.where(used, index, index[:1])


class ActiveSum(torch.autograd.Function):
    r"""``a M`` for ``a`` ``(rows, cells)`` with few nonzero cells a row, with a backward of its own.

    Forward: the compressed-row product, ``B k n`` for ``k`` active cells a row. Backward,
    for an upstream gradient ``g`` ``(rows, cells)``:

    .. math::
        \frac{\partial L}{\partial a} = g M^\top, \qquad
        \frac{\partial L}{\partial M_{j\cdot}} = \sum_{b:\,a_{bj} \ne 0} a_{bj}\, g_{b\cdot},

    the first a dense product (only where ``a`` needs a gradient: a surrogate-gradient firing
    passes one to every cell), the second over the active cells only. The value and both
    gradients equal the dense product's, up to the order of the additions. Under a backward
    that records its own graph (``create_graph=True``) the second is taken densely, so that it
    stays differentiable in every entry of ``a``.
    """

    @staticmethod
    def forward(ctx, flat: torch.Tensor, matrix: torch.Tensor) -> torch.Tensor:
        rows = compressed(flat)
        ctx.save_for_backward(flat, matrix)
        ctx.save_for_forward(matrix)
        ctx.rows = rows  # built here, never written: its transpose serves the backward
        return rows @ matrix

    @staticmethod
    def jvp(ctx, tangent_flat: torch.Tensor | None, tangent_matrix: torch.Tensor | None) -> torch.Tensor:
        """Forward mode: ``da M + a dM``, the second over the active cells."""
        (matrix,) = ctx.saved_tensors
        out = 0
        if tangent_flat is not None:
            out = out + tangent_flat @ matrix
        if tangent_matrix is not None:
            out = out + ctx.rows @ tangent_matrix
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        flat, matrix = ctx.saved_tensors
        grad_flat = grad_matrix = None
        if ctx.needs_input_grad[0]:
            grad_flat = grad @ matrix.mT
        if ctx.needs_input_grad[1]:
            if torch.is_grad_enabled():  # a graph of the backward: dense, differentiable in all of a
                grad_matrix = flat.mT @ grad
            else:  # row j of M: a's column j (its few active samples) against their gradients
                grad_matrix = ctx.rows.t() @ grad
        return grad_flat, grad_matrix


def reached_once(radius: int, shape: tuple[int, ...], device: torch.device | None = None) -> torch.Tensor:
    """Which entries of a ``(2r + 1,) * ndim`` stencil stand for a cell of their own on a ring of
    ``shape``: all, except on an axis of even length ``n = 2r``, where offsets ``+n/2`` and
    ``-n/2`` are one cell, the opposite one; its ``+n/2`` entry (the last) is then left out, so
    the cell counts once. Boolean, ``(2r + 1,) * ndim``."""
    keep = torch.ones((2 * radius + 1,) * len(shape), dtype=torch.bool, device=device)
    for axis, n in enumerate(shape):
        if 2 * radius == n:
            keep.select(axis, 2 * radius).fill_(False)
    return keep


def _opposite_once(weight: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    """``weight`` with the entries :func:`reached_once` leaves out zeroed (an isotropic kernel
    has the same weight at ``+n/2`` and ``-n/2``, so the sum is the same whichever is kept)."""
    r = (weight.shape[0] - 1) // 2
    if 2 * r not in shape:
        return weight
    return weight * reached_once(r, shape, weight.device).to(weight.dtype)


def dense_operator(weight: torch.Tensor, shape: tuple[int, ...], boundary: str) -> torch.Tensor:
    """The dense operator ``M[j, i] = w(x_i - x_j)``, ``(cells, cells)``, so that ``a @ M`` is the lateral sum.

    Per axis, ``diagonals[m]`` holds the weight at offset ``m - (n - 1)``, for every offset a
    pair of cells can have: the stencil padded with zeros, or on a ring the circulant column
    repeated. Windows of ``n`` consecutive diagonals (``unfold``) are the matrix rows in
    reverse order. Built from tensor operations only, so it traces, exports and runs on the
    meta device, and the gradient reaches every stencil entry.
    """
    ndim, r = len(shape), (weight.shape[0] - 1) // 2
    if boundary == "zero":
        widths: list[int] = []
        for n in reversed(shape):
            widths += [n - 1 - r, n - 1 - r]  # negative: a stencil wider than this axis is cut
        diagonals = F.pad(weight, widths)
    else:
        # column[k] = w at offset k (mod n): the stencil padded to the ring and rolled to offset 0
        dims = tuple(range(ndim))
        column = torch.roll(F.pad(weight, _pad_to(weight.shape, shape)), shifts=(-r,) * ndim, dims=dims)
        diagonals = column.repeat((2,) * ndim)[tuple(slice(1, 2 * n) for n in shape)]
    windows = diagonals
    for axis, n in enumerate(shape):
        windows = windows.unfold(axis, n, 1)  # windows[s..., t...] = diagonals[s + t]
    cells = math.prod(shape)
    return windows.flip(tuple(range(ndim))).reshape(cells, cells)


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
