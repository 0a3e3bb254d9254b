"""What an explorer page shows and steps: the :class:`Live` protocol, its sliders, and the
views other packages register.

A page (:mod:`torchfield.explore.app`) draws whatever satisfies :class:`Live`: a DFT
architecture (:class:`~torchfield.explore.session.Session`), or a controlled plant. The plant
views live with the plants and controllers they show, outside ``torchfield``, and are found by
name through the entry-point group ``torchfield.explore``: each entry is a callable
``view(choice: str | None) -> Live``, ``choice`` one of the names its menu offers (``None``:
its first). The project registers ``cartpole`` and ``walker``; another package adds a view by
declaring an entry point in that group.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

GROUP = "torchfield.explore"


@dataclass(frozen=True)
class Slider:
    """One continuous setting (``label.name``), with the range a slider gives it."""

    label: str
    name: str
    value: float
    low: float
    high: float

    @property
    def key(self) -> str:
        return f"{self.label}.{self.name}"


@runtime_checkable
class Live(Protocol):
    """A run an explorer page shows and steps.

    ``fields()`` maps a label to its components, each a ``(rows, cols)`` array (a 1D field has
    one row; ``activation`` is drawn, ``output`` beside it where given); ``picture()`` is an
    ``(H, W, 3)`` uint8 image of the plant now, or ``None``; ``readout()`` the numbers shown
    beside the speed (a plant's state, F1 or effort). ``choices`` is the view's menu (presets,
    controllers) and ``choose(name)`` the run of one of them, from its start.
    """

    title: str
    steps_per_second: float
    choices: list[str]
    choice: str

    @property
    def time(self) -> int: ...

    def reset(self) -> None: ...

    def step(self, steps: int = 1) -> None: ...

    def sliders(self) -> list[Slider]: ...

    def value(self, key: str) -> float: ...

    def set(self, key: str, value: float) -> None: ...

    def fields(self) -> dict[str, dict[str, np.ndarray]]: ...

    def picture(self) -> np.ndarray | None: ...

    def readout(self) -> dict[str, float]: ...

    def choose(self, name: str) -> Live: ...


class StartSettings:
    """The settings of a view whose sliders set where its run starts: ``start.<name>`` for each
    name of ``ranges`` (name -> ``(low, high)``), the values in ``self.start``; setting one
    starts the run again (``self.reset()``). A plant view inherits :meth:`sliders`,
    :meth:`value` and :meth:`set` from here."""

    ranges: dict[str, tuple[float, float]]
    start: dict[str, float]

    def reset(self) -> None:
        raise NotImplementedError

    def sliders(self) -> list[Slider]:
        return [Slider("start", n, self.start[n], *self.ranges[n]) for n in self.ranges]

    def value(self, key: str) -> float:
        return self.start[self._name(key)]

    def set(self, key: str, value: float) -> None:
        """Set a start component (``"start.theta"``, ...) and start the run again from it."""
        name = self._name(key)
        if not math.isfinite(value):
            raise ValueError(f"`{key}` must be a finite number, got {value!r}")
        self.start[name] = float(value)
        self.reset()

    def _name(self, key: str) -> str:
        label, _, name = key.partition(".")
        if label != "start" or name not in self.ranges:
            raise ValueError(f"no setting {key!r}; the settings are {', '.join('start.' + n for n in self.ranges)}")
        return name


def views() -> dict[str, Callable[[str | None], Live]]:
    """The registered views by name (the entry points of :data:`GROUP`), loaded on call."""
    from importlib.metadata import entry_points

    return {ep.name: (lambda choice, ep=ep: ep.load()(choice)) for ep in entry_points(group=GROUP)}


def view(name: str, choice: str | None = None) -> Live:
    """The registered view ``name`` (``"cartpole"``, ``"walker"``) showing ``choice``.

    Raises:
        ValueError: no view of that name is registered (the project not installed), or
            ``choice`` is not on its menu.
    """
    found = views()
    if name not in found:
        known = ", ".join(sorted(found)) or "none"
        raise ValueError(f"no explorer view {name!r} is registered (registered: {known}); the project's views "
                         f"come with its install: pip install -e \".[explore]\"")
    try:
        live = found[name](choice)
    except ImportError as err:  # a view's own dependencies (the plants' Gymnasium envs)
        raise ValueError(f"the {name} view needs {err.name or 'a missing package'}: "
                         f"pip install -e \".[explore]\"") from None
    if not isinstance(live, Live):
        raise TypeError(f"the view {name!r} gave a {type(live).__name__}, which lacks the torchfield.explore.Live "
                        "methods")
    return live

