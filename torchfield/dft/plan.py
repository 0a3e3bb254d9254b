"""An architecture's step as a few stacked element calls instead of one call per element.

cosivina's step updates the elements in file order, each reading the current values of its
inputs. The same step is computed in **waves**: element ``e`` goes in the first wave after
the waves of the sources it reads *new* (listed before it) and no earlier than the waves of
the elements before it that read its *old* value. A wave reads the state as it was before
the wave and then writes, so every element still reads what it read in file order. Within a
wave, elements of one class, size, settings and input pattern are **stacked**: one call of
the class's step on a batch of ``G x B`` rows (``G`` elements, ``B`` variants), with each
element's parameters per row. A preset of a hundred fields of one shape steps as a handful
of tensor operations. A compiled run makes the steps between two parameter changes one
program (:meth:`Plan.loop`), with its noise from a counter (:mod:`~torchfield.dft.counter`).
"""

from __future__ import annotations

import json
import types
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch._higher_order_ops import scan

from . import native
from .counter import Counter, row_keys
from .element import Element, Params, Tensor

Stacked = dict[str, Tensor]  # component -> (G, B, rows, cols)
Keys = dict[int, tuple[Tensor, Tensor]]  # group -> the row keys of its counter noise


@dataclass
class Group:
    """Elements stepped together: ``members`` (labels, in order) of one class and settings;
    ``reads[j]`` is where input ``j`` of every member comes from: ``(group, component, index)``,
    ``index`` ``(G,)`` the member of the source group each member reads (None: all of them, in order)."""

    wave: int
    element: Element  # the first member: its class, size and settings step the whole group
    members: list[str]
    reads: list[tuple[int, str, Tensor | None]] = field(default_factory=list)


def _signature(e: Element) -> str:
    settings = {k: v for k, v in e.param().items() if k not in e.numbers}
    shapes = {k: tuple(getattr(e, k).shape) for k in e.numbers}
    return json.dumps([type(e).__name__, list(e.size), settings, shapes], sort_keys=True, default=str)


def waves(labels: list[str], inputs: Mapping[str, list[tuple[str, str]]]) -> dict[str, int]:
    """The wave of every element (see the module docstring): the least that keeps file-order reads."""
    position = {label: i for i, label in enumerate(labels)}
    wave: dict[str, int] = {}
    readers_of: dict[str, list[str]] = {label: [] for label in labels}
    for label in labels:
        for source, _ in inputs[label]:
            readers_of[source].append(label)
    for label in labels:
        i = position[label]
        low = 0
        for source, _ in inputs[label]:
            if position[source] < i:  # read new: after the source's wave
                low = max(low, wave[source] + 1)
        for reader in readers_of[label]:
            if position[reader] < i:  # an earlier element reads this one's old value: not before it
                low = max(low, wave[reader])
        wave[label] = low
    return wave


