"""Parameters and buffers that keep their construction values exactly across dtype changes.

A module built in float32 and then cast with ``.double()`` would carry float32 rounding
(``0.1`` becomes ``0.10000000149011612``), unlike the same module built with
``dtype=torch.float64``. :class:`ExactValues` records how each of its tensors was made, a
*recipe*: a module-level function and its plain Python arguments (no tensors, so nothing
outlives a trace, and the module still pickles). When a cast changes a tensor's dtype and
the tensor still holds its construction value, it is made again, exactly, in the new dtype;
a tensor that has been changed since (trained, loaded, edited) is cast as usual, keeping
its current value. Building in one dtype and casting to another therefore gives what
building in the second dtype gives, for every untouched tensor.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import nn

from .validation import readable

Recipe = tuple[Callable[..., torch.Tensor], tuple[Any, ...]]


def constant(values: float | Sequence, *, dtype: torch.dtype | None = None,
             device: torch.device | str | None = None) -> torch.Tensor:
    """``torch.tensor(values)``: one correctly rounded conversion of exact Python numbers."""
    return torch.tensor(values, dtype=dtype, device=device)


def given_values(values) -> tuple[torch.Tensor, torch.dtype, torch.device | None]:
    """A tensor argument as it is, or Python / numpy data as an exact float64 CPU tensor; with
    the floating dtype the values come in (the default dtype for Python numbers and integers)
    and the device of a tensor (``None`` for other data)."""
    if isinstance(values, torch.Tensor):
        t = values.detach()
        return t, t.dtype if t.is_floating_point() else torch.get_default_dtype(), t.device
    natural = torch.as_tensor(values, device="cpu")
    dtype = natural.dtype if natural.is_floating_point() else torch.get_default_dtype()
    return torch.as_tensor(values, dtype=torch.float64, device="cpu"), dtype, None


def exact_data(x: torch.Tensor | Sequence | float) -> float | list | None:
    """``x`` as plain Python numbers (a float64 reading of a tensor is exact), or ``None``
    where the values cannot be read (meta or fake tensors, inside a trace)."""
    if isinstance(x, torch.Tensor):
        if not readable(x):
            return None
        return x.detach().to("cpu", torch.float64).tolist()
    return torch.as_tensor(x, dtype=torch.float64, device="cpu").tolist()


class ExactValues(nn.Module):
    """An ``nn.Module`` whose recorded parameters and buffers follow dtype casts exactly.

    Subclasses make their tensors with :meth:`exact_parameter` / :meth:`exact_buffer`, or
    register one made elsewhere with :meth:`remember`.
    """

    def __init__(self) -> None:
        super().__init__()
        self._recipes: dict[str, Recipe] = {}

    def remember(self, name: str, make: Callable[..., torch.Tensor], *args: Any) -> None:
        """Record that tensor ``name`` is ``make(*args, dtype=..., device=...)``."""
        self._recipes[name] = (make, args)

    def exact_parameter(self, name: str, make: Callable[..., torch.Tensor], *args: Any,
                        device=None, dtype=None) -> nn.Parameter:
        """Register and return parameter ``name = make(*args, dtype=dtype, device=device)``."""
        parameter = nn.Parameter(make(*args, dtype=dtype, device=device))
        self.register_parameter(name, parameter)
        self.remember(name, make, *args)
        return parameter

    def exact_buffer(self, name: str, make: Callable[..., torch.Tensor], *args: Any,
                     device=None, dtype=None, persistent: bool = True) -> torch.Tensor:
        """Register and return buffer ``name = make(*args, dtype=dtype, device=device)``."""
        self.register_buffer(name, make(*args, dtype=dtype, device=device), persistent=persistent)
        self.remember(name, make, *args)
        return getattr(self, name)

    def store(self, name: str, values: torch.Tensor, *, parameter: bool = False, device=None,
             dtype=None) -> torch.Tensor:
        """Register a copy of ``values`` as parameter or buffer ``name``, on ``device`` in ``dtype``
        (default: the default ones), remembered exactly where its values can be read."""
        data = exact_data(values)
        if data is not None:
            make = self.exact_parameter if parameter else self.exact_buffer
            return make(name, constant, data, device=device, dtype=dtype)
        # values unknown (meta, fake): a plain copy, cast as usual
        tensor = values.detach().to(device=device, dtype=dtype or torch.get_default_dtype()).clone()
        if parameter:
            self.register_parameter(name, nn.Parameter(tensor))
        else:
            self.register_buffer(name, tensor)
        return getattr(self, name)

    def _tensor(self, name: str) -> torch.Tensor | None:
        return self._parameters.get(name, self._buffers.get(name))

    def _untouched(self, name: str, make: Callable[..., torch.Tensor], args: tuple) -> bool:
        """Whether tensor ``name`` still equals its recipe in its own dtype and device."""
        tensor = self._tensor(name)
        if tensor is None or not tensor.is_floating_point() or not readable(tensor):
            return False
        fresh = make(*args, dtype=tensor.dtype, device=tensor.device)
        return fresh.shape == tensor.shape and torch.equal(fresh, tensor)

    # ``_apply`` is the one hook every cast (``to``, ``double``, ``half``...) goes through, as
    # torch's own RNN modules use it to re-flatten their weights after a move
    def check_cast(self, cast: Callable[[torch.Tensor], torch.Tensor]) -> None:
        """Called with a cast's tensor map before the cast applies: raise ``ValueError`` if a
        scalar would not survive it (``tau=1e5`` is inf in float16). Nothing by default."""

    def _apply(self, fn, recurse: bool = True):
        self.check_cast(fn)  # before anything is cast: a refused cast leaves this module as it was
        recipes = self.__dict__.get("_recipes", {})  # absent from modules pickled before recipes existed
        before = {name: self._tensor(name).dtype for name, recipe in recipes.items() if self._untouched(name, *recipe)}
        result = super()._apply(fn, recurse)
        with torch.no_grad():
            for name, dtype in before.items():
                tensor = self._tensor(name)
                if tensor is not None and tensor.dtype != dtype and tensor.is_floating_point() and readable(tensor):
                    make, args = recipes[name]
                    tensor.copy_(make(*args, dtype=tensor.dtype, device=tensor.device))
        return result
