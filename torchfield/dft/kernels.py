"""The interaction elements: truncated Gaussian kernels in 1D and 2D (cosivina's separable
product over a rectangle), difference-of-Gaussian kernels with a global term, and the
whole-field kernel applied by FFT.

A kernel's weights are made once a run (:meth:`prepare`) from its parameters, so that
gradients reach ``sigma`` and the amplitudes. Its reach (:func:`~torchfield.dft.gauss.reach`)
is a whole number of cells for each variant of a batch, and each variant's Gaussian is
normalised over its own reach. A component with amplitude 0 reaches no cell.
"""

from __future__ import annotations

from typing import Any

import torch

from .element import Element, Params, State, Tensor, cell, column, fit
from .gauss import apply, gauss, kernel_weights, operator, reach


def _width(sigma: Tensor, amplitude: Tensor) -> Tensor:
    """``(B, 1)``: the width that sets each variant's reach, 0 where its amplitude is 0."""
    sigma, amplitude = torch.broadcast_tensors(column(sigma), column(amplitude))
    return torch.where(amplitude == 0, torch.zeros_like(sigma), sigma)


def _weights(sigma: Tensor, amplitude: Tensor, reach_: tuple[Tensor, Tensor], normalized: bool) -> dict[str, Any]:
    w, left, right = kernel_weights(column(sigma), column(amplitude), *reach_, normalized)
    return {"w": w, "reach": (left, right)}


def _pass(parts: dict[str, Any], n: int, circular: bool) -> dict[str, Any]:
    return operator(parts["w"], *parts["reach"], n, circular)


class GaussKernel1D(Element):
    """cosivina's ``GaussKernel1D``: ``output = amplitude * g (*) input`` along each row."""

    numbers = {"sigma": 1.0, "amplitude": 0.0, "cutoffFactor": 5.0}
    flags = {"circular": True, "normalized": True}
    inputs_needed = (1, None)

    def prepare(self, p: Params) -> dict[str, Any]:
        span = reach(_width(p["sigma"], p["amplitude"]), p["cutoffFactor"], self.size[1], self.circular)
        return {"op": _pass(_weights(p["sigma"], p["amplitude"], span, self.normalized), self.size[1], self.circular)}

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        x = fit(inputs[0], self.size, self.label)
        return {"output": apply(x, prep["op"], -1)}


class MexicanHatKernel1D(Element):
    """cosivina's ``MexicanHatKernel1D``: ``(a_exc g_exc - a_inh g_inh) (*) input`` on one reach."""

    numbers = {"sigmaExc": 1.0, "amplitudeExc": 0.0, "sigmaInh": 1.0, "amplitudeInh": 0.0, "cutoffFactor": 5.0}
    flags = {"circular": True, "normalized": True}
    inputs_needed = (1, None)

    def prepare(self, p: Params) -> dict[str, Any]:
        width = torch.maximum(_width(p["sigmaExc"], p["amplitudeExc"]), _width(p["sigmaInh"], p["amplitudeInh"]))
        span = reach(width, p["cutoffFactor"], self.size[1], self.circular)
        exc = _weights(p["sigmaExc"], p["amplitudeExc"], span, self.normalized)
        inh = _weights(p["sigmaInh"], p["amplitudeInh"], span, self.normalized)
        return {"op": _pass({"w": exc["w"] - inh["w"], "reach": exc["reach"]}, self.size[1], self.circular)}

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        x = fit(inputs[0], self.size, self.label)
        return {"output": apply(x, prep["op"], -1)}


class LateralInteractions1D(MexicanHatKernel1D):
    """cosivina's ``LateralInteractions1D``: the Mexican hat plus ``amplitudeGlobal * fullSum``,
    ``fullSum`` the input's total (a component of its own)."""

    numbers = {**MexicanHatKernel1D.numbers, "amplitudeGlobal": 0.0}
    components = ("output", "fullSum")

    def start(self, p: Params, prep: dict[str, Any], like: Tensor) -> State:
        return {"output": like.new_zeros(like.shape[0], *self.size), "fullSum": like.new_zeros(like.shape[0], 1, 1)}

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        x = fit(inputs[0], self.size, self.label)
        total = inputs[0].sum(dim=(1, 2))[:, None, None]
        out = apply(x, prep["op"], -1) + cell(p["amplitudeGlobal"]) * total
        return {"output": out, "fullSum": total}


class GaussKernel2D(Element):
    """cosivina's ``GaussKernel2D``: a pass of ``amplitude * g_y`` down the columns, then of
    ``g_x`` along the rows."""

    numbers = {"sigmaY": 1.0, "sigmaX": 1.0, "amplitude": 0.0, "cutoffFactor": 5.0}
    flags = {"circularY": True, "circularX": True, "normalized": True}
    inputs_needed = (1, None)

    def prepare(self, p: Params) -> dict[str, Any]:
        cut, amplitude = p["cutoffFactor"], p["amplitude"]
        y = _weights(p["sigmaY"], amplitude, reach(_width(p["sigmaY"], amplitude), cut, self.size[0], self.circularY),
                     self.normalized)
        x = _weights(p["sigmaX"], torch.ones_like(amplitude),
                     reach(_width(p["sigmaX"], amplitude), cut, self.size[1], self.circularX), self.normalized)
        return {"y": _pass(y, self.size[0], self.circularY), "x": _pass(x, self.size[1], self.circularX)}

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        x = fit(inputs[0], self.size, self.label)
        return {"output": apply(apply(x, prep["y"], -2), prep["x"], -1)}


