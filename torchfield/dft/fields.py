"""The dynamic elements: a neural field and a memory trace.

A field steps by Euler, ``u <- u + dt/tau (-u + h + s)`` with ``s`` the sum of its inputs,
and outputs ``f(u) = 1 / (1 + exp(-beta u))``; it starts at rest, ``u = h``. A memory trace
``p`` of an input ``a`` builds where ``a`` exceeds ``threshold`` and decays elsewhere,
``p <- p + (a - p) / tau_build`` on active cells and ``p <- p - p / tau_decay`` on the rest,
once per step whatever ``dt`` (as cosivina defines it), and only in steps where some cell is active.
"""

from __future__ import annotations

from typing import Any

import torch

from .element import Element, Params, State, Tensor, cell, fit


class NeuralField(Element):
    """cosivina's ``NeuralField``: components ``activation``, ``output``, ``inputSum``."""

    numbers = {"tau": 10.0, "h": -5.0, "beta": 4.0}
    components = ("activation", "output", "inputSum")
    inputs_needed = (0, None)

    def start(self, p: Params, prep: dict[str, Any], like: Tensor) -> State:
        u = like.new_zeros(like.shape[0], *self.size) + cell(p["h"])
        return {"activation": u, "output": torch.sigmoid(cell(p["beta"]) * u), "inputSum": torch.zeros_like(u)}

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        u = state["activation"]
        total = torch.zeros_like(u)
        for x in inputs:
            total = total + fit(x, self.size, self.label)
        u = u + dt / cell(p["tau"]) * (-u + cell(p["h"]) + total)
        return {"activation": u, "output": torch.sigmoid(cell(p["beta"]) * u), "inputSum": total}

    def read(self, state: State, component: str, p: Params) -> Tensor:
        """A component, or ``h`` (the resting level, which cosivina lets a connection read)."""
        if component == "h":
            return cell(p["h"]).expand(state["activation"].shape[0], 1, 1)
        return state[component]


class MemoryTrace(Element):
    """cosivina's ``MemoryTrace`` (MATLAB): components ``output`` and ``activeRegions``. It reads
    its first input; cosivina ignores any further ones (the looking model connects noise there)."""

    numbers = {"tauBuild": 100.0, "tauDecay": 100.0, "threshold": 0.5}
    components = ("output", "activeRegions")
    inputs_needed = (1, None)

    def step(self, p: Params, prep: dict[str, Any], inputs: list[Tensor], state: State, dt: float,
             noise: Any) -> State:
        a = fit(inputs[0], self.size, self.label)
        active = a > cell(p["threshold"])
        out = state["output"]
        moved = torch.where(active, out + (a - out) / cell(p["tauBuild"]), out - out / cell(p["tauDecay"]))
        some = active.flatten(1).any(dim=1)[:, None, None]
        return {"output": torch.where(some, moved, out), "activeRegions": active.to(out.dtype)}
