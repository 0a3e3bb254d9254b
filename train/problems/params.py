"""The flat-vector view of a module's tunable parameters, shared by every trainer."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


class ParameterSpace:
    """Which parameters of ``module`` are tuned, their bounds, and the flat vector that holds them.

    The vector is the concatenation of the named parameters, flattened, in the given order.
    Evolution asks and tells in this space; BPTT differentiates the same entries; the
    population evaluator turns ``(P, D)`` vectors into stacked parameter dicts for
    ``torch.func.functional_call``.

    Args:
        module: the controller (any ``nn.Module``).
        names: parameter names to tune (as in ``named_parameters()``); default: all that
            require grad.
        bounds: optional ``{name: (low, high)}`` in the space's coordinates; vectors are clipped to them.
        log: names searched as ``log |value|``, for positive scales such as time constants and
            widths (mutations become relative); each entry keeps the sign it has now.

    Example::

        >>> space = ParameterSpace(controller, ["input_connection.kernel.values"])
        >>> x = space.get()             # (D,)
        >>> space.set(x + 0.1)          # writes back into the module
    """

    def __init__(
        self,
        module: nn.Module,
        names: Sequence[str] | None = None,
        bounds: dict[str, tuple[float, float]] | None = None,
        log: Sequence[str] = (),
    ) -> None:
        params = dict(module.named_parameters())
        if names is None:
            names = [n for n, p in params.items() if p.requires_grad]
        unknown = [n for n in names if n not in params]
        if unknown:
            raise ValueError(f"unknown parameter name(s) {unknown}; the module has {sorted(params)}")
        if not names:
            raise ValueError("`names` selects no parameter to tune")
        self.module = module
        self.names = list(names)
        self.shapes = [params[n].shape for n in self.names]
        self.sizes = [params[n].numel() for n in self.names]
        self.dim = sum(self.sizes)
        ref = params[self.names[0]]
        low = torch.full((self.dim,), -torch.inf, dtype=ref.dtype)
        high = torch.full((self.dim,), torch.inf, dtype=ref.dtype)
        for name, pair in (bounds or {}).items():
            if name not in self.names:
                raise ValueError(f"`bounds` names {name!r}, which is not tuned; tuned: {self.names}")
            if not isinstance(pair, (tuple, list)) or len(pair) != 2 or not all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) for v in pair):
                raise TypeError(f"`bounds[{name!r}]` must be a pair of numbers (low, high), got {pair!r}")
            lo, hi = pair
            if not lo < hi:
                raise ValueError(f"`bounds[{name!r}]` must have low < high, got ({lo}, {hi})")
            sl = self.slice(name)
            # rounded to the parameter's dtype: a bound beyond its range is no bound (+-inf)
            low[sl], high[sl] = (torch.tensor(float(v), dtype=torch.float64).to(ref.dtype) for v in (lo, hi))
        self.low, self.high = low, high
        sign = torch.ones(self.dim, dtype=ref.dtype)
        for name in log:
            if name not in self.names:
                raise ValueError(f"`log` names {name!r}, which is not tuned; tuned: {self.names}")
            values = params[name].detach().reshape(-1)
            if bool((values == 0).any()):
                raise ValueError(f"`log` parameter {name!r} has a zero entry; its log is not defined")
            sign[self.slice(name)] = torch.sign(values).to(sign)
        self.log = [n for n in self.names if n in log]
        self._log_mask = torch.zeros(self.dim, dtype=torch.bool)
        for name in self.log:
            self._log_mask[self.slice(name)] = True
        self._sign = sign

    @property
    def log_mask(self) -> torch.Tensor:
        """``(D,)`` bool: the entries searched as ``log |value|``."""
        return self._log_mask

    def to_values(self, x: torch.Tensor) -> torch.Tensor:
        """Space coordinates ``(..., D)`` -> parameter values (``sign exp(x)`` on the log entries)."""
        if not self.log:
            return x
        mask, sign = self._log_mask.to(x.device), self._sign.to(x)
        return torch.where(mask, sign * torch.exp(torch.where(mask, x, torch.zeros_like(x))), x)

    def from_values(self, values: torch.Tensor) -> torch.Tensor:
        """Parameter values -> space coordinates (``log |value|`` on the log entries)."""
        if not self.log:
            return values
        mask = self._log_mask.to(values.device)
        return torch.where(mask, torch.log(torch.where(mask, values.abs(), torch.ones_like(values))), values)

    def slice(self, name: str) -> slice:
        """The entries of parameter ``name`` in the flat vector."""
        start = 0
        for n, size in zip(self.names, self.sizes):
            if n == name:
                return slice(start, start + size)
            start += size
        raise ValueError(f"{name!r} is not tuned; tuned: {self.names}")

    def _params(self) -> dict[str, nn.Parameter]:
        return dict(self.module.named_parameters())

    def get(self) -> torch.Tensor:
        """The current values, ``(D,)`` (a detached copy)."""
        params = self._params()
        return self.from_values(torch.cat([params[n].detach().reshape(-1) for n in self.names])).clone()

    def clip(self, x: torch.Tensor) -> torch.Tensor:
        return torch.minimum(torch.maximum(x, self.low.to(x)), self.high.to(x))

    def check(self, x: torch.Tensor, name: str = "x") -> torch.Tensor:
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"`{name}` must be a tensor of shape (..., {self.dim}), got {type(x).__name__}")
        if x.shape[-1] != self.dim:
            raise ValueError(f"`{name}` must end in the space's dimension {self.dim}, got shape {tuple(x.shape)}")
        return x

    def set(self, x: torch.Tensor) -> None:
        """Write a finite ``(D,)`` vector (clipped to the bounds) into the module's parameters.

        Raises ``ValueError`` naming `x`, and writes nothing, if ``x`` is not finite or if its
        parameter values are not (``exp`` of a huge log entry, or a value outside the
        parameter's dtype).
        """
        x = self.check(x).reshape(-1)
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"`x` must be finite to be written into the module, got {x.tolist()}; "
                             "a diverged candidate's vector is not a parameter setting")
        values = self.to_values(self.clip(x))
        params = self._params()
        # every chunk is checked in its parameter's dtype before any is written: exp(1000) on a
        # log entry (or a value beyond float32's range) would write inf into the module
        chunks = [chunk.to(params[name].dtype) for name, chunk in zip(self.names, self.split(values))]
        bad = [name for name, chunk in zip(self.names, chunks) if not bool(torch.isfinite(chunk).all())]
        if bad:
            dtype = params[bad[0]].dtype
            hint = (f"; a log entry must stay below log(max {dtype}) = {math.log(torch.finfo(dtype).max):.1f}"
                    if any(n in self.log for n in bad) else "")
            raise ValueError(f"`x` gives non-finite values for {', '.join(map(repr, bad))} once converted to "
                             f"parameter values in {dtype} (largest entry of x: {float(x.max()):.6g}); "
                             f"nothing was written{hint}")
        with torch.no_grad():
            for name, chunk in zip(self.names, chunks):
                params[name].copy_(chunk)

    def split(self, x: torch.Tensor) -> list[torch.Tensor]:
        """``(..., D)`` -> one ``(..., *shape)`` tensor per tuned parameter."""
        lead = x.shape[:-1]
        return [c.reshape(tuple(lead) + tuple(s)) for c, s in zip(torch.split(x, self.sizes, dim=-1), self.shapes)]

    def stacked(self, population: torch.Tensor) -> dict[str, torch.Tensor]:
        """``(P, D)`` -> ``{name: (P, *shape)}``: the stacked parameters of P individuals."""
        ref = self._params()[self.names[0]]
        population = self.clip(self.check(population, "population").to(dtype=ref.dtype, device=ref.device))
        return dict(zip(self.names, self.split(self.to_values(population))))

    def __repr__(self) -> str:
        log = f", log={self.log}" if self.log else ""
        return f"ParameterSpace(dim={self.dim}, names={self.names}{log})"
