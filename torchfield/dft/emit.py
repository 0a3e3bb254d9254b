"""The C form of each element's step, for the generated loop of :mod:`~torchfield.dft.native`.

Each emitter writes the C statements of one element's step for one batch row ``b``, in the
variables of a :class:`Source` context: ``ctx.component(label, name)`` the pointer to a
component of that row, ``ctx.param(label, name)`` a parameter's value, ``ctx.input(label, j)``
where input ``j`` is read. The statements compute what the element's :meth:`step` computes, in
the same order where the order is the element's own (the terms of a sum of inputs, the taps of
a kernel); they differ from the stacked step by rounding only: the compiler fuses multiplies
and adds, the stacked step applies kernels as matrix products, and sums over a field are
added in another order (8e-14 at most, measured on the presets and random architectures).
An element class without an emitter here (the 2D sums, transposes and expansions,
``LateralInteractions2D`` and the FFT kernel) is stepped by ``torch.compile`` instead.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from .arithmetic import PointwiseProduct, ScaleInput, SumDimension, SumInputs
from .element import Element
from .fields import MemoryTrace, NeuralField
from .kernels import GaussKernel1D, GaussKernel2D, LateralInteractions1D, MexicanHatKernel1D
from .stimuli import NormalNoise


class Unsupported(Exception):
    """An element, or an input of it, that the generated loop does not step."""


@dataclass(frozen=True)
class Read:
    """Where a row reads one input: ``pointer`` a C expression, ``rows`` x ``cols`` its cells."""

    pointer: str
    rows: int
    cols: int

    @property
    def cells(self) -> int:
        return self.rows * self.cols

    def at(self, i: str, size: tuple[int, int]) -> str:
        """The value at cell ``i`` of an input to an element of ``size`` ``(rows, cols)``: an input
        of that size, or a ``(1, 1)`` broadcast (as ``fit`` broadcasts it); any other shape is
        left to the stacked step (which broadcasts a row or refuses it)."""
        if (self.rows, self.cols) == tuple(size):
            return f"{self.pointer}[{i}]"
        if self.cells == 1:
            return f"{self.pointer}[0]"
        raise Unsupported(f"an input of size {[self.rows, self.cols]} to an element of size {list(size)}")


class Source(Protocol):
    """What an emitter reads its element's buffers from (:class:`~torchfield.dft.native.Program`)."""

    dt: float

    def component(self, label: str, name: str) -> str: ...

    def param(self, label: str, name: str) -> str: ...

    def input(self, label: str, j: int) -> Read: ...

    def inputs(self, label: str) -> int: ...

    def prep(self, label: str) -> dict[str, Any]: ...

    def weights(self, label: str, op: dict[str, Any]) -> str: ...

    def noise_key(self, label: str) -> tuple[str, str]: ...

    def scratch(self, cells: int, kind: str = "real") -> str: ...


def _locals(reads: list[Read], size: tuple[int, int]) -> tuple[str, list[str]]:
    """Declarations of ``reads`` as pointers ``x0, x1, ...``, and each one's value at cell ``i``
    of an element of ``size``. They are not ``restrict``: an input may be one of the element's
    own components (the compiler checks for overlap before it vectorises)."""
    declare = "".join(f"const real *x{j} = {r.pointer}; " for j, r in enumerate(reads))
    return declare, [Read(f"x{j}", r.rows, r.cols).at("i", size) for j, r in enumerate(reads)]


def _cells(e: Element) -> int:
    return e.size[0] * e.size[1]


def _field(ctx: Source, e: NeuralField) -> str:
    n, lab = _cells(e), e.label
    declare, values = _locals([ctx.input(lab, j) for j in range(ctx.inputs(lab))], e.size)
    total = "(real)0" + "".join(f" + {v}" for v in values)
    u, out, s = (ctx.component(lab, c) for c in ("activation", "output", "inputSum"))
    return f"""{{
  {declare}
  const real rate = (real){ctx.dt!r} / {ctx.param(lab, "tau")}, h = {ctx.param(lab, "h")};
  const real beta = {ctx.param(lab, "beta")};
  real *u = {u}, *out = {out}, *s = {s};
  for (int64_t i = 0; i < {n}; i++) {{
    const real total = {total};
    const real next = u[i] + rate * ((-u[i] + h) + total);
    u[i] = next; s[i] = total; out[i] = (real)1 / ((real)1 + EXP(-(beta * next)));
  }}
}}"""


