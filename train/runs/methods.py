"""The commands' trainer names: ``--method haea|ea|cmaes|bptt`` to a trainer.

Library code builds its trainer directly, ``Evolution(problem, HAEA.around(problem.space))``
or ``BPTT(problem, lr=1e-2)``; this table is for the command lines (and :func:`train.fit`),
where a method is a word.
"""

from __future__ import annotations

import torch

from torchfield.validation import check_count

from ..problems.problem import Problem
from ..search.algorithm import check_scale
from ..search.around import MAX_POPULATION
from ..search.bptt import BPTT
from ..search.cmaes import CMAES
from ..search.evolution import Evolution
from ..search.haea import HAEA
from ..search.simple_ea import SimpleEA
from .distributed import in_process, on_workers

SEARCHES = {"haea": HAEA, "ea": SimpleEA, "cmaes": CMAES}
METHODS = (*SEARCHES, "bptt")


def make_trainer(problem: Problem, method: str, *, seed: int = 0, population: int = 32,
                 sigma: float = 0.3, lr: float = 1e-2, clip: float | None = 1.0,
                 start: torch.Tensor | None = None, operators: list | None = None,
                 guard: Problem | None = None) -> Evolution | BPTT:
    """The trainer ``method`` names (``"haea"``, ``"ea"``, ``"cmaes"`` or ``"bptt"``) on one problem.

    Evolution starts around the module's current parameters (``HAEA.around`` and its
    siblings: ``sigma`` Gaussian noise, or the population ``start`` ``(P, D)``, one mutation
    per tuned parameter, and for HAEA the blend crossover, unless ``operators`` are given).
    ``guard`` (BPTT only) is a problem checked after every gradient step, which undoes a step
    that lowers its fitness (see :class:`~train.search.bptt.BPTT`).

    Inside :func:`train.runs.distributed.evaluate_on` the evolution methods evaluate their
    populations on Ray workers; BPTT always steps in this process (a
    :class:`~train.runs.distributed.RayEvaluation` it is given is unwrapped).

    ``population`` must be a whole number (at least 2 for HAEA and CMA-ES, 4 for the EA),
    ``sigma`` a positive finite number and ``start`` finite; BPTT's ``lr`` and ``clip`` are
    positive finite numbers (``clip=None`` turns clipping off). A bad value raises
    ``ValueError``/``TypeError`` naming it before anything is built.
    """
    if method not in METHODS:
        raise ValueError(f"`method` must be one of {', '.join(map(repr, METHODS))}; got {method!r}")
    unused = [name for name, value in (("start", start), ("operators", operators)) if value is not None]
    if method in ("bptt", "cmaes") and unused:
        raise ValueError(f"{' and '.join(map(repr, unused))} apply to 'haea' and 'ea', not {method!r}; leave them out")
    if method == "bptt":  # gradient steps run in this process, on the problem Ray workers would evaluate
        return BPTT(in_process(problem), lr=lr, clip=clip, guard=None if guard is None else in_process(guard))
    if guard is not None:
        raise ValueError(f"`guard` applies to 'bptt', not {method!r}: evolution ranks on the whole problem")
    search = SEARCHES[method]
    check_count(population, "population", search.min_population, MAX_POPULATION)
    check_scale(sigma, "sigma")
    problem = on_workers(problem)  # Ray workers evaluate it inside train.runs.distributed.evaluate_on
    if problem.space is None:
        raise ValueError(f"`problem` ({type(problem).__name__}) has no parameter space: the trainers search "
                         "a module's parameters through `problem.space`; give it a ParameterSpace(module)")
    if method == "cmaes":
        return Evolution(problem, CMAES.around(problem.space, population=population, sigma=sigma, seed=seed))
    return Evolution(problem, search.around(problem.space, population=population, sigma=sigma, seed=seed,
                                            start=start, operators=operators))
