"""What a field and a connection share: a grid, a kernel on it, and a boundary."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any

import torch
from torch import nn

from .conv_choice import Plan, auto_plan
from .convolution import BOUNDARIES, METHODS, Lateral
from .exact import ExactValues
from .kernels import Kernel
from .validation import check_choice, check_positive, readable


def normalise_shape(shape: int | tuple[int, ...]) -> tuple[int, ...]:
    """``n`` -> ``(n,)`` (1D); ``(h, w)`` stays (2D). Every size must be a positive int."""
    dims = (shape,) if isinstance(shape, int) else tuple(shape) if isinstance(shape, (tuple, list)) else None
    if dims is None or len(dims) not in (1, 2) or not all(isinstance(n, int) and not isinstance(n, bool) for n in dims):
        raise TypeError(f"`shape` must be an int (1D) or a pair of ints (2D), got {shape!r}")
    if min(dims) < 1:
        raise ValueError(f"`shape` sizes must be positive, got {shape!r}")
    return dims


class Lattice(ExactValues):
    """A ``kernel`` convolved over a 1D or 2D grid of ``shape`` cells of length ``spacing``.

    ``cell`` is the cell measure (``spacing`` or ``spacing**2``), which turns the lateral
    sum into a Riemann sum of the integral ``int w(x - x') a(x') dx'``.

    With ``conv="auto"`` the batch plan of the cost model (:mod:`torchfield.conv_choice`) is
    worked out here, once, so a traced step only compares its batch with a few integers.
    ``device`` and ``dtype``, when given, move the kernel there (``kernel.to``).
    """

    def __init__(
        self,
        shape: int | tuple[int, int],
        kernel: Kernel,
        *,
        boundary: str = "zero",
        spacing: float = 1.0,
        conv: str = "auto",
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        self.shape = normalise_shape(shape)
        check_device(device)
        if not isinstance(kernel, Kernel):
            raise TypeError(f"`kernel` must be a torchfield.kernels.Kernel, got {type(kernel).__name__}")
        self.boundary = check_choice(boundary, "boundary", BOUNDARIES)
        self.conv = check_choice(conv, "conv", METHODS)
        self.spacing = float(check_positive(spacing, "spacing"))
        self.kernel = moved(kernel, device, dtype)
        self.radius = self._resolve_radius(kernel.radius)
        self._memo: dict[str, tuple[tuple, tuple, Any]] = {}
        self._held: dict[str, Any] | None = None
        self._plans: dict[tuple, Plan] = {}
        self.conv_plan()

    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def ring(self) -> tuple[int, ...] | None:
        """The grid's shape if it is periodic (see :meth:`Kernel.weight`), else ``None``."""
        return self.shape if self.boundary == "periodic" else None

    @property
    def cell(self) -> float:
        return self.spacing**self.ndim

    def _resolve_radius(self, radius: int | None) -> int:
        if self.boundary == "zero":
            widest, why = max(self.shape) - 1, "a kernel wider than the field reaches no cell"
        else:
            widest, why = min(self.shape) // 2, "a wider kernel would wrap onto itself"
        if radius is None:
            return widest
        if radius > widest:
            raise ValueError(
                f"kernel `radius`={radius} cells is wider than the {self.boundary}-boundary field of shape "
                f"{self.shape}: at most {widest} ({why}); reduce the kernel radius"
            )
        return radius

    def conv_plan(self) -> Plan | None:
        """The ``conv="auto"`` batch plan for the current grid, radius and boundary (``None``
        for a fixed algorithm): worked out once per setting, outside traced code."""
        if self.conv != "auto":
            return None
        key = (self.shape, self.radius, self.boundary)
        plan = self._plans.get(key)
        if plan is None:
            plan = self._plans[key] = auto_plan(*key)
        return plan

    def lateral_operator(self, scale: float | None = None) -> Lateral:
        """The prepared sum ``cell * sum_j w(x_i - x_j) a_j``, optionally times ``scale``."""
        weight = self.kernel.weight(self.ndim, self.spacing, self.radius, ring=self.ring) * self.cell
        if scale is not None:
            weight = weight * scale
        return Lateral(weight, self.shape, self.boundary, self.conv, plan=self.conv_plan())

    def memoized(self, name: str, build: Callable[[], Any]) -> Any:
        """``build()``, reused while no parameter or buffer has changed and no gradient is needed.

        With gradients on, each call builds afresh: a cached operator would tie every step
        to one autograd graph that a ``backward()`` frees. Under ``torch.func`` transforms the
        parameters are substitutes, and in a trace or on the meta device they have no values
        to compare, so nothing is cached.
        """
        # read the parameter dicts directly: parameters() is slow at this call rate, and the dicts
        # are what functional_call swaps
        if self._held is not None:  # inside `holding(...)`: one build for the whole block
            if name not in self._held:
                self._held[name] = build()
            return self._held[name]
        tensors = [t for m in self.modules() for d in (m._parameters, m._buffers) for t in d.values() if t is not None]
        if (
            (torch.is_grad_enabled() and any(t.requires_grad for t in tensors))
            or not readable(*tensors)
            or torch.is_inference_mode_enabled()  # inference tensors cannot serve a later autograd call
        ):
            return build()
        settings = (self.shape, self.spacing, self.boundary, self.conv, self.radius)
        # compare values, not version counters: `p.data.copy_(...)`, common in evolution
        # code, changes a parameter without bumping its version
        hit = self._memo.get(name)
        if hit is not None and hit[0] == settings and len(hit[1]) == len(tensors) and all(
            a.dtype == b.dtype and a.device == b.device and torch.equal(a, b) for a, b in zip(hit[1], tensors)
        ):
            return hit[2]
        value = build()
        self._memo[name] = (settings, tuple(t.detach().clone() for t in tensors), value)
        return value

    def extra_repr(self) -> str:
        return f"shape={self.shape}, boundary={self.boundary!r}, spacing={self.spacing:g}, radius={self.radius}"


