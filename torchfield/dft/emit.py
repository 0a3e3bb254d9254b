"""The C form of each element's step, for the generated loop of :mod:`~torchfield.dft.native`.

Each emitter writes the C statements of one element's step for one batch row ``b``, in the
variables of a :class:`Source` context: ``ctx.component(label, name)`` the pointer to a
component of that row, ``ctx.param(label, name)`` a parameter's value, ``ctx.input(label, j)``
where input ``j`` is read. The statements compute what the element's :meth:`step` computes, in
the same order where the order is the element's own (the terms of a sum of inputs, the taps of
a kernel); they differ from the stacked step by rounding only: the compiler fuses multiplies
and adds, the stacked step applies kernels as matrix products, sums over a field are added in
another order, a field's stimuli are added up before its other inputs, and the FFT kernel's
transform is the loop's own (at most 6.4e-12 from cosivina_python over the 74 reference
variants, float64). Every element class has an emitter; an input one does not read raises
:class:`Unsupported`, and the run is left to ``torch.compile``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from . import fftc, passes, sigmoidc
from .arithmetic import (
    ExpandDimension2D,
    PointwiseProduct,
    ScaleInput,
    SumAllDimensions,
    SumDimension,
    SumInputs,
    Transpose,
)
from .element import Element
from .fields import MemoryTrace, NeuralField
from .kernels import (
    GaussKernel1D,
    GaussKernel2D,
    KernelFFT,
    LateralInteractions1D,
    LateralInteractions2D,
    MexicanHatKernel1D,
)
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
        """The value at cell ``i`` (row ``r``, column ``c`` where :func:`_over` loops over both)
        of an input to an element of ``size`` ``(rows, cols)``: an input of that size, or one
        broadcast as ``fit`` broadcasts it (a ``(1, 1)``, a row ``(1, cols)``, a column
        ``(rows, 1)``); any other shape is refused, as the stacked step refuses it."""
        if (self.rows, self.cols) == tuple(size):
            return f"{self.pointer}[{i}]"
        if self.cells == 1:
            return f"{self.pointer}[0]"
        if (self.rows, self.cols) == (1, size[1]):
            return f"{self.pointer}[c]"
        if (self.rows, self.cols) == (size[0], 1):
            return f"{self.pointer}[r]"
        raise Unsupported(f"an input of size {[self.rows, self.cols]} to an element of size {list(size)}")

    def broadcast(self, size: tuple[int, int]) -> bool:
        """Whether reading this input at an element of ``size`` needs the row and column."""
        return (self.rows, self.cols) != tuple(size) and self.cells != 1


def _over(size: tuple[int, int], reads: list[Read]) -> str:
    """The loop head over the cells ``i`` of an element of ``size``: one loop, or a loop over
    rows ``r`` and columns ``c`` where an input is a broadcast row or column; it opens a brace
    that the caller closes."""
    if not any(r.broadcast(size) for r in reads):
        return f"for (int64_t i = 0; i < {size[0] * size[1]}; i++) {{"
    return (f"for (int64_t r = 0; r < {size[0]}; r++) for (int64_t c = 0; c < {size[1]}; c++) {{ "
            f"const int64_t i = r * {size[1]} + c;")


class Source(Protocol):
    """What an emitter reads its element's buffers from (:class:`~torchfield.dft.native.Program`)."""

    dt: float
    real: str  # the C type of a value: "double" or "float"

    def component(self, label: str, name: str) -> str: ...

    def param(self, label: str, name: str) -> str: ...

    def input(self, label: str, j: int) -> Read: ...

    def inputs(self, label: str) -> int: ...

    def prep(self, label: str) -> dict[str, Any]: ...

    def weights(self, label: str, op: dict[str, Any]) -> str: ...

    def noise_key(self, label: str) -> tuple[str, str]: ...

    def scratch(self, cells: int, kind: str = "real") -> str: ...

    def array(self, label: str, table: Any, work: int) -> str: ...

    def need(self, helpers: str) -> None: ...

    def stimuli(self, label: str) -> tuple[list[int], Read | None]: ...

    def fused(self, label: str) -> tuple[set[int], list[Read]]: ...

    def read(self, label: str, component: str) -> bool: ...

    def paired(self, label: str) -> tuple[str, str] | None: ...


