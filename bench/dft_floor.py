"""The arithmetic floor of a DFT architecture's step: the operations that every implementation
of the step must do, each timed alone with torch's own kernels (float64, one thread), with no
wrapper, no allocation between them and nothing else of the step.

- **2D presets** (SceneRepresentation): the sigmoid of every two-dimensional field's cells;
  one ``rfft2``, spectrum product and ``irfft2`` for each ``KernelFFT``; and the two passes of
  every two-dimensional Gaussian whose amplitude is not 0, as compiled shifted sums over its
  own reach (the form a compiled step uses). Every 2D field, FFT and Gaussian of the preset is
  counted at its own size; the FFTs of a preset's kernels have one size. Beside torch's, the
  fastest forms known here: the FFTs by FFTW (``pyfftw``, planned with ``FFTW_MEASURE``, where
  it is installed) and the Gaussians as the generated C loop sums them (each one's cost in a
  C-loop run of a field with that kernel, less the field's alone); ``fastest_floor_us`` takes
  the faster of each.
- **A batch of variants**: the sigmoid of every field, each kernel whose reach is not 0 as the
  matrix product the library applies at that batch, and the counter noise of every noise
  element (compiled).

The cost of calling a compiled program is measured once and taken off each compiled part, so
the floor is a lower bound for a step that applies each element on its own: no such step is
faster than the sum. A step that applies elements together does less arithmetic and can be
faster: the C loop applies kernels of one shape that feed one field once to the sum of their
inputs, and two FFT kernels of one spectrum as one complex transform (``torchfield.dft.fusion``).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable

import torch

from torchfield import dft
from torchfield.dft import counter
from torchfield.dft.gauss import apply, shifted


def seconds(f: Callable[[], object], calls: int = 50, repeats: int = 5) -> float:
    """Seconds a call of ``f``, the fastest of ``repeats`` rounds of ``calls`` after two warm-up calls."""
    f(), f()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            f()
        best = min(best, (time.perf_counter() - start) / calls)
    return best


@functools.cache
def _overhead() -> float:
    """Seconds of calling a compiled program that does next to nothing: taken off each compiled
    part, so that the floor counts arithmetic, not calls."""
    one = torch.zeros(1, dtype=torch.float64)
    f = torch.compile(lambda u: u + 1, dynamic=False)
    return seconds(lambda: f(one), calls=200)


def _compiled(f: Callable[[], object], calls: int = 50) -> float:
    return max(seconds(f, calls) - _overhead(), 0.0)


def _params(e: dft.Element) -> dict[str, torch.Tensor]:
    return {k: v.detach().reshape(1, *v.shape) for k, v in e.params().items()}


def _sigmoid(fields: list[dft.NeuralField], batch: int) -> float:
    if not fields:
        return 0.0
    rows, cols = fields[0].size
    u = torch.randn(len(fields) * batch, rows, cols, dtype=torch.float64)
    beta = torch.full((len(fields) * batch, 1, 1), 4.0, dtype=torch.float64)
    f = torch.compile(lambda u, beta: torch.sigmoid(beta * u), dynamic=False)
    return _compiled(lambda: f(u, beta))


def _gauss_2d(kernels: list[dft.Element]) -> float:
    """The two passes of every two-dimensional Gaussian component whose amplitude is not 0."""
    passes = []
    for e in kernels:
        prep = e.prepare(_params(e))
        pairs = [(prep["y"], prep["x"])] if "y" in prep else [prep["Exc"], prep["Inh"]]
        passes += [(y, x) for y, x in pairs if sum(y["reach"]) + sum(x["reach"]) > 0]
    if not passes:
        return 0.0
    rows, cols = kernels[0].size
    u = torch.randn(1, rows, cols, dtype=torch.float64)

    def all_passes(u: torch.Tensor) -> list[torch.Tensor]:
        return [shifted(shifted(u, y["w"], *y["reach"], y["circular"], -2), x["w"], *x["reach"], x["circular"], -1)
                for y, x in passes]

    f = torch.compile(all_passes, dynamic=False)
    return _compiled(lambda: f(u))


def _fft_fftw(ffts: list[dft.Element]) -> float | None:
    """The ``KernelFFT``s' transforms and products by FFTW, one thread; None without pyfftw."""
    try:
        import pyfftw.builders
    except ImportError:
        return None
    rows, cols = ffts[0].size
    x = torch.randn(len(ffts), rows, cols, dtype=torch.float64).numpy()
    forward = pyfftw.builders.rfft2(x.copy(), threads=1, planner_effort="FFTW_MEASURE")
    spectrum = forward(x).copy()
    inverse = pyfftw.builders.irfft2(spectrum.copy(), s=(rows, cols), threads=1, planner_effort="FFTW_MEASURE")
    return seconds(lambda: inverse(forward(x) * spectrum))


def _gauss_pairs(e: dft.Element) -> list[dict[str, float]]:
    """The Gaussian components of a 2D kernel with an amplitude and a width, as GaussKernel2D settings."""
    p = {k: float(v.detach()) for k, v in e.params().items() if v.ndim == 0}
    flags = {"circularY": int(e.circularY), "circularX": int(e.circularX)}
    if isinstance(e, dft.GaussKernel2D):
        parts = [(p["amplitude"], p["sigmaY"], p["sigmaX"])]
    else:
        parts = [(p[f"amplitude{k}"], p[f"sigma{k}Y"], p[f"sigma{k}X"]) for k in ("Exc", "Inh")]
    return [{"sigmaY": y, "sigmaX": x, "amplitude": 1.0, "cutoffFactor": p["cutoffFactor"], **flags}
            for a, y, x in parts if a != 0 and (y > 0 or x > 0)]


