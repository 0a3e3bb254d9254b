"""Argument checks shared by every module, with messages that say how to fix the input.

Checks that need to look at tensor *values* (finiteness) cost a device sync. They are
skipped wherever a tensor's values cannot be read (inside ``torch.func`` transforms, while
``torch.compile`` or ``torch.export`` traces, for tensors on the meta device and fake
tensors), and globally inside ``with torchfield.no_validation():`` for hot loops that have
already validated their inputs once. Shape, dtype and device checks always apply.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import math
import numbers
from collections.abc import Callable, Iterator

import numpy as np
import torch
from torch._C._functorch import is_functorch_wrapped_tensor, maybe_current_level
from torch._subclasses.fake_tensor import FakeTensor

_ENABLED = True
SEED_MAX = 2**32 - 1  # the largest seed every generator a run draws from takes (numpy's legacy one the least)


@contextlib.contextmanager
def no_validation() -> Iterator[None]:
    """Skip value checks (NaN stimuli, non-finite states) inside the block."""
    global _ENABLED
    previous, _ENABLED = _ENABLED, False
    try:
        yield
    finally:
        _ENABLED = previous


def in_transform(*tensors: torch.Tensor) -> bool:
    """True inside a ``torch.func`` transform (vmap, grad, jacrev...) or for its wrapped tensors,
    and while ``torch.compile`` traces.

    Inside one, values cannot be read and ``out=`` / in-place fast paths have no batching rule;
    under compilation, reading a value or probing functorch would break the graph.
    """
    if torch.compiler.is_compiling():
        return True
    return maybe_current_level() is not None or any(is_functorch_wrapped_tensor(t) for t in tensors)


def readable(*tensors: torch.Tensor) -> bool:
    """True when the values of every tensor can be read now: not in a transform or a trace
    (:func:`in_transform`), not on the meta device, not a fake tensor."""
    if in_transform(*tensors):
        return False
    return not any(t.is_meta or isinstance(t, FakeTensor) for t in tensors)


def shown(x: torch.Tensor) -> str:
    """A scalar's value for ``extra_repr`` (``4g``), or its device and shape where it cannot be read."""
    if x.numel() == 1 and readable(x):
        return f"{x.item():.4g}"
    return f"<{x.device.type} tensor of shape {tuple(x.shape)}>"


def check_dt(dt: float | torch.Tensor, name: str = "dt", dtype: torch.dtype | None = None) -> float | torch.Tensor:
    """A time step must be one positive, finite number; with ``dtype`` (the state's), also once
    rounded to it (``dt=1e-300`` is 0 in float32, a step that never moves)."""
    if isinstance(dt, torch.Tensor):
        if dt.numel() != 1:
            raise ValueError(f"`{name}` must be a single number, got a tensor of shape {tuple(dt.shape)}")
        if not _ENABLED or not readable(dt):
            return dt
        value = float(dt.detach())
    elif isinstance(dt, (int, float)) and not isinstance(dt, bool):
        value = float(dt)
    else:
        raise TypeError(f"`{name}` must be a positive float, got {type(dt).__name__}")
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"`{name}` must be positive and finite, got {value}; pass e.g. {name}=0.025")
    if dtype is not None and not torch.compiler.is_compiling():  # a tensor dt is rounded to the state's dtype too
        check_positive_in(value, name, dtype)
    return dt


WHOLE_STEPS_RTOL = 1e-9  # how near a whole number t_end / dt must be (0.3 / 0.1 is 2.9999999999999996)


def whole_steps(t_end: float, dt: float) -> int:
    """The number of steps ``dt`` in ``t_end``, which must be a whole number of them (to
    :data:`WHOLE_STEPS_RTOL`): a run's time grid ends at ``t_end``, never short of it or past it.
    At least one step."""
    steps = float(t_end) / float(dt)
    whole = round(steps)
    if whole < 1:
        raise ValueError(f"`t_end`={t_end} is shorter than one step of `dt`={dt}")
    if abs(steps - whole) > WHOLE_STEPS_RTOL * whole:
        below, above = math.floor(steps) * float(dt), math.ceil(steps) * float(dt)
        raise ValueError(f"`t_end`={t_end} is not a whole number of steps of `dt`={dt} ({steps:.6g} steps): "
                         f"pass t_end={below:.6g} or {above:.6g}, or a `dt` that divides it")
    return whole


