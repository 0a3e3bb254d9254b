"""Counter-based normal noise: the random numbers of a step as a pure function of a key and the step.

A compiled run cannot draw from a ``torch.Generator`` inside its program, so it computes its
noise from integers instead. Threefry-2x32 with 20 rounds (Salmon, Moraes, Dror and Shaw,
"Parallel random numbers: as easy as 1, 2, 3", SC 2011; the generator JAX uses) maps a key
``(k0, k1)`` and a counter ``(c0, c1)`` of 32-bit words to two 32-bit words: with
``k2 = k0 ^ k1 ^ 0x1BD11BDA``, ``x = (c0 + k0, c1 + k1)``, then for rounds ``i = 0..19``

    x0 <- x0 + x1,   x1 <- rotl(x1, R[i mod 8]) ^ x0,

with ``R = (13, 15, 26, 6, 17, 29, 16, 24)``, and after every fourth round ``s`` the key words
``k[s mod 3]`` and ``k[(s + 1) mod 3] + s`` added to ``x0`` and ``x1`` (all sums mod 2^32).
The words live in int64 tensors (values below 2^32), so every operation is exact and fuses
into one vectorised loop.

An element's noise at step ``t``, row ``r`` (variant) and cell pair ``j`` is Box-Muller of the
words for key ``(k0_r, k1_r)`` and counter ``(t, j)``: with ``u1 = (w0 + 1) / 2^32`` in (0, 1]
and ``u2 = w1 / 2^32``, the two cells ``2j`` and ``2j + 1`` get
``sqrt(-2 ln u1) cos(2 pi u2)`` and ``sqrt(-2 ln u1) sin(2 pi u2)``. Each row's key is the
run's key folded with the element's position in the file and the row's variant
(:func:`row_keys`), so noise does not depend on how elements are stacked or batched.
"""

from __future__ import annotations

import math

import torch

Tensor = torch.Tensor
Word = Tensor | int  # 32-bit words: a tensor of them, or one as a Python integer

WORD = 0xFFFFFFFF
ROTATIONS = (13, 15, 26, 6, 17, 29, 16, 24)
PARITY = 0x1BD11BDA


def _rotl(x: Word, r: int) -> Word:
    return ((x << r) & WORD) | (x >> (32 - r))


def threefry2x32(k0: Word, k1: Word, c0: Word, c1: Word) -> tuple[Word, Word]:
    """Threefry-2x32-20 of key ``(k0, k1)`` and counter ``(c0, c1)``: int64 tensors of 32-bit
    words (broadcast together), or Python integers; returns the two output words, in ``[0, 2^32)``."""
    k2 = k0 ^ k1 ^ PARITY
    keys = (k0, k1, k2)
    x0, x1 = (c0 + k0) & WORD, (c1 + k1) & WORD
    for i in range(20):
        x0 = (x0 + x1) & WORD
        x1 = _rotl(x1, ROTATIONS[i % 8]) ^ x0
        if i % 4 == 3:
            s = (i + 1) // 4
            x0 = (x0 + keys[s % 3]) & WORD
            x1 = (x1 + keys[(s + 1) % 3] + s) & WORD
    return x0, x1


def run_key(generator: torch.Generator | None) -> Tensor:
    """``(2,)`` int64: a run's key, two 32-bit words drawn from ``generator`` (None: torch's default)."""
    return torch.randint(0, 2 ** 32, (2,), generator=generator, dtype=torch.int64)


def row_keys(key: Tensor, elements: Tensor, batch: int) -> tuple[Tensor, Tensor]:
    """The keys of the rows of a group of elements, ``(G x B,)`` each: ``key`` ``(2,)`` folded with
    each element's position ``elements`` ``(G,)`` and then with each variant ``0..B-1``."""
    # a few words as Python integers: the tensor form costs its ~80 operations' overhead
    if key.device.type == "cpu" and len(elements) * batch <= 64:
        k0, k1 = (int(v) for v in key.tolist())
        rows = [threefry2x32(*threefry2x32(k0, k1, int(e), 0), b, 1) for e in elements.tolist()
                for b in range(batch)]
        return (torch.tensor([r[0] for r in rows], dtype=torch.int64), torch.tensor([r[1] for r in rows],
                                                                                    dtype=torch.int64))
    e0, e1 = threefry2x32(key[0], key[1], elements.to(torch.int64), torch.zeros_like(elements, dtype=torch.int64))
    variants = torch.arange(batch, dtype=torch.int64, device=key.device)
    r0, r1 = threefry2x32(e0[:, None], e1[:, None], variants[None, :], torch.ones_like(variants)[None, :])
    return r0.reshape(-1), r1.reshape(-1)


def normal(keys: tuple[Tensor, Tensor], step: Tensor | int, shape: tuple[int, ...], dtype: torch.dtype) -> Tensor:
    """Standard normal numbers ``(N, *shape)``, row ``r`` from key ``(keys[0][r], keys[1][r])`` at
    counter word ``step`` (see the module docstring)."""
    k0, k1 = keys
    n = math.prod(shape)
    pairs = torch.arange((n + 1) // 2, dtype=torch.int64, device=k0.device)
    step = torch.as_tensor(step, dtype=torch.int64, device=k0.device)
    w0, w1 = threefry2x32(k0[:, None], k1[:, None], step, pairs[None, :])
    radius = torch.sqrt(-2.0 * torch.log((w0 + 1).to(dtype) * 2.0 ** -32))
    angle = (2 * math.pi * 2.0 ** -32) * w1.to(dtype)
    z = torch.stack([radius * torch.cos(angle), radius * torch.sin(angle)], dim=-1).reshape(k0.shape[0], -1)
    return z[:, :n].reshape(k0.shape[0], *shape)


class Counter:
    """The noise source of one group at one step inside a compiled run: its rows' keys
    (:func:`row_keys`) and the step number, in place of a ``torch.Generator``."""

    def __init__(self, keys: tuple[Tensor, Tensor], step: Tensor) -> None:
        self.keys, self.step = keys, step

    def normal(self, like: Tensor) -> Tensor:
        """Standard normal numbers of the shape and dtype of ``like`` ``(N, rows, cols)``."""
        return normal(self.keys, self.step, tuple(like.shape[1:]), like.dtype)
