"""A compiled run's loop over the steps as generated C, with no allocation and no call per step.

cosivina's step updates the elements in file order, each reading the current values of its
inputs. Done in place, in that order, one step needs no buffer of its own: an element reads
the new values of the elements before it and the old values of those after it because that is
what the buffers hold when it runs. :func:`loop` writes that step as C, one block per element
(:mod:`~torchfield.dft.emit`) inside a loop over the batch rows and over the steps, compiles it
once with the system's C compiler (``$CC``, else ``cc``) into a shared library kept in a cache
folder, and calls it through :mod:`ctypes` on the stacked states of a run
(:class:`~torchfield.dft.plan.Plan`). Its noise is the counter noise of
:mod:`~torchfield.dft.counter`, so it gives the numbers of the compiled step to the rounding
of ``log``, ``cos`` and ``sin`` (glibc's vector forms, within 4 ulp, where the machine has
them) and of the sigmoid's own inlined ``exp`` (:mod:`~torchfield.dft.sigmoidc`); kernels of
every reach are summed tap by tap, as the compiled step sums the short ones, and the FFT
kernel is applied by an FFT of the loop's own (:mod:`~torchfield.dft.fftc`). The stimuli of a
field, which no step changes, are added up once a run; the buffers an element works in are
shared with the other elements. A run that continues another with the same prepared kernels
and stimuli uses its program again.

Every element class has a C form. An input the C form does not read (a whole-field kernel of
a broadcast input), a dtype other than float32 and float64, a device other than the CPU, or
a machine without a C compiler leaves the run to ``torch.compile``.
``TORCHFIELD_DFT_NATIVE=0`` (read when the module is first imported) turns the C loop off.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shlex
import shutil
import stat
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from . import fftc, fusion
from .counter import PARITY, ROTATIONS
from .emit import VECTORS, Read, Unsupported, emit
from .fields import NeuralField

Tensor = torch.Tensor
REAL = {torch.float64: "double", torch.float32: "float"}
MATH = {"double": ("exp", "log", "sqrt", "cos", "sin"), "float": ("expf", "logf", "sqrtf", "cosf", "sinf")}
# steps per call, at most, and cells and kernel taps per call (SceneRepresentation, 3.7 million
# a step, runs 72 steps a call, about 30 ms here), so that Ctrl-C stops a long run between calls
CHUNK, CELL_STEPS = 4096, 2**28
CACHE_DAYS = 30.0  # a library no run has loaded for this long is removed from the cache
FLAGS = ("-O3", "-march=native", "-fPIC", "-shared", "-fno-math-errno")
# glibc's libmvec, within 4 ulp of the scalar functions; sin and cos kept apart, as libmvec has
# no vector form of the sincos that the compiler would merge them into
VECTOR_MATH = ("-DTORCHFIELD_VECTOR_MATH", "-fno-builtin-sin", "-fno-builtin-cos", "-fno-builtin-sinf",
               "-fno-builtin-cosf", "-lmvec")
GCC = ("--param", "vect-max-version-for-alias-checks=200")  # a field's loop reads many inputs
ENABLED = os.environ.get("TORCHFIELD_DFT_NATIVE", "1") != "0"  # read once, when the module is imported
FUSE = True  # elements applied together where nothing can tell (torchfield.dft.fusion)
COMPILE_TIMEOUT_S = 600
_LIBRARIES: dict[str, Any] = {}
_CALLING = threading.Lock()

_HEADER = """#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#ifdef TORCHFIELD_VECTOR_MATH
__attribute__((simd("notinbranch"), const)) extern {real} {exp}({real});
__attribute__((simd("notinbranch"), const)) extern {real} {log}({real});
__attribute__((simd("notinbranch"), const)) extern {real} {cos}({real});
__attribute__((simd("notinbranch"), const)) extern {real} {sin}({real});
#endif
typedef {real} real;
#define TORCHFIELD_{upper}
#define EXP {exp}
#define LOG {log}
#define SQRT {sqrt}
#define COS {cos}
#define SIN {sin}
#define LANES ((int64_t)(32 / sizeof(real)))
#define BLOCK ({vectors} * LANES)
typedef real vec __attribute__((vector_size(32)));
static inline vec load(const real *p) {{ vec v; memcpy(&v, p, sizeof v); return v; }}
static inline void store(real *p, vec v) {{ memcpy(p, &v, sizeof v); }}
#ifdef TORCHFIELD_DOUBLE
static inline vec splat(real v) {{ return (vec){{v, v, v, v}}; }}
#else
static inline vec splat(real v) {{ return (vec){{v, v, v, v, v, v, v, v}}; }}
#endif

