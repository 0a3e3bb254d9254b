"""Gaussians on cosivina's grids, and the truncated convolutions of its kernel elements.

A field of ``n`` cells has positions ``1..n``. A kernel of width ``sigma`` is cut off at
``r = ceil(cutoff * sigma)`` cells; on a ring the reach is capped at ``floor((n - 1) / 2)``
to one side and ``ceil((n - 1) / 2)`` to the other (so no cell is counted twice), on a finite
field at ``n - 1``. A normalised Gaussian sums to 1 over the cells it covers. In a batch of
variants each row keeps its own reach (zeros beyond it), so a batched run equals separate ones. The lateral
sum of a kernel ``w`` over offsets ``d = -left..right`` is

    c_i = sum_d w(d) u_(i + d),

with ``u`` wrapped on a ring and zero past a finite field's edge.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def reach(width: torch.Tensor, cutoff: torch.Tensor, n: int, circular: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """``(left, right)``, each ``(B, 1)`` whole numbers: the cells a kernel of ``width`` ``(B, 1)``
    reaches on each side (a width of 0, a kernel whose amplitude is 0, reaches none)."""
    r = torch.ceil(width.detach() * cutoff.detach().reshape(-1, 1))
    if circular:
        return r.clamp(max=(n - 1) // 2), r.clamp(max=math.ceil((n - 1) / 2))
    r = r.clamp(max=n - 1)
    return r, r


def gauss(x: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor, normalized: bool,
          mask: torch.Tensor | None = None) -> torch.Tensor:
    """``exp(-(x - mu)^2 / (2 sigma^2))`` over the last axis of ``x``, for each row of ``mu``
    and ``sigma`` ``(B, 1)``; a width of 0 is a unit impulse at ``mu``. Entries outside ``mask``
    are 0. ``normalized``: each row divided by its sum (a row of zeros is left as it is)."""
    safe = torch.where(sigma == 0, torch.ones_like(sigma), sigma)
    g = torch.where(sigma == 0, (x == mu).to(x.dtype), torch.exp(-0.5 * ((x - mu) / safe) ** 2))
    if mask is not None:
        g = g * mask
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


def kernel_weights(sigma: torch.Tensor, amplitude: torch.Tensor, left: torch.Tensor, right: torch.Tensor,
                   normalized: bool) -> tuple[torch.Tensor, int, int]:
    """``(w, L, R)``: ``w`` ``(B, L + R + 1)`` holds ``amplitude * g(d)`` for offsets
    ``d = -L..R``, the widest reach of the batch, each row 0 beyond its own reach ``left``,
    ``right`` ``(B, 1)`` and normalised over it."""
    big_left, big_right = int(left.max()), int(right.max())
    d = torch.arange(-big_left, big_right + 1, dtype=sigma.dtype, device=sigma.device)
    mask = ((d >= -left) & (d <= right)).to(sigma.dtype)
    return amplitude * gauss(d, torch.zeros_like(sigma), sigma, normalized, mask), big_left, big_right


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
    b = u.shape[0]
    weights = weights.expand(b, -1)  # one kernel per variant: a grouped convolution, variants as channels
    out = F.conv1d(padded.transpose(0, 1), weights[:, None, :], groups=b)
    return out.transpose(0, 1)


MATRIX_MAX = 256  # fields up to this many cells along an axis take their kernel as an (n, n) matrix


def lateral_matrix(weights: torch.Tensor, left: int, right: int, n: int, circular: bool) -> torch.Tensor:
    """``(K, n, n)``: the matrix ``M`` with ``(M u)_i = sum_d w(d) u_(i + d)`` on ``n`` cells, one
    per row of ``weights`` ``(K, taps)``."""
    d = torch.arange(-left, right + 1, device=weights.device)
    target = torch.arange(n, device=weights.device)[:, None] + d[None, :]  # (n, taps)
    inside = (target >= 0) & (target < n)
    target = target % n if circular else target.clamp(0, n - 1)
    w = weights[:, None, :] * (inside | circular).to(weights.dtype)  # (K, n, taps); past a finite edge: 0
    m = weights.new_zeros(weights.shape[0], n, n)
    return m.scatter_add(2, target[None].expand(weights.shape[0], -1, -1), w.expand(-1, n, -1))


def _runs(weights: torch.Tensor) -> list[tuple[int, int]]:
    """``[(start, stop), ...]``: the rows of ``weights`` as runs of one kernel each."""
    w = weights.detach()
    change = (w[1:] != w[:-1]).any(dim=1).nonzero().flatten().tolist()
    edges = [0, *(i + 1 for i in change), w.shape[0]]
    return list(zip(edges[:-1], edges[1:]))


def apply_matrix(u: torch.Tensor, op: dict, dim: int) -> torch.Tensor:
    """The kernel pass ``op`` (matrices, one per run of rows) along axis ``dim`` (-1 or -2) of
    ``u`` ``(B, rows, cols)``."""
    if dim == -2:
        return apply_matrix(u.transpose(-1, -2), op, -1).transpose(-1, -2)
    m, runs = op["m"], op["runs"]
    if len(runs) == 1:
        return u @ m[0].transpose(0, 1)
    if len(runs) == u.shape[0]:
        return torch.bmm(u, m.transpose(1, 2))
    return torch.cat([u[a:b] @ m[k].transpose(0, 1) for k, (a, b) in enumerate(runs)])


def operator(weights: torch.Tensor, left: int, right: int, n: int, circular: bool) -> dict:
    """What a kernel pass along an axis of ``n`` cells needs: one matrix per run of rows that
    share a kernel (the variants of one element, or a whole batch), or its weights and reach."""
    if n <= MATRIX_MAX and left + right > 0:
        runs = _runs(weights)
        if len(runs) > weights.shape[0] // 2:  # mostly distinct kernels: one matrix per row
            runs = [(i, i + 1) for i in range(weights.shape[0])]
        first = torch.tensor([a for a, _ in runs], device=weights.device)
        m = lateral_matrix(weights.index_select(0, first), left, right, n, circular)
        return {"m": m, "runs": runs, "w": weights, "reach": (left, right), "circular": circular}
    return {"w": weights, "reach": (left, right), "circular": circular}


SHIFTS_MAX = 64  # a compiled step sums kernels of up to this many taps as shifted copies


def shifted(u: torch.Tensor, weights: torch.Tensor, left: int, right: int, circular: bool, dim: int) -> torch.Tensor:
    """:func:`lateral` as a sum of shifted copies, ``c = sum_d w(d) u(. + d)``, one term per tap:
    one multiply for a one-tap kernel, and the form a compiled step fuses into one loop."""
    if dim == -2:
        return shifted(u.transpose(-1, -2), weights, left, right, circular, -1).transpose(-1, -2)
    n = u.shape[-1]
    if left == 0 and right == 0:
        return u * weights[:, :1, None]
    if circular:
        padded = torch.cat([u[..., n - left:], u, u[..., :right]], dim=-1)
    else:
        padded = F.pad(u, (left, right))
    out = weights[:, :1, None] * padded[..., :n]
    for j in range(1, left + right + 1):
        out = out + weights[:, j:j + 1, None] * padded[..., j:j + n]
    return out


def apply(u: torch.Tensor, op: dict, dim: int) -> torch.Tensor:
    """The kernel pass ``op`` (from :func:`operator`) along axis ``dim`` of ``u``: a one-tap
    kernel as a product; inside a compiled step, a kernel of at most :data:`SHIFTS_MAX` taps as
    shifted copies (which the compiler fuses); else as matrices or a grouped convolution."""
    left, right = op["reach"]
    if left + right == 0 or (left + right < SHIFTS_MAX and torch.compiler.is_compiling()):
        return shifted(u, op["w"], left, right, op["circular"], dim)
    if "m" in op:
        return apply_matrix(u, op, dim)
    return lateral(u, op["w"], left, right, op["circular"], dim)
