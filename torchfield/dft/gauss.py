"""Gaussians on cosivina's grids, and the truncated convolutions of its kernel elements.

A field of ``n`` cells has positions ``1..n``. A kernel of width ``sigma`` is cut off at
``r = ceil(cutoff * sigma)`` cells; on a ring the reach is capped at ``floor((n - 1) / 2)``
to one side and ``ceil((n - 1) / 2)`` to the other (so no cell is counted twice), on a finite
field at ``n - 1``. A normalised Gaussian sums to 1 over the cells it covers. The lateral
sum of a kernel ``w`` over offsets ``d = -left..right`` is

    c_i = sum_d w(d) u_(i + d),

with ``u`` wrapped on a ring and zero past a finite field's edge.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def reach(sigma: float, cutoff: float, n: int, circular: bool) -> tuple[int, int]:
    """``(left, right)``: the cells a kernel of width ``sigma`` reaches on each side."""
    r = math.ceil(sigma * cutoff)
    if circular:
        half = (n - 1) / 2
        return int(min(r, math.floor(half))), int(min(r, math.ceil(half)))
    r = int(min(r, n - 1))
    return r, r


def gauss(x: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor, normalized: bool) -> torch.Tensor:
    """``exp(-(x - mu)^2 / (2 sigma^2))`` over the last axis of ``x``, for each row of ``mu``
    and ``sigma`` ``(B, 1)``; a width of 0 is a unit impulse at ``mu``. ``normalized``: each
    row divided by its sum (a row of zeros is left as it is)."""
    safe = torch.where(sigma == 0, torch.ones_like(sigma), sigma)
    g = torch.where(sigma == 0, (x == mu).to(x.dtype), torch.exp(-0.5 * ((x - mu) / safe) ** 2))
    if normalized:
        total = g.sum(dim=-1, keepdim=True)
        g = g / torch.where(total == 0, torch.ones_like(total), total)
    return g


def ring_gauss(n: int, mu: torch.Tensor, sigma: torch.Tensor, normalized: bool, circular: bool) -> torch.Tensor:
    """``(B, n)``: a Gaussian over positions ``1..n`` centred at ``mu`` ``(B, 1)``, the distance
    taken round the ring of ``n`` cells where ``circular``."""
    x = torch.arange(1, n + 1, dtype=mu.dtype, device=mu.device)
    if not circular:
        return gauss(x, mu, sigma, normalized)
    d = torch.remainder(x - mu + n / 2, n) - n / 2
    return gauss(d, torch.zeros_like(mu), sigma, normalized)


def kernel_weights(sigma: torch.Tensor, amplitude: torch.Tensor, left: int, right: int,
                   normalized: bool) -> torch.Tensor:
    """``(B, left + right + 1)``: ``amplitude * g(d)`` for offsets ``d = -left..right``."""
    d = torch.arange(-left, right + 1, dtype=sigma.dtype, device=sigma.device)
    return amplitude * gauss(d, torch.zeros_like(sigma), sigma, normalized)


def lateral(u: torch.Tensor, weights: torch.Tensor, left: int, right: int, circular: bool, dim: int) -> torch.Tensor:
    """``c_i = sum_d w(d) u_(i + d)`` along axis ``dim`` (-1 or -2) of ``u`` ``(B, rows, cols)``,
    ``weights`` ``(B or 1, left + right + 1)`` one kernel per batch row."""
    if dim == -2:
        return lateral(u.transpose(-1, -2), weights, left, right, circular, -1).transpose(-1, -2)
    if left == 0 and right == 0:
        return u * weights[:, :1, None]
    n = u.shape[-1]
    if circular:  # the reach is below n on a ring (see :func:`reach`)
        padded = torch.cat([u[..., n - left:], u, u[..., :right]], dim=-1)
    else:
        padded = F.pad(u, (left, right))
    windows = padded.unfold(-1, left + right + 1, 1)  # (B, rows, cols, taps)
    return torch.einsum("brck,bk->brc", windows, weights.expand(u.shape[0], -1))
