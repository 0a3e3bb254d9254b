"""Elements the C loop applies together: kernels of one shape that feed one field, once to the
sum of their inputs; and two FFT kernels of one spectrum, as one complex transform.

Convolution is linear: where kernels ``w_1 .. w_m`` are multiples of one kernel, ``w_i = r_i w_1``,
and a field adds up their outputs,

    sum_i w_i (*) x_i = w_1 (*) (sum_i r_i x_i),

one pass (two for a 2D kernel) takes the place of ``m``. The C loop does this where nothing
tells the two apart: each kernel's output is read by that field alone and is not recorded, no
element between the first kernel and the last (in the file's order) writes what any of them
reads, and the field does not run between them. A lateral kernel joins without inhibition
only; the field adds its global term ``g * fullSum`` from a cell of the sum's own, and its
sums are made each step as before.

The field reads the sum from a buffer of its own. On the last step of each call of the loop
every kernel runs as it does alone and the buffer takes the sum of their outputs, so the state
a run ends with, and where the next one starts, holds each kernel's own output. The numbers
differ from the kernels applied one by one by rounding only (the ratios ``r_i`` are taken
from the weights, which must be multiples to 2e-15 in every variant).

Two FFT kernels whose spectra are equal in every variant (:func:`pairs`) transform their two
real fields as the real and imaginary parts of one: the kernel's spectrum being real, the
product transforms back to the two outputs as the real and imaginary parts
(:func:`~torchfield.dft.fftc.convolve_pair`). Both are applied at the first one's place,
where nothing between the two writes what the second reads or reads what it writes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from .element import Element
from .fields import NeuralField
from .kernels import (
    GaussKernel1D,
    GaussKernel2D,
    KernelFFT,
    LateralInteractions1D,
    LateralInteractions2D,
    MexicanHatKernel1D,
)

ONE_D = (GaussKernel1D, MexicanHatKernel1D, LateralInteractions1D)
LATERAL = (LateralInteractions1D, LateralInteractions2D)  # the kernels with a global term
RTOL = 2e-15  # multiples to the rounding of their amplitudes times one Gaussian


@dataclass(frozen=True)
class Fused:
    """Kernels ``members`` (in file order) whose outputs field ``reader`` adds at its inputs
    ``slots``; ``ratios[i]`` ``(rows, 1)`` the multiple of the first kernel's weights that
    member ``i``'s are, one a variant (or one for all)."""

    members: tuple[str, ...]
    reader: str
    slots: tuple[int, ...]
    ratios: tuple[torch.Tensor, ...]
    lateral: bool  # a member has a global term (a lateral kernel)


def ops(e: Element, prep: dict[str, Any]) -> tuple[dict[str, Any], ...] | None:
    """The passes of a kernel that can join a sum: ``(op,)`` in 1D, ``(y, x)`` in 2D; None for
    any other element, and for a lateral kernel whose inhibition is not 0."""
    if isinstance(e, ONE_D):
        return (prep["op"],)
    if isinstance(e, GaussKernel2D):
        return prep["y"], prep["x"]
    if isinstance(e, LateralInteractions2D):
        if not any(bool((op["w"] == 0).all()) for op in prep["Inh"]):  # as the kernel alone: no inhibition pass
            return None
        return prep["Exc"]
    return None


def _rows(w: torch.Tensor, k: int, batch: int) -> torch.Tensor:
    """Member ``k``'s weights ``(batch, taps)`` from its group's table (one row a variant of each
    member, or one row for all)."""
    return w.expand(batch, *w.shape[1:]) if w.shape[0] == 1 else w[k * batch:(k + 1) * batch]


def _ratio(first: tuple[dict[str, Any], ...], other: tuple[dict[str, Any], ...], kf: int, ko: int,
           batch: int) -> torch.Tensor | None:
    """``(batch, 1)``: how many times ``first``'s weights ``other``'s are, variant by variant, or
    None where they are not multiples (another reach, edge, or shape; the second pass of a 2D
    kernel must be equal)."""
    ratio = None
    if len(first) != len(other):
        return None
    for n, (a, b) in enumerate(zip(first, other)):
        if a["reach"] != b["reach"] or a["circular"] != b["circular"] or a["w"].shape[1] != b["w"].shape[1]:
            return None
        wa, wb = _rows(a["w"], kf, batch), _rows(b["w"], ko, batch)
        if n > 0:  # the pass along the rows: the same weights
            if not torch.equal(wa, wb):
                return None
            continue
        centre = wa[:, a["reach"][0]:a["reach"][0] + 1]
        if bool((centre == 0).any()) or not bool(torch.isfinite(wa).all() and torch.isfinite(wb).all()):
            return None
        ratio = wb[:, a["reach"][0]:a["reach"][0] + 1] / centre
        if not bool(((wb - ratio * wa).abs() <= RTOL * wb.abs()).all()):
            return None
    return ratio


