"""A DFT architecture stepped live: the state an explorer page shows and the calls its controls make.

A :class:`Session` holds an :class:`~torchfield.dft.Architecture` and the run it is in. Its
controls map one to one onto the architecture's calls: :meth:`Session.step` continues the run
(``arch.run(k, start=run)``), :meth:`Session.set` changes a parameter from the next step on
(``changes``) and in the architecture itself, so that :meth:`Session.save` writes what is on
screen, and :meth:`Session.reset` starts again from ``init()``. The session knows nothing of
the page: the app (:mod:`torchfield.explore.app`) draws :meth:`Session.fields`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import torch

from .. import dft
from .live import Slider


def _range(name: str, value: float) -> tuple[float, float]:
    """A slider's range around ``value``: time constants stay above zero (a twentieth of their
    value, at least 0.1), widths and steepness at zero or above, the rest reach as far below
    zero as above."""
    span = max(abs(value) * 2.0, 1.0)
    if name.startswith("tau"):
        return max(value / 20.0, 0.1), max(value * 3.0, 1.0)
    if name.startswith(("sigma", "beta", "cutoff", "padding")):
        return 0.0, max(value * 3.0, 1.0)
    return -span, span


class Session:
    """A live run of ``arch``.

    Args:
        arch: the architecture.
        seed: seeds the run's noise.
        compiled: step as a compiled loop (generated C where every element has a C form).
        menu: the architectures :meth:`choose` offers by name (:func:`~torchfield.explore.presets.menu`).
        choice: the name ``arch`` has on the menu (its title).
    """

    def __init__(self, arch: dft.Architecture, *, seed: int = 0, compiled: bool = True,
                 menu: Mapping[str, Callable[[], dft.Architecture]] | None = None,
                 choice: str = "architecture") -> None:
        self.arch, self.compiled, self.seed = arch, compiled, seed
        self.menu = dict(menu or {})
        self.choice, self.title = choice, choice
        self.choices = list(self.menu) if choice in self.menu else [choice, *self.menu]
        self.generator = torch.Generator().manual_seed(seed)
        self.steps_per_second = math.nan
        self._pending: dict[str, float] = {}
        try:  # an architecture that loads but cannot step (an input of the wrong size) is refused here
            with torch.no_grad():
                arch.run(1, record=[])
        except (ValueError, RuntimeError) as err:
            raise ValueError(f"the architecture cannot step: {err}") from None
        self.reset()

    @property
    def time(self) -> int:
        """Steps since ``init()``."""
        return self.run.steps

    def reset(self) -> None:
        """Back to ``init()`` with the current parameters, the noise seeded as at the start."""
        self.generator.manual_seed(self.seed)
        with torch.no_grad():
            self.run = self.arch.run(0, record=[], compiled=self.compiled)["run"]
        self._pending = {}

    def step(self, steps: int = 1) -> None:
        """``steps`` more steps, with the parameters set since the last call changed before the first."""
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ValueError(f"`steps` must be a whole number >= 1, got {steps!r}")
        changes = {1: dict(self._pending)} if self._pending else None
        start = time.perf_counter()
        with torch.no_grad():
            self.run = self.arch.run(steps, record=[], start=self.run, changes=changes, generator=self.generator,
                                     compiled=self.compiled)["run"]
        self.steps_per_second = steps / max(time.perf_counter() - start, 1e-9)
        self._pending = {}

    def sliders(self) -> list[Slider]:
        """Every continuous scalar parameter of every element, in file order."""
        out = []
        for e in self.arch.elements:
            for name in e.numbers:
                value = getattr(e, name).detach()
                if value.ndim == 0:
                    out.append(Slider(e.label, name, float(value), *_range(name, float(value))))
        return out

    def _parameter(self, key: str) -> tuple[str, str]:
        label, _, name = key.rpartition(".")
        if label not in self.arch.index or name not in self.arch[label].numbers or \
                getattr(self.arch[label], name).ndim != 0:
            raise ValueError(f"no parameter {key!r}; the parameters are 'label.name' of the architecture's "
                             "elements, one number each (as the sliders list them)")
        return label, name

    def value(self, key: str) -> float:
        """The current value of ``"label.parameter"``."""
        label, name = self._parameter(key)
        return float(getattr(self.arch[label], name).detach())

    def set(self, key: str, value: float) -> None:
        """Set ``"label.parameter"`` to ``value`` from the next step on, and in the architecture."""
        label, name = self._parameter(key)
        if not math.isfinite(value):
            raise ValueError(f"`{key}` must be a finite number, got {value!r}")
        if name.startswith("tau") and value <= 0:
            raise ValueError(f"`{key}` is a time constant and must be > 0, got {value!r}")
        with torch.no_grad():
            getattr(self.arch[label], name).fill_(float(value))
        self._pending[key] = float(value)

    def fields(self) -> dict[str, dict[str, np.ndarray]]:
        """Each field's ``activation`` and ``output`` now, ``(rows, cols)`` arrays."""
        out = {}
        for label in self.arch.fields():
            out[label] = {c: self.run.value(self.arch, label, c)[0].detach().numpy().copy()
                          for c in ("activation", "output")}
        return out

    def picture(self) -> None:
        """An architecture has no plant to draw."""
        return None

    def readout(self) -> dict[str, float]:
        return {}

    def choose(self, name: str) -> Session:
        """The session of menu entry ``name``, from ``init()`` (the architecture read or made anew)."""
        if name not in self.menu:
            raise ValueError(f"no architecture {name!r} on the menu; choose one of {', '.join(self.menu)}")
        return Session(self.menu[name](), seed=self.seed, compiled=self.compiled, menu=self.menu, choice=name)

    def save(self, path: str | Path) -> Path:
        """The architecture with its current parameters as cosivina JSON (:func:`~torchfield.dft.save`)."""
        return dft.save(self.arch, path)
