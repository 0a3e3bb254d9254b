"""An architecture of DFT elements, stepped as cosivina steps its ``Simulator``.

``init`` puts every element in its starting state (fields at rest, kernels' outputs at 0).
A step updates the elements one by one in their order, each reading the current values of
its inputs: an element sees the new values of the inputs before it in the order and the
previous step's values of those after it (a field reads a kernel listed after it from the
previous step, zero in the first). A run is ``init`` then ``steps`` steps, batched over
variants of the parameters and differentiable in every continuous parameter.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from .counter import run_key
from .element import Element, Params, Tensor

MAX_STEPS = 10**8  # beyond this a step count is a typo, not an experiment
MAX_BATCH = 2**24  # variants a run holds at most (their states alone pass a GB long before)
Connection = tuple[str, str]  # (source label, component)
Components = dict[str, dict[str, Tensor]]  # label -> component -> (B, rows, cols)


@dataclass
class Run:
    """What a run carries from step to step: the components of every element, the kernels
    made from the parameters, and the parameters (with overrides) themselves. A run of the
    stacked step (:mod:`~torchfield.dft.plan`) keeps them per group: ``state`` and ``prep``
    are then lists, and ``stacked`` holds the groups' parameters."""

    state: Any
    prep: Any
    params: dict[str, Params]
    steps: int = 0
    stacked: list[Params] | None = None
    batch: int = 1

    def value(self, arch: Architecture, label: str, component: str) -> Tensor:
        """``(B, rows, cols)``: one element's component now."""
        if self.stacked is None:
            return self.state[label][component]
        return arch.plan().value(self.state, label, component)


