"""The sources: Gaussian stimuli in 1D and 2D, a homogeneous boost, and normal noise.

A stimulus is fixed once the architecture starts: ``amplitude * g(x)`` with ``g`` a Gaussian
over positions ``1..n`` (round the ring where ``circular``), normalised to sum 1 where
``normalized``; a 2D stimulus is the product of a Gaussian over rows and one over columns.
Noise draws ``amplitude / sqrt(dt) * xi``, ``xi`` standard normal, at every step: from a
``torch.Generator``, or in a compiled run from a counter (:mod:`~torchfield.dft.counter`).
"""

from __future__ import annotations

from typing import Any

import torch

from .counter import Counter
from .element import Element, Params, State, Tensor, cell, column
from .gauss import ring_gauss


class GaussStimulus1D(Element):
    """cosivina's ``GaussStimulus1D``: a Gaussian along the first row."""

    numbers = {"sigma": 1.0, "amplitude": 0.0, "position": 1.0}
    fixed_output = True
    flags = {"circular": True, "normalized": False}

    def start(self, p: Params, prep: dict[str, Any], like: Tensor) -> State:
        out = like.new_zeros(like.shape[0], *self.size)
        g = ring_gauss(self.size[1], column(p["position"]).to(like), column(p["sigma"]).to(like), self.normalized,
                       self.circular)
        row = column(p["amplitude"]).to(like) * g
        return {"output": torch.cat([row.expand(like.shape[0], -1)[:, None], out[:, 1:]], dim=1)}


class GaussStimulus2D(Element):
    """cosivina's ``GaussStimulus2D``: ``amplitude * g_y(row) g_x(col)``."""

    numbers = {"sigmaY": 1.0, "sigmaX": 1.0, "amplitude": 0.0, "positionY": 1.0, "positionX": 1.0}
    fixed_output = True
    flags = {"circularY": True, "circularX": True, "normalized": False}

    def start(self, p: Params, prep: dict[str, Any], like: Tensor) -> State:
        rows, cols = self.size
        gy = ring_gauss(rows, column(p["positionY"]), column(p["sigmaY"]), self.normalized, self.circularY)
        gx = ring_gauss(cols, column(p["positionX"]), column(p["sigmaX"]), self.normalized, self.circularX)
        out = cell(p["amplitude"]) * gy[:, :, None] * gx[:, None, :]
        return {"output": out.to(like).expand(like.shape[0], rows, cols)}


class BoostStimulus(Element):
    """cosivina's ``BoostStimulus``: the same ``amplitude`` everywhere, as a ``(1, 1)`` output."""

    numbers = {"amplitude": 0.0}
    has_size = False
    fixed_output = True

    def start(self, p: Params, prep: dict[str, Any], like: Tensor) -> State:
        return {"output": (cell(p["amplitude"]) + like.new_zeros(like.shape[0], 1, 1))}


class NormalNoise(Element):
    """cosivina's ``NormalNoise``: ``amplitude / sqrt(dt)`` times standard normal draws, each step."""

    numbers = {"amplitude": 0.0}

    def prepare(self, p: Params) -> dict[str, Any]:
        return {"silent": bool((p["amplitude"] == 0).all())}  # cosivina's zero amplitude: zeros, no draw

    def restarts(self, p: Params, prep: dict[str, Any]) -> bool:
        return prep["silent"]  # a silent noise's output stays the zeros it starts with

    def draw(self, p: Params, prep: dict[str, Any], state: State,
             generator: torch.Generator | Counter | None) -> Tensor | None:
        out = state["output"]
        if prep["silent"]:
            return None
        if isinstance(generator, Counter):
            return generator.normal(out)
        return torch.randn(out.shape, dtype=out.dtype, device=out.device, generator=generator)

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        if prep["silent"]:
            return {}  # the output stays at its start, zeros
        xi = noise if isinstance(noise, Tensor) else self.draw(p, prep, state, noise)
        return {"output": cell(p["amplitude"]) / dt ** 0.5 * xi}
