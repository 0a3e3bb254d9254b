"""What a run is made of, by name and digest: the functions, modules and tensors that decide its results.

A run folder's config records them so that a resume with a different fitness, start set,
plant or controller is refused instead of mixing two experiments in one log. The digest is
the same in every process of the same Python: a function's is taken over its compiled code
(constants and the names it reads included), its defaults and the values its closure holds;
a module's over its class, its plain settings and its tensors; a tensor's over its dtype,
shape and values.
"""

from __future__ import annotations

import functools
import hashlib
import re
import types
from typing import Any

import torch
from torch import nn

_ADDRESS = re.compile(r" at 0x[0-9a-fA-F]+")
_PLAIN = (bool, int, float, complex, str, bytes, type(None))


def identity(value: Any, *, values: bool = True) -> dict[str, str]:
    """``{"name", "digest"}`` of a function, module or tensor (anything else by its type and repr).

    Args:
        value: what to identify.
        values: for a module, whether its tensors' values count (``False``: only their names,
            shapes and dtypes, for a module whose values a checkpoint restores).
    """
    h = hashlib.sha256()
    _feed(h, value, values, set())
    return {"name": _name(value), "digest": h.hexdigest()[:32]}


def _name(value: Any) -> str:
    if isinstance(value, torch.Tensor):
        return f"tensor{tuple(value.shape)} {str(value.dtype).removeprefix('torch.')}"
    if isinstance(value, functools.partial):
        return f"partial({_name(value.func)})"
    if isinstance(value, (types.FunctionType, types.MethodType, types.BuiltinFunctionType)):
        return f"{getattr(value, '__module__', None) or '?'}.{value.__qualname__}"
    kind = type(value)
    return f"{kind.__module__}.{kind.__qualname__}"


def _feed(h: Any, value: Any, values: bool, seen: set[int]) -> None:
    """Add ``value`` to the hash ``h``, walking containers, code and modules (each object once)."""
    if isinstance(value, _PLAIN):
        h.update(f"{type(value).__name__}:{value!r};".encode())
        return
    if id(value) in seen:
        h.update(b"<seen>;")
        return
    seen.add(id(value))
    if isinstance(value, torch.Tensor):
        h.update(f"tensor{str(value.dtype)}{tuple(value.shape)}".encode())
        if values:
            h.update(value.detach().cpu().contiguous().numpy().tobytes() if value.dtype != torch.bfloat16
                     else value.detach().float().cpu().numpy().tobytes())
    elif isinstance(value, nn.Module):
        _module(h, value, values, seen)
    elif isinstance(value, (list, tuple, set, frozenset)):
        h.update(f"{type(value).__name__}[".encode())
        for item in sorted(value, key=repr) if isinstance(value, (set, frozenset)) else value:
            _feed(h, item, values, seen)
        h.update(b"]")
    elif isinstance(value, dict):
        h.update(b"{")
        for key in sorted(value, key=repr):
            _feed(h, key, values, seen)
            _feed(h, value[key], values, seen)
        h.update(b"}")
    elif isinstance(value, functools.partial):
        h.update(b"partial")
        _feed(h, value.func, values, seen)
        _feed(h, value.args, values, seen)
        _feed(h, value.keywords, values, seen)
    elif isinstance(value, types.MethodType):
        h.update(b"method")
        _feed(h, value.__func__, values, seen)
        _feed(h, value.__self__, values, seen)
    elif isinstance(value, types.FunctionType):
        h.update(_name(value).encode())
        _code(h, value.__code__)
        _feed(h, value.__defaults__, values, seen)
        _feed(h, value.__kwdefaults__, values, seen)
        for cell in value.__closure__ or ():
            try:
                _feed(h, cell.cell_contents, values, seen)
            except ValueError:  # an empty cell
                h.update(b"<empty>;")
    elif isinstance(value, types.CodeType):
        _code(h, value)
    elif isinstance(value, (type, types.ModuleType, types.BuiltinFunctionType)):
        h.update(f"{_name(value)}:{getattr(value, '__qualname__', getattr(value, '__name__', ''))};".encode())
    elif callable(value) and hasattr(value, "__dict__"):  # a callable object: its class and its settings
        h.update(_name(value).encode())
        call = getattr(type(value).__call__, "__code__", None)
        if call is not None:
            _code(h, call)
        _feed(h, vars(value), values, seen)
    else:
        h.update(f"{_name(value)}:{_ADDRESS.sub('', repr(value))};".encode())


def _module(h: Any, module: nn.Module, values: bool, seen: set[int]) -> None:
    for name, m in module.named_modules(remove_duplicate=False):
        kind = type(m)
        h.update(f"module {name} {kind.__module__}.{kind.__qualname__};".encode())
        for key, item in sorted(vars(m).items()):
            if not key.startswith("_") and isinstance(item, (*_PLAIN, tuple)):
                _feed(h, key, values, seen)
                _feed(h, item, values, seen)
        for key, t in (*m._parameters.items(), *m._buffers.items()):
            h.update(f"{key}:".encode())
            if t is None:
                h.update(b"None;")
            elif values:
                _feed(h, t, values, seen)
            else:
                h.update(f"{t.dtype}{tuple(t.shape)};".encode())


def _code(h: Any, code: types.CodeType) -> None:
    h.update(code.co_code)
    h.update(repr((code.co_names, code.co_varnames, code.co_argcount, code.co_kwonlyargcount)).encode())
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            _code(h, const)
        else:
            h.update(f"{const!r};".encode())