def _locals(reads: list[Read], size: tuple[int, int]) -> tuple[str, list[str], str]:
    """Declarations of ``reads`` as pointers ``x0, x1, ...``, each one's value at cell ``i``
    of an element of ``size``, and the loop head over the cells. They are not ``restrict``: an
    input may be one of the element's own components (the compiler checks for overlap before
    it vectorises)."""
    declare = "".join(f"const real *x{j} = {r.pointer}; " for j, r in enumerate(reads))
    return declare, [Read(f"x{j}", r.rows, r.cols).at("i", size) for j, r in enumerate(reads)], _over(size, reads)


def _cells(e: Element) -> int:
    return e.size[0] * e.size[1]


def _field(ctx: Source, e: NeuralField) -> str:
    lab = e.label
    fixed, stimuli = ctx.stimuli(lab)  # the inputs that stay as they are, added up once
    summed, sums = ctx.fused(lab)  # kernels applied once to the sum of their inputs
    reads = [ctx.input(lab, j) for j in range(ctx.inputs(lab)) if j not in fixed and j not in summed]
    declare, values, over = _locals(reads + sums + ([stimuli] if stimuli else []), e.size)
    total = "(real)0" + "".join(f" + {v}" for v in values)
    u, out, s = (ctx.component(lab, c) for c in ("activation", "output", "inputSum"))
    ctx.need(sigmoidc.HELPERS)
    # the input sum only where something reads it, else once a call (for the state a run ends with)
    keep = "s[i] = total;" if ctx.read(lab, "inputSum") else "if (last) s[i] = total;"
    return f"""{{
  {declare}
  const real rate = (real){ctx.dt!r} / {ctx.param(lab, "tau")}, h = {ctx.param(lab, "h")};
  const real beta = {ctx.param(lab, "beta")};
  real *u = {u}, *out = {out}, *s = {s};
  {over}
    const real total = {total};
    const real next = u[i] + rate * ((-u[i] + h) + total);
    u[i] = next; {keep}
  }}
  tf_sigmoid(out, u, beta, {_cells(e)});
}}"""


def _sum_inputs(ctx: Source, e: SumInputs) -> str:
    lab = e.label
    declare, values, over = _locals([ctx.input(lab, j) for j in range(ctx.inputs(lab))], e.size)
    total = "out[i] * (real)0" + "".join(f" + {v}" for v in values)
    return f"""{{
  {declare}
  real *out = {ctx.component(lab, "output")};
  {over} out[i] = {total}; }}
}}"""


def _scale(ctx: Source, e: ScaleInput) -> str:
    lab = e.label
    x = ctx.input(lab, 0)
    return f"""{{
  const real a = {ctx.param(lab, "amplitude")};
  real *out = {ctx.component(lab, "output")};
  {_over(e.size, [x])} out[i] = a * {x.at("i", e.size)}; }}
}}"""


def _product(ctx: Source, e: PointwiseProduct) -> str:
    lab = e.label
    x, y = ctx.input(lab, 0), ctx.input(lab, 1)
    return f"""{{
  real *out = {ctx.component(lab, "output")};
  {_over(e.size, [x, y])} out[i] = {x.at("i", e.size)} * {y.at("i", e.size)}; }}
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


VECTORS = 8  # the vectors of outputs a kernel pass keeps in registers over its taps (FMA latency x 2 ports)
BLOCK = VECTORS * 8  # the most outputs of one block (vectors of float32)


def _zeros() -> str:
    return "vec " + ", ".join(f"a{k} = {{0}}" for k in range(VECTORS)) + ";"


def _taps(p: str) -> str:
    """Each output vector's next tap: ``wj`` times the vectors from ``p``."""
    return " ".join(f"a{k} = a{k} + wj * load({p} + {k} * LANES);" for k in range(VECTORS))