def _sum_inputs(ctx: Source, e: SumInputs) -> str:
    n, lab = _cells(e), e.label
    declare, values = _locals([ctx.input(lab, j) for j in range(ctx.inputs(lab))], e.size)
    total = "out[i] * (real)0" + "".join(f" + {v}" for v in values)
    return f"""{{
  {declare}
  real *out = {ctx.component(lab, "output")};
  for (int64_t i = 0; i < {n}; i++) out[i] = {total};
}}"""


def _scale(ctx: Source, e: ScaleInput) -> str:
    n, lab = _cells(e), e.label
    x = ctx.input(lab, 0)
    return f"""{{
  const real a = {ctx.param(lab, "amplitude")};
  real *out = {ctx.component(lab, "output")};
  for (int64_t i = 0; i < {n}; i++) out[i] = a * {x.at("i", e.size)};
}}"""


def _product(ctx: Source, e: PointwiseProduct) -> str:
    n, lab = _cells(e), e.label
    x, y = ctx.input(lab, 0), ctx.input(lab, 1)
    if x.cells != y.cells:
        raise Unsupported("a product of inputs of different sizes")
    return f"""{{
  real *out = {ctx.component(lab, "output")};
  for (int64_t i = 0; i < {n}; i++) out[i] = {x.at("i", e.size)} * {y.at("i", e.size)};
}}"""


def _sum_dimension(ctx: Source, e: SumDimension) -> str:
    n, lab = _cells(e), e.label
    x = ctx.input(lab, 0)
    a, out = ctx.param(lab, "amplitude"), ctx.component(lab, "output")
    if e.sumDimensions == (1, 2) or e.sumDimensions == (2, 1):
        return f"""{{
  const real a = {a};
  real *out = {out}, total = 0;
  for (int64_t i = 0; i < {x.cells}; i++) total += {x.pointer}[i];
  out[0] = total;
  for (int64_t i = 0; i < {n}; i++) out[i] = a * out[i];
}}"""
    along_rows = e.sumDimensions == (1,)
    count = x.cols if along_rows else x.rows
    if count != n:
        raise Unsupported("a sum whose length is not the element's size")
    inner, outer = (x.rows, x.cols) if along_rows else (x.cols, x.rows)
    index = "r * " + str(x.cols) + " + c" if along_rows else "c * " + str(x.cols) + " + r"
    return f"""{{
  const real a = {a};
  real *out = {out};
  for (int64_t c = 0; c < {outer}; c++) {{
    real total = 0;
    for (int64_t r = 0; r < {inner}; r++) total += {x.pointer}[{index}];
    out[c] = a * total;
  }}
}}"""


BLOCK = 32  # the most outputs (four vectors of float32) a kernel pass keeps in registers over its taps