class Architecture(nn.Module):
    """Named elements and the connections between them, stepped by Euler with step ``dt``.

    Args:
        elements: the elements in their update order.
        inputs: for each element's label, the ``(label, component)`` pairs it reads, in order;
            a component ``""`` or ``None`` is the source's default (``output`` for most).
        dt: the step (cosivina's ``deltaT``).
        t_zero: the time at ``init`` (cosivina's ``tZero``), kept for saving.

    Raises:
        ValueError: a repeated label, a connection from a label or component that does not
            exist, or an element given more or fewer inputs than it reads.
    """

    def __init__(self, elements: Sequence[Element], inputs: Mapping[str, Sequence[Connection]] | None = None, *,
                 dt: float = 1.0, t_zero: float = 0.0) -> None:
        super().__init__()
        self.elements = nn.ModuleList(elements)
        self.labels = [e.label for e in elements]
        self.index = {}
        for i, e in enumerate(elements):
            if not isinstance(e, Element):
                raise TypeError(f"element {i} must be a torchfield.dft element, got {type(e).__name__}")
            if e.label in self.index:
                raise ValueError(f"the label {e.label!r} is used by two elements; labels must be unique")
            self.index[e.label] = i
        inputs = dict(inputs or {})
        unknown = sorted(set(inputs) - set(self.index))
        if unknown:
            raise ValueError(f"inputs are given for {unknown}, which are not elements of the architecture")
        self.inputs: dict[str, list[Connection]] = {}
        for e in elements:
            self.inputs[e.label] = [self._connection(e, c) for c in inputs.get(e.label, ())]
            least, most = e.inputs_needed
            n = len(self.inputs[e.label])
            if n < least or (most is not None and n > most):
                wanted = f"{least}" if least == most else f"at least {least}" if most is None else f"{least} to {most}"
                raise ValueError(f"{type(e).__name__} {e.label!r} reads {wanted} input(s), got {n}")
        if not isinstance(dt, (int, float)) or isinstance(dt, bool) or not dt > 0 or dt == float("inf"):
            raise ValueError(f"`dt` must be a positive number (cosivina's deltaT), got {dt!r}")
        self.dt, self.t_zero = float(dt), float(t_zero)

    def _connection(self, target: Element, connection: Connection) -> Connection:
        if not (isinstance(connection, (tuple, list)) and len(connection) == 2):
            raise ValueError(f"element {target.label!r}: an input must be (label, component), got {connection!r}")
        label, component = connection
        if label not in self.index:
            raise ValueError(f"element {target.label!r} reads {label!r}, which is no element of the architecture")
        source = self.elements[self.index[label]]
        component = component or source.default
        readable = (*source.components, "h") if type(source).__name__ == "NeuralField" else source.components
        if component not in readable:
            raise ValueError(f"element {target.label!r} reads component {component!r} of {label!r}, which has "
                             f"only {list(readable)}")
        return label, component

    def __getitem__(self, label: str) -> Element:
        """The element called ``label``."""
        if label not in self.index:
            raise KeyError(f"no element {label!r}; the elements are {self.labels}")
        return self.elements[self.index[label]]

    def fields(self) -> list[str]:
        """The labels of the neural fields, in order."""
        return [e.label for e in self.elements if type(e).__name__ == "NeuralField"]

    # -- running ----------------------------------------------------------------------------

    def _params(self, overrides: Mapping[str, Any] | None, batch: int,
                base: dict[str, Params] | None = None) -> dict[str, Params]:
        params = {e.label: e.params() for e in self.elements} if base is None else \
            {label: dict(p) for label, p in base.items()}
        for key, value in (overrides or {}).items():
            label, _, name = str(key).rpartition(".")
            if label not in self.index:
                raise ValueError(f"override {key!r}: no element {label!r} (write 'label.parameter')")
            if name not in params[label]:
                raise ValueError(f"override {key!r}: {label!r} has no parameter {name!r}; it has "
                                 f"{sorted(params[label])}")
            own = getattr(self[label], name)
            value = torch.as_tensor(value, dtype=own.dtype, device=own.device)
            if value.shape != (batch, *own.shape) and value.shape != own.shape:
                raise ValueError(f"override {key!r} must have shape {(batch, *own.shape)} (one value per run of "
                                 f"the batch) or {tuple(own.shape)}, got {tuple(value.shape)}")
            params[label][name] = value
        return params

    def start(self, batch: int = 1, overrides: Mapping[str, Any] | None = None) -> Run:
        """cosivina's ``init()`` for ``batch`` variants: every element in its starting state.

        Args:
            batch: the number of variants run side by side.
            overrides: ``{"label.parameter": values}``, ``(batch,)`` values (one per variant) or
                one value for all, in place of the element's own parameter.
        """
        params, like = self._begin(batch, overrides)
        prep = {e.label: e.prepare(params[e.label]) for e in self.elements}
        state = {e.label: e.start(params[e.label], prep[e.label], like) for e in self.elements}
        return Run(state, prep, params, 0, None, batch)

    def step(self, run: Run, generator: torch.Generator | None = None) -> Run:
        """One step of every element in order (cosivina's ``step()``); returns the run moved on."""
        state = dict(run.state)
        for e in self.elements:
            label = e.label
            reads = [self.elements[self.index[src]].read(state[src], comp, run.params[src])
                     for src, comp in self.inputs[label]]
            changed = e.step(run.params[label], run.prep[label], reads, state[label], self.dt, generator)
            if changed:
                state[label] = {**state[label], **changed}
        return Run(state, run.prep, run.params, run.steps + 1, None, run.batch)

    def plan(self) -> Any:
        """The stacked step of this architecture (:class:`~torchfield.dft.plan.Plan`), made once."""
        if getattr(self, "_plan", None) is None:
            from .plan import Plan

            self._plan = Plan.build(self)
        return self._plan

    def _begin(self, batch: int, overrides: Mapping[str, Any] | None) -> tuple[dict[str, Params], Tensor]:
        """The parameters of a run of ``batch`` variants, and a ``(batch,)`` tensor of their dtype and device."""
        if isinstance(batch, bool) or not isinstance(batch, int) or not 1 <= batch <= MAX_BATCH:
            raise ValueError(f"`batch` must be a whole number in [1, {MAX_BATCH}], got {batch!r}")
        params = self._params(overrides, batch)
        first = next((p for ps in params.values() for p in ps.values()), None)
        return params, torch.zeros(batch) if first is None else first.new_zeros(batch)

    def _start_stacked(self, batch: int, overrides: Mapping[str, Any] | None) -> Run:
        """:meth:`start` for the stacked step: every group's components after ``init()``."""
        params, like = self._begin(batch, overrides)
        stacked = self.plan().params(params, batch)
        states, preps = self.plan().start(stacked, batch, like)
        return Run(states, preps, params, 0, stacked, batch)

    def run(self, steps: int, record: Iterable[str | Connection] | None = None, *, start: Run | None = None,
            batch: int | None = None, overrides: Mapping[str, Any] | None = None,
            generator: torch.Generator | None = None,
            changes: Mapping[int, Mapping[str, Any]] | None = None, stacked: bool = True,
            compiled: bool = False) -> dict[str, Tensor]:
        """``init()`` (or continue from ``start``), then ``steps`` steps, recording after each.

        Args:
            steps: the number of steps.
            record: the labels whose values are kept after every step: a field's ``activation``,
                any other element's default component, or ``(label, component)``. Default: every field.
            start: a :class:`Run` to continue (the ``"run"`` entry of an earlier result), instead of ``init()``.
            batch: variants run side by side (default 1; the batch axis is then left out).
            overrides: parameters per variant, as in :meth:`start`.
            generator: the generator noise elements draw from.
            changes: ``{step: {"label.parameter": value}}``: parameters changed before that step
                (1-based), with the stimuli and kernels they make remade.
            stacked: step the elements stacked in waves (:mod:`~torchfield.dft.plan`, the same
                numbers faster); ``False`` steps them one by one, the reference. Noise is drawn
                per group when stacked, so the two draw different (equally seeded) noise.
            compiled: run the stacked steps between changes as one compiled loop: generated C
                (:mod:`~torchfield.dft.native`, where its C forms read every element's inputs),
                else a program made by ``torch.compile`` (a step per program where gradients are
                recorded or an element holds complex tensors). The same numbers as the stacked step, to rounding;
                its noise comes from a counter keyed from ``generator``
                (:mod:`~torchfield.dft.counter`), not from the generator's stream. Under a second
                to seconds to compile (torch.compile: up to a minute), once per architecture,
                batch and record, then several times faster (see ``docs/performance.md``).

        Returns:
            ``{label: (steps, [batch,] rows, cols)}`` for each recorded label (keyed
            ``"label.component"`` for a named component), and ``"run"``: the :class:`Run` at the end.
        """
        if isinstance(steps, bool) or not isinstance(steps, int) or not 0 <= steps <= MAX_STEPS:
            raise ValueError(f"`steps` must be a whole number in [0, {MAX_STEPS:.0e}], got {steps!r}")
        if not isinstance(stacked, bool):
            raise TypeError(f"`stacked` must be True or False, got {stacked!r}")
        if not isinstance(compiled, bool):
            raise TypeError(f"`compiled` must be True or False, got {compiled!r}")
        if compiled and not stacked:
            raise ValueError("`compiled=True` compiles the stacked step; it cannot be used with `stacked=False`")
        if overrides is not None and not isinstance(overrides, Mapping):
            raise TypeError(f"`overrides` must be a dict {{'label.parameter': values}}, got {type(overrides).__name__}")
        if changes is not None and not (isinstance(changes, Mapping) and all(
                isinstance(k, int) and not isinstance(k, bool) and isinstance(v, Mapping) for k, v in changes.items())):
            raise TypeError(f"`changes` must be a dict {{step: {{'label.parameter': value}}}}, got {changes!r}"[:300])
        wanted = self._recorded(record)
        if start is not None:
            current = start
        elif stacked:
            current = self._start_stacked(1 if batch is None else batch, overrides)
        else:
            current = self.start(1 if batch is None else batch, overrides)
        fused = current.stacked is not None
        if compiled and not fused:
            raise ValueError("`compiled=True` compiles the stacked step; `start` is a run of the element-by-element "
                             "step (stacked=False): start it stacked")
        squeeze = batch is None and _batch(current) == 1
        changes = dict(changes or {})
        if compiled:
            current, traces = self._run_compiled(current, steps, wanted, changes, generator)
        else:
            current, traces = self._run_eager(current, steps, wanted, changes, generator)
        out: dict[str, Any] = {}
        for key, label, component in wanted:
            values = torch.cat(traces[key]) if traces[key] else current.value(self, label, component)[None][:0]
            out[key] = values[:, 0] if squeeze else values
        out["run"] = current
        return out

    def _run_eager(self, current: Run, steps: int, wanted: list[tuple[str, str, str]],
                   changes: Mapping[int, Mapping[str, Any]], generator: torch.Generator | None
                   ) -> tuple[Run, dict[str, list[Tensor]]]:
        traces: dict[str, list[Tensor]] = {key: [] for key, _, _ in wanted}
        fused = current.stacked is not None
        plan = self.plan() if fused else None
        for k in range(1, steps + 1):
            if k in changes:
                current = self._changed(current, changes[k])
            if fused:
                states = plan.step(current.state, current.prep, current.stacked, self.dt, generator)
                current = Run(states, current.prep, current.params, current.steps + 1, current.stacked, current.batch)
            else:
                current = self.step(current, generator)
            for key, label, component in wanted:
                traces[key].append(current.value(self, label, component)[None])
        return current, traces

    def _run_compiled(self, current: Run, steps: int, wanted: list[tuple[str, str, str]],
                      changes: Mapping[int, Mapping[str, Any]], generator: torch.Generator | None
                      ) -> tuple[Run, dict[str, list[Tensor]]]:
        """The steps between parameter changes as compiled programs: one loop over the steps
        each, or one compiled step per step where gradients are recorded or where neither the
        C loop nor a ``scan`` can loop an element (:attr:`~torchfield.dft.element.Element.loops`). The noise comes from
        a counter keyed from ``generator`` (:mod:`~torchfield.dft.counter`)."""
        plan = self.plan()
        keys = plan.keys(run_key(generator), current.batch)
        traces: dict[str, list[Tensor]] = {key: [] for key, _, _ in wanted}
        record = [(label, component) for _, label, component in wanted]
        edges = [1, *sorted(k for k in changes if 1 < k <= steps), steps + 1]
        for a, b in zip(edges[:-1], edges[1:]):
            if a in changes and a <= steps:
                current = self._changed(current, changes[a])
            numbers = torch.arange(current.steps + 1, current.steps + 1 + b - a)
            if not len(numbers):
                continue
            tensors = [v for part in (current.state, current.stacked) for d in part for v in d.values()]
            looped = None
            if not (torch.is_grad_enabled() and any(v.requires_grad for v in tensors)):
                looped = plan.loop(current.state, current.prep, current.stacked, self.dt, keys, numbers, record)
            if looped is None:
                states = current.state
                for number in numbers:  # each step's number its own tensor: a view would change the
                    # storage offset the program is compiled for, step by step
                    states = plan.step(states, current.prep, current.stacked, self.dt, None, (keys, number.clone()))
                    for (key, _, _), (label, component) in zip(wanted, record):
                        traces[key].append(plan.value(states, label, component)[None])
            else:
                states, ys = looped
                for (key, _, _), y in zip(wanted, ys):
                    traces[key].append(y)
            current = Run(states, current.prep, current.params, current.steps + len(numbers), current.stacked,
                          current.batch)
        return current, traces

    def _recorded(self, record: Iterable[str | Connection] | None) -> list[tuple[str, str, str]]:
        if record is None:
            return [(label, label, "activation") for label in self.fields()]
        if isinstance(record, str):
            record = [record]
        out = []
        for item in record:
            label, component = (item, None) if isinstance(item, str) else tuple(item)
            element = self[label]
            if component is None:
                component = "activation" if "activation" in element.components else element.default
                key = label
            else:
                key = f"{label}.{component}"
            if component not in element.components:
                raise ValueError(f"cannot record {component!r} of {label!r}; it has {list(element.components)}")
            if (key, label, component) not in out:  # a label asked for twice is recorded once
                out.append((key, label, component))
        return out

    def _changed(self, run: Run, change: Mapping[str, Any]) -> Run:
        batch = _batch(run)
        params = self._params(change, batch, base=run.params)
        touched = {str(key).rpartition(".")[0] for key in change}
        if run.stacked is not None:
            plan = self.plan()
            stacked, prep, state = plan.params(params, batch), list(run.prep), list(run.state)
            for gi, g in enumerate(plan.groups):
                if touched & set(g.members):
                    prep[gi] = g.element.prepare(stacked[gi])
                    if g.element.restarts(stacked[gi], prep[gi]):  # a stimulus: made anew from its new parameters
                        like = stacked[gi][next(iter(stacked[gi]))].new_zeros(len(g.members) * batch)
                        s = g.element.start(stacked[gi], prep[gi], like)
                        state[gi] = {k: v.reshape(len(g.members), batch, *v.shape[1:]) for k, v in s.items()}
            return Run(state, prep, params, run.steps, stacked, batch)
        prep, state = dict(run.prep), dict(run.state)
        for label in touched:
            e = self[label]
            prep[label] = e.prepare(params[label])
            if e.restarts(params[label], prep[label]):  # a stimulus: made anew from its new parameters
                like = next(iter(state[label].values())).new_zeros(batch)
                state[label] = e.start(params[label], prep[label], like)
        return Run(state, prep, params, run.steps, None, batch)


def _batch(run: Run) -> int:
    if run.stacked is not None:
        return run.batch
    return next(iter(next(iter(run.state.values())).values())).shape[0]