def check_count(value: object, name: str, minimum: int, maximum: int | None = None, *, fix: str = "") -> int:
    """``value`` must be a whole number (not a bool, float or string) of at least ``minimum``
    (and at most ``maximum``, where given, ``fix`` saying what to do instead); returned as an int."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"`{name}` must be a whole number >= {minimum}, got {value!r}")
    if maximum is not None and value > maximum:
        raise ValueError(f"`{name}` must be at most {maximum:,}{'; ' + fix if fix else ''}, got {value!r}")
    return int(value)


def check_positive_in(value: float, name: str, dtype: torch.dtype, *, inverse: bool = True) -> float:
    """``value`` (already positive and finite) must stay so once rounded to ``dtype``, and so
    must its reciprocal where ``inverse`` (``1/tau`` scales the field's drive): ``tau=1e-300``
    is 0 in float32, ``tau=1e39`` is inf."""
    if not dtype.is_floating_point or _representable(float(value), dtype, inverse):
        return value
    info = torch.finfo(dtype)
    stored = torch.tensor(float(value), dtype=torch.float64, device="cpu").to(dtype)
    low = max(info.tiny, 1.0 / info.max) if inverse else info.tiny
    raise ValueError(
        f"`{name}`={value!r} is not a positive finite number in {dtype} (stored as {stored.item()}); "
        f"pass `{name}` between {low:.3g} and {info.max:.3g}, or build in a wider dtype"
    )


def check_positive(value: float, name: str, *, maximum: float | None = None) -> float:
    """A scalar constructor argument that must be > 0 and finite (tau, sigma, steepness), and at
    most ``maximum`` where given."""
    return _in_range(_check_scalar(value, name, positive=True), name, None, maximum)


def check_number(value: float, name: str, *, minimum: float | None = None, maximum: float | None = None) -> float:
    """A scalar constructor argument of either sign that must be finite (threshold, amplitude,
    fallback), and within ``[minimum, maximum]`` where given."""
    return _in_range(_check_scalar(value, name, positive=False), name, minimum, maximum)


def _in_range(value: float, name: str, minimum: float | None, maximum: float | None) -> float:
    if minimum is None and maximum is None or (isinstance(value, torch.Tensor) and not readable(value)):
        return value
    number = float(value)
    if (minimum is not None and number < minimum) or (maximum is not None and number > maximum):
        low = "-inf" if minimum is None else f"{minimum:g}"
        high = "inf" if maximum is None else f"{maximum:g}"
        raise ValueError(f"`{name}` must lie in [{low}, {high}], got {value!r}")
    return value


def _check_scalar(value: float, name: str, *, positive: bool) -> float:
    """One number (a real number or a one-element tensor) that is finite, and ``> 0`` where ``positive``."""
    if isinstance(value, torch.Tensor):
        if value.numel() != 1:
            raise ValueError(f"`{name}` must be a single number, got a tensor of shape {tuple(value.shape)}")
        if not readable(value):
            return value
        number = value.detach().item()
    elif isinstance(value, numbers.Real) and not isinstance(value, bool):
        number = float(value)
    else:
        raise TypeError(f"`{name}` must be a {'positive' if positive else 'finite'} number, "
                        f"got {type(value).__name__}")
    if not math.isfinite(number) or (positive and number <= 0):
        raise ValueError(f"`{name}` must be {'positive and finite' if positive else 'a finite number'}, "
                         f"got {number}")
    return value


@functools.lru_cache(maxsize=256)
def _representable(value: float, dtype: torch.dtype, inverse: bool) -> bool:
    # cached: a field's step checks the same dt in the same dtype every call
    stored = torch.tensor(value, dtype=torch.float64, device="cpu").to(dtype)
    ok = bool(torch.isfinite(stored)) and bool(stored > 0)
    return ok and (not inverse or bool(torch.isfinite(1.0 / stored)))


def check_finite(x: torch.Tensor, name: str, *, always: bool = False,
                 fix: str = "check the upstream computation") -> None:
    """Raise if ``x`` holds NaN or inf (skipped where values cannot be read, see :func:`readable`,
    and under ``no_validation`` unless ``always``: constructor arguments are checked once, always)."""
    if not (_ENABLED or always) or not readable(x):
        return
    if not bool(torch.isfinite(x).all()):
        bad = int((~torch.isfinite(x)).sum())
        raise ValueError(f"`{name}` holds {bad} NaN or infinite value(s); {fix}")


def check_tensor(x: object, name: str, like: torch.Tensor) -> torch.Tensor:
    """``x`` must be a floating tensor with the dtype and device of ``like`` (a module parameter)."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"`{name}` must be a torch.Tensor, got {type(x).__name__}")
    if x.dtype != like.dtype:
        raise TypeError(
            f"`{name}` has dtype {x.dtype} but the module is {like.dtype}; "
            f"call `module.to({like.dtype})` or `{name}.to({like.dtype})`"
        )
    if x.device != like.device:
        raise ValueError(
            f"`{name}` is on {x.device} but the module is on {like.device}; move one with `.to(device)`"
        )
    return x


def check_choice(value: str, name: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"`{name}` must be one of {', '.join(map(repr, choices))}; got {value!r}")
    return value


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one ``error:`` line at the shell, exit code 2."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"error: {message} (see `{self.prog} --help`)\n")


def at_least(low: int, high: int | None = None) -> Callable[[str], int]:
    """argparse type: a whole number of at least ``low`` (and at most ``high``, where given)."""

    def whole(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"must be at most {high}, got {value}")
        return value

    whole.__name__ = f"int >= {low}" if high is None else f"int in [{low}, {high}]"
    return whole


# -- what Gymnasium-facing code takes: actions in their Box, resets' seeds, starts and options --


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