def _pass_1d(ctx: Source, label: str, op: dict[str, Any], n: int, x: str, out: str) -> str:
    """``out[i] = sum_j w[j] x[i + j - L]`` over one row of ``n`` cells (``x`` wrapped on a ring,
    zero past a finite edge), the taps summed in order, four vectors of outputs at a time."""
    left, right = op["reach"]
    w = ctx.weights(label, op)
    taps = left + right + 1
    pad = ctx.scratch(n + left + right + BLOCK)
    edge_left = f"{x}[{n - left} + i]" if op["circular"] else "(real)0"
    edge_right = f"{x}[i]" if op["circular"] else "(real)0"
    return f"""{{
  const real *restrict w = {w};
  real *restrict pad = {pad};
  for (int64_t i = 0; i < {left}; i++) pad[i] = {edge_left};
  for (int64_t i = 0; i < {n}; i++) pad[{left} + i] = {x}[i];
  for (int64_t i = 0; i < {right}; i++) pad[{left + n} + i] = {edge_right};
  for (int64_t i = 0; i < BLOCK; i++) pad[{left + n + right} + i] = 0;
  for (int64_t i0 = 0; i0 < {n}; i0 += BLOCK) {{
    const vec w0 = (vec){{0}} + w[0];
    vec a0 = w0 * load(pad + i0), a1 = w0 * load(pad + i0 + LANES);
    vec a2 = w0 * load(pad + i0 + 2 * LANES), a3 = w0 * load(pad + i0 + 3 * LANES);
    for (int64_t j = 1; j < {taps}; j++) {{
      const vec wj = (vec){{0}} + w[j];
      const real *p = pad + i0 + j;
      a0 = a0 + wj * load(p); a1 = a1 + wj * load(p + LANES);
      a2 = a2 + wj * load(p + 2 * LANES); a3 = a3 + wj * load(p + 3 * LANES);
    }}
    real acc[BLOCK];
    store(acc, a0); store(acc + LANES, a1); store(acc + 2 * LANES, a2); store(acc + 3 * LANES, a3);
    const int64_t stop = {n} - i0 < BLOCK ? {n} - i0 : BLOCK;
    for (int64_t q = 0; q < stop; q++) {out}[i0 + q] = acc[q];
  }}
}}"""


def _kernel_1d(ctx: Source, e: GaussKernel1D | MexicanHatKernel1D) -> str:
    rows, cols = e.size
    lab = e.label
    x = ctx.input(lab, 0)
    src = ctx.scratch(rows * cols)
    acc = ctx.scratch(cols)
    out = ctx.component(lab, "output")
    fill = f"for (int64_t i = 0; i < {rows * cols}; i++) {src}[i] = {x.at('i', e.size)};"
    body = _pass_1d(ctx, lab, ctx.prep(lab)["op"], cols, f"({src} + r * {cols})", acc)
    extra, tail = "", ""
    if isinstance(e, LateralInteractions1D):
        extra = (f"real total = 0; for (int64_t i = 0; i < {x.cells}; i++) total += {x.pointer}[i];\n"
                 f"  const real g = {ctx.param(lab, 'amplitudeGlobal')};")
        tail = f"\n  {ctx.component(lab, 'fullSum')}[0] = total;"
        add = " + g * total"
    else:
        add = ""
    return f"""{{
  {fill}
  {extra}
  real *out = {out};
  for (int64_t r = 0; r < {rows}; r++) {{
    {body}
    for (int64_t i = 0; i < {cols}; i++) out[r * {cols} + i] = {acc}[i]{add};
  }}{tail}
}}"""


def _kernel_2d(ctx: Source, e: GaussKernel2D) -> str:
    rows, cols = e.size
    lab = e.label
    x = ctx.input(lab, 0)
    prep = ctx.prep(lab)
    y_op, x_op = prep["y"], prep["x"]
    up, down = y_op["reach"]
    wy = ctx.weights(lab, y_op)
    src, mid, acc = ctx.scratch(rows * cols + BLOCK), ctx.scratch(rows * cols), ctx.scratch(cols)
    row = f"(r + j - {up} + {rows}) % {rows}" if y_op["circular"] else f"r + j - {up}"
    inside = "1" if y_op["circular"] else f"(r + j - {up} >= 0 && r + j - {up} < {rows})"
    out = ctx.component(lab, "output")
    x_pass = _pass_1d(ctx, lab, x_op, cols, f"({mid} + r * {cols})", acc)
    return f"""{{
  for (int64_t i = 0; i < {rows * cols}; i++) {src}[i] = {x.at('i', e.size)};
  const real *restrict wy = {wy};
  for (int64_t r = 0; r < {rows}; r++) {{
    for (int64_t c0 = 0; c0 < {cols}; c0 += BLOCK) {{
      vec a0 = {{0}}, a1 = {{0}}, a2 = {{0}}, a3 = {{0}};
      for (int64_t j = 0; j < {up + down + 1}; j++) {{
        if (!{inside}) continue;
        const vec wj = (vec){{0}} + wy[j];
        const real *p = {src} + ({row}) * {cols} + c0;
        a0 = a0 + wj * load(p); a1 = a1 + wj * load(p + LANES);
        a2 = a2 + wj * load(p + 2 * LANES); a3 = a3 + wj * load(p + 3 * LANES);
      }}
      real acc[BLOCK];
      store(acc, a0); store(acc + LANES, a1); store(acc + 2 * LANES, a2); store(acc + 3 * LANES, a3);
      const int64_t stop = {cols} - c0 < BLOCK ? {cols} - c0 : BLOCK;
      for (int64_t q = 0; q < stop; q++) {mid}[r * {cols} + c0 + q] = acc[q];
    }}
  }}
  real *out = {out};
  for (int64_t r = 0; r < {rows}; r++) {{
    {x_pass}
    for (int64_t i = 0; i < {cols}; i++) out[r * {cols} + i] = {acc}[i];
  }}
}}"""