def find(arch: Any, plan: Any, preps: list[dict[str, Any]], batch: int, recorded: set[str]) -> list[Fused]:
    """The sums of kernels the C loop applies as one (see the module docstring)."""
    order = {label: i for i, label in enumerate(arch.labels)}
    readers: dict[str, list[tuple[str, int, str]]] = {}
    for label, connections in arch.inputs.items():
        for j, (source, component) in enumerate(connections):
            readers.setdefault(source, []).append((label, j, component))
    candidates: dict[tuple[str, tuple[int, int]], list[tuple[str, int]]] = {}
    for e in arch.elements:
        gi, k = plan.where[e.label]
        passes = ops(e, preps[gi])
        reads = [r for r in readers.get(e.label, []) if r[2] == "output"]
        if passes is None or e.label in recorded or len(reads) != 1:
            continue
        reader, j, _ = reads[0]
        if not isinstance(arch[reader], NeuralField):
            continue
        candidates.setdefault((reader, tuple(e.size)), []).append((e.label, j))
    out = []
    for (reader, _), members in candidates.items():
        members.sort(key=lambda m: order[m[0]])
        while len(members) > 1:
            group = _take(arch, plan, preps, batch, order, reader, members)
            if group is not None:
                out.append(group)
                members = [m for m in members if m[0] not in group.members]
            else:
                members = members[1:]
    return out


def _take(arch: Any, plan: Any, preps: list[dict[str, Any]], batch: int, order: dict[str, int], reader: str,
          members: list[tuple[str, int]]) -> Fused | None:
    """The longest run of ``members`` from the first that joins one sum, or None."""
    first, j0 = members[0]
    gf, kf = plan.where[first]
    base = ops(arch[first], preps[gf])
    chosen, slots, ratios = [first], [j0], [torch.ones(batch, 1, dtype=base[0]["w"].dtype)]
    sources = {s for s, _ in arch.inputs[first]}
    for label, j in members[1:]:
        go, ko = plan.where[label]
        ratio = _ratio(base, ops(arch[label], preps[go]), kf, ko, batch)
        if ratio is None:
            continue
        span = range(order[first], order[label] + 1)
        touched = sources | {s for s, _ in arch.inputs[label]}
        between = {arch.labels[i] for i in span}
        if order[reader] in span or touched & between:
            break
        chosen.append(label)
        slots.append(j)
        ratios.append(ratio)
        sources = touched
    if len(chosen) < 2:
        return None
    lateral = any(isinstance(arch[m], LATERAL) for m in chosen)
    return Fused(tuple(chosen), reader, tuple(slots), tuple(ratios), lateral)


def pairs(arch: Any, plan: Any, preps: list[dict[str, Any]], batch: int, lanes: int) -> list[tuple[str, str]]:
    """FFT kernels ``(first, second)`` of one spectrum in every variant, on fields of whole
    vectors, that the C loop applies together at the first one's place, as one complex
    transform (:func:`~torchfield.dft.fftc.convolve_pair`): nothing between them writes what the
    second reads or reads what it writes, and neither reads the other."""
    order = {label: i for i, label in enumerate(arch.labels)}
    readers: dict[str, set[str]] = {}
    for label, connections in arch.inputs.items():
        for source, _ in connections:
            readers.setdefault(source, set()).add(label)
    free = [e for e in arch.elements if isinstance(e, KernelFFT) and e.size[0] > 1 and e.size[1] > 1
            and e.size[0] % lanes == 0 and e.size[1] % lanes == 0
            and all(c == "output" and tuple(arch[s].size) == tuple(e.size) for s, c in arch.inputs[e.label])]
    out, taken = [], set()
    for i, one in enumerate(free):
        if one.label in taken:
            continue
        g1, k1 = plan.where[one.label]
        for two in free[i + 1:]:
            if two.label in taken or tuple(two.size) != tuple(one.size):
                continue
            g2, k2 = plan.where[two.label]
            if not torch.equal(_rows(preps[g1]["fft"], k1, batch), _rows(preps[g2]["fft"], k2, batch)):
                continue
            (src1, _), (src2, _) = arch.inputs[one.label][0], arch.inputs[two.label][0]
            between = {arch.labels[j] for j in range(order[one.label] + 1, order[two.label])}
            if src2 in between | {one.label} or src1 == two.label or readers.get(two.label, set()) & between:
                continue
            out.append((one.label, two.label))
            taken |= {one.label, two.label}
            break
    return out


