"""Input checks the environments share: actions against their Box, and constructor options."""

from __future__ import annotations

import math
import numbers

import numpy as np
import torch


def check_action(action: object, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """``action`` as a float64 array of the Box's shape, finite and inside ``[low, high]``.

    Raises ``ValueError`` naming ``action`` with the shape and bounds it should have.
    """
    shape = low.shape
    if isinstance(action, torch.Tensor):  # a policy's output, perhaps with a graph: its values only
        action = action.detach().cpu()
        action = action if action.is_complex() else action.to(torch.float64).numpy()
    try:
        raw = np.asarray(action)
        if np.iscomplexobj(raw) or (isinstance(action, torch.Tensor) and action.is_complex()):
            raise ValueError(f"`action` must be real numbers, got a complex {type(action).__name__}: "
                             "pass its real part explicitly if that is what is meant")
        a = raw.astype(np.float64)
    except (TypeError, ValueError) as err:
        if "real numbers" in str(err):
            raise
        raise ValueError(f"`action` must be an array of shape {shape} in [{_fmt(low)}, {_fmt(high)}], "
                         f"got {action!r}") from None
    if a.shape != shape:
        raise ValueError(f"`action` must have shape {shape} (the action space's), got {a.shape}; "
                         f"pass e.g. np.array({np.zeros(shape).tolist()}, dtype=np.float32)")
    if not np.isfinite(a).all():
        raise ValueError(f"`action` must be finite, got {a.tolist()}")
    if (a < low).any() or (a > high).any():
        raise ValueError(f"`action` must lie in [{_fmt(low)}, {_fmt(high)}] (the action space), got {a.tolist()}; "
                         "clip it to the space first")
    return a


def _fmt(bound: np.ndarray) -> str:
    values = np.asarray(bound, dtype=np.float64).ravel()
    return f"{values[0]:g}" if np.all(values == values[0]) else str(values.tolist())


def check_number(value: object, name: str, *, positive: bool = False, minimum: float | None = None,
                 maximum: float | None = None) -> float:
    """A real, finite number (not a bool), optionally positive or within ``[minimum, maximum]``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"`{name}` must be a number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v) or (positive and v <= 0):
        raise ValueError(f"`{name}` must be a {'positive ' if positive else ''}finite number, got {value!r}")
    if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        raise ValueError(f"`{name}` must lie in [{minimum}, {maximum}], got {value!r}")
    return v


def check_steps(value: object, name: str, at_most: int | None = None) -> int:
    """A whole number >= 1 (and at most ``at_most``, where given)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"`{name}` must be a whole number >= 1, got {value!r}")
    if at_most is not None and value > at_most:
        raise ValueError(f"`{name}` must be at most {at_most:,}; split a larger batch into several environments, "
                         f"got {value!r}")
    return int(value)


def check_seed(value: object) -> int | None:
    """A reset's seed: ``None`` or a whole number >= 0 (what Gymnasium's seeding takes)."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0):
        raise ValueError(f"`seed` must be None or a whole number >= 0, got {value!r}")
    return None if value is None else int(value)


def check_start(value: object, name: str, size: int) -> np.ndarray:
    """A finite start vector of ``size`` numbers (a reset option)."""
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"`{name}` must be {size} numbers, got {value!r}") from None
    if v.shape != (size,) or not np.isfinite(v).all():
        raise ValueError(f"`{name}` must be {size} finite numbers, got {value!r}")
    return v


def check_options(options: dict | None, allowed: tuple[str, ...]) -> dict:
    """``reset``'s options: a dict whose keys are among ``allowed``."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise TypeError(f"`options` must be a dict or None, got {type(options).__name__}")
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(f"`options` has unknown key(s) {unknown}; use one of {list(allowed)}")
    return options


def check_choice(value: object, name: str, choices: tuple) -> object:
    """``value`` must be one of ``choices``."""
    if value not in choices:
        raise ValueError(f"`{name}` must be one of {choices}, got {value!r}")
    return value
