"""Chunks of the branch-free simulator compiled ahead of time, kept in a persistent cache.

A chunk (:func:`plants.chunked.simulate_chunked`) is exported with ``torch.export`` and
compiled by AOTInductor into a shared library, once per system, shape, dtype and setting,
and stored under :func:`cache_dir`. A later call, in this process or another, loads it in
milliseconds. The module's parameters and buffers are the program's inputs, handed in at
every call, so one compiled chunk serves every value of them (evolution changes parameters
between calls). As constants they would not: inductor inlines a 0-d constant's value and
folds arithmetic on constants into the program, and loading new constants redoes neither.

Only runs without gradients use it: AOTInductor compiles inference code. A chunk that
cannot be exported (an unsupported construct in a user's system) runs eagerly instead, with
a warning naming the cause.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import torch
from torch import nn
from torch.nn.utils.stateless import _reparametrize_module
from torch.utils import _pytree as pytree

import torchfield
from torchfield.lattice import held_parts, held_tensors, holding_given

ENV = "TORCHFIELD_CACHE"
_LOADED: dict[str, object] = {}
_LOCK = threading.Lock()


def cache_dir() -> Path:
    """Where compiled chunks are kept: ``$TORCHFIELD_CACHE``, else ``~/.cache/torchfield/chunks``."""
    given = os.environ.get(ENV)
    return Path(given) if given else Path.home() / ".cache" / "torchfield" / "chunks"


def enabled() -> bool:
    """Whether chunks are compiled: yes, unless ``$TORCHFIELD_COMPILE`` is ``0`` (the test suite
    sets it, so that its many small shapes run eagerly on the same branch-free code). With
    ``always``, a chunk missing from the cache is compiled whatever the run's length."""
    return os.environ.get("TORCHFIELD_COMPILE", "1") != "0"


def warn_eager(what: str, err: BaseException, stacklevel: int) -> None:
    """Warn that ``what`` could not be compiled (``err``'s type and first line) and runs eagerly."""
    first = str(err).splitlines()[0] if str(err) else ""
    warnings.warn(f"{what} could not be compiled ({type(err).__name__}: {first}); it runs eagerly", RuntimeWarning,
                  stacklevel=stacklevel + 1)


def always() -> bool:
    """Whether ``$TORCHFIELD_COMPILE`` is ``always``: compile whatever a run's length."""
    return os.environ.get("TORCHFIELD_COMPILE", "1") == "always"


def _stable(text: str) -> str:
    """``text`` without memory addresses (a function's repr names one), which change from process to process."""
    return re.sub(r" at 0x[0-9a-fA-F]+", "", text)


def structure(module: nn.Module) -> str:
    """What of ``module`` a traced chunk bakes in, as text: each submodule's class, its plain
    settings (numbers, strings, settings dataclasses) and its tensors' shapes and dtypes (their
    values are handed in at each call)."""
    parts = []
    for name, m in module.named_modules():
        plain = sorted((k, _stable(repr(v))) for k, v in vars(m).items() if not k.startswith("_") and (
            isinstance(v, (bool, int, float, str, tuple, type(None))) or dataclasses.is_dataclass(v)))
        tensors = [(k, t.dtype, tuple(t.shape)) for k, t in (*m._parameters.items(), *m._buffers.items())
                   if t is not None]
        code = [(k, getattr(v, "__qualname__", type(v).__qualname__)) for k, v in vars(m).items()
                if callable(v) and not isinstance(v, (nn.Module, type)) and not k.startswith("_")]
        # a tensor held as a plain attribute is baked into the program: its values are part of the key
        held = [(k, hashlib.sha256(v.detach().cpu().contiguous().numpy().tobytes()).hexdigest()[:16], v.dtype,
                 tuple(v.shape)) for k, v in vars(m).items() if isinstance(v, torch.Tensor)]
        code += held
        parts.append(f"{name}:{type(m).__module__}.{type(m).__qualname__}:{plain}:{tensors}:{code}")
    return ";".join(parts)


_DIGESTS: dict[str, str] = {}


def _file_digest(path: str) -> str:
    if path not in _DIGESTS:
        _DIGESTS[path] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return _DIGESTS[path]


_PACKAGE_FILES: list[str] = []  # torchfield's and plants' sources, listed once a process