def _noise(ctx: Source, e: NormalNoise) -> str:
    if ctx.prep(e.label)["silent"]:
        return ""  # its output stays the zeros it starts with
    n, lab = _cells(e), e.label
    pairs = (n + 1) // 2
    k0, k1 = ctx.noise_key(lab)
    w0, w1, z = ctx.scratch(pairs, "uint32_t"), ctx.scratch(pairs, "uint32_t"), ctx.scratch(2 * pairs)
    scale = f"({ctx.param(lab, 'amplitude')} / (real){ctx.dt ** 0.5!r})"
    return f"""{{
  real *out = {ctx.component(lab, "output")};
  const real scale = {scale};
  const uint32_t k0 = (uint32_t){k0}, k1 = (uint32_t){k1};
  for (int64_t j = 0; j < {pairs}; j++) threefry(k0, k1, (uint32_t)step, (uint32_t)j, {w0} + j, {w1} + j);
  for (int64_t j = 0; j < {pairs}; j++) {{
    const real radius = SQRT((real)-2.0 * LOG((real)((double){w0}[j] + 1.0) * (real)0x1p-32));
    const real angle = (real){2 * math.pi * 2.0 ** -32!r} * (real)(double){w1}[j];
    {z}[2 * j] = scale * (radius * COS(angle));
    {z}[2 * j + 1] = scale * (radius * SIN(angle));
  }}
  memcpy(out, {z}, {n} * sizeof(real));
}}"""


def _trace(ctx: Source, e: MemoryTrace) -> str:
    n, lab = _cells(e), e.label
    a = ctx.input(lab, 0)
    active = ctx.scratch(n)
    return f"""{{
  const real threshold = {ctx.param(lab, "threshold")};
  const real build = {ctx.param(lab, "tauBuild")}, decay = {ctx.param(lab, "tauDecay")};
  real *out = {ctx.component(lab, "output")}, *regions = {ctx.component(lab, "activeRegions")};
  int some = 0;
  for (int64_t i = 0; i < {n}; i++) {{ {active}[i] = {a.at("i", e.size)}; some |= {active}[i] > threshold; }}
  for (int64_t i = 0; i < {n}; i++) {{
    const int on = {active}[i] > threshold;
    if (some) out[i] = on ? out[i] + ({active}[i] - out[i]) / build : out[i] - out[i] / decay;
    regions[i] = (real)on;
  }}
}}"""


EMITTERS: dict[type[Element], Callable[[Source, Any], str]] = {
    NeuralField: _field, SumInputs: _sum_inputs, ScaleInput: _scale, PointwiseProduct: _product,
    SumDimension: _sum_dimension, GaussKernel1D: _kernel_1d, MexicanHatKernel1D: _kernel_1d,
    LateralInteractions1D: _kernel_1d, GaussKernel2D: _kernel_2d, NormalNoise: _noise, MemoryTrace: _trace,
}


def emit(ctx: Source, e: Element) -> str:
    """The C statements of ``e``'s step for batch row ``b``; raises :class:`Unsupported` where
    the element has no C form (its step then runs by ``torch.compile``)."""
    if e.fixed_output:
        return ""  # a stimulus: made at init, read as it is
    emitter = EMITTERS.get(type(e))
    if emitter is None:
        raise Unsupported(f"{type(e).__name__} has no C form")
    return emitter(ctx, e)
