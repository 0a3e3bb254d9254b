r"""Tuning an SMNF for effort, basin and smoothness together: one scalarised cost per weighting.

The cost of a setting is

.. math::
    J = \int_0^{t_{end}} T^2\,dt \;(\text{from } v_0) \;+\; w_b \cdot (\text{proxy starts that fall})
        \;+\; w_s \cdot \max(0,\; \tfrac{0.01}{dt_{v0}} \max_n |k_{n+1} - k_n| - s_0),

where ``k_n`` is the gain at the ``n``-th RK4 step of the walk from ``v_0`` (step ``dt_v0``),
so that the middle term is the largest change over a step of 0.01 s, the step ``compare``
reports it at (exact where the gain changes smoothly within a step), ``s_0`` the largest such
change that costs nothing, and
the proxy starts a coarse ``n x n`` grid over the basin region ``[0, 0.6] x [-0.6, 0]``, walked
``t_proxy`` seconds: a cheap stand-in for the 400-start basin. A floor on ``tau`` is a bound of
the search (CMA-ES samples inside it). Each weighting ``(w_b, w_s)`` gives one point of the
effort-basin front; :mod:`train.walker.pareto` measures those points on the real basin.

The setting is searched as ``log |value|`` of the ten settings of :data:`~train.walker.tuning.PARAMETERS`
and of ``lift`` (capped at 1); the run goes through :func:`train.runs.runner.run`, so it is logged,
checkpointed and resumable like ``tune``.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import asdict, replace
from pathlib import Path

import torch

from torchfield import no_validation

from ..problems.params import ParameterSpace
from ..problems.problem import ProblemSum, RolloutProblem
from ..runs.distributed import on_workers
from ..runs.report import write_json
from ..runs.runner import run
from ..search.cmaes import CMAES
from ..search.evolution import Evolution
from .controllers import load_tuned
from .controllers import walker as make_walker
from .experiments import basin_grid
from .gainmap import WIDE, load_map
from .smnf import SMNF, SMNFSettings
from .tuning import PARAMETERS, V0
from .walk import Walk

SEARCHED = {**PARAMETERS, "lift": "lift"}  # each setting and the SMNF parameter that holds it
START_LIFT = 0.5  # log-searched, so the start needs a lift above 0
REPORTED_DT = 0.01  # the step at which compare reports the largest gain change


def largest_step_change(gain: torch.Tensor) -> torch.Tensor:
    """``max_n |k_{n+1} - k_n|`` over the time axis of a ``(T, B)`` gain record, ``(B,)``; 0 for ``T < 2``."""
    if gain.shape[0] < 2:
        return gain.new_zeros(gain.shape[1:])
    return gain.diff(dim=0).abs().amax(dim=0)


def start_settings(tau_min: float, base: SMNFSettings | None = None) -> SMNFSettings:
    """Where the search starts: ``base`` (default: the shipped tuned SMNF) with ``tau`` raised to
    ``tau_min`` and ``lift`` to at least :data:`START_LIFT`."""
    base = load_tuned() if base is None else base
    return replace(base, tau=max(base.tau, tau_min), lift=max(base.lift, START_LIFT))


def encode(settings: SMNFSettings) -> torch.Tensor:
    """``log |value|`` of each searched setting, in :data:`SEARCHED` order."""
    return torch.tensor([math.log(abs(getattr(settings, n))) for n in SEARCHED], dtype=torch.float64)


def decode(x: torch.Tensor, base: SMNFSettings) -> SMNFSettings:
    """The settings of search vector ``x`` (readout sharpness and firing from ``base``)."""
    values = {n: math.exp(float(v)) for n, v in zip(SEARCHED, x)}
    values["rest"] = -values["rest"]
    values["lift"] = min(values["lift"], 1.0)
    return replace(base, **values)


def problem(kmap: torch.Tensor, starts: torch.Tensor, *, base: SMNFSettings, w_basin: float, w_smooth: float,
            free_change: float, tau_min: float, t_end: float, dt_v0: float, t_proxy: float,
            dt: float) -> ProblemSum:
    """Fitness ``-J`` of search vectors (see the module docstring), the search bounded to
    ``tau >= tau_min`` and ``lift <= 1``."""
    walker = make_walker("smnf-wide", kmap, base)
    law: SMNF = walker.hip.law
    names = list(SEARCHED.values())
    space = ParameterSpace(law, names, log=names,
                           bounds={"field.tau": (math.log(tau_min), math.inf), "lift": (-math.inf, 0.0)})

    def effort(record, dt_: float) -> torch.Tensor:
        excess = (largest_step_change(record.gain) * (REPORTED_DT / dt_v0) - free_change).clamp(min=0)
        cost = record.effort + w_smooth * excess
        return torch.where(record.fallen, torch.full_like(cost, -math.inf), -cost)

    def fallen(record, dt_: float) -> torch.Tensor:
        return -w_basin * record.fallen.to(record.effort.dtype)

    v0 = torch.tensor([V0], dtype=starts.dtype)
    return ProblemSum(RolloutProblem(Walk(walker, t_end=t_end, dt=dt_v0), v0, effort, space=space),
                      RolloutProblem(Walk(walker, t_end=t_proxy, dt=dt), starts, fallen, space=space, reduce="sum"))


def measure(settings: SMNFSettings, kmap: torch.Tensor, starts: torch.Tensor, *, t_end: float, dt_v0: float,
            t_proxy: float, dt: float) -> dict:
    """The parts of ``J`` for ``settings``: effort and largest step change from ``v_0``, proxy starts walked."""
    walker = make_walker("smnf-wide", kmap, settings)
    with torch.no_grad(), no_validation():
        walk = walker.rollout(torch.tensor([V0], dtype=starts.dtype), t_end=t_end, dt=dt_v0)
        proxy = walker.rollout(starts, t_end=t_proxy, dt=dt)
    return {"walked": not bool(walk.fallen[0]), "effort": float(walk.effort[0]),
            "largest_change_per_0.01s": float(largest_step_change(walk.gain)[0]) * REPORTED_DT / dt_v0,
            "proxy_walked": int((~proxy.fallen).sum()), "proxy_starts": int(starts.shape[0])}


def tune_front_point(*, w_basin: float, w_smooth: float = 100.0, free_change: float = 2.5, tau_min: float = 0.15,
                     generations: int = 8, population: int = 8, sigma: float = 0.3, seed: int = 0,
                     proxy_grid: int = 6, t_end: float = 100.0, dt_v0: float = 0.02, t_proxy: float = 30.0,
                     dt: float = 0.02, kmap: torch.Tensor | None = None, start: SMNFSettings | None = None,
                     out: Path = Path("out/walker/front"), resume: bool = False, overwrite: bool = False,
                     progress: bool = True) -> dict:
    """CMA-ES on ``J`` for one weighting, from :func:`start_settings` (``start`` overrides the base).

    Writes the runner's ``out/log.jsonl`` and ``out/checkpoint.pt``, and ``out/smnf_wide.json``
    (the best setting, or the start if nothing beat it, with :func:`measure` of both); returns
    that file's content.
    """
    for name, value in (("w_basin", w_basin), ("w_smooth", w_smooth), ("free_change", free_change)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ValueError(f"`{name}` must be a finite number >= 0, got {value!r}")
    if not (isinstance(tau_min, (int, float)) and math.isfinite(tau_min) and tau_min > 0):
        raise ValueError(f"`tau_min` must be a positive number (seconds), got {tau_min!r}")
    if isinstance(proxy_grid, bool) or not isinstance(proxy_grid, int) or proxy_grid < 2:
        raise ValueError(f"`proxy_grid` must be an integer >= 2, got {proxy_grid!r}")
    kmap = load_map(WIDE, nodes=None) if kmap is None else kmap
    base = start_settings(tau_min, start)
    starts = basin_grid(proxy_grid)
    config = {"objective": "effort + w_basin * proxy falls + w_smooth * excess step change", "w_basin": w_basin,
              "w_smooth": w_smooth, "free_change": free_change, "tau_min": tau_min, "proxy_grid": proxy_grid,
              "t_end": t_end, "dt_v0": dt_v0, "t_proxy": t_proxy, "dt": dt, "population": population,
              "sigma": sigma, "seed": seed, "start": asdict(base),
              "kmap": hashlib.sha256(kmap.double().numpy().tobytes()).hexdigest()[:16]}
    prob = problem(kmap, starts, base=base, w_basin=w_basin, w_smooth=w_smooth, free_change=free_change,
                   tau_min=tau_min, t_end=t_end, dt_v0=dt_v0, t_proxy=t_proxy, dt=dt)
    trainer = Evolution(on_workers(prob), CMAES.around(prob.space, population=population, sigma=sigma, seed=seed))
    result = run(trainer, generations=generations, out=out, config=config, resume=resume, overwrite=overwrite,
                 progress=progress)
    if result["interrupted"]:  # the checkpoint resumes it
        raise KeyboardInterrupt
    x0 = encode(base)
    start_cost = -float(prob.evaluate(x0[None]).fitness[0])
    best_x = result["best_vector"]
    best_cost = math.inf if best_x is None else -float(result["best"])
    better = best_x is not None and best_cost < start_cost
    settings = decode(best_x, base) if better else base
    kw = dict(t_end=t_end, dt_v0=dt_v0, t_proxy=t_proxy, dt=dt)
    report = {"settings": asdict(settings), "cost": best_cost if better else start_cost, "start_cost": start_cost,
              "tuned": measure(settings, kmap, starts, **kw), "start": measure(base, kmap, starts, **kw),
              "improved": better, "config": {**config, "generations": generations}}
    write_json(Path(out) / "smnf_wide.json", report, indent=1)
    return report
