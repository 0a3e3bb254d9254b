"""The optimal-gain map of thesis section 4.3: the smallest swing-leg gain ``k_phi`` with which
the walker, started from a Poincare point, walks for ``t_walk`` seconds.

Two searches, each with every node in one batched simulation per round: bisection, and HAEA
(the thesis's search) as a :class:`GainMapProblem` run by :func:`train.runs.runner.run`.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import nn

from plants import SimplestWalker, SwingLegPD

from ..problems.params import ParameterSpace
from ..problems.problem import Evaluation, Problem

GAMMA = 0.004
NODES, STEP = 17, 0.025  # theta0 in [0, 0.4], theta_dot0 in [-0.4, 0]


def grid(dtype: torch.dtype = torch.float64, nodes: int = NODES) -> torch.Tensor:
    """The ``nodes x nodes`` Poincare points ``theta0 = i h``, ``theta_dot0 = -j h`` (default 17 x 17,
    ``(289, 2)``), row-major over theta0; 25 nodes span ``[0, 0.6] x [-0.6, 0]``."""
    if isinstance(nodes, bool) or not isinstance(nodes, int) or nodes < 2:
        raise ValueError(f"`nodes` must be an integer >= 2, got {nodes!r}")
    steps = torch.arange(nodes, dtype=dtype) * STEP
    return torch.cartesian_prod(steps, -steps)


def walks(v: torch.Tensor, gains: torch.Tensor, *, t_walk: float, dt: float, gamma: float = GAMMA) -> torch.Tensor:
    """Whether each walker, started at ``v[i]`` with gain ``gains[i]``, is still walking at ``t_walk``."""
    walker = SimplestWalker(gamma=gamma, hip=SwingLegPD(gains))
    with torch.no_grad():
        record = walker.rollout(v, t_end=t_walk, dt=dt)
    return ~record.fallen


class GainWalks(Problem):
    """:func:`walks` as a problem over rows ``(theta0, theta_dot0, k)``: fitness 1 where the walker
    with gain ``k`` walks ``t_walk`` seconds from that point, else 0 (rows walk independently, so
    Ray workers can split a round of bisection)."""

    dim = 3

    def __init__(self, *, t_walk: float, dt: float, gamma: float = GAMMA) -> None:
        self.t_walk, self.dt, self.gamma = t_walk, dt, gamma

    def evaluate(self, population: torch.Tensor) -> Evaluation:
        ok = walks(population[:, :2], population[:, 2], t_walk=self.t_walk, dt=self.dt, gamma=self.gamma)
        return Evaluation(ok.to(population.dtype), torch.zeros_like(ok))


def bisect_gains(v: torch.Tensor, *, k_max: float = 400.0, iterations: int = 12, t_walk: float = 30.0,
                 dt: float = 0.02, gamma: float = GAMMA) -> tuple[torch.Tensor, torch.Tensor]:
    """Smallest walking gain per node by bisection on ``[0, k_max]``, every node in one batch
    (split over the Ray workers of :func:`train.runs.distributed.evaluate_on`).

    Assumes that walking is monotone in the gain at each node (a larger gain widens the basin).
    Returns ``(gains, walkable)``: NaN gains where even ``k_max`` falls.
    """
    from ..runs.distributed import workers_for

    with workers_for(GainWalks(t_walk=t_walk, dt=dt, gamma=gamma)) as problem:
        return _bisect(v, problem, k_max=k_max, iterations=iterations)


def _bisect(v: torch.Tensor, problem: Problem, *, k_max: float, iterations: int) -> tuple[torch.Tensor, torch.Tensor]:
    def walks_with(gains: torch.Tensor) -> torch.Tensor:
        return problem.evaluate(torch.cat([v, gains[:, None]], dim=1)).fitness > 0

    n = v.shape[0]
    lo = torch.zeros(n, dtype=v.dtype)
    hi = torch.full((n,), k_max, dtype=v.dtype)
    walkable = walks_with(hi)
    passive = walks_with(lo)
    hi = torch.where(passive, lo, hi)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        ok = walks_with(mid)
        active = walkable & ~passive
        hi = torch.where(active & ok, mid, hi)
        lo = torch.where(active & ~ok, mid, lo)
    gains = torch.where(walkable | passive, hi, torch.full_like(hi, float("nan")))
    return gains, walkable | passive


def monotonicity(kmap: torch.Tensor) -> dict:
    """Where the map fails to rise with theta0 and as theta_dot0 falls (the thesis's assumption).

    ``kmap`` is ``(17, 17)`` indexed ``[theta0, theta_dot0]`` (theta_dot0 falling along axis 1).
    """
    finite = torch.isfinite(kmap)
    along_theta = (kmap[1:] < kmap[:-1]) & finite[1:] & finite[:-1]
    along_dot = (kmap[:, 1:] < kmap[:, :-1]) & finite[:, 1:] & finite[:, :-1]
    return {"violations_theta0": int(along_theta.sum()), "violations_theta_dot0": int(along_dot.sum()),
            "monotone": bool(not along_theta.any() and not along_dot.any())}


class GainMapProblem(Problem):
    """The smallest walking gain at every node at once, as one problem for the shared trainers.

    An individual is one candidate ``log k`` for one node: the population holds ``population``
    candidates per node, node after node, and all of them walk as one batch. Fitness is
    ``-k`` for a gain that walks ``t_walk`` seconds and ``k - 2 k_max - 1`` for one that falls
    (so falling candidates climb, walking ones descend). Gains are searched as ``log k`` in
    ``[log 0.1, log k_max]``: they span orders of magnitude, so mutations are relative.
    """

    def __init__(self, v: torch.Tensor, *, population: int, k_max: float = 400.0, t_walk: float = 30.0,
                 dt: float = 0.02, gamma: float = GAMMA) -> None:
        self.controller = nn.ParameterDict({"log_k": nn.Parameter(torch.zeros(1, dtype=torch.float64))})
        self.space = ParameterSpace(self.controller, ["log_k"], bounds={"log_k": (math.log(0.1), math.log(k_max))})
        self.dim = 1
        self.states = v.repeat_interleave(population, dim=0)
        self.k_max, self.t_walk, self.dt, self.gamma = k_max, t_walk, dt, gamma

    def evaluate(self, population: torch.Tensor) -> Evaluation:
        k = torch.exp(self.space.clip(population)[:, 0])
        ok = walks(self.states, k.to(self.states.dtype), t_walk=self.t_walk, dt=self.dt, gamma=self.gamma)
        fitness = torch.where(ok, -k, k - 2 * self.k_max - 1).to(torch.float64)  # every fall below every walk
        return Evaluation(fitness, torch.zeros_like(ok))


def haea_gains(v: torch.Tensor, *, population: int = 8, generations: int = 15, k_max: float = 400.0,
               t_walk: float = 30.0, dt: float = 0.02, gamma: float = GAMMA, seed: int = 0,
               out: Path | None = None, resume: bool = False, progress: bool = False):
    """Smallest walking gain per node by HAEA, as the thesis searched it (see :class:`GainMapProblem`).

    The search starts from gains drawn uniformly in ``log k``; its operators are unary (two
    Gaussian mutations of ``log k``, scales 0.5 and 0.05), so HAEA's child-versus-parent
    replacement keeps each node's candidates to that node. The first of the ``generations + 1``
    rounds evaluates the initial population. With ``out`` the run is logged, checkpointed and
    resumable like every other training run.

    Returns ``(gains, walkable)``: the best walking gain of each node, NaN where none walked.
    """
    from train.runs.distributed import on_workers
    from train.runs.runner import run
    from train.search.evolution import Evolution
    from train.search.haea import HAEA
    from train.search.operators import GaussianMutation

    n = v.shape[0]
    problem = GainMapProblem(v, population=population, k_max=k_max, t_walk=t_walk, dt=dt, gamma=gamma)
    low, high = float(problem.space.low[0]), float(problem.space.high[0])
    g = torch.Generator().manual_seed(seed)
    start = low + (high - low) * torch.rand(n * population, 1, generator=g, dtype=torch.float64)
    search = HAEA.around(problem.space, seed=seed, start=start,
                         operators=[GaussianMutation(0.5, name="coarse"), GaussianMutation(0.05, name="fine")])
    trainer = Evolution(on_workers(problem), search)
    config = {"search": "gain map", "nodes": n, "population": population, "k_max": k_max, "t_walk": t_walk,
              "dt": dt, "gamma": gamma, "seed": seed}
    result = run(trainer, generations=generations + 1, out=out, config=config, resume=resume, progress=progress)
    if result["interrupted"]:  # the checkpoint holds the last complete generation: resume from it
        raise KeyboardInterrupt
    best = trainer.algorithm.fitness.reshape(n, population).max(dim=1).values
    walkable = best >= -k_max
    return torch.where(walkable, -best, torch.full_like(best, float("nan"))).to(v.dtype), walkable


def disagreement(a: torch.Tensor, b: torch.Tensor, rel: float = 0.05) -> torch.Tensor:
    """Nodes where two maps differ by more than ``rel`` (relative), or where only one has a gain."""
    both = torch.isfinite(a) & torch.isfinite(b)
    differ = both & ((a - b).abs() > rel * torch.maximum(a.abs(), b.abs()).clamp(min=1e-9))
    return differ | (torch.isfinite(a) ^ torch.isfinite(b))