class Plan:
    """The stacked step of an :class:`~torchfield.dft.Architecture` (built by its ``plan()``)."""

    def __init__(self, arch: Any) -> None:
        self.arch = arch
        wave = waves(arch.labels, arch.inputs)
        buckets: dict[tuple[int, str], list[str]] = {}
        for label in arch.labels:  # members keep file order within a group
            e = arch[label]
            buckets.setdefault((wave[label], _signature(e)), []).append(label)
        # groups of a wave are split further until every member reads the same groups and components
        groups: list[Group] = []
        for (w, _), labels in buckets.items():
            groups += self._by_pattern(w, labels)
        self._settle(groups)
        self.loops = all(type(arch[label]).loops for label in arch.labels)
        self.native: bool | None = None  # whether the last compiled loop ran as generated C

    def _settle(self, groups: list[Group]) -> None:
        """Take ``groups`` in wave order, index their members and resolve their reads."""
        self.groups = sorted(groups, key=lambda g: g.wave)
        self.where = {label: (gi, k) for gi, g in enumerate(self.groups) for k, label in enumerate(g.members)}
        for g in self.groups:
            g.reads = self._reads(g)

    def _by_pattern(self, w: int, labels: list[str]) -> list[Group]:
        by_pattern: dict[str, list[str]] = {}
        for label in labels:
            pattern = json.dumps([c for _, c in self.arch.inputs[label]] + [len(self.arch.inputs[label])])
            by_pattern.setdefault(pattern, []).append(label)
        return [Group(w, self.arch[members[0]], members) for members in by_pattern.values()]

    def _reads(self, g: Group) -> list[tuple[int, str, Tensor | None]]:
        """Where each input slot of ``g``'s members comes from; empty where the members read
        different source groups in one slot (:meth:`build` then splits the group)."""
        reads = []
        for j in range(len(self.arch.inputs[g.members[0]])):
            sources = [self.arch.inputs[m][j] for m in g.members]
            groups = {self.where[s][0] for s, _ in sources}
            if len(groups) != 1:
                return []
            gi = groups.pop()
            index = [self.where[s][1] for s, _ in sources]
            whole = index == list(range(len(self.groups[gi].members)))
            reads.append((gi, sources[0][1], None if whole else torch.tensor(index)))
        return reads

    @classmethod
    def build(cls, arch: Any) -> Plan:
        """A plan in which every group's input slots each come from one source group: groups whose
        members read from several are split member by member until they do."""
        plan = cls(arch)
        while True:
            broken = [g for g in plan.groups if len(g.reads) != len(arch.inputs[g.members[0]])]
            if not broken:
                return plan
            plan._split(broken)

    def _split(self, broken: list[Group]) -> None:
        keep = [g for g in self.groups if g not in broken]
        for g in broken:
            by_sources: dict[str, list[str]] = {}
            for m in g.members:
                key = json.dumps([self.where[s][0] for s, _ in self.arch.inputs[m]])
                by_sources.setdefault(key, []).append(m)
            keep += [Group(g.wave, self.arch[ms[0]], ms) for ms in by_sources.values()]
        self._settle(keep)

    # -- running ----------------------------------------------------------------------------

    def params(self, per_label: Mapping[str, Params], batch: int) -> list[Params]:
        """Each group's parameters, ``(G x B, *shape)``: member by member, variant by variant."""
        out = []
        for g in self.groups:
            p = {}
            for name, own in g.element.params().items():
                values = [per_label[m][name] for m in g.members]
                rows = [v.expand(batch, *own.shape) if v.shape == own.shape else v for v in values]
                p[name] = torch.stack(rows).reshape(len(g.members) * batch, *own.shape)
            out.append(p)
        return out

    def start(self, params: list[Params], batch: int, like: Tensor) -> tuple[list[Stacked], list[dict[str, Any]]]:
        """Every group's components after ``init()`` and its prepared kernels."""
        states, preps = [], []
        for g, p in zip(self.groups, params):
            prep = g.element.prepare(p)
            s = g.element.start(p, prep, like.new_zeros(len(g.members) * batch))
            if not g.element.fixed_output:  # laid out as a compiled step lays out what it makes
                s = {k: v.clone(memory_format=torch.contiguous_format) for k, v in s.items()}
            states.append({k: v.reshape(len(g.members), batch, *v.shape[1:]) for k, v in s.items()})
            preps.append(prep)
        return states, preps

    def step(self, states: list[Stacked], preps: list[dict[str, Any]], params: list[Params], dt: float,
             generator: torch.Generator | None, counter: tuple[Keys, Tensor] | None = None) -> list[Stacked]:
        """One step of every group, wave by wave; returns the new stacked states. The random
        numbers are drawn first, group by group, from ``generator``; given ``counter``
        ``(keys, step)`` (:meth:`keys`), the step runs instead as one program made by
        ``torch.compile`` that computes its noise from the counter (made once, and again only
        when shapes or reaches change)."""
        if counter is None:
            changed = self.advance(states, preps, params, dt, self.draw(states, preps, params, generator))
        else:
            changed = self._program("_compiled_step", Plan._step_canonical)(states, preps, params, dt, *counter)
        return [{**s, **changed[gi]} if gi in changed else s for gi, s in enumerate(states)]

    def _program(self, name: str, function: Any) -> Any:
        """``function`` (a method) compiled for this plan, made once: on its own code object,
        since torch keeps at most 8 compiled programs per code object and every plan's would share one."""
        if getattr(self, name, None) is None:
            own = types.FunctionType(function.__code__.replace(), globals())
            setattr(self, name, torch.compile(types.MethodType(own, self), fullgraph=True, dynamic=False))
        return getattr(self, name)

    def _step_canonical(self, states: list[Stacked], preps: list[dict[str, Any]], params: list[Params], dt: float,
                        keys: Keys, step: Tensor) -> dict[int, Stacked]:
        """:meth:`advance` with the counter's noise and every new component laid out
        contiguously, so that a compiled step's outputs, fed back in, match the layout it was compiled for."""
        changed = self.advance(states, preps, params, dt, self.draw(states, preps, params, None, keys, step))
        return {gi: {k: v.clone(memory_format=torch.contiguous_format) for k, v in c.items()}
                for gi, c in changed.items()}

    def keys(self, key: Tensor, batch: int) -> Keys:
        """The row keys (:func:`~torchfield.dft.counter.row_keys`) of every group that draws,
        for a run keyed ``key`` ``(2,)`` of ``batch`` variants."""
        out = {}
        for gi, g in enumerate(self.groups):
            if type(g.element).draw is not Element.draw:
                positions = torch.tensor([self.arch.index[m] for m in g.members], device=key.device)
                out[gi] = row_keys(key, positions, batch)
        return out

    def loop(self, states: list[Stacked], preps: list[dict[str, Any]], params: list[Params], dt: float,
             keys: Keys, steps: Tensor, record: Sequence[tuple[str, str]]
             ) -> tuple[list[Stacked], list[Tensor]] | None:
        """The steps numbered ``steps`` ``(K,)`` (consecutive) as one compiled program: generated
        C (:mod:`~torchfield.dft.native`) where its C forms read every element, else a ``scan``
        over the steps made by ``torch.compile``, its wrapper in C++ so that a step costs no Python. Returns the
        states after the last step and, for each ``(label, component)`` of ``record``, its
        values after each step ``(K, B, rows, cols)``; None where the C loop cannot run it and an
        element cannot be scanned (:attr:`loops`). Noise comes from the counter (``keys``)."""
        found = native.loop(self, states, preps, params, dt, keys, steps, record)
        self.native = found is not None
        if found is not None:  # the loop as generated C
            return found
        if not self.loops:
            return None
        moving = [gi for gi, g in enumerate(self.groups) if not g.element.fixed_output]
        carry = [{k: v.contiguous() for k, v in states[gi].items()} for gi in moving]
        torch._dynamo.maybe_mark_dynamic(steps, 0)  # one program for every number of steps
        with torch._inductor.config.patch(cpp_wrapper=True):
            carry, ys = self._program("_compiled_loop", Plan._loop_canonical)(
                carry, states, preps, params, dt, keys, steps, tuple(record))
        out = list(states)
        for j, gi in enumerate(moving):
            out[gi] = carry[j]
        return out, list(ys)

    def _loop_canonical(self, carry: list[Stacked], states: list[Stacked], preps: list[dict[str, Any]],
                        params: list[Params], dt: float, keys: Keys, steps: Tensor,
                        record: tuple[tuple[str, str], ...]) -> tuple[list[Stacked], tuple[Tensor, ...]]:
        """What :meth:`loop` compiles: ``carry`` holds the groups that change (the stimuli stay
        in ``states``), each step's new components laid out contiguously, as a scan needs its
        carry to keep its layout; each recorded value is copied out of the carry."""
        moving = [gi for gi, g in enumerate(self.groups) if not g.element.fixed_output]

        def one(carry: list[Stacked], step: Tensor) -> tuple[list[Stacked], tuple[Tensor, ...]]:
            now = list(states)
            for j, gi in enumerate(moving):
                now[gi] = carry[j]
            changed = self.advance(now, preps, params, dt, self.draw(now, preps, params, None, keys, step))
            new = [{k: changed.get(gi, {}).get(k, v).clone(memory_format=torch.contiguous_format)
                    for k, v in carry[j].items()} for j, gi in enumerate(moving)]
            for j, gi in enumerate(moving):
                now[gi] = new[j]
            return new, tuple(self.value(now, label, component).clone() for label, component in record)

        return scan(one, carry, steps)

    def draw(self, states: list[Stacked], preps: list[dict[str, Any]], params: list[Params],
             generator: torch.Generator | None, keys: Keys | None = None, step: Tensor | None = None
             ) -> dict[int, Tensor]:
        """The random numbers of one step, by group (those that draw): from ``generator``, or
        given ``keys`` from the counter at ``step``."""
        draws = {}
        for gi, g in enumerate(self.groups):
            if type(g.element).draw is Element.draw:
                continue
            flat = {k: v.reshape(-1, *v.shape[2:]) for k, v in states[gi].items()}
            source = generator if keys is None else Counter(keys[gi], step)
            xi = g.element.draw(params[gi], preps[gi], flat, source)
            if xi is not None:
                draws[gi] = xi
        return draws

    def advance(self, states: list[Stacked], preps: list[dict[str, Any]], params: list[Params], dt: float,
                draws: Mapping[int, Tensor]) -> dict[int, Stacked]:
        """One step of every group given its random numbers ``draws``: the components that
        changed, by group."""
        states, out = list(states), {}
        i = 0
        while i < len(self.groups):
            w = self.groups[i].wave
            j = i
            while j < len(self.groups) and self.groups[j].wave == w:
                j += 1
            before = list(states)  # a wave reads the state from before it
            for gi in range(i, j):
                g = self.groups[gi]
                n, batch = len(g.members), next(iter(before[gi].values())).shape[1]
                reads = []
                for src, component, index in g.reads:
                    value = self._read(src, component, before, params)
                    if index is not None:
                        value = value.index_select(0, index.to(value.device))
                    reads.append(value.reshape(n * batch, *value.shape[2:]))
                flat = {k: v.reshape(n * batch, *v.shape[2:]) for k, v in before[gi].items()}
                changed = g.element.step(params[gi], preps[gi], reads, flat, dt, draws.get(gi))
                if changed:
                    out[gi] = {k: v.reshape(n, batch, *v.shape[1:]) for k, v in changed.items()}
                    states[gi] = {**before[gi], **out[gi]}
            i = j
        return out

    def _read(self, src: int, component: str, states: list[Stacked], params: list[Params]) -> Tensor:
        g = self.groups[src]
        if component in states[src]:
            return states[src][component]
        n = len(g.members)
        first = next(iter(states[src].values()))
        flat = g.element.read({k: v.reshape(-1, *v.shape[2:]) for k, v in states[src].items()}, component,
                              params[src])
        return flat.reshape(n, first.shape[1], *flat.shape[1:])

    def value(self, states: list[Stacked], label: str, component: str) -> Tensor:
        """``(B, rows, cols)``: one element's component."""
        gi, k = self.where[label]
        return states[gi][component][k]