def source_digest(owner: nn.Module) -> str:
    """A digest of the code a chunk is made of (torchfield, plants, and the modules that define
    ``owner``'s submodules), so that edited code never loads a stale chunk."""
    if not _PACKAGE_FILES:
        _PACKAGE_FILES.extend(str(f) for package in (torchfield, sys.modules[__package__])
                              for f in Path(package.__file__).parent.rglob("*.py"))
    files = set(_PACKAGE_FILES)
    for m in owner.modules():
        source = getattr(sys.modules.get(type(m).__module__), "__file__", None)
        if source:
            files.add(source)
    h = hashlib.sha256(torch.__version__.encode())
    for f in sorted(files):
        h.update(f.encode() + _file_digest(f).encode())
    return h.hexdigest()


def _tensors(owner: nn.Module) -> dict[str, torch.Tensor]:
    """The owner's parameters and buffers by name (a shared tensor under each of its names)."""
    return {**dict(owner.named_parameters(remove_duplicate=False)), **dict(owner.named_buffers(remove_duplicate=False))}


class _Chunk(nn.Module):
    """The chunk as a module over the system's owner. Its inputs are the kernels the run holds
    (so the program never rebuilds them), then the owner's parameters and buffers (named by
    ``names``), then the chunk's own."""

    def __init__(self, owner: nn.Module, fn: Callable, steps: int, held: list, names: tuple[str, ...]) -> None:
        super().__init__()
        self.owner = owner
        self.fn = fn
        self.steps = steps
        self.held = held
        self.names = names

    def forward(self, *args):
        count = sum(len(held_tensors(value)) for _, _, value in self.held)
        values = dict(zip(self.names, args[count:count + len(self.names)]))
        with holding_given(self.owner, self.held, args[:count]), _reparametrize_module(self.owner, values):
            return self.fn(*args[count + len(self.names):], self.steps)


def _signature(args: tuple) -> str:
    parts = []
    for a in args:
        if isinstance(a, torch.Tensor):
            parts.append(f"{a.dtype}{tuple(a.shape)}{a.device.type}")
        else:
            parts.append(repr(a))
    return ";".join(parts)


def _shapes(x: object, leaves: list[torch.Tensor]) -> object:
    """``x``'s tensors appended to ``leaves`` (in pytree's order: tuples and lists in order), and
    what a program of ``x`` depends on, as a hashable value: its structure and each tensor's
    dtype, shape and device. ``TypeError`` for any other leaf, ``None`` included (a program's
    inputs are tensors)."""
    if isinstance(x, torch.Tensor):
        leaves.append(x)
        return x.dtype, x.shape, x.device
    if type(x) is tuple or type(x) is list:
        return type(x), tuple(_shapes(v, leaves) for v in x)
    raise TypeError(f"not a tensor, a tuple or a list: {type(x).__name__}")


def _builder(spec: pytree.TreeSpec) -> Callable[[Iterator[torch.Tensor]], object]:
    """A function that rebuilds ``spec``'s structure from an iterator over its leaves (tuples
    built here, pytree's own unflatten for any other node)."""
    if spec.is_leaf():
        return next
    if spec.type is tuple:
        parts = [_builder(child) for child in spec.children()]
        return lambda leaves: tuple(part(leaves) for part in parts)
    return lambda leaves: pytree.tree_unflatten([next(leaves) for _ in range(spec.num_leaves)], spec)


PAYOFF_SECONDS = 60.0  # runs predicted to take longer eagerly compile their chunk (40 to 300 s, once a shape)
_SPENT: dict[str, float] = {}  # predicted eager seconds of each chunk's earlier runs in this process


