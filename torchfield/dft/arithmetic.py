"""The elements that combine and reshape their inputs: sums, scaling, products, sums over
dimensions, transposes and expansions, each as cosivina defines it on ``(rows, cols)`` arrays."""

from __future__ import annotations

from typing import Any

from .element import Element, Params, State, Tensor, cell, fit


class SumInputs(Element):
    """``output = sum of the inputs`` (each broadcast to the size)."""

    inputs_needed = (0, None)

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        total = state["output"] * 0.0
        for x in inputs:
            total = total + fit(x, self.size, self.label)
        return {"output": total}


class ScaleInput(Element):
    """``output = amplitude * input``."""

    numbers = {"amplitude": 0.0}
    inputs_needed = (1, None)

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        return {"output": fit(cell(p["amplitude"]) * inputs[0], self.size, self.label)}


class PointwiseProduct(Element):
    """``output = input 1 * input 2``, elementwise."""

    inputs_needed = (2, None)

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        return {"output": fit(inputs[0] * inputs[1], self.size, self.label)}


class SumDimension(Element):
    """``output = amplitude * sum`` of the input over dimension 1 (rows), 2 (columns) or both,
    reshaped to the size."""

    numbers = {"amplitude": 1.0}
    flags = {"sumDimensions": [1], "dimensionOrder": [1, 2]}
    inputs_needed = (1, None)

    def flag(self, name: str, value: Any) -> Any:
        dims = tuple(int(v) for v in (value if isinstance(value, (list, tuple)) else [value]))
        if name == "sumDimensions" and sorted(dims) not in ([1], [2], [1, 2]):
            raise ValueError(f"SumDimension {self.label!r}: `sumDimensions` must be 1, 2 or [1, 2], got {value!r}")
        return dims

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        x = inputs[0]
        if self.sumDimensions == (1,):
            total = x.sum(dim=1)
        elif self.sumDimensions == (2,):
            total = x.sum(dim=2)
        else:
            out = state["output"].clone()
            out[:, 0, 0] = x.sum(dim=(1, 2))
            return {"output": cell(p["amplitude"]) * out}
        if total[0].numel() != self.size[0] * self.size[1]:
            raise ValueError(f"SumDimension {self.label!r}: the sum has {total[0].numel()} values, its size "
                             f"{list(self.size)} holds {self.size[0] * self.size[1]}")
        return {"output": cell(p["amplitude"]) * total.reshape(-1, *self.size)}

    def param(self) -> dict[str, Any]:
        out = super().param()
        out["sumDimensions"], out["dimensionOrder"] = list(self.sumDimensions), list(self.dimensionOrder)
        return out


class SumAllDimensions(Element):
    """The sums of a 2D input ``(rows, cols)``: ``verticalSum`` ``(1, cols)``, ``horizontalSum``
    ``(1, rows)`` and ``fullSum`` ``(1, 1)``; ``size`` is the input's."""

    components = ("verticalSum", "horizontalSum", "fullSum")
    default = "fullSum"
    inputs_needed = (1, None)

    def start(self, p: Params, prep: dict[str, Any], like: Tensor) -> State:
        rows, cols = self.size
        zeros = like.new_zeros
        b = like.shape[0]
        return {"verticalSum": zeros(b, 1, cols), "horizontalSum": zeros(b, 1, rows), "fullSum": zeros(b, 1, 1)}

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        x = fit(inputs[0], self.size, self.label)
        return {"verticalSum": x.sum(dim=1, keepdim=True), "horizontalSum": x.sum(dim=2)[:, None, :],
                "fullSum": x.sum(dim=(1, 2))[:, None, None]}


class Transpose(Element):
    """``output = input`` transposed (``size`` is the output's)."""

    inputs_needed = (1, None)

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        return {"output": fit(inputs[0].transpose(1, 2), self.size, self.label)}


class ExpandDimension2D(Element):
    """A row (``expandDimension`` 1: the input as ``(1, cols)``, repeated down the rows) or a
    column (2: as ``(rows, 1)``, repeated across) expanded to the size."""

    flags = {"expandDimension": 1}
    inputs_needed = (1, None)

    def flag(self, name: str, value: Any) -> Any:
        if value not in (1, 2):
            raise ValueError(f"ExpandDimension2D {self.label!r}: `expandDimension` must be 1 or 2, got {value!r}")
        return int(value)

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        rows, cols = self.size
        x = inputs[0].reshape(inputs[0].shape[0], -1)
        shape = (1, cols) if self.expandDimension == 1 else (rows, 1)
        if x.shape[1] != shape[0] * shape[1]:
            raise ValueError(f"ExpandDimension2D {self.label!r}: an input of {x.shape[1]} values cannot be "
                             f"expanded along dimension {self.expandDimension} to {list(self.size)}")
        return {"output": x.reshape(-1, *shape).expand(-1, rows, cols)}
