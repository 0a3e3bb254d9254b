r"""The gradient of the SMNF's effort with respect to its settings, through every heel strike.

For a walk of ``t_end`` seconds from ``v_0``, the effort is :math:`E = \int_0^{t_{end}} T^2\,dt`.
:func:`effort_gradient` differentiates it by backprop through the whole hybrid rollout: the
RK4 steps, the field, the readout and the heel strikes, whose times move with the settings.
:func:`central_differences` gives the independent reference, ``(E(p + h) - E(p - h)) / 2h``
per setting with ``h`` relative to the setting. :func:`check` compares the two over several
walk lengths and records how the gradient's norm grows with the length of the walk.

With a smooth firing rate (``firing_beta`` a number) the autograd gradient is the exact
derivative of the simulated effort. With the Heaviside field it is the surrogate gradient: the
step's derivative is replaced by a sigmoid's, so it differs from the finite differences by the
part of the true derivative that moves cells across threshold.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import torch

from torchfield import no_validation

from .controllers import walker as make_walker
from .smnf import SMNFSettings
from .tuning import PARAMETERS, V0

DT = 0.01


def _walk(settings: SMNFSettings, kmap: torch.Tensor | None):
    w = make_walker("smnf", kmap, settings)
    law = w.hip.law
    params = dict(law.named_parameters())
    return w, [params[PARAMETERS[name]] for name in PARAMETERS]


def effort_gradient(settings: SMNFSettings, kmap: torch.Tensor | None = None, *, t_end: float,
                    dt: float = DT) -> dict:
    """``E`` from ``v_0`` and ``dE/d setting`` for each setting of :data:`~train.walker.tuning.PARAMETERS`.

    Returns ``effort``, ``gradient`` (setting -> float), ``strikes`` (heel strikes in the walk),
    ``fallen`` and ``seconds`` (forward and backward pass together).
    """
    start = time.perf_counter()
    w, params = _walk(settings, kmap)
    for p in params:
        p.requires_grad_(True)
    record = w.rollout(torch.tensor([V0], dtype=torch.float64), t_end=t_end, dt=dt)
    effort = record.effort.sum()
    grads = torch.autograd.grad(effort, params)
    return {"effort": float(effort.detach()), "gradient": {n: float(g) for n, g in zip(PARAMETERS, grads)},
            "strikes": int(record.strikes.sum()), "fallen": bool(record.fallen.any()),
            "seconds": time.perf_counter() - start}


def central_differences(settings: SMNFSettings, kmap: torch.Tensor | None = None, *, t_end: float,
                        dt: float = DT, rel_step: float = 1e-5, names: tuple[str, ...] = tuple(PARAMETERS)) -> dict:
    """``(E(p + h) - E(p - h)) / 2h`` for each setting ``p`` of ``names``, ``h = rel_step * |p|``
    (setting -> float)."""
    out = {}
    for name in names:
        value = getattr(settings, name)
        h = rel_step * abs(value)
        sides = []
        for sign in (1.0, -1.0):
            w, _ = _walk(replace(settings, **{name: value + sign * h}), kmap)
            with torch.no_grad(), no_validation():
                sides.append(float(w.rollout(torch.tensor([V0], dtype=torch.float64), t_end=t_end, dt=dt).effort.sum()))
        out[name] = (sides[0] - sides[1]) / (2 * h)
    return out


def compare(settings: SMNFSettings, kmap: torch.Tensor | None = None, *, t_end: float, dt: float = DT,
            rel_step: float = 1e-5) -> dict:
    """:func:`effort_gradient` against :func:`central_differences` for one walk: the rows, the
    largest relative difference, the gradient's norm and the heel strikes."""
    ad = effort_gradient(settings, kmap, t_end=t_end, dt=dt)
    start = time.perf_counter()
    fd = central_differences(settings, kmap, t_end=t_end, dt=dt, rel_step=rel_step)
    rows = []
    for name in PARAMETERS:
        a, f = ad["gradient"][name], fd[name]
        rows.append({"setting": name, "autograd": a, "central_difference": f,
                     "relative_difference": abs(a - f) / max(abs(f), 1e-300)})
    return {"t_end": t_end, "effort": ad["effort"], "strikes": ad["strikes"], "fallen": ad["fallen"],
            "norm": math.sqrt(sum(g * g for g in ad["gradient"].values())),
            "max_relative_difference": max(r["relative_difference"] for r in rows),
            "autograd_seconds": ad["seconds"], "difference_seconds": time.perf_counter() - start, "rows": rows}


def check(t_ends: list[float], firings: list[float | None], kmap: torch.Tensor | None = None, *,
          dt: float = DT, rel_step: float = 1e-5, progress: bool = True) -> dict:
    """:func:`compare` for the hand-set SMNF with each firing (``None``: Heaviside) and walk length."""
    from tqdm.auto import tqdm

    runs = [(f, t) for f in firings for t in t_ends]
    out = []
    for firing, t_end in tqdm(runs, desc="gradients", disable=not progress):
        settings = SMNFSettings(firing_beta=firing)
        result = compare(settings, kmap, t_end=t_end, dt=dt, rel_step=rel_step)
        out.append({"firing": "heaviside" if firing is None else f"sigmoid beta={firing:g}", **result})
    return {"dt": dt, "rel_step": rel_step, "runs": out}