def check_device(device: object) -> None:
    """``device`` must be ``None``, a ``torch.device`` or a string / index ``torch.device`` reads."""
    if device is None or isinstance(device, torch.device):
        return
    try:
        torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise ValueError(f"`device` must be a torch.device or a device string such as 'cpu' or 'cuda:0', "
                         f"got {device!r}") from None


def given_activation(activation: object, device, dtype, *, default: Callable[[], nn.Module]) -> Callable:
    """The firing function of a field or connection: ``default()`` for ``None``, an ``nn.Module``
    moved to ``device`` / ``dtype``, or a plain callable ``u -> f(u)`` (a function has no tensors)."""
    if activation is None:
        return default()
    if isinstance(activation, nn.Module):
        return moved(activation, device, dtype)
    if callable(activation) and not isinstance(activation, type):
        return activation
    hint = "an instance, e.g. `Heaviside()`" if isinstance(activation, type) else "e.g. `torchfield.Heaviside()`"
    raise TypeError(f"`activation` must be an nn.Module or a callable u -> f(u) ({hint}), "
                    f"got {type(activation).__name__} {activation!r}")


def moved(module: nn.Module, device: torch.device | str | None, dtype: torch.dtype | None) -> nn.Module:
    """``module.to(device, dtype)`` for the arguments given; ``module`` itself when neither is."""
    kwargs = {k: v for k, v in (("device", device), ("dtype", dtype)) if v is not None}
    return module.to(**kwargs) if kwargs else module


@contextlib.contextmanager
def holding(module: nn.Module) -> Iterator[None]:
    """Build each field's and connection's prepared kernel once for the whole block.

    A rollout calls every field hundreds of times with the same parameters; inside this
    block the kernel weight (and its matrix or spectrum) is built on first use and reused,
    with gradients, under ``torch.func`` transforms too. Parameters must not change inside
    the block.
    """
    lattices = [m for m in module.modules() if isinstance(m, Lattice)]
    previous = [m._held for m in lattices]
    for m in lattices:
        m._held = {}
    try:
        yield
    finally:
        for m, held in zip(lattices, previous):
            m._held = held


HeldPart = tuple[nn.Module, str, Any]  # a field or connection, the name of what it holds, the value


def held_parts(module: nn.Module) -> list[HeldPart]:
    """What the fields and connections in ``module`` hold inside :func:`holding` (their prepared
    kernels), in a fixed order."""
    return [(m, name, value) for m in module.modules() if isinstance(m, Lattice) and m._held
            for name, value in sorted(m._held.items())]


def held_tensors(value: Any) -> list[torch.Tensor]:
    """The tensors in a held value: a tensor, a tuple of held values, or a prepared lateral sum
    (its stencil, then its cached operators)."""
    if isinstance(value, torch.Tensor):
        return [value]
    if isinstance(value, (tuple, list)):
        return [t for v in value for t in held_tensors(v)]
    if isinstance(value, Lateral):
        return [value.weight, *(value._cache[k] for k in sorted(value._cache, key=str))]
    raise TypeError(f"cannot hand over a held {type(value).__name__}: only tensors, tuples and Lateral")


def rebuilt(value: Any, tensors: list[torch.Tensor]) -> Any:
    """``value`` with its tensors taken, in the order of :func:`held_tensors`, from ``tensors``
    (consumed)."""
    if isinstance(value, torch.Tensor):
        return tensors.pop(0)
    if isinstance(value, (tuple, list)):
        return type(value)(rebuilt(v, tensors) for v in value)
    copy = Lateral.__new__(Lateral)
    copy.__dict__.update(value.__dict__)
    copy.weight = tensors.pop(0)
    copy._cache = {k: tensors.pop(0) for k in sorted(value._cache, key=str)}
    return copy


@contextlib.contextmanager
def holding_given(module: nn.Module, parts: list[HeldPart], tensors: list[torch.Tensor]) -> Iterator[None]:
    """:func:`holding` with what ``parts`` held, rebuilt from ``tensors`` (:func:`held_tensors` of
    each part's value, in order): kernels built elsewhere (once per run, or once per parameter
    set under ``vmap``) and handed in, so that nothing in the block builds them again."""
    tensors = list(tensors)
    with holding(module):
        for m, name, value in parts:
            m._held[name] = rebuilt(value, tensors)
        yield