def _stores(acc: str) -> str:
    return " ".join(f"store({acc} + {k} * LANES, a{k});" for k in range(VECTORS))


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
    {_zeros()}
    for (int64_t j = 0; j < {taps}; j++) {{
      const vec wj = splat(w[j]);
      const real *p = pad + i0 + j;
      {_taps("p")}
    }}
    real acc[BLOCK];
    {_stores("acc")}
    const int64_t stop = {n} - i0 < BLOCK ? {n} - i0 : BLOCK;
    for (int64_t q = 0; q < stop; q++) {out}[i0 + q] = acc[q];
  }}
}}"""


def _total(x: Read) -> str:
    """The statements that sum every cell of ``x`` into ``total``."""
    return f"real total = 0; for (int64_t i = 0; i < {x.cells}; i++) total += {x.pointer}[i];"


def _kernel_1d(ctx: Source, e: GaussKernel1D | MexicanHatKernel1D) -> str:
    rows, cols = e.size
    lab = e.label
    x = ctx.input(lab, 0)
    src = ctx.scratch(rows * cols)
    acc = ctx.scratch(cols)
    out = ctx.component(lab, "output")
    fill = f"{_over(e.size, [x])} {src}[i] = {x.at('i', e.size)}; }}"
    body = _pass_1d(ctx, lab, ctx.prep(lab)["op"], cols, f"({src} + r * {cols})", acc)
    extra, tail = "", ""
    if isinstance(e, LateralInteractions1D):
        extra = f"{_total(x)}\n  const real g = {ctx.param(lab, 'amplitudeGlobal')};"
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


def _zero(op: dict[str, Any]) -> bool:
    """Whether a pass's weights are all 0 (an amplitude of 0): its output is 0."""
    return bool((op["w"] == 0).all())


def _separable(ctx: Source, label: str, y_op: dict[str, Any], x_op: dict[str, Any], size: tuple[int, int],
               src: str, dest: str) -> str:
    """A pass of ``y_op`` down the columns of the plane ``src``, then of ``x_op`` along its
    rows, into the plane ``dest`` (planes of :func:`_stride` values a row); ``0 * src`` where
    an amplitude of 0 makes each pass a single tap of 0."""
    rows, cols = size
    cp = _stride(ctx, cols)
    if _zero(y_op) and y_op["reach"] == (0, 0) and x_op["reach"] == (0, 0):
        # an amplitude of 0 reaches no cell: 0 times each input, as the stacked step has it
        return f"for (int64_t i = 0; i < {rows * cp}; i++) {dest}[i] = (real)0 * {src}[i];"
    ctx.need(passes.HELPERS)
    up, down = y_op["reach"]
    left, right = x_op["reach"]
    mid, zero, pad = ctx.scratch(rows * cp), ctx.scratch(cp), ctx.scratch(cp + left + right + 1)
    return f"""memset({zero}, 0, {cp} * sizeof(real));
  tf_down({src}, {mid}, {rows}, {cp}, {ctx.weights(label, y_op)}, {up}, {down}, {int(y_op["circular"])}, {zero});
  tf_along({mid}, {dest}, {rows}, {cols}, {cp}, {ctx.weights(label, x_op)}, {left}, {right}, {int(x_op["circular"])},
           {pad});"""


def _stride(ctx: Source, cols: int) -> int:
    """The values a row of a kernel's plane holds: ``cols`` rounded up to whole vectors."""
    return fftc.padded(cols, ctx.real)


def _plane_in(ctx: Source, e: Element) -> tuple[Read, str, str]:
    """The input of a 2D kernel as a plane: the input itself where it is one (its size, rows of
    whole vectors), else a copy broadcast to the size; and the statements that copy it."""
    x = ctx.input(e.label, 0)
    rows, cols = e.size
    cp = _stride(ctx, cols)
    if (x.rows, x.cols) == (rows, cols) and cp == cols:
        return x, x.pointer, ""
    src = ctx.scratch(rows * cp)
    return x, src, (f"for (int64_t r = 0; r < {rows}; r++) for (int64_t c = 0; c < {cp}; c++) {{ "
                    f"const int64_t i = r * {cols} + c; {src}[r * {cp} + c] = c < {cols} ? {x.at('i', e.size)} : 0; }}")


def _plane_out(ctx: Source, e: Element, dest: str) -> tuple[str, str]:
    """Where a kernel writes its plane (``dest`` itself where its rows are whole vectors, else a
    scratch plane) and the statements that copy that plane to ``dest``."""
    rows, cols = e.size
    cp = _stride(ctx, cols)
    if cp == cols:
        return dest, ""
    plane = ctx.scratch(rows * cp)
    return plane, (f"for (int64_t r = 0; r < {rows}; r++) for (int64_t c = 0; c < {cols}; c++) "
                   f"{dest}[r * {cols} + c] = {plane}[r * {cp} + c];")


