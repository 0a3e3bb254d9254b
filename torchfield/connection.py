"""A connection between two fields of the same grid, through a kernel (thesis eq. 2-1)."""

from __future__ import annotations

import torch
from torch import nn

from .activations import Identity
from .field import check_spacing
from .kernels import Kernel
from .lattice import Lattice, given_activation
from .validation import check_finite, check_tensor


class Connection(Lattice):
    r"""Input to a target field from a source layer: ``s_i = sum_j w(x_i - x_j) f(a_j) Delta``.

    In Amari's multi-layer model (eq. 2-1) layer ``i`` receives ``sum_j w_ij * f_j(u_j)``.
    A connection is one such term; the target's stimulus is the sum of its incoming
    connections, so a layered controller is a composition of fields and connections.

    Args:
        shape: grid shape shared by source and target (``n`` or ``(h, w)``).
        kernel: the connection kernel ``w``.
        activation: ``f`` applied to the source before the sum, an ``nn.Module`` (or a
            callable ``u -> f(u)``). The default
            :class:`~torchfield.activations.Identity` passes a static input layer (a buffer of
            coded values) through; pass the source field's activation for a dynamic one.
        boundary: as for :class:`~torchfield.NeuralField`.
        spacing: as for :class:`~torchfield.NeuralField`.
        conv: as for :class:`~torchfield.NeuralField`.
        device: the kernel and the activation are moved there (``.to``), exactly for values
            given as Python numbers (see :mod:`torchfield.exact`).
        dtype: likewise.

    Shape: source ``(B, *shape)`` -> stimulus ``(B, *shape)``.
    """

    def __init__(
        self,
        shape: int | tuple[int, int],
        kernel: Kernel,
        *,
        activation: nn.Module | None = None,
        boundary: str = "zero",
        spacing: float = 1.0,
        conv: str = "auto",
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__(shape, kernel, boundary=boundary, spacing=spacing, conv=conv, device=device, dtype=dtype)
        ref = self.kernel._reference()
        check_spacing(self.spacing, self.ndim, ref.dtype if ref.is_floating_point() else torch.get_default_dtype())
        self.activation = given_activation(activation, device, dtype, default=Identity)

    def forward(self, source: torch.Tensor) -> torch.Tensor:
        ref = self.kernel._reference()
        if ref.numel():
            check_tensor(source, "source", ref)
        if tuple(source.shape[-self.ndim :]) != self.shape:
            raise ValueError(f"`source` must end in the grid shape {self.shape}, got {tuple(source.shape)}")
        # NaN or inf activity would smear over the kernel's reach (skipped where values cannot be
        # read and under no_validation, where it propagates)
        check_finite(source, "source", fix="the source layer diverged or was coded from a non-finite value")
        return self.memoized("lateral", self.lateral_operator)(self.activation(source))
