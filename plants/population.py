r"""A population of gain laws in one batch: P parameter sets of one law, each over its own K walkers.

A walker population (a tuner's generation, say) differs only in its gain law's parameters. Run
as one batch of ``P K`` walkers, individual-major (rows ``i K`` to ``(i + 1) K - 1`` are
individual ``i``'s), the simulator's loop and its event work serve the whole generation at
once, instead of one individual after another. Its chunks run eagerly: inductor cannot compile
the batching that ``vmap`` leaves in an exported graph.

:class:`PopulationLaw` is the law of such a batch. Each of the law's parts maps the law over
the P parameter sets with ``torch.func.vmap`` of ``functional_call``, each set on its
individual's ``(K, ...)`` rows, so that an individual's walkers see its parameters only: a
batched product per individual where the law has a field (its ``P`` operators stacked). The
kernels the law's fields hold for a walk (:func:`torchfield.lattice.holding`) are built once
per parameter set, when the law is made, and handed to every call.

The rows of a call must come in ``P`` equal blocks, in order: the branch-free simulator
(:mod:`plants.chunked`) calls a law with ``groups > 1`` that way; the reference simulator,
which steps subsets of rows, does not, so a population walks in chunks and without autograd.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn

from torchfield.lattice import held_parts, held_tensors, holding, holding_given, rebuilt

from .hip import GainLaw, SwingLegPD
from .walker import SimplestWalker

__all__ = ["NotMappable", "PopulationLaw", "population_walker"]


class NotMappable(ValueError):
    """A gain law that ``torch.func.vmap`` cannot map over parameter sets (it branches in Python
    on tensor values, for one): its population must walk one individual at a time."""


class _Part(nn.Module):
    """One of a law's parts as a module's forward, so that ``functional_call`` swaps its parameters."""

    def __init__(self, law: GainLaw, name: str) -> None:
        super().__init__()
        self.law, self.name = law, name

    def forward(self, *args: torch.Tensor) -> torch.Tensor:
        return getattr(self.law, self.name)(*args)


class _Touch(nn.Module):
    """Every part of a law once, at the Poincare points ``v``: what makes its fields build the
    kernels they hold for a walk."""

    def __init__(self, law: GainLaw) -> None:
        super().__init__()
        self.law = law

    def forward(self, v: torch.Tensor) -> torch.Tensor:
        c = self.law.context(v)
        z = self.law.initial_state(v, c)
        return self.law.gain(z, c) + self.law.rate(z, c).sum(dim=1)


class PopulationLaw(GainLaw):
    """``law`` with ``P`` parameter sets at once (see the module docstring).

    The law must be mappable by ``torch.func.vmap``: no Python branch on tensor values in its
    parts (:class:`NotMappable` otherwise, raised here, where its parts are first run).

    Args:
        law: the gain law; its own values stand in for every parameter or buffer not in ``params``.
        params: name (as in ``law.named_parameters()`` or ``named_buffers()``) -> ``(P, *shape)``
            values, one row per individual.

    Shapes: every part takes and returns ``(P K, ...)`` rows, individual-major; ``groups = P``.
    """

    def __init__(self, law: GainLaw, params: Mapping[str, torch.Tensor]) -> None:
        super().__init__()
        if not isinstance(law, GainLaw) or isinstance(law, PopulationLaw):
            raise TypeError(f"`law` must be a GainLaw (not a PopulationLaw), got {type(law).__name__}")
        if not isinstance(params, Mapping) or not params:
            raise ValueError("`params` must map at least one of the law's parameter names to (P, ...) values")
        own = dict(law.named_parameters()) | dict(law.named_buffers())
        sizes = set()
        for name, value in params.items():
            if name not in own:
                raise ValueError(f"`params` names {name!r}, which the law does not have; "
                                 f"its parameters and buffers are {sorted(own)}")
            if not isinstance(value, torch.Tensor) or value.ndim != own[name].ndim + 1 \
                    or tuple(value.shape[1:]) != tuple(own[name].shape):
                got = tuple(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__
                raise ValueError(f"`params[{name!r}]` must have shape (P, *{tuple(own[name].shape)}), one row "
                                 f"per individual, got {got}")
            sizes.add(value.shape[0])
        if len(sizes) != 1 or 0 in sizes:
            raise ValueError(f"every `params` value must hold the same number P >= 1 of individuals, "
                             f"got {sorted(sizes)}")
        self.law = law
        self.state_size, self.rereads, self.groups = law.state_size, law.rereads, sizes.pop()
        self._names = sorted(params)
        for i, name in enumerate(self._names):
            self.register_buffer(f"set_{i}", params[name].detach().to(own[name]), persistent=False)
        self._parts_of = {name: _Part(law, name) for name in ("context", "initial_state", "rate", "gain")}
        try:
            self._held_parts, self._held_count = self._hold()
        except RuntimeError as err:  # a Python branch on values, say: vmap cannot map it
            raise NotMappable(f"the {type(law).__name__} law cannot be mapped over parameter sets with "
                              f"torch.func.vmap ({str(err).splitlines()[0]}); walk its individuals one "
                              "at a time") from None

    def _sets(self) -> dict[str, torch.Tensor]:
        return {f"law.{name}": getattr(self, f"set_{i}") for i, name in enumerate(self._names)}

    def _held(self) -> list[torch.Tensor]:
        return [getattr(self, f"held_{j}") for j in range(self._held_count)]

    def _hold(self) -> tuple[list, int]:
        """Build, once per parameter set, what the law's fields hold for a walk: kept as
        ``(P, ...)`` buffers, and the parts' layout (with empty tensors) as the template."""
        touch, layout = _Touch(self.law), []
        v = self.set_0.new_zeros(self.groups, 1, 2)  # mapped, as in a walk

        def build(sets: dict[str, torch.Tensor], v: torch.Tensor) -> list[torch.Tensor]:
            with holding(self.law):
                torch.func.functional_call(touch, sets, (v,))
                parts = held_parts(self.law)
                layout[:] = [(m, name, rebuilt(value, [torch.empty(0)] * len(held_tensors(value))))
                             for m, name, value in parts]
                return [t for _, _, value in parts for t in held_tensors(value)]

        with torch.no_grad():
            stacked = torch.func.vmap(build, randomness="same")(self._sets(), v)
        for j, t in enumerate(stacked):
            self.register_buffer(f"held_{j}", t.contiguous(), persistent=False)
        return layout, len(stacked)

    def _mapped(self, part: str, *args: torch.Tensor) -> torch.Tensor:
        p = self.groups
        for a in args:
            if a.shape[0] % p:
                raise ValueError(f"a population of {p} needs its rows in {p} equal blocks, got {a.shape[0]} rows")
        module, layout = self._parts_of[part], self._held_parts

        def one(sets: dict[str, torch.Tensor], held: list[torch.Tensor], *blocks: torch.Tensor) -> torch.Tensor:
            with holding_given(self.law, layout, held):
                return torch.func.functional_call(module, sets, blocks)

        blocks = [a.reshape(p, a.shape[0] // p, *a.shape[1:]) for a in args]
        out = torch.func.vmap(one, randomness="same")(self._sets(), self._held(), *blocks)
        return out.reshape(out.shape[0] * out.shape[1], *out.shape[2:])

    def context(self, v: torch.Tensor) -> torch.Tensor:
        return self._mapped("context", v)

    def initial_state(self, v: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        return self._mapped("initial_state", v, context)

    def rate(self, z: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        return self._mapped("rate", z, context)

    def gain(self, z: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        return self._mapped("gain", z, context)

    def extra_repr(self) -> str:
        return f"individuals={self.groups}, params={self._names}"


def population_walker(walker: SimplestWalker, params: Mapping[str, torch.Tensor]) -> SimplestWalker:
    """A copy of ``walker`` whose hip law is :class:`PopulationLaw` of its own law with ``params``:
    walk it from ``v.repeat(P, 1)`` to walk every individual from each of the K points ``v``."""
    if not isinstance(walker, SimplestWalker) or walker.hip is None:
        raise ValueError("`walker` must be a SimplestWalker with a hip law (SwingLegPD(law))")
    hip = SwingLegPD(PopulationLaw(walker.hip.law, params), phi_ref=walker.hip.phi_ref)
    twin = SimplestWalker(float(walker.gamma), hip, fall_angle=walker.fall_angle, max_step_time=walker.max_step_time,
                          method=walker.integrator if walker.method is not None else None, compiled=walker.compiled)
    twin.gamma = walker.gamma.detach().clone()
    return twin