def _kernel_2d(ctx: Source, e: GaussKernel2D) -> str:
    prep = ctx.prep(e.label)
    _, src, fill = _plane_in(ctx, e)
    plane, copy = _plane_out(ctx, e, ctx.component(e.label, "output"))
    passes_ = _separable(ctx, e.label, prep["y"], prep["x"], e.size, src, plane)
    return f"{{\n  {fill}\n  {passes_}\n  {copy}\n}}"


def _sums(ctx: Source, x: Read, size: tuple[int, int], vertical: str, horizontal: str) -> str:
    """Statements that write the sums of ``x`` (broadcast to ``size``) down its columns to
    ``vertical``, along its rows to ``horizontal`` and over all to ``total``; each row's sum
    in vectors where ``x`` has the size (then its lanes, then the row's last values). The sums
    are made in buffers of their own and copied at the end, as ``x`` may be one of them."""
    rows, cols = size
    down, along = ctx.scratch(cols), ctx.scratch(rows)
    if x.broadcast(size) or x.cells == 1 and rows * cols > 1:
        row = f"""real sum = 0;
    for (int64_t c = 0; c < {cols}; c++) {{ const int64_t i = r * {cols} + c; const real v = {x.at("i", size)};
      sum += v; {down}[c] += v; }}"""
    else:
        row = f"""const real *row = {x.pointer} + r * {cols};
    vec lanes = {{0}};
    int64_t c = 0;
    for (; c + LANES <= {cols}; c += LANES) {{
      const vec v = load(row + c);
      lanes = lanes + v; store({down} + c, load({down} + c) + v);
    }}
    real sum = 0;
    for (int64_t q = 0; q < LANES; q++) sum += lanes[q];
    for (; c < {cols}; c++) {{ sum += row[c]; {down}[c] += row[c]; }}"""
    return f"""real total = 0;
  for (int64_t c = 0; c < {cols}; c++) {down}[c] = 0;
  for (int64_t r = 0; r < {rows}; r++) {{
    {row}
    {along}[r] = sum; total += sum;
  }}
  memcpy({vertical}, {down}, {cols} * sizeof(real)); memcpy({horizontal}, {along}, {rows} * sizeof(real));"""


def _lateral_2d(ctx: Source, e: LateralInteractions2D) -> str:
    lab, (rows, cols) = e.label, e.size
    cp = _stride(ctx, cols)
    prep = ctx.prep(lab)
    x, src, fill = _plane_in(ctx, e)
    out = ctx.component(lab, "output")
    exc, copy = _plane_out(ctx, e, out)
    inhibits = not (_zero(prep["Inh"][0]) or _zero(prep["Inh"][1]))
    inh = ctx.scratch(rows * cp) if inhibits else ""
    take = f" - {inh}[r * {cp} + c]" if inhibits else ""
    sums = _sums(ctx, x, e.size, ctx.component(lab, "verticalSum"), ctx.component(lab, "horizontalSum"))
    # the sums and the inhibition first: the excitation is written to the output, which the
    # input may be (an element reading its own output reads its old values)
    return f"""{{
  {fill}
  {sums}
  {_separable(ctx, lab, *prep["Inh"], e.size, src, inh) if inhibits else ""}
  {_separable(ctx, lab, *prep["Exc"], e.size, src, exc)}
  {ctx.component(lab, "fullSum")}[0] = total;
  const real g = {ctx.param(lab, "amplitudeGlobal")};
  for (int64_t r = 0; r < {rows}; r++) for (int64_t c = 0; c < {cols}; c++)
    {exc}[r * {cp} + c] = {exc}[r * {cp} + c]{take} + g * total;
  {copy}
}}"""


def _sum_all(ctx: Source, e: SumAllDimensions) -> str:
    lab = e.label
    x = ctx.input(lab, 0)
    sums = _sums(ctx, x, e.size, ctx.component(lab, "verticalSum"), ctx.component(lab, "horizontalSum"))
    return f"""{{
  {sums}
  {ctx.component(lab, "fullSum")}[0] = total;
}}"""