def emit_member(ctx: Any, fused: Fused, label: str, alone: str) -> str:
    """The C statements of member ``label`` of ``fused``: on a call's last step what it does
    alone (and, for the last member, the sum of their outputs into the reader's buffer), on
    the others only its sums, and for the last member the one pass over the sum of the inputs."""
    from . import emit as em

    e = ctx.element[label]
    buffer = ctx.fused_buffer(fused)
    size, cells = tuple(e.size), e.size[0] * e.size[1]
    sums = _sums(ctx, e)
    if label != fused.members[-1]:
        return f"if (last) {alone}\n  else {{\n  {sums}\n  }}"
    outs = [ctx.component(m, "output") for m in fused.members]
    add = " + ".join(f"{o}[i]" for o in outs)
    reads = [ctx.input(m, 0) for m in fused.members]
    ratios = [ctx.row(r) for r in fused.ratios]
    total = " + ".join(f"{r}[0] * {x.at('i', size)}" for r, x in zip(ratios, reads))
    # the lateral kernels' global terms in a cell of their own, which the reader adds (0 where the
    # buffer holds the outputs themselves)
    put, clear = "", ""
    if fused.lateral:
        globals_ = " + ".join(f"{ctx.param(m, 'amplitudeGlobal')} * {ctx.component(m, 'fullSum')}[0]"
                              for m in fused.members if isinstance(ctx.element[m], LATERAL))
        cell = ctx.fused_cell(fused)
        put, clear = f"{cell}[0] = {globals_};", f"{cell}[0] = 0;"
    first = fused.members[0]
    passes = ops(ctx.element[first], ctx.prep(first))
    if len(passes) == 2 and em._stride(ctx, size[1]) == size[1]:
        # rows of whole vectors: the sum straight into a plane, the passes straight into the buffer
        src = ctx.scratch(cells)
        body = f"""{em._over(size, reads)} {src}[i] = {total}; }}
    {em._separable(ctx, first, passes[0], passes[1], size, src, buffer)}"""
    elif len(passes) == 2:
        rows, cols = size
        cp = em._stride(ctx, cols)
        src, plane = ctx.scratch(rows * cp), ctx.scratch(rows * cp)
        body = f"""for (int64_t r = 0; r < {rows}; r++) for (int64_t c = 0; c < {cp}; c++) {{
      const int64_t i = r * {cols} + c; {src}[r * {cp} + c] = c < {cols} ? {total} : 0; }}
    {em._separable(ctx, first, passes[0], passes[1], size, src, plane)}
    for (int64_t r = 0; r < {rows}; r++) for (int64_t c = 0; c < {cols}; c++)
      {buffer}[r * {cols} + c] = {plane}[r * {cp} + c];"""
    else:
        rows, cols = size
        src, acc = ctx.scratch(cells), ctx.scratch(cols)
        one = em._pass_1d(ctx, first, passes[0], cols, f"({src} + r * {cols})", acc)
        body = f"""{em._over(size, reads)} {src}[i] = {total}; }}
    for (int64_t r = 0; r < {rows}; r++) {{
      {one}
      for (int64_t i = 0; i < {cols}; i++) {buffer}[r * {cols} + i] = {acc}[i];
    }}"""
    return f"""if (last) {{
  {alone}
  for (int64_t i = 0; i < {cells}; i++) {buffer}[i] = {add};
  {clear}
  }} else {{
    {sums}
    {body}
    {put}
  }}"""


def _sums(ctx: Any, e: Element) -> str:
    """What a member makes besides its output: a lateral kernel's sums of its input."""
    from . import emit as em

    if isinstance(e, LateralInteractions2D):
        x = ctx.input(e.label, 0)
        sums = em._sums(ctx, x, tuple(e.size), ctx.component(e.label, "verticalSum"),
                        ctx.component(e.label, "horizontalSum"))
        return f"{{\n  {sums}\n  {ctx.component(e.label, 'fullSum')}[0] = total;\n  }}"
    if isinstance(e, LateralInteractions1D):
        return f"{{ {em._total(ctx.input(e.label, 0))} {ctx.component(e.label, 'fullSum')}[0] = total; }}"
    return ""


def prologue(ctx: Any, fused: Fused) -> str:
    """The reader's buffer at the start of a call: the sum of the members' outputs (what the
    state holds), for a reader that runs before them."""
    e = ctx.element[fused.members[0]]
    cells = e.size[0] * e.size[1]
    add = " + ".join(f"{ctx.component(m, 'output')}[i]" for m in fused.members)
    clear = f" {ctx.fused_cell(fused)}[0] = 0;" if fused.lateral else ""
    return f"for (int64_t i = 0; i < {cells}; i++) {ctx.fused_buffer(fused)}[i] = {add};{clear}"