def _gauss_2d_c(kernels: list[dft.Element], steps: int = 200) -> float | None:
    """The 2D Gaussians' passes as the generated C loop sums them; None where it cannot run."""
    settings = [s for e in kernels for s in _gauss_pairs(e)]
    if not settings:
        return 0.0
    size = list(kernels[0].size)

    def rate(with_kernels: bool) -> float:
        elements, inputs = [], {}
        for i, s in enumerate(settings):
            elements.append(dft.NeuralField(f"f{i}", size=size, dtype=torch.float64))
            if with_kernels:
                elements.append(dft.GaussKernel2D(f"k{i}", size=size, dtype=torch.float64, **s))
                inputs |= {f"f{i}": [(f"k{i}", "output")], f"k{i}": [(f"f{i}", "output")]}
        arch = dft.Architecture(elements, inputs)
        with torch.no_grad():
            arch.run(2, record=(), compiled=True)
            if not arch.plan().native:
                raise RuntimeError("no C loop")
            return seconds(lambda: arch.run(steps, record=(), compiled=True), calls=1, repeats=5) / steps

    try:
        return max(rate(True) - rate(False), 0.0)
    except RuntimeError:
        return None


def census(arch: dft.Architecture) -> dict[str, list[dft.Element]]:
    """The elements a floor counts: ``fields_2d``, ``ffts`` and ``gauss_2d`` (2D Gaussian kernels)
    of a 2D preset; ``fields``, ``noises`` (amplitude not 0) and ``kernels_1d`` of a 1D one."""
    of = lambda *kinds: [e for e in arch.elements if isinstance(e, kinds)]  # noqa: E731
    return {"fields_2d": [e for e in of(dft.NeuralField) if min(e.size) > 1], "ffts": of(dft.KernelFFT),
            "gauss_2d": of(dft.GaussKernel2D, dft.LateralInteractions2D), "fields": of(dft.NeuralField),
            "noises": [e for e in of(dft.NormalNoise) if float(e.amplitude.detach()) != 0],
            "kernels_1d": of(dft.GaussKernel1D, dft.MexicanHatKernel1D)}


def columns(floor: dict, steps_per_s: float, peer: str) -> dict:
    """A floor as columns of a bench row: its parts, the steps/s it allows, and that rate over
    ``steps_per_s`` (the rate it is compared with, named ``peer``)."""
    allowed = 1e6 / floor["floor_us"]
    out = {**{f"floor_{k.removeprefix('floor_')}": v for k, v in floor.items()},
           "floor_steps_per_s": allowed, f"floor_vs_{peer}": allowed / steps_per_s}
    if "fastest_floor_us" in floor:
        out[f"fastest_floor_vs_{peer}"] = 1e6 / floor["fastest_floor_us"] / steps_per_s
    return out


def two_dimensional(arch: dft.Architecture) -> dict:
    """Microseconds of the floor of one step at batch 1 of an architecture with 2D fields, by part."""
    found = census(arch)
    fields, ffts, kernels = found["fields_2d"], found["ffts"], found["gauss_2d"]
    fft = 0.0
    if ffts:
        rows, cols = ffts[0].size
        x = torch.randn(len(ffts), rows, cols, dtype=torch.float64)
        spectrum = torch.fft.rfft2(torch.randn(len(ffts), rows, cols, dtype=torch.float64))
        fft = seconds(lambda: torch.fft.irfft2(torch.fft.rfft2(x) * spectrum, s=(rows, cols)))
    parts = {"sigmoid_us": _sigmoid(fields, 1) * 1e6, "fft_us": fft * 1e6, "gauss_2d_us": _gauss_2d(kernels) * 1e6}
    fftw = _fft_fftw(ffts) if ffts else 0.0
    in_c = _gauss_2d_c(kernels) if kernels else 0.0
    fastest = {"fft_fftw_us": None if fftw is None else fftw * 1e6,
               "gauss_2d_c_us": None if in_c is None else in_c * 1e6}
    best = (parts["sigmoid_us"] + min(v for v in (parts["fft_us"], fastest["fft_fftw_us"]) if v is not None)
            + min(v for v in (parts["gauss_2d_us"], fastest["gauss_2d_c_us"]) if v is not None))
    return {**parts, "floor_us": sum(parts.values()), **fastest, "fastest_floor_us": best,
            "counted": f"{len(fields)} 2D fields, {len(ffts)} KernelFFT, {len(kernels)} 2D Gaussian kernels"}


def batched(arch: dft.Architecture, batch: int) -> dict:
    """Microseconds of the floor of one step of ``batch`` variants of a 1D architecture, by part."""
    found = census(arch)
    fields, noises = found["fields"], found["noises"]
    ops = [op for op in (e.prepare(_params(e))["op"] for e in found["kernels_1d"]) if sum(op["reach"]) > 0]
    n = fields[0].size[1]
    x = torch.randn(batch, 1, n, dtype=torch.float64)
    kernels = seconds(lambda: [apply(x, op, -1) for op in ops], calls=10)
    keys = counter.row_keys(counter.run_key(torch.Generator().manual_seed(0)), torch.arange(len(noises)), batch)
    step = torch.tensor(1)
    draw = torch.compile(lambda keys, step: counter.normal(keys, step, (1, n), torch.float64),
                         dynamic=False)
    noise = _compiled(lambda: draw(keys, step), calls=10) if noises else 0.0
    parts = {"sigmoid_us": _sigmoid(fields, batch) * 1e6, "kernels_us": kernels * 1e6, "noise_us": noise * 1e6}
    return {**parts, "floor_us": sum(parts.values()),
            "counted": f"{len(fields)} fields, {len(ops)} kernels with a reach, {len(noises)} noise elements, "
                       f"batch {batch}"}
