"""Population (vector) coding of values into fields, and readouts of fields into values.

A coder places a value ``v`` on a grid of cell positions spanning ``[low, high]``:

* ``mode="hard"``: a one-hot field with ``amplitude`` at the cell nearest to ``v`` (the thesis's coding);
* ``mode="soft"``: a Gaussian bump ``amplitude * exp(-|p - v|^2 / (2 width^2))``, differentiable in ``v``.

``v`` is the input itself, or a linear combination ``v = x @ weights.T`` of state variables
(the cart-pole controller codes ``theta + 0.5 omega`` with ``weights=[1.0, 0.5]``). An input
that is an angle can be declared periodic (``periods=``): it is wrapped into ``[-p/2, p/2)``
before it is weighted, so a pole that has turned once round codes as it did before. A 2D
field codes a point ``(v1, v2)`` (the walker's Poincare point). Cell positions are the
grid's ``"nodes"`` (``linspace(low, high, n)``: both ends are cells, 0 maps to the centre of
a symmetric range) or ``"cells"`` (cell centres, ``low + (i + 1/2) (high - low) / n``).

Coders and decoders take ``device=`` and ``dtype=`` for their buffers (and a learnable map),
which follow later dtype casts exactly (see :mod:`torchfield.exact`): cell positions are
recomputed in the new dtype, not rounded from the old one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from .exact import ExactValues, constant
from .kernels import given_numbers
from .validation import (
    check_choice,
    check_finite,
    check_number,
    check_positive,
    check_positive_in,
    check_tensor,
    readable,
)

Shape = int | tuple[int, int]
Bound = float | Sequence[float]  # one number per axis (a pair in 2D)
Device = torch.device | str | None


def positions(centres: str, n: int, low: float, high: float, *, dtype=None, device=None) -> torch.Tensor:
    """Cell positions along one axis of ``n`` cells over ``[low, high]`` (see the module doc)."""
    if centres == "nodes":
        if n > 1:
            return torch.linspace(low, high, n, dtype=dtype, device=device)
        return torch.tensor([(low + high) / 2], dtype=dtype, device=device)
    cells = torch.arange(n, dtype=dtype or torch.get_default_dtype(), device=device)
    return low + (cells + 0.5) * (high - low) / n


def _axes(shape, low, high) -> tuple[tuple[int, ...], tuple[float, ...], tuple[float, ...]]:
    from .lattice import normalise_shape

    dims = normalise_shape(shape)
    lows = tuple(low) if isinstance(low, (tuple, list)) else (low,)
    highs = tuple(high) if isinstance(high, (tuple, list)) else (high,)
    if len(lows) != len(dims) or len(highs) != len(dims):
        raise ValueError(f"`low` and `high` need one value per field axis ({len(dims)}), got {low!r} and {high!r}")
    for lo, hi in zip(lows, highs):
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (lo, hi)):
            raise TypeError(f"`low` and `high` must be numbers, got low={low!r}, high={high!r}")
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"`low` and `high` must be finite, got low={low!r}, high={high!r}")
        if not float(lo) < float(hi):
            raise ValueError(f"`low` must be below `high` on every axis, got low={low!r}, high={high!r}")
    return dims, tuple(map(float, lows)), tuple(map(float, highs))


class _Grid(ExactValues):
    """Cell positions along each axis of a 1D or 2D field, held as buffers."""

    def __init__(self, shape: Shape, low: Bound, high: Bound, centres: str = "nodes", *,
                 device: Device = None, dtype: torch.dtype | None = None) -> None:
        super().__init__()
        self.shape, self.low, self.high = _axes(shape, low, high)
        self.centres = check_choice(centres, "centres", ("nodes", "cells"))
        self.pitch = []
        grid_dtype = dtype or torch.get_default_dtype()
        for i, (n, lo, hi) in enumerate(zip(self.shape, self.low, self.high)):
            if not bool(torch.isfinite(torch.tensor([lo, hi], dtype=torch.float64, device="cpu").to(grid_dtype)).all()):
                raise ValueError(f"`low`={lo!r} and `high`={hi!r} overflow {grid_dtype}; pass a range within "
                                 f"+-{torch.finfo(grid_dtype).max:.3g}")
            self.pitch.append((hi - lo) / max(n - 1, 1) if centres == "nodes" else (hi - lo) / n)
            axis = self.exact_buffer(f"axis{i}", positions, centres, n, lo, hi, device=device, dtype=dtype)
            if readable(axis) and not (bool(torch.isfinite(axis).all()) and (n == 1 or bool((axis.diff() > 0).all()))):
                raise ValueError(f"`low`={lo!r} and `high`={hi!r} give cell positions that {axis.dtype} cannot "
                                 "hold apart or at all; pass a range within its limits")
            # offsets are divided by the pitch in the grid's dtype
            try:
                check_positive_in(self.pitch[-1], "pitch", axis.dtype)
            except ValueError:
                raise ValueError(
                    f"`low`={lo!r} and `high`={hi!r} give a cell pitch of {self.pitch[-1]:.3g}, which {axis.dtype} "
                    "cannot hold (or invert); widen the range or build in a wider dtype"
                ) from None

    @property
    def ndim(self) -> int:
        return len(self.shape)

    def axes(self) -> list[torch.Tensor]:
        return [getattr(self, f"axis{i}") for i in range(self.ndim)]

    def points(self) -> torch.Tensor:
        """Positions of every cell, ``(*shape, ndim)``."""
        return torch.stack(torch.meshgrid(*self.axes(), indexing="ij"), dim=-1)

    def midpoint(self) -> torch.Tensor:
        return torch.tensor([(lo + hi) / 2 for lo, hi in zip(self.low, self.high)], dtype=self.axis0.dtype,
                            device=self.axis0.device)


def wrap(x: torch.Tensor, period: float) -> torch.Tensor:
    """``x - period * round(x / period)``: a periodic value brought into ``[-period/2, period/2]``
    (a value exactly half a period off keeps its sign: ``pi`` stays ``pi``)."""
    return x - period * torch.round(x / period)


class VectorCoder(_Grid):
    """Encode a value (1D field) or a point (2D field) as activity on a grid.

    Args:
        shape: ``n`` or ``(h, w)``.
        low: lower end of the value range, a float for 1D, a pair for 2D.
        high: upper end of the value range, of the same form.
        weights: optional ``(S,)`` (1D) or ``(2, S)`` (2D) matrix; the coded value is then
            ``x @ weights.T`` of an input ``x`` of ``S`` state variables.
        learn_weights: hold ``weights`` as a parameter (trained and tuned with the rest of the
            module) rather than a buffer; needs ``weights``.
        periods: optional period of each input variable (``S`` of them with ``weights``,
            ``ndim`` without), ``None`` for one that is not periodic; each periodic input ``x_i``
            is coded as :func:`wrap` ``(x_i, p_i)``, in ``[-p_i/2, p_i/2]``.
        mode: ``"hard"`` (one-hot) or ``"soft"`` (Gaussian bump).
        width: bump width for ``"soft"``, in value units; defaults to one cell pitch.
        amplitude: activity of the coded cell or bump peak.
        centres: ``"nodes"`` or ``"cells"`` (see module docs).
        clip: values beyond the range are clipped to its ends. With ``clip=False`` a hard
            code of an out-of-range value is all zeros and a soft bump is simply off-centre.
        device: of the cell positions and ``weights`` (default: the default device).
        dtype: of the cell positions and ``weights`` (default: the default dtype).

    Shape: input ``(B,)`` or ``(B, S)`` (1D), ``(B, 2)`` or ``(B, S)`` (2D) -> ``(B, *shape)``.
    """

    def __init__(
        self,
        shape: Shape,
        low: Bound,
        high: Bound,
        *,
        weights: torch.Tensor | Sequence | None = None,
        learn_weights: bool = False,
        periods: Sequence[float | None] | None = None,
        mode: str = "hard",
        width: float | None = None,
        amplitude: float = 1.0,
        centres: str = "nodes",
        clip: bool = True,
        device: Device = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__(shape, low, high, centres, device=device, dtype=dtype)
        self.mode = check_choice(mode, "mode", ("hard", "soft"))
        self.amplitude = float(check_number(amplitude, "amplitude"))
        self.clip = bool(clip)
        self.width = float(check_positive(width, "width")) if width is not None else min(self.pitch)
        check_positive_in(self.width, "width", self.axis0.dtype)
        if not isinstance(learn_weights, bool):
            raise TypeError(f"`learn_weights` must be True or False, got {learn_weights!r}")
        if weights is None:
            if learn_weights:
                raise ValueError("`learn_weights=True` needs `weights`, the (S,) or (2, S) matrix to learn")
            self.weights = None
        else:
            w = given_numbers(weights, "weights")[0]
            w = w.reshape(1, -1) if w.ndim == 1 else w
            if w.ndim != 2 or w.shape[0] != self.ndim:
                raise ValueError(f"`weights` must have shape (S,) for 1D or ({self.ndim}, S), got {tuple(w.shape)}")
            check_finite(w, "weights", always=True, fix="pass finite weights")
            # the grid's dtype and device: codes and values must agree
            self.store("weights", w, parameter=learn_weights, device=self.axis0.device, dtype=self.axis0.dtype)
            check_finite(self.weights, "weights", always=True,
                         fix=f"they overflow {self.weights.dtype}; pass smaller weights")
        self.periods = self._check_periods(periods)

    def _check_periods(self, periods) -> tuple[float | None, ...] | None:
        if periods is None:
            return None
        inputs = self.ndim if self.weights is None else self.weights.shape[1]
        if isinstance(periods, (str, bytes)) or not hasattr(periods, "__len__") or len(periods) != inputs:
            raise ValueError(f"`periods` must be a sequence of {inputs} entries, one per input variable "
                             f"(None where it is not periodic), got {periods!r}")
        out = []
        for i, p in enumerate(periods):
            if p is not None:
                p = float(check_positive(p, f"periods[{i}]"))
                check_positive_in(p, f"periods[{i}]", self.axis0.dtype)
            out.append(p)
        return tuple(out) if any(p is not None for p in out) else None

    def _wrap(self, x: torch.Tensor) -> torch.Tensor:
        if self.periods is None:
            return x
        columns = x[:, None] if x.ndim == 1 else x
        wrapped = [c if p is None else wrap(c, p) for c, p in zip(columns.unbind(1), self.periods)]
        out = torch.stack(wrapped, dim=1)
        return out[:, 0] if x.ndim == 1 else out

    def value(self, x: torch.Tensor) -> torch.Tensor:
        """The coded value(s) ``(B, ndim)`` from an input ``x``."""
        check_tensor(x, "x", self.axis0)
        check_finite(x, "x")
        if self.weights is not None:
            if x.ndim != 2 or x.shape[1] != self.weights.shape[1]:
                raise ValueError(f"`x` must have shape (B, {self.weights.shape[1]}), got {tuple(x.shape)}")
            return self._wrap(x) @ self.weights.T
        if self.ndim == 1 and x.ndim == 1:
            return self._wrap(x)[:, None]
        if x.ndim != 2 or x.shape[1] != self.ndim:
            raise ValueError(f"`x` must have shape (B,) for a 1D field or (B, {self.ndim}), got {tuple(x.shape)}")
        return self._wrap(x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        v = self.value(x)
        # a non-finite value (allowed only under no_validation) codes NaN in every mode: +-inf would
        # otherwise clip to an end cell, or code all zeros without clipping
        v = torch.nan_to_num(v, nan=math.nan, posinf=math.nan, neginf=math.nan)  # one pass over (B, ndim)
        if self.clip:
            v = torch.stack([v[:, i].clamp(lo, hi) for i, (lo, hi) in enumerate(zip(self.low, self.high))], dim=1)
        profiles = []
        for i, axis in enumerate(self.axes()):
            vi = v[:, i : i + 1]
            if self.mode == "soft":
                profiles.append(torch.exp(-0.5 * ((axis - vi) / self.width) ** 2))
            else:
                profiles.append(self._one_hot(i, axis, vi))
        code = profiles[0] if self.ndim == 1 else profiles[0][:, :, None] * profiles[1][:, None, :]
        return self.amplitude * code

    # a NaN value (allowed only under no_validation) codes NaN, never an all-zero "nothing here"
    # that a controller downstream would read as a believable input

    def _one_hot(self, i: int, axis: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        offset = (v - self.low[i]) / self.pitch[i]
        index = torch.round(offset) if self.centres == "nodes" else torch.floor(offset)
        n = self.shape[i]
        if self.clip:  # the top of a "cells" range floors to n
            index = index.clamp(0, n - 1)
        else:  # out of range codes nothing, even within half a pitch of an end node
            index = torch.where(v == self.high[i], torch.full_like(index, n - 1.0), index)
            index = torch.where((v < self.low[i]) | (v > self.high[i]), torch.full_like(index, -1.0), index)
        cells = torch.arange(n, device=v.device, dtype=v.dtype)
        hot = (cells == index).to(v.dtype)
        return torch.where(torch.isnan(v), torch.full_like(hot, torch.nan), hot)

    def extra_repr(self) -> str:
        periods = "" if self.periods is None else f", periods={self.periods}"
        return (f"shape={self.shape}, low={self.low}, high={self.high}, mode={self.mode!r}, "
                f"centres={self.centres!r}{periods}")


class _Decoder(_Grid):
    """Shared readout machinery: a grid, a zero-activity fallback, and output squeezing."""

    def __init__(self, shape, low, high, *, centres: str = "nodes", fallback=None, eps: float = 1e-9,
                 device=None, dtype=None) -> None:
        super().__init__(shape, low, high, centres, device=device, dtype=dtype)
        middle = [(lo + hi) / 2 for lo, hi in zip(self.low, self.high)]
        given = given_numbers(middle if fallback is None else fallback, "fallback")[0]
        if given.numel() not in (1, self.ndim):
            raise ValueError(f"`fallback` must be a scalar or {self.ndim} values (one per axis), "
                             f"got shape {tuple(given.shape)}")
        check_finite(given, "fallback", always=True, fix="pass a finite fallback")
        self.store("fallback", given.reshape(-1).expand(self.ndim), device=device, dtype=dtype)
        check_finite(self.fallback, "fallback", always=True,
                     fix=f"it overflows {self.fallback.dtype}; pass a smaller `fallback`")
        self.eps = _check_eps(eps)

    def _check(self, a: torch.Tensor) -> torch.Tensor:
        check_tensor(a, "activity", self.axis0)
        check_finite(a, "activity")
        if a.ndim != self.ndim + 1 or tuple(a.shape[1:]) != self.shape:
            raise ValueError(f"`activity` must have shape (B, {', '.join(map(str, self.shape))}), got {tuple(a.shape)}")
        return a

    def _out(self, value: torch.Tensor) -> torch.Tensor:
        return value[:, 0] if self.ndim == 1 else value


class ArgmaxDecoder(_Decoder):
    """Position of the most active cell. A flat field (no peak) decodes to ``fallback``
    (default: the middle of the range). Not differentiable.

    Args: ``shape, low, high, centres`` as for :class:`VectorCoder`; ``fallback``; ``eps``, the
    activity spread below which a field counts as flat; ``device, dtype`` of the buffers.

    Shape: ``(B, *shape)`` -> ``(B,)`` (1D) or ``(B, 2)`` (2D).
    """

    def forward(self, activity: torch.Tensor) -> torch.Tensor:
        a = self._check(activity).flatten(1)
        points = self.points().reshape(-1, self.ndim)
        best = points[a.argmax(dim=1)]
        flat = (a.max(dim=1).values - a.min(dim=1).values) <= self.eps
        out = torch.where(flat[:, None], self.fallback, best)
        # NaN or inf activity (only under no_validation) decodes to NaN, not to that cell's position
        sound = torch.isfinite(a).all(dim=1, keepdim=True)
        return self._out(torch.where(sound, out, torch.full_like(out, torch.nan)))


def _check_eps(eps: float) -> float:
    """The flat-field tolerance: a finite number >= 0."""
    check_number(eps, "eps")
    if float(eps) < 0:
        raise ValueError(f"`eps` must be a non-negative finite number (the activity below which a field "
                         f"counts as quiet), got {float(eps)}")
    return float(eps)


def _weighted_mean(a: torch.Tensor, values: torch.Tensor, fallback: torch.Tensor, eps: float) -> torch.Tensor:
    """``sum_x values(x) a(x) / sum_x a(x)`` per sample, or ``fallback`` where ``|sum a| <= eps``.

    ``a``: ``(B, C)``; ``values``: ``(C, K)``; returns ``(B, K)``. Never NaN for finite ``a``,
    also in the gradient; NaN where ``a`` holds NaN or inf (only under no_validation), not the
    fallback, so a diverged state cannot pass for a quiet field.
    """
    total = a.sum(dim=1, keepdim=True)
    live = ~(total.abs() <= eps)  # NaN totals count as live, and divide to NaN
    if torch.compiler.is_compiling():  # products and row sums fuse with the kernel that computes `a`;
        weighted = (a[:, :, None] * values).sum(dim=1)  # a matrix product is a library call and a buffer
    else:
        weighted = a @ values
    mean = weighted / torch.where(live, total, torch.ones_like(total))
    return torch.where(live, mean, fallback)


class CentroidDecoder(_Decoder):
    """Activity-weighted mean position ``sum_x x a(x) / sum_x a(x)``; ``fallback`` when the
    activity sums to zero (default: the middle of the range). Differentiable.

    Shape: ``(B, *shape)`` -> ``(B,)`` (1D) or ``(B, 2)`` (2D).
    """

    def forward(self, activity: torch.Tensor) -> torch.Tensor:
        a = self._check(activity).flatten(1)
        return self._out(_weighted_mean(a, self.points().reshape(-1, self.ndim), self.fallback, self.eps))


class ValueMapDecoder(ExactValues):
    """Weighted average of a value map, ``sum_x W(x) a(x) / sum_x a(x)`` (thesis eq. 4-7).

    Args:
        values: the map ``W``, of the field's shape (a fixed buffer; ``learnable=True`` makes it a parameter).
        fallback: output when the activity sums to zero (default 0.0).
        device: of the map and of ``fallback`` (default: that of a ``values`` tensor, else the
            default device).
        dtype: of the map and of ``fallback`` (default: that of a ``values`` tensor, else the
            default dtype).

    Shape: ``(B, *shape)`` -> ``(B,)``.
    """

    def __init__(self, values: torch.Tensor | Sequence, *, fallback: float = 0.0, learnable: bool = False,
                 eps: float = 1e-9, device: Device = None, dtype: torch.dtype | None = None) -> None:
        super().__init__()
        w, natural, own_device = given_numbers(values, "values")
        if w.ndim not in (1, 2) or w.numel() == 0:
            raise ValueError(f"`values` must be a non-empty 1D or 2D map, got shape {tuple(w.shape)}")
        check_finite(w, "values", always=True, fix="pass a finite value map")
        device = own_device if device is None else device
        self.store("values", w, parameter=learnable, device=device, dtype=dtype or natural)
        check_finite(self.values, "values", always=True,
                     fix=f"they overflow {self.values.dtype}; pass smaller values or build in a wider dtype")
        self.exact_buffer("fallback", constant, [float(check_number(fallback, "fallback"))], device=device,
                          dtype=dtype)
        check_finite(self.fallback, "fallback", always=True,
                     fix=f"it overflows {self.fallback.dtype}; pass a smaller `fallback`")
        self.eps = _check_eps(eps)

    def forward(self, activity: torch.Tensor) -> torch.Tensor:
        return self.average(activity, self.values)

    def average(self, activity: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
        """``sum_x V(x) a(x) / sum_x a(x)`` for another map ``values`` of the same shape, with this
        decoder's fallback (a blend of two maps read in one pass: the mean is linear in the map).

        Shape: ``activity`` ``(B, *shape)``, ``values`` ``shape`` -> ``(B,)``."""
        check_tensor(activity, "activity", self.values)
        check_finite(activity, "activity")
        if tuple(activity.shape[1:]) != tuple(self.values.shape):
            raise ValueError(f"`activity` needs shape (B, *{tuple(self.values.shape)}), got {tuple(activity.shape)}")
        if tuple(values.shape) != tuple(self.values.shape):
            raise ValueError(f"`values` must have the map's shape {tuple(self.values.shape)}, "
                             f"got {tuple(values.shape)}")
        a = activity.flatten(1)
        return _weighted_mean(a, values.reshape(-1, 1), self.fallback, self.eps)[:, 0]