def chunk_runner(owner: nn.Module, describe: str, prepare: Callable, *, payoff: float | None = None
                 ) -> Callable[[Callable, int], Callable]:
    """A ``runner`` for :mod:`plants.chunked` that runs the chunk compiled.

    A chunk already in the cache is loaded and used. One that is not is compiled only where its
    runs in this process would take longer than ``payoff`` seconds eagerly, each judged from
    its first chunk run eagerly: a long run compiles at once, a tuner's many shorter walks of
    one shape once they add up to that; a few short runs stay eager. The chunk's inputs and
    outputs are tensors or tuples of them.

    Args:
        owner: the module whose parameters and buffers the system reads (the walker).
        describe: what else decides the code (the hip law's structure, the recording), as text.
        prepare: ``prepare(*chunk_args)``, which builds what the system holds for the run (the
            fields' kernels, inside the caller's :func:`torchfield.lattice.holding`); they are
            handed to the program as inputs, so it never rebuilds them.

        payoff: eager seconds (predicted) above which a missing chunk is compiled (default
            :data:`PAYOFF_SECONDS`); ``0`` compiles it at once.
    """

    def wrap(fn: Callable, calls: int) -> Callable:
        state: dict = {"keys": {}, "eager": set()}  # a run may call the chunk at more than one batch size

        def run(*args):
            steps, inputs = args[-1], args[:-1]
            leaves: list[torch.Tensor] = []
            try:
                shapes = _shapes(inputs, leaves)
            except TypeError:
                return fn(*args)
            if shapes in state["eager"]:
                return fn(*args)
            # a compiled program assumes its inputs' strides: it is built, and called, on row-major ones
            leaves = [a.contiguous() for a in leaves]
            if "held" not in state:
                prepare(*inputs)  # the run's kernels, built once (outside the program) and handed in
                state["held"] = held = held_parts(owner)
                state["kernels"] = [t.detach().contiguous() for _, _, value in held for t in held_tensors(value)]
                named = _tensors(owner)
                state["names"] = names = tuple(named)
                state["kernels"] += [t.detach().contiguous() for t in named.values()]
            held, kernels, names = state["held"], state["kernels"], state["names"]
            key = state["keys"].get(shapes)
            if key is None:
                spec = pytree.tree_flatten(inputs)[1]
                key = state["keys"][shapes] = hashlib.sha256("|".join([
                    source_digest(owner), describe, str(steps), _signature(tuple(kernels)), _signature(tuple(leaves)),
                    str(spec), str([(type(m).__qualname__, name) for m, name, _ in held]), str(names),
                    torchfield.__version__,
                ]).encode()).hexdigest()[:32]
            if key not in _LOADED and not (cache_dir() / f"{key}.pt2").is_file() and not always():
                start = time.perf_counter()
                out = fn(*args)
                spent = _SPENT.get(key, 0.0) + (time.perf_counter() - start) * calls
                if spent < (PAYOFF_SECONDS if payoff is None else payoff):
                    _SPENT[key] = spent
                    state["eager"].add(shapes)
                    return out
                _program(key, owner, fn, steps, held, names, (*kernels, *_rows(inputs)))  # the rest of the run uses it
                return out
            program = _LOADED.get(key) or _program(key, owner, fn, steps, held, names, (*kernels, *_rows(inputs)))
            if program is None:
                return fn(*args)
            return program.run([*kernels, *leaves])

        return run

    return wrap


class _Program:
    """A loaded chunk, called on flat tensors; it hands back the chunk's outputs in their structure."""

    def __init__(self, path: Path) -> None:
        self.loader = torch._C._aoti.AOTIModelPackageLoader(str(path), "model", False, 1, -1)
        self.build = _builder(pytree.treespec_loads(self.loader.get_call_spec()[1]))

    def run(self, leaves: list[torch.Tensor]) -> tuple:
        """The outputs for the inputs' tensors ``leaves``, row-major, as the program was built on."""
        return tuple(self.build(iter(self.loader.run(leaves))))


def _rows(inputs: tuple) -> tuple:
    """``inputs`` with every tensor row-major."""
    return pytree.tree_map(lambda a: a.contiguous() if isinstance(a, torch.Tensor) else a, inputs)


def _program(key: str, owner: nn.Module, fn: Callable, steps: int, held: list, names: tuple[str, ...],
             inputs: tuple):
    with _LOCK:
        if key in _LOADED:
            return _LOADED[key]
        path = cache_dir() / f"{key}.pt2"
        try:
            if not path.is_file():
                _build(path, owner, fn, steps, held, names, inputs)
            program = _Program(path)
        except Exception as err:  # an unsupported construct: run eagerly rather than fail
            warn_eager("a simulation chunk", err, stacklevel=4)
            program = None
        _LOADED[key] = program
        return program


def _build(path: Path, owner: nn.Module, fn: Callable, steps: int, held: list, names: tuple[str, ...],
           inputs: tuple) -> None:
    """Export and compile the chunk into ``path``, atomically: a second process never loads half a file."""
    import torch._inductor

    path.parent.mkdir(parents=True, exist_ok=True)
    exported = torch.export.export(_Chunk(owner, fn, steps, held, names), tuple(inputs), strict=False)
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.pt2")
    try:
        torch._inductor.aoti_compile_and_package(exported, package_path=str(tmp))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