def _transpose(ctx: Source, e: Transpose) -> str:
    lab, (rows, cols) = e.label, e.size
    x = ctx.input(lab, 0)
    out = ctx.component(lab, "output")
    if x.cells == 1:
        return f"{{ real *out = {out}; for (int64_t i = 0; i < {rows * cols}; i++) out[i] = {x.pointer}[0]; }}"
    flipped = Read(x.pointer, x.cols, x.rows)  # the input as the transpose sees it
    if not flipped.broadcast(e.size) and (flipped.rows, flipped.cols) != (rows, cols):
        raise Unsupported(f"a transpose of {[x.rows, x.cols]} to {list(e.size)}")
    source, copy = x.pointer, ""
    if flipped.broadcast(e.size):  # a transposed row or column, broadcast: x's cells in order
        index = "r" if (flipped.rows, flipped.cols) == (rows, 1) else "c"
    else:
        index = f"c * {rows} + r"
        if source == out:  # its own output, transposed: a copy of the old values first
            source = ctx.scratch(rows * cols)
            copy = f"memcpy({source}, {out}, {rows * cols} * sizeof(real)); "
    return (f"{{ real *out = {out}; {copy}for (int64_t r = 0; r < {rows}; r++) for (int64_t c = 0; c < {cols}; c++) "
            f"out[r * {cols} + c] = {source}[{index}]; }}")


def _expand(ctx: Source, e: ExpandDimension2D) -> str:
    lab, (rows, cols) = e.label, e.size
    x = ctx.input(lab, 0)
    along = cols if e.expandDimension == 1 else rows
    if x.cells != along:
        raise Unsupported(f"an expansion of {x.cells} values to {list(e.size)}")
    value = "c" if e.expandDimension == 1 else "r"
    return (f"{{ real *out = {ctx.component(lab, 'output')}; for (int64_t r = 0; r < {rows}; r++) "
            f"for (int64_t c = 0; c < {cols}; c++) out[r * {cols} + c] = {x.pointer}[{value}]; }}")


def _kernel_fft(ctx: Source, e: KernelFFT) -> str:
    lab, (rows, cols) = e.label, e.size
    x = ctx.input(lab, 0)
    if (x.rows, x.cols) != (rows, cols):
        raise Unsupported(f"a KernelFFT input of size {[x.rows, x.cols]}")
    pair = ctx.paired(lab)
    if pair is not None:  # two of one spectrum as one complex field, at the first one's place
        if lab == pair[1]:
            return ""
        table = ctx.array(lab, fftc.spectrum_full(ctx.prep(lab)["fft"], rows, cols), rows * cols * 8)
        planes = [ctx.scratch(rows * cols) for _ in range(4)]
        ctx.need(fftc.HELPERS)
        declarations, code = fftc.convolve_pair(
            "tw", rows, cols, ctx.real, (x.pointer, ctx.input(pair[1], 0).pointer),
            (ctx.component(lab, "output"), ctx.component(pair[1], "output")), table, planes)
        return f"{{\n{declarations}\n  {code}\n}}"
    table = ctx.array(lab, fftc.spectrum_rows(ctx.prep(lab)["fft"], rows, cols, ctx.real), rows * cols * 4)
    planes = [ctx.scratch(fftc.plane_cells(rows, cols, ctx.real)) for _ in range(6)]
    ctx.need(fftc.HELPERS)
    declarations, code = fftc.convolve("tw", rows, cols, ctx.real, x.pointer, ctx.component(lab, "output"), table,
                                       planes)
    return f"{{\n{declarations}\n  {code}\n}}"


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
  {_over(e.size, [a])} {active}[i] = {a.at("i", e.size)}; some |= {active}[i] > threshold; }}
  for (int64_t i = 0; i < {n}; i++) {{
    const int on = {active}[i] > threshold;
    if (some) out[i] = on ? out[i] + ({active}[i] - out[i]) / build : out[i] - out[i] / decay;
    regions[i] = (real)on;
  }}
}}"""


EMITTERS: dict[type[Element], Callable[[Source, Any], str]] = {
    NeuralField: _field, SumInputs: _sum_inputs, ScaleInput: _scale, PointwiseProduct: _product,
    SumDimension: _sum_dimension, GaussKernel1D: _kernel_1d, MexicanHatKernel1D: _kernel_1d,
    LateralInteractions1D: _kernel_1d, GaussKernel2D: _kernel_2d, LateralInteractions2D: _lateral_2d,
    SumAllDimensions: _sum_all, Transpose: _transpose, ExpandDimension2D: _expand, KernelFFT: _kernel_fft,
    NormalNoise: _noise, MemoryTrace: _trace,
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
