r"""Tuning the SMNF: its time constant, resting level and kernels, by any trainer of :mod:`train.runs.runner`.

The cost of a setting is

.. math::
    J = \int_0^{t_{end}} T^2\,dt \;(\text{from } v_0) \;+\; 1000 \cdot (\text{check points lost}),

where the check points are the Poincare points of a grid over the map's region from which the
hand-set SMNF walks ``t_check`` seconds: a setting may not walk from fewer of them. The problem
is a :class:`~train.problems.problem.ProblemSum` of walker :class:`~train.problems.problem.RolloutProblem`\ s
(fitness ``-J``; the check only where some point is required) over the SMNF's own parameters,
each searched as ``log |value|`` (the resting level stays negative, the rest positive); it runs
through :func:`train.runs.runner.run`, with its checkpoints, exact resume, JSONL log and progress bar.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import asdict
from pathlib import Path

import torch

from plants.walker import V0
from torchfield import no_validation

from ..problems.params import ParameterSpace
from ..problems.problem import ProblemSum, RolloutProblem
from ..runs.methods import make_trainer
from ..runs.report import write_json
from ..runs.runner import run
from .controllers import walker as make_walker
from .kmap import NODES, STEP
from .smnf import SMNF, SMNFSettings
from .walk import Walk

# each setting and the SMNF parameter that holds it, in the order of the search vector
PARAMETERS = {"tau": "field.tau", "rest": "field.rest",
              "in_exc": "input.kernel.a_exc", "in_exc_width": "input.kernel.s_exc",
              "in_inh": "input.kernel.a_inh", "in_inh_width": "input.kernel.s_inh",
              "lat_exc": "field.kernel.a_exc", "lat_exc_width": "field.kernel.s_exc",
              "lat_inh": "field.kernel.a_inh", "lat_inh_width": "field.kernel.s_inh"}
TUNED = tuple(PARAMETERS)
LOST_PENALTY = 1000.0


def encode(settings: SMNFSettings) -> torch.Tensor:
    """The search vector of ``settings``: ``log |value|`` of each tuned setting, in :data:`TUNED` order."""
    return torch.tensor([math.log(abs(getattr(settings, n))) for n in TUNED], dtype=torch.float64)


def decode(x: torch.Tensor, base: SMNFSettings | None = None) -> SMNFSettings:
    """The settings of search vector ``x`` (the readout's sharpness and the firing from ``base``)."""
    values = {n: math.exp(float(v)) for n, v in zip(TUNED, x)}
    values["rest"] = -values["rest"]
    base = base or SMNFSettings()
    return SMNFSettings(**values, readout_beta=base.readout_beta, firing_beta=base.firing_beta)


def check_points(every: int = 2) -> torch.Tensor:
    """Every ``every``-th node of the map grid, ``(K, 2)``."""
    steps = torch.arange(0, NODES, every, dtype=torch.float64) * STEP
    return torch.cartesian_prod(steps, -steps)


def walks_from(settings: SMNFSettings, kmap: torch.Tensor, v: torch.Tensor, *, t_end: float, dt: float):
    """``(walked (K,), effort (K,))`` of the SMNF with ``settings`` from each of ``v``."""
    walker = make_walker("smnf", kmap, settings)
    with torch.no_grad(), no_validation():
        record = walker.rollout(v, t_end=t_end, dt=dt)
    return ~record.fallen, record.effort


def problem(kmap: torch.Tensor, required: torch.Tensor, points: torch.Tensor, *, t_end: float, t_check: float,
            dt: float, base: SMNFSettings | None = None) -> ProblemSum:
    """Fitness ``-J`` of SMNF parameter vectors (see the module docstring), starting from ``base``:
    the walk from ``v0``, then (for the settings that walk from it) the check walks from the
    ``points`` where ``required`` holds (a fall from any other point would cost nothing)."""
    walker = make_walker("smnf", kmap, base or SMNFSettings())
    law: SMNF = walker.hip.law
    names = list(PARAMETERS.values())
    space = ParameterSpace(law, names, log=names)

    def effort(record, dt_: float) -> torch.Tensor:
        return torch.where(record.fallen, torch.full_like(record.effort, -math.inf), -record.effort)

    def lost(record, dt_: float) -> torch.Tensor:
        return -LOST_PENALTY * record.fallen.to(record.effort.dtype)

    v0 = torch.tensor([V0], dtype=points.dtype)
    parts = [RolloutProblem(Walk(walker, t_end=t_end, dt=dt), v0, effort, space=space)]
    if bool(required.any()):  # a setting is checked from the required points only: the others cost nothing
        parts.append(RolloutProblem(Walk(walker, t_end=t_check, dt=dt), points[required], lost, space=space,
                                    reduce="sum"))
    return ProblemSum(*parts)


def _cost(prob: ProblemSum, x: torch.Tensor, *, hand_set: bool = False) -> dict:
    """The parts of ``J`` at search vector ``x``: as the problem's last evaluation of ``x`` gave
    them (:meth:`~train.problems.problem.ProblemSum.part_fitness`). ``hand_set``: ``x`` is the hand-set
    vector in a problem built on the hand-set settings, which walk from every required point by
    their definition, so its check part is 0 without walking."""
    if hand_set:
        effort_part, check_part = float(prob.parts[0].evaluate(x[None]).fitness[0]), 0.0
    else:
        effort_part, *check = prob.part_fitness(x)
        check_part = check[0] if check else 0.0  # no point to keep
    walked = math.isfinite(effort_part)
    lost = round(-check_part / LOST_PENALTY) if math.isfinite(check_part) else None
    return {"cost": -(effort_part + check_part), "walked": walked,
            "effort": -effort_part if walked else math.inf, "lost": lost}


def tune(kmap: torch.Tensor, *, generations: int = 12, population: int = 8, sigma: float = 0.4, seed: int = 0,
         t_end: float = 100.0, t_check: float = 30.0, dt: float = 0.02, every: int = 2, method: str = "cmaes",
         lr: float = 0.1, out: Path = Path("out/walker/tune"), resume: bool = False, overwrite: bool = False,
         progress: bool = True, start: SMNFSettings | None = None) -> dict:
    """Tune from the hand-set settings (or from ``start``, say another run's result) with ``method``
    (default CMA-ES); writes the runner's
    ``out/log.jsonl``, ``out/checkpoint.pt`` and learning curve, and ``out/smnf_tuned.json`` at the
    end (the best setting found, or the hand-set one if nothing beat it; with ``generations=0`` the
    hand-set one, evaluated and labelled ``evaluate_only``, ``tuned`` null). Returns that file's content.

    ``method="bptt"`` descends the effort's gradient through every heel strike (Adam in the
    same log coordinates, step ``lr``), and the check walks guard each step: one that loses a
    check point is undone and the step halved (:class:`~train.search.bptt.BPTT`). The evolution
    methods rank candidates on the whole cost.

    The check points a setting must keep are always those the hand-set SMNF walks from, and
    the result is compared with the hand-set cost, whatever ``start`` is: a run from another
    run's result can be chained to it (gradient steps, then CMA-ES around their result)."""
    config = {"method": method, "t_end": t_end, "t_check": t_check, "dt": dt, "every": every,
              "kmap": hashlib.sha256(kmap.double().numpy().tobytes()).hexdigest()[:16]}
    config.update({"lr": lr} if method == "bptt" else {"population": population, "sigma": sigma, "seed": seed})
    base = SMNFSettings()
    if start is not None:
        if not isinstance(start, SMNFSettings):
            raise TypeError(f"`start` must be SMNFSettings (see load_tuned), got {type(start).__name__}")
        config["start"] = asdict(start)
    points = check_points(every)
    required, _ = walks_from(base, kmap, points, t_end=t_check, dt=dt)
    prob = problem(kmap, required, points, t_end=t_end, t_check=t_check, dt=dt, base=start or base)
    hand = _cost(prob, encode(base), hand_set=start is None)  # from another start the problem's other settings differ
    if method == "bptt":
        effort_part, *check = prob.parts
        trainer = make_trainer(effort_part, method, lr=lr, clip=None, guard=check[0] if check else None)
    else:
        trainer = make_trainer(prob, method, seed=seed, population=population, sigma=sigma)
    result = run(trainer, generations=generations, out=out, config=config, resume=resume, overwrite=overwrite,
                 progress=progress)
    if result["interrupted"]:  # no settings from a partial run; the checkpoint resumes it
        raise KeyboardInterrupt
    best_x = result["best_vector"]
    tuned = hand if best_x is None else _cost(prob, best_x)
    settings = base if best_x is None or tuned["cost"] >= hand["cost"] else decode(best_x, start or base)
    report = {"settings": asdict(settings), "evaluate_only": generations == 0,
              "tuned": None if generations == 0 else (tuned if settings is not base else hand), "hand_set": hand,
              "config": {**config, "generations": generations}, "check_points": int(points.shape[0]),
              "required": int(required.sum())}
    write_json(Path(out) / "smnf_tuned.json", report, indent=1)
    return report