class LateralInteractions2D(Element):
    """cosivina's ``LateralInteractions2D``: separable excitatory and inhibitory kernels (each its
    own reach) plus ``amplitudeGlobal * fullSum``; components ``verticalSum`` ``(1, cols)``,
    ``horizontalSum`` ``(1, rows)`` and ``fullSum`` of the input too."""

    numbers = {"sigmaExcY": 1.0, "sigmaExcX": 1.0, "amplitudeExc": 0.0, "sigmaInhY": 1.0, "sigmaInhX": 1.0,
               "amplitudeInh": 0.0, "amplitudeGlobal": 0.0, "cutoffFactor": 5.0}
    flags = {"circularY": True, "circularX": True, "normalized": True}
    components = ("output", "verticalSum", "horizontalSum", "fullSum")
    inputs_needed = (1, None)

    def prepare(self, p: Params) -> dict[str, Any]:
        cut, out = p["cutoffFactor"], {}
        for part in ("Exc", "Inh"):
            amplitude, sy, sx = p[f"amplitude{part}"], p[f"sigma{part}Y"], p[f"sigma{part}X"]
            y = _weights(sy, amplitude, reach(_width(sy, amplitude), cut, self.size[0], self.circularY),
                         self.normalized)
            x = _weights(sx, torch.ones_like(amplitude), reach(_width(sx, amplitude), cut, self.size[1],
                                                                self.circularX), self.normalized)
            out[part] = (_pass(y, self.size[0], self.circularY), _pass(x, self.size[1], self.circularX))
        return out

    def start(self, p: Params, prep: dict[str, Any], like: Tensor) -> State:
        b, (rows, cols) = like.shape[0], self.size
        return {"output": like.new_zeros(b, rows, cols), "verticalSum": like.new_zeros(b, 1, cols),
                "horizontalSum": like.new_zeros(b, 1, rows), "fullSum": like.new_zeros(b, 1, 1)}

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        x = fit(inputs[0], self.size, self.label)
        exc, inh = (apply(apply(x, y, -2), xs, -1) for y, xs in (prep["Exc"], prep["Inh"]))
        total = x.sum(dim=(1, 2))[:, None, None]
        return {"output": exc - inh + cell(p["amplitudeGlobal"]) * total, "verticalSum": x.sum(dim=1, keepdim=True),
                "horizontalSum": x.sum(dim=2)[:, None, :], "fullSum": total}


class KernelFFT(Element):
    """cosivina's ``KernelFFT``: a difference of Gaussians over the whole ring plus a constant
    ``amplitudeGlobal``, applied by FFT (every dimension circular). ``sigmaExc`` and ``sigmaInh``
    hold one width per dimension of the field (one for a 1D field)."""

    numbers = {"sigmaExc": 1.0, "amplitudeExc": 0.0, "sigmaInh": 1.0, "amplitudeInh": 0.0,
               "amplitudeGlobal": 0.0, "paddingFactor": 5.0}
    loops = False  # complex tensors: outside the C loop a compiled run steps it one program per step
    flags = {"circular": True, "normalized": True}
    inputs_needed = (1, None)

    def _axis(self, n: int, like: Tensor) -> Tensor:
        ahead = torch.arange(0, n // 2 + 1, dtype=like.dtype, device=like.device)
        behind = torch.arange(-((n - 1) // 2), 0, dtype=like.dtype, device=like.device)
        return torch.cat([ahead, behind])

    def prepare(self, p: Params) -> dict[str, Any]:
        rows, cols = self.size
        two = rows > 1 and cols > 1
        like = p["amplitudeExc"]

        def sigma(name: str, i: int) -> Tensor:  # one width for every dimension, or one a dimension
            s = p[name]
            if getattr(self, name).ndim == 1:  # one a dimension: the last axis of (dims,) or (rows, dims)
                s = s[..., i if two and s.shape[-1] > 1 else 0]
            return column(s)

        kernel = 0.0
        for part, sign in (("Exc", 1.0), ("Inh", -1.0)):
            amplitude = column(p[f"amplitude{part}"])
            if two:
                gy = gauss(self._axis(rows, like), torch.zeros_like(amplitude), sigma(f"sigma{part}", 0),
                           self.normalized)
                gx = gauss(self._axis(cols, like), torch.zeros_like(amplitude), sigma(f"sigma{part}", 1),
                           self.normalized)
                k = amplitude[:, :, None] * gy[:, :, None] * gx[:, None, :]
            else:
                g = gauss(self._axis(max(rows, cols), like), torch.zeros_like(amplitude), sigma(f"sigma{part}", 0),
                          self.normalized)
                k = (amplitude * g).reshape(-1, rows, cols)
            kernel = kernel + sign * k
        kernel = kernel + cell(p["amplitudeGlobal"])
        return {"fft": torch.fft.rfft2(kernel)}

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        x = fit(inputs[0], self.size, self.label)
        return {"output": torch.fft.irfft2(torch.fft.rfft2(x) * prep["fft"], s=self.size)}
