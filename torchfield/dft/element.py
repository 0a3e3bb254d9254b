"""The element contract of a DFT architecture, and the base that holds an element's parameters.

An element has named components (a field's ``activation``, ``output`` and ``inputSum``; a
kernel's ``output``), each a tensor ``(B, rows, cols)`` in cosivina's 2D shapes (a 1D field of
``n`` cells is ``(1, n)``). :meth:`Element.start` gives the components after cosivina's
``init()``; :meth:`Element.step` the components one step of ``dt`` later, from the current
values of the element's inputs. Continuous parameters (``h``, ``tau``, ``sigma``,
``amplitude``...) are module parameters, so gradients reach them and a run can override them
with one value per batch row; discrete settings (``size``, ``circular``, ``normalized``...) are
attributes.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, ClassVar

import torch
from torch import nn

Tensor = torch.Tensor
State = dict[str, Tensor]
Params = dict[str, Tensor]


def column(value: Tensor) -> Tensor:
    """A parameter ``()`` or ``(B,)`` as ``(B or 1, 1)``."""
    return value.reshape(-1, 1)


def cell(value: Tensor) -> Tensor:
    """A parameter ``()`` or ``(B,)`` as ``(B or 1, 1, 1)``, to scale ``(B, rows, cols)`` components."""
    return value.reshape(-1, 1, 1)


def _size(value: Any, label: str) -> tuple[int, int]:
    flat = [value] if isinstance(value, numbers.Number) else _flatten(value)
    if len(flat) == 1:
        flat = [1, flat[0]]
    if len(flat) != 2 or not all(isinstance(v, numbers.Number) and float(v) == int(v) and v >= 1 for v in flat):
        raise ValueError(f"element {label!r}: `size` must be [rows, cols] of whole numbers >= 1, got {value!r}")
    return int(flat[0]), int(flat[1])


def _flatten(value: Any) -> list:
    if isinstance(value, (list, tuple)):
        return [x for v in value for x in _flatten(v)]
    return [value]


class Element(nn.Module):
    """One element of an architecture (the base of every element class).

    Subclasses declare ``numbers`` (continuous parameters, with defaults), ``flags`` (discrete
    settings, with defaults), ``components`` and ``default`` (the component a connection reads
    when it names none), and implement :meth:`start` and :meth:`step`.

    Args:
        label: the element's unique name in its architecture.
        dtype: the dtype of its parameters.
        **param: its parameters as cosivina writes them (missing ones take cosivina's defaults).
    """

    numbers: ClassVar[dict[str, float]] = {}
    flags: ClassVar[dict[str, Any]] = {}
    components: ClassVar[tuple[str, ...]] = ("output",)
    default: ClassVar[str] = "output"
    has_size: ClassVar[bool] = True
    fixed_output: ClassVar[bool] = False  # made at init from the parameters alone (a stimulus)
    # whether a compiled run can step the element inside its loop over steps (torch's compiler
    # cannot yet lower a loop whose body holds complex tensors, as an FFT kernel's does)
    loops: ClassVar[bool] = True
    # (least, most) connections: an element that reads one input (or two) reads the first of them,
    # and ignores any further ones, as cosivina does (the looking model connects noise there)
    inputs_needed: ClassVar[tuple[int, int | None]] = (0, 0)

    def __init__(self, label: str, *, dtype: torch.dtype | None = None, **param: Any) -> None:
        super().__init__()
        if not isinstance(label, str) or not label:
            raise ValueError(f"an element's label must be a non-empty string, got {label!r}")
        self.label = label
        known = set(self.numbers) | set(self.flags) | ({"size"} if self.has_size else set())
        unknown = sorted(set(param) - known)
        if unknown:
            raise ValueError(f"{type(self).__name__} {label!r} has no parameter(s) {unknown}; "
                             f"its parameters are {sorted(known)}")
        self.size = _size(param.get("size", (1, 1)), label) if self.has_size else (1, 1)
        dtype = torch.get_default_dtype() if dtype is None else dtype
        for name, default in self.numbers.items():
            value = param.get(name, default)
            tensor = self._number(name, value, dtype)
            self.register_parameter(name, nn.Parameter(tensor))
        for name, default in self.flags.items():
            setattr(self, name, self.flag(name, param.get(name, default)))

    def _number(self, name: str, value: Any, dtype: torch.dtype) -> Tensor:
        flat = _flatten(value) if isinstance(value, (list, tuple)) else [value]
        if not flat or not all(isinstance(v, numbers.Number) and not isinstance(v, bool) for v in flat) \
                or not all(math.isfinite(float(v)) for v in flat):
            raise ValueError(f"{type(self).__name__} {self.label!r}: `{name}` must be a finite number, got {value!r}")
        shape = () if not isinstance(value, (list, tuple)) else (len(flat),)
        return torch.tensor([float(v) for v in flat], dtype=dtype).reshape(shape)

    def flag(self, name: str, value: Any) -> Any:
        """A discrete setting as given (a subclass checks its own); 0/1 flags become bools."""
        if isinstance(self.flags[name], bool):
            if isinstance(value, (list, tuple)):
                return tuple(bool(v) for v in _flatten(value))
            if value not in (0, 1, True, False):
                raise ValueError(f"{type(self).__name__} {self.label!r}: `{name}` must be 0 or 1, got {value!r}")
            return bool(value)
        return value

    def params(self) -> Params:
        """The element's continuous parameters by name (its own values, without overrides)."""
        return {name: getattr(self, name) for name in self.numbers}

    def prepare(self, p: Params) -> dict[str, Any]:
        """What a run computes once from the parameters ``p`` (a kernel's weights); default nothing."""
        return {}

    def start(self, p: Params, prep: dict[str, Any], like: Tensor) -> State:
        """The components after ``init()``, one row per entry of ``like`` ``(B,)`` (whose dtype
        and device they take): zeros of the element's size by default."""
        return {c: like.new_zeros(like.shape[0], *self.size) for c in self.components}

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        """The components that change in one step of ``dt`` (the others keep their values).
        ``noise`` is the generator a random element draws from, or the draws themselves
        (:meth:`draw`'s, made before a compiled step)."""
        return {}

    def restarts(self, p: Params, prep: dict[str, Any]) -> bool:
        """Whether a change of parameters mid-run restarts the components (:meth:`start` anew):
        so for an output made at init from the parameters alone (``fixed_output``)."""
        return self.fixed_output

    def draw(self, p: Params, prep: dict[str, Any], state: State, generator: Any) -> Tensor | None:
        """The random numbers one step uses, drawn from ``generator`` (a ``torch.Generator`` or
        None, or inside a compiled run a :class:`~torchfield.dft.counter.Counter`); None: the
        element draws none."""
        return None

    def read(self, state: State, component: str, p: Params) -> Tensor:
        """The value a connection reads from ``component`` (``state[component]``)."""
        return state[component]

    def param(self) -> dict[str, Any]:
        """The parameters as cosivina's JSON writes them."""
        out: dict[str, Any] = {"size": list(self.size)} if self.has_size else {}
        for name in self.numbers:
            value = getattr(self, name).detach()
            out[name] = value.item() if value.ndim == 0 else [[v] for v in value.tolist()]
        for name in self.flags:
            value = getattr(self, name)
            if isinstance(value, tuple):
                out[name] = [[int(v)] for v in value]
            else:
                out[name] = int(value) if isinstance(value, bool) else value
        return out

    def extra_repr(self) -> str:
        return f"{self.label!r}, size={self.size}"


def fit(value: Tensor, size: tuple[int, int], label: str) -> Tensor:
    """``value`` ``(B, rows, cols)`` broadcast to ``(B, *size)``, as cosivina adds an input of
    another shape (a boost's ``(1, 1)``)."""
    try:
        return value.expand(value.shape[0], *size) if value.shape[-2:] != size else value
    except RuntimeError:
        raise ValueError(f"element {label!r} of size {list(size)} cannot take an input of size "
                         f"{list(value.shape[-2:])}") from None