{threefry}"""


def _threefry() -> str:
    """Threefry-2x32-20 (:func:`~torchfield.dft.counter.threefry2x32`) as C, its rounds written out."""
    lines = ["static inline void threefry(uint32_t k0, uint32_t k1, uint32_t c0, uint32_t c1, "
             "uint32_t *o0, uint32_t *o1) {",
             f"  const uint32_t k2 = k0 ^ k1 ^ {PARITY:#x}u;", "  uint32_t x0 = c0 + k0, x1 = c1 + k1;"]
    keys = ("k0", "k1", "k2")
    for i in range(20):
        r = ROTATIONS[i % 8]
        lines.append(f"  x0 += x1; x1 = ((x1 << {r}) | (x1 >> {32 - r})) ^ x0;")
        if i % 4 == 3:
            s = (i + 1) // 4
            lines.append(f"  x0 += {keys[s % 3]}; x1 += {keys[(s + 1) % 3]} + {s}u;")
    return "\n".join([*lines, "  *o0 = x0; *o1 = x1;", "}"])


@functools.cache
def _machine() -> str:
    """The processor a library is built for (``-march=native``): a cache shared by machines
    with other instruction sets keeps one library for each."""
    try:
        flags = next((line for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("flags")), "")
    except OSError:
        flags = ""
    return f"{platform.machine()} {flags}"


def cache_folder() -> Path:
    """Where compiled loops are kept: ``$TORCHFIELD_CACHE/dft``, else ``~/.cache/torchfield/dft``."""
    root = os.environ.get("TORCHFIELD_CACHE") or Path.home() / ".cache" / "torchfield"
    return Path(root) / "dft"


class Program:
    """The C source of one architecture's loop over the steps, and the tensors it reads and
    writes (pointer ``P[i]`` is ``tensors[i]``). Implements the emitters'
    :class:`~torchfield.dft.emit.Source`."""

    def __init__(self, plan: Any, states: list[dict[str, Tensor]], preps: list[dict[str, Any]],
                 params: list[dict[str, Tensor]], dt: float, keys: dict[int, tuple[Tensor, Tensor]],
                 record: Sequence[tuple[str, str]], steps: int) -> None:
        self.plan, self.arch, self.dt = plan, plan.arch, float(dt)
        self.element = dict(zip(self.arch.labels, self.arch.elements))  # faster than the ModuleList's index
        self.states, self.preps, self.params, self.keys = states, preps, params, keys
        self.batch = next(iter(states[0].values())).shape[1]
        self.tensors: list[Tensor] = []
        self._pointers: dict[int, int] = {}
        self.scratches: list[tuple[int, str]] = []
        self._kinds: dict[str, list[int]] = {}  # the scratch buffers of each kind, in order
        self._components: dict[tuple[str, str], str] = {}
        self.taps = 0  # the kernel taps a step sums, over every element and batch row
        self.dtype = next(iter(states[0].values())).dtype
        self.real = real = REAL[self.dtype]
        self.helpers: list[str] = []
        self.ys = [_trace(self._state(label, component), steps) for label, component in record]
        ys = [self.pointer(y) for y in self.ys]  # the first pointers: a chunk moves them along its steps
        self._buffers: dict[Any, str] = {}
        self._reads = {c for cs in self.arch.inputs.values() for c in cs} | set(record)
        self.fusions = fusion.find(self.arch, plan, preps, self.batch, {label for label, _ in record}) if FUSE else []
        self._member = {m: f for f in self.fusions for m in f.members}
        pairs = fusion.pairs(self.arch, plan, preps, self.batch, fftc.LANES_OF[self.real]) if FUSE else []
        self._pair = {a: (a, b) for a, b in pairs} | {b: (a, b) for a, b in pairs}
        codes = [code for code in (self._emit(label) for label in self.arch.labels) if code]
        self.prologue = [fusion.prologue(self, f) for f in self.fusions]
        copies = []
        for y, (label, component) in zip(ys, record):
            state, k = self._state(label, component), plan.where[label][1]
            per = self._cells(state) * self.batch
            copies.append(f"    memcpy(P{y} + t * {per}, P{self.pointer(state)} + {k * per}, "
                          f"{per} * sizeof(real));")
        self.source = self._source(real, codes, copies)
        # what a step touches: the states' cells and the kernels' taps (so a chunk's time is bounded)
        self.work = sum(t.numel() for t in self.tensors[len(self.ys):] if t.ndim == 4) + self.taps

    def _source(self, real: str, codes: list[str], copies: list[str]) -> str:
        """The library: the buffers as file-scope pointers, each element's step a function of
        its own (small functions compile far faster than one large one), and ``run``."""
        kinds = ["real" if t.is_floating_point() else "int64_t" for t in self.tensors]
        pointers = [f"static {kind} *P{i};" for i, kind in enumerate(kinds)]
        scratches = [f"static {kind} *S{i};" for i, (_, kind) in enumerate(self.scratches)]
        steps = [f"static __attribute__((noinline)) void e{i}(const int64_t step, const int last) {{\n"
                 f"  (void)step; (void)last;\n"
                 f"  for (int64_t b = 0; b < {self.batch}; b++) {code}\n}}" for i, code in enumerate(codes)]
        prologue = [f"  if (ok) for (int64_t b = 0; b < {self.batch}; b++) {{ {code} }}" for code in self.prologue]
        take = [f"  P{i} = ({kind} *)P[{i}];" for i, kind in enumerate(kinds)]
        # on cache lines: a vector load that straddles two is slower (the FFT's planes a third)
        allocate = [f"  {{ void *p = 0; ok = ok && !posix_memalign(&p, 64, ({max(n, 1)} * sizeof({kind}) + 63) "
                    f"/ 64 * 64); S{i} = ({kind} *)p; }}" for i, (n, kind) in enumerate(self.scratches)]
        free = [f"  free(S{i}); S{i} = 0;" for i in range(len(self.scratches))]
        functions = dict(zip(("exp", "log", "sqrt", "cos", "sin"), MATH[real]))
        header = _HEADER.format(real=real, upper=real.upper(), vectors=VECTORS, threefry=_threefry(), **functions)
        return "\n".join([
            header, *pointers, *scratches, *self.helpers, *steps,
            "int run(void **P, const int64_t *steps, int64_t count) {", *take, "  int ok = 1;", *allocate,
            *prologue,
            "  for (int64_t t = 0; ok && t < count; t++) {", "    const int64_t step = steps[t]; (void)step;",
            "    const int last = t + 1 == count;",
            *(f"    e{i}(step, last);" for i in range(len(codes))), *copies, "  }", *free, "  return !ok;", "}", ""])

    # -- the emitters' view -------------------------------------------------------------------

    def pointer(self, tensor: Tensor) -> int:
        """The index of ``tensor`` (contiguous) in ``P``, added once."""
        if id(tensor) not in self._pointers:
            if not tensor.is_contiguous():
                raise Unsupported("a buffer that is not contiguous")
            if tensor.is_floating_point() and tensor.dtype != self.dtype:
                raise Unsupported(f"a buffer of {tensor.dtype} in a run of {self.dtype}")
            self._pointers[id(tensor)] = len(self.tensors)
            self.tensors.append(tensor)
        return self._pointers[id(tensor)]

    @staticmethod
    def _cells(t: Tensor) -> int:
        return t.shape[-2] * t.shape[-1]

    def _state(self, label: str, component: str) -> Tensor:
        gi, _ = self.plan.where[label]
        return self.states[gi][component]

    def _row(self, label: str) -> str:
        _, k = self.plan.where[label]
        return f"({k} * {self.batch} + b)"

    def component(self, label: str, name: str) -> str:
        if (label, name) not in self._components:
            t = self._state(label, name)
            self._components[label, name] = f"(P{self.pointer(t)} + {self._row(label)} * {self._cells(t)})"
        return self._components[label, name]

    def param(self, label: str, name: str) -> str:
        gi, _ = self.plan.where[label]
        t = self.params[gi][name]
        if t.ndim != 1:
            raise Unsupported(f"the parameter {name} of {label} holds more than one value a row")
        return f"P{self.pointer(t)}[{self._row(label)}]"

    def inputs(self, label: str) -> int:
        return len(self.arch.inputs[label])

    def input(self, label: str, j: int) -> Read:
        source, component = self.arch.inputs[label][j]
        gi, _ = self.plan.where[source]
        if component in self.states[gi]:
            t = self.states[gi][component]
            return Read(self.component(source, component), t.shape[-2], t.shape[-1])
        if component == "h" and isinstance(self.element[source], NeuralField):
            return Read(f"(&{self.param(source, 'h')})", 1, 1)
        raise Unsupported(f"the component {component} of {source}")

    def prep(self, label: str) -> dict[str, Any]:
        return self.preps[self.plan.where[label][0]]

    def weights(self, label: str, op: dict[str, Any]) -> str:
        size = self.element[label].size
        return self.array(label, op["w"], op["w"].shape[1] * size[0] * size[1])

    def noise_key(self, label: str) -> tuple[str, str]:
        gi, _ = self.plan.where[label]
        k0, k1 = self.keys[gi]
        return f"P{self.pointer(k0)}[{self._row(label)}]", f"P{self.pointer(k1)}[{self._row(label)}]"

    def array(self, label: str, table: Tensor, work: int) -> str:
        """Row ``b`` of ``table`` ``(1 or rows, n)``, one row for every variant or one for all; a
        step of the element works ``work`` values of it (the bound on a chunk's steps)."""
        gi, _ = self.plan.where[label]
        rows = len(self.plan.groups[gi].members) * self.batch
        if table.shape[0] not in (1, rows):
            raise Unsupported("a table of another batch")
        row = self._row(label) if table.shape[0] == rows else "0"
        self.taps += work * self.batch
        return f"(P{self.pointer(table.contiguous())} + {row} * {table.shape[1]})"

    def stimuli(self, label: str) -> tuple[list[int], Read | None]:
        """The inputs of ``label`` that no step changes (the stimuli) and their sum at its size,
        made here once a run (None where it is 0 everywhere)."""
        size = tuple(self.element[label].size)
        fixed, total = [], None
        for j, (source, component) in enumerate(self.arch.inputs[label]):
            gi, k = self.plan.where[source]
            if not self.plan.groups[gi].element.fixed_output or component not in self.states[gi]:
                continue
            t = self.states[gi][component][k]  # (B, rows, cols)
            t = t.expand(self.batch, *size) if tuple(t.shape[-2:]) != size else t
            fixed.append(j)
            total = t if total is None else total + t
        if total is None or not bool(total.any()):
            return fixed, None
        total = total.contiguous()
        return fixed, Read(f"(P{self.pointer(total)} + b * {size[0] * size[1]})", *size)

    def need(self, helpers: str) -> None:
        if helpers not in self.helpers:
            self.helpers.append(helpers)

    def _emit(self, label: str) -> str:
        self._slot: dict[str, int] = {}  # an element's scratch buffers, counted by kind
        alone = emit(self, self.element[label])
        if label in self._member:
            return fusion.emit_member(self, self._member[label], label, alone)
        return alone

    def fused(self, label: str) -> tuple[set[int], list[Read]]:
        """The inputs of field ``label`` that it reads as sums of kernels (:mod:`~torchfield.dft.fusion`),
        and the buffers that hold those sums."""
        slots, reads = set(), []
        for f in self.fusions:
            if f.reader == label:
                slots |= set(f.slots)
                size = self.element[f.members[0]].size
                reads.append(Read(self.fused_buffer(f), size[0], size[1]))
                if f.lateral:
                    reads.append(Read(self.fused_cell(f), 1, 1))
        return slots, reads

    def paired(self, label: str) -> tuple[str, str] | None:
        """The FFT kernels ``(first, second)`` applied together (:func:`~torchfield.dft.fusion.pairs`)
        where ``label`` is one of them, else None."""
        return self._pair.get(label)

    def _kept(self, key: Any, cells: int) -> str:
        """Row ``b`` of a buffer of ``cells`` values a row that holds its values from step to
        step within a call: its own, not shared with other elements; made once for ``key``."""
        if key not in self._buffers:
            self.scratches.append((cells * self.batch, "real"))
            self._buffers[key] = f"S{len(self.scratches) - 1}"
        return f"({self._buffers[key]} + b * {cells})"

    def fused_buffer(self, f: fusion.Fused) -> str:
        """Row ``b`` of the buffer that holds the sum ``f`` from step to step within a call."""
        size = self.element[f.members[0]].size
        return self._kept(("sum", id(f)), size[0] * size[1])

    def fused_cell(self, f: fusion.Fused) -> str:
        """Row ``b`` of the cell that holds the global terms of the sum ``f`` (see :mod:`~torchfield.dft.fusion`)."""
        return self._kept(("cell", id(f)), 1)

    def read(self, label: str, component: str) -> bool:
        """Whether a step reads ``component`` of ``label``: an element takes it as an input, or the run records it."""
        return (label, component) in self._reads

    def row(self, table: Tensor) -> str:
        """Row ``b`` of a ``(batch, n)`` table."""
        return f"(P{self.pointer(table.contiguous())} + b * {table.shape[1]})"

    def scratch(self, cells: int, kind: str = "real") -> str:
        """A buffer of ``cells`` values that holds nothing between elements: the ``k``-th
        buffer of a kind that one element asks for is the ``k``-th that every element gets, as
        large as the largest of them (so that the step's working set stays small)."""
        k = self._slot.get(kind, 0)
        self._slot[kind] = k + 1
        same = self._kinds.setdefault(kind, [])
        if k < len(same):
            i = same[k]
            self.scratches[i] = (max(self.scratches[i][0], cells), kind)
            return f"S{i}"
        same.append(len(self.scratches))
        self.scratches.append((cells, kind))
        return f"S{len(self.scratches) - 1}"


def _build(source: str, compiler: list[str], library: Path) -> None:
    """Compile ``source`` into ``library``, with the fastest flags the compiler takes; the file
    appears whole or not at all, so runs that share the cache never load half a library."""
    library.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=library.parent) as scratch:
        code, built = Path(scratch) / "loop.c", Path(scratch) / "loop.so"
        code.write_text(source)
        for extra in ((*GCC, *VECTOR_MATH), VECTOR_MATH, ()):
            try:
                done = subprocess.run([*compiler, *FLAGS, *extra, "-o", str(built), str(code), "-lm"],
                                      capture_output=True, text=True, timeout=COMPILE_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                raise Unsupported(f"the C compiler took more than {COMPILE_TIMEOUT_S} s") from None
            if done.returncode == 0:
                break
        if done.returncode != 0:
            raise Unsupported(f"the C compiler failed: {done.stderr[-500:]}")
        with open(built, "rb") as f:
            os.fsync(f.fileno())
        os.replace(built, library)
    _prune(library.parent)


def _prune(folder: Path, days: float = CACHE_DAYS) -> None:
    """Remove the libraries of ``folder`` that no run has loaded for ``days`` (a load touches
    its library); another process's removal, or a file it holds, is left alone."""
    old = time.time() - days * 86400
    for path in folder.glob("loop_*.so"):
        try:
            if path.stat().st_mtime < old:
                path.unlink()
        except OSError:
            continue


def _whole(library: Path) -> bool:
    """Whether ``library`` is an ELF file as long as its header says (a copy cut short would
    crash the loader, not raise)."""
    try:
        data = library.read_bytes()
    except OSError:
        return False
    if data[:4] != b"\x7fELF" or data[4] != 2 or len(data) < 64:  # 64-bit ELF
        return sys.platform != "linux" and len(data) > 0  # other formats are left to the loader
    order = "little" if data[5] == 1 else "big"
    sections, size, count = (int.from_bytes(data[a:b], order) for a, b in ((0x28, 0x30), (0x3A, 0x3C), (0x3C, 0x3E)))
    return len(data) >= sections + size * count


def _load(library: Path) -> Any:
    try:
        os.utime(library)  # used now: kept by the cache's pruning
    except OSError:
        pass
    function = ctypes.CDLL(str(library)).run
    function.restype = ctypes.c_int
    function.argtypes = [ctypes.POINTER(ctypes.c_void_p), ctypes.c_void_p, ctypes.c_int64]
    return function


def _private_temporary() -> Path:
    """A cache folder in the temporary folder that only this user can write: made with mode
    0700, and refused where it exists with another owner or where others can write it."""
    uid = os.getuid() if hasattr(os, "getuid") else 0
    folder = Path(tempfile.gettempdir()) / f"torchfield-{uid}"
    folder.mkdir(mode=0o700, exist_ok=True)
    info = folder.lstat()
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != uid or info.st_mode & 0o022:
        raise Unsupported(f"{folder} belongs to another user or others can write it")
    return folder / "dft"


def _compile(source: str) -> Any:
    """The ``run`` function of ``source`` compiled, from the cache where it was compiled before
    (a cache folder that cannot be written falls back to a private one in the temporary folder;
    a library in it that cannot be loaded is built again). A source that failed to build is not
    tried again in this process."""
    compiler = shlex.split(os.environ.get("CC") or "cc")
    digest = hashlib.sha256("\n".join([*compiler, *FLAGS, *GCC, *VECTOR_MATH, _machine(), source]).encode()
                            ).hexdigest()[:24]
    if digest in _LIBRARIES:
        if _LIBRARIES[digest] is None:
            raise Unsupported("this loop failed to build before")
        return _LIBRARIES[digest]
    if not compiler or shutil.which(compiler[0]) is None:
        _LIBRARIES[digest] = None
        raise Unsupported(f"no C compiler ({os.environ.get('CC') or 'cc'})")
    name = f"loop_{digest}.so"
    for folder in (cache_folder, _private_temporary):
        try:
            library = folder() / name
            if not (library.exists() and _whole(library)):
                _build(source, compiler, library)
            _LIBRARIES[digest] = _load(library)
            return _LIBRARIES[digest]
        except (OSError, AttributeError):  # an unwritable folder, a library without `run`
            continue
        except Unsupported:  # the compiler failed, or the temporary folder is not private
            break
    _LIBRARIES[digest] = None
    raise Unsupported("the loop could not be built or loaded")


@dataclass(frozen=True)
class _Made:
    """A program made for one run, kept to be used again by the next run that has the same
    prepared kernels and stimuli (the same objects), batch, dtype, step and record: its
    library, and where each of its pointers comes from in a run (``("s", group, component)``
    a state, ``("p", group, name)`` a parameter, ``("k", group, i)`` a noise key, ``("y", j)``
    a recording, ``("t", tensor)`` a table made from the kernels and stimuli)."""

    key: tuple[Any, ...]
    held: tuple[Any, ...]  # what the key names by identity, kept alive so that no id is reused
    function: Any
    where: tuple[tuple[Any, ...], ...]
    ys: tuple[tuple[str, str], ...]
    work: int


def _key(plan: Any, states: list[dict[str, Tensor]], preps: list[dict[str, Any]], params: list[dict[str, Tensor]],
         dt: float, keys: dict[int, tuple[Tensor, Tensor]], record: Sequence[tuple[str, str]]
         ) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
    """What a program depends on beyond the values it reads at run time: the prepared kernels
    and the stimuli (by identity: the loop is made from their values), the layout of every
    state and parameter, the step and the record."""
    fixed = tuple(v for g, s in zip(plan.groups, states) if g.element.fixed_output for v in s.values())
    layout = tuple((k, v.shape, v.dtype, v.is_contiguous()) for part in (states, params) for d in part
                   for k, v in d.items())
    key = (tuple(map(id, preps)), tuple(map(id, fixed)), layout, tuple(keys), float(dt), tuple(record))
    return key, (tuple(preps), fixed)


def _where(program: Program, states: list[dict[str, Tensor]], params: list[dict[str, Tensor]],
           keys: dict[int, tuple[Tensor, Tensor]]) -> tuple[tuple[Any, ...], ...]:
    """Where each of ``program``'s tensors comes from (:class:`_Made`)."""
    found: dict[int, tuple[Any, ...]] = {}
    for j, y in enumerate(program.ys):
        found[id(y)] = ("y", j)
    for gi, (k0, k1) in keys.items():
        found.setdefault(id(k0), ("k", gi, 0))
        found.setdefault(id(k1), ("k", gi, 1))
    for part, tag in ((params, "p"), (states, "s")):
        for gi, d in enumerate(part):
            for name, v in d.items():
                found.setdefault(id(v), (tag, gi, name))
    return tuple(found.get(id(t), ("t", t)) for t in program.tensors)


def _trace(state: Tensor, steps: int) -> Tensor:
    """The buffer a recorded component ``(G, B, rows, cols)`` is copied into: ``(steps, B, rows, cols)``."""
    return state.new_empty(steps, *state.shape[1:])


def _found(where: tuple[Any, ...], ys: list[Tensor], states: list[dict[str, Tensor]],
           params: list[dict[str, Tensor]], keys: dict[int, tuple[Tensor, Tensor]]) -> Tensor:
    """The tensor of a run that a program's pointer ``where`` names (:class:`_Made`)."""
    tag = where[0]
    if tag == "y":
        return ys[where[1]]
    if tag == "s":
        return states[where[1]][where[2]]
    if tag == "p":
        return params[where[1]][where[2]]
    if tag == "k":
        return keys[where[1]][where[2]]
    return where[1]


def loop(plan: Any, states: list[dict[str, Tensor]], preps: list[dict[str, Any]], params: list[dict[str, Tensor]],
         dt: float, keys: dict[int, tuple[Tensor, Tensor]], steps: Tensor, record: Sequence[tuple[str, str]]
         ) -> tuple[list[dict[str, Tensor]], list[Tensor]] | None:
    """:meth:`~torchfield.dft.plan.Plan.loop` as generated C: the states after the steps
    numbered ``steps`` ``(K,)`` and each recorded value after each step ``(K, B, rows, cols)``,
    or None where the C loop cannot run the architecture (see the module docstring). A run
    that continues another (the same prepared kernels and stimuli) uses its program again."""
    first = next(iter(states[0].values()))
    if not ENABLED or first.dtype not in REAL or first.device.type != "cpu":
        return None
    own = [{k: v.clone(memory_format=torch.contiguous_format) if not g.element.fixed_output else v.contiguous()
            for k, v in s.items()} for g, s in zip(plan.groups, states)]
    flat = [{k: v.contiguous() for k, v in p.items()} for p in params]
    numbers = steps.to(torch.int64).contiguous()
    key, held = _key(plan, own, preps, flat, dt, keys, record)
    made = getattr(plan, "_native_made", None)
    if made is None or made.key != key:
        try:
            program = Program(plan, own, preps, flat, dt, keys, record, len(numbers))
            function = _compile(program.source)
        except Unsupported:
            return None
        made = _Made(key, held, function, _where(program, own, flat, keys), tuple(record), program.work)
        plan._native_made = made
    ys = [_trace(own[plan.where[label][0]][component], len(numbers)) for label, component in made.ys]
    tensors = [_found(w, ys, own, flat, keys) for w in made.where]
    recorded = {i for i, w in enumerate(made.where) if w[0] == "y"}
    chunk = max(1, min(CHUNK, CELL_STEPS // max(1, made.work)))
    for start in range(0, len(numbers), chunk):
        count = min(chunk, len(numbers) - start)
        pointers = [t[start:].data_ptr() if i in recorded else t.data_ptr() for i, t in enumerate(tensors)]
        array = (ctypes.c_void_p * max(len(pointers), 1))(*pointers)
        with _CALLING:  # a library's buffers are file-scope: one call at a time
            failed = made.function(array, numbers[start:].data_ptr(), count)
        if failed:
            raise MemoryError("the compiled DFT loop could not allocate its scratch buffers")
    return own, ys
