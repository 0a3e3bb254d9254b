"""cosivina's JSON architecture files: read into an :class:`Architecture`, and written back.

A file holds ``{"simulator": {"deltaT", "tZero", "nElements", "elementLabels", "elements"}}``,
each element ``{"label", "class", "param", "nInputs", "input"}``. ``input`` is ``null`` or
``[]`` (no inputs), one ``{"label", "component"}``, or a list of them; newer MATLAB jsonlab
writes an empty list as ``{"_ArrayType_": ..., "_ArraySize_": [0, 0], "_ArrayData_": null}``,
which is read as no inputs too.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from .architecture import Architecture
from .arithmetic import (
    ExpandDimension2D,
    PointwiseProduct,
    ScaleInput,
    SumAllDimensions,
    SumDimension,
    SumInputs,
    Transpose,
)
from .element import Element
from .fields import MemoryTrace, NeuralField
from .kernels import (
    GaussKernel1D,
    GaussKernel2D,
    KernelFFT,
    LateralInteractions1D,
    LateralInteractions2D,
    MexicanHatKernel1D,
)
from .stimuli import BoostStimulus, GaussStimulus1D, GaussStimulus2D, NormalNoise

ELEMENTS: dict[str, type[Element]] = {cls.__name__: cls for cls in (
    NeuralField, MemoryTrace, GaussStimulus1D, GaussStimulus2D, BoostStimulus, NormalNoise,
    GaussKernel1D, GaussKernel2D, MexicanHatKernel1D, LateralInteractions1D, LateralInteractions2D, KernelFFT,
    SumInputs, ScaleInput, PointwiseProduct, SumDimension, SumAllDimensions, Transpose, ExpandDimension2D)}


def _empty(value: Any) -> bool:
    if value is None or value == []:
        return True
    return isinstance(value, dict) and "_ArraySize_" in value and 0 in list(value["_ArraySize_"])


def _inputs(element: Mapping[str, Any], where: str) -> list[tuple[str, str]]:
    raw = element.get("input")
    if _empty(raw):
        return []
    raw = [raw] if isinstance(raw, dict) else raw
    if not isinstance(raw, list):
        raise ValueError(f"{where}: `input` must be null, one {{label, component}} or a list of them, got {raw!r}")
    out = []
    for item in raw:
        if not isinstance(item, dict) or not isinstance(item.get("label"), str):
            raise ValueError(f"{where}: each input must be {{\"label\": ..., \"component\": ...}}, got {item!r}")
        component = item.get("component") or ""
        out.append((item["label"], component if isinstance(component, str) else ""))
    return out


def load(source: str | os.PathLike | Mapping[str, Any], *, dtype: torch.dtype | None = None) -> Architecture:
    """The architecture in a cosivina JSON file (a path), or in its parsed content (a dict).

    Args:
        source: the file, or ``{"simulator": ...}`` (or the simulator's dict itself).
        dtype: the parameters' and states' dtype (default: torch's default dtype).

    Raises:
        ValueError: a malformed file, an unknown element class or parameter, or a connection
            to a label or component that does not exist, naming the file and the element.
    """
    where = "the architecture"
    if isinstance(source, (str, os.PathLike)):
        where = str(source)
        try:
            data = json.loads(Path(source).read_text())
        except FileNotFoundError:
            raise FileNotFoundError(f"{where}: no such file (`source` is a cosivina JSON file or its parsed dict)") \
                from None
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise ValueError(f"{where} is not JSON ({error})") from None
    elif isinstance(source, Mapping):
        data = source
    else:
        raise TypeError(f"`source` must be a path or a dict, got {type(source).__name__}")
    sim = data.get("simulator", data) if isinstance(data, Mapping) else None
    if not isinstance(sim, Mapping) or not isinstance(sim.get("elements"), list):
        raise ValueError(f"{where} is not a cosivina architecture: it needs {{\"simulator\": {{\"elements\": [...]}}}}")
    elements, inputs = [], {}
    for i, raw in enumerate(sim["elements"]):
        if not isinstance(raw, Mapping):
            raise ValueError(f"{where}: element {i} must be an object, got {raw!r}")
        label, kind = raw.get("label"), raw.get("class")
        at = f"{where}, element {i} ({label!r})"
        if kind not in ELEMENTS:
            raise ValueError(f"{at}: unknown element class {kind!r}; torchfield.dft reads {sorted(ELEMENTS)}")
        param = raw.get("param") or {}
        if not isinstance(param, Mapping):
            raise ValueError(f"{at}: `param` must be an object, got {param!r}")
        try:
            element = ELEMENTS[kind](label, dtype=dtype, **param)
        except ValueError as error:
            raise ValueError(f"{where}: {error}") from None
        elements.append(element)
        inputs[element.label] = _inputs(raw, at)
    try:
        return Architecture(elements, inputs, dt=sim.get("deltaT", 1.0), t_zero=sim.get("tZero", 0.0))
    except ValueError as error:
        raise ValueError(f"{where}: {error}") from None


def to_dict(arch: Architecture) -> dict[str, Any]:
    """The architecture as cosivina's JSON structure."""
    elements = []
    for e in arch.elements:
        reads = [{"label": label, "component": component} for label, component in arch.inputs[e.label]]
        elements.append({"label": e.label, "class": type(e).__name__, "param": e.param(), "nInputs": len(reads),
                         "input": None if not reads else reads[0] if len(reads) == 1 else reads})
    return {"simulator": {"deltaT": arch.dt, "tZero": arch.t_zero, "nElements": len(elements),
                          "elementLabels": list(arch.labels), "elements": elements}}


def save(arch: Architecture, path: str | os.PathLike) -> Path:
    """Write ``arch`` as a cosivina JSON file (atomically: a temporary file, then renamed)."""
    path = Path(path)
    text = json.dumps(to_dict(arch), indent=1) + "\n"
    handle, temporary = tempfile.mkstemp(dir=path.parent if str(path.parent) else ".", prefix=f".{path.name}.")
    try:
        with os.fdopen(handle, "w") as out:
            out.write(text)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path
