"""The cost model behind ``conv="auto"``, and the batch plan it gives a grid.

One lateral sum costs ``overhead + per_unit * work`` microseconds, with ``work``:

* ``matrix``: ``n^2 (B + 12)`` (a GEMM, plus streaming the matrix once at small batches);
* ``direct``: ``B n K^d`` (multiply-adds; 2D stencils of ``K <= 9`` run a much faster kernel);
* ``fft``: ``B L log2 L`` (``L``: cells of the padded grid).

Every cost is affine in the batch ``B``, so the cheapest algorithm changes only where two
cost lines cross. :func:`auto_plan` finds those batches once, outside any traced code, and
returns them as plain Python data; choosing an algorithm for a batch is then one walk over a
short tuple, which ``torch.compile`` and ``torch.export`` trace without cost.
"""

from __future__ import annotations

import itertools
import math

# fitted on a 2-core AVX-512 CPU (checked by `python -m bench --only lateral_cost`): (per_unit, overhead)
COST = {
    "matrix": (6.9e-6, 5.5),
    "direct": (2.4e-4, 11.5),
    "direct2d_small": (2.2e-5, 30.0),
    "direct2d": (3.0e-4, 30.0),
    "fft": (1.1e-4, 40.0),
    "fft2d": (3.4e-4, 40.0),
}
MATRIX_MAX_CELLS = 2048  # the dense matrix stays under 16 MB in float32

Plan = tuple[tuple[int, str], ...]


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


def fft_size(shape: tuple[int, ...], radius: int, boundary: str) -> tuple[int, ...]:
    """The grid the FFT runs on: the field itself on a ring, else padded against wrap-around."""
    if boundary == "periodic":
        return tuple(shape)
    # a circular convolution of length >= n + r has no wrap-around into the n outputs
    return tuple(fast_length(n + radius) for n in shape)


def cost(method: str, shape: tuple[int, ...], radius: int, boundary: str, batch: int) -> float:
    """Estimated microseconds of one lateral sum on ``batch`` samples."""
    cells, ndim, k = math.prod(shape), len(shape), 2 * radius + 1
    if method == "matrix":
        key, work = "matrix", cells**2 * (batch + 12)
    elif method == "direct":
        key = "direct" if ndim == 1 else "direct2d_small" if k <= 9 else "direct2d"
        work = batch * cells * k**ndim
    else:
        padded = math.prod(fft_size(shape, radius, boundary))
        key = "fft" if ndim == 1 else "fft2d"
        work = batch * padded * math.log2(max(padded, 2))
    per, overhead = COST[key]
    return overhead + per * work


def candidates(shape: tuple[int, ...]) -> tuple[str, ...]:
    """The algorithms ``auto`` weighs, in the order that breaks ties."""
    return ("direct", "fft") if math.prod(shape) > MATRIX_MAX_CELLS else ("matrix", "direct", "fft")


def cheapest(shape: tuple[int, ...], radius: int, boundary: str, batch: int) -> str:
    """The algorithm of least :func:`cost` at ``batch`` (the first of equals)."""
    best, best_cost = "", math.inf
    for method in candidates(shape):
        c = cost(method, shape, radius, boundary, batch)
        if c < best_cost:
            best, best_cost = method, c
    return best


def auto_plan(shape: tuple[int, ...], radius: int, boundary: str) -> Plan:
    """``((first_batch, method), ...)``, ascending: ``method`` is the cheapest from ``first_batch`` on.

    Equal to :func:`cheapest` at every batch: each crossing of two cost lines is bracketed
    by integer batches, two either side, that are evaluated exactly; between brackets the
    order of the costs cannot change.
    """
    methods = candidates(shape)
    lines = [(cost(m, shape, radius, boundary, 0), cost(m, shape, radius, boundary, 1)) for m in methods]
    batches = {0, 1}
    for (a0, b0), (a1, b1) in itertools.combinations(lines, 2):
        slope0, slope1 = b0 - a0, b1 - a1
        if slope0 != slope1:
            cross = (a1 - a0) / (slope0 - slope1)
            if 0 < cross < 2**53:
                base = math.floor(cross)
                batches.update(range(max(base - 2, 0), base + 4))
    plan: list[tuple[int, str]] = []
    for batch in sorted(batches):
        method = cheapest(shape, radius, boundary, batch)
        if not plan or plan[-1][1] != method:
            plan.append((batch, method))
    return tuple(plan)


def planned(plan: Plan, batch: int) -> str:
    """The method ``plan`` gives for ``batch`` (plain comparisons, cheap to trace)."""
    method = plan[0][1]
    for first, candidate in plan[1:]:
        if batch < first:
            break
        method = candidate
    return method
