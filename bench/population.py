"""Population evaluation: one batched generation against a per-individual loop, and thesis-sized runs.

* A generation of ``P`` cart-pole field controllers x ``K`` starts (the thesis's P = 64, K = 4,
  10 s at h = 0.025 in the full run): ``RolloutProblem.evaluate`` (one vmapped simulation)
  against ``evaluate_loop`` (one individual at a time, timed on a subset and scaled). Both must
  give the same fitness. Target: 20x.
* Full run only, wall times of the thesis-sized commands: ``python -m train.cartpole evolve``
  (HAEA, 150 generations of 32 on 21 starts) and ``python -m train.walker kmap`` (289 nodes,
  30 s walks, 12 bisection steps; target: within 5 minutes).
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Callable

import torch

import torchfield as tf
from plants import CartPole
from train.problems.fitness import stability_f1
from train.problems.params import ParameterSpace
from train.problems.problem import RolloutProblem
from train.problems.rollout import ClosedLoop

from .timing import medians


def make_problem(t_end: float, dt: float, states: int) -> RolloutProblem:
    """A 21-cell field controller with free input and recurrent kernels on ``states`` cart-pole starts."""
    g = torch.Generator().manual_seed(0)
    n = 21
    field = tf.NeuralField(n, tf.ArrayKernel(0.3 * torch.randn(11, generator=g)), tau=0.1, rest=-0.5)
    ctl = tf.LayeredController(
        tf.VectorCoder(n, -1.0, 1.0, weights=[0.0, 1.0, 0.0, 0.5]), field, tf.ArgmaxDecoder(n, -10.0, 10.0),
        input_connection=tf.Connection(n, tf.ArrayKernel(0.3 * torch.randn(11, generator=g))),
        action_connection=tf.Connection(n, tf.WizardHat(1.0, 2.0, 0.0, radius=10)), dt=dt)
    x0 = torch.zeros(states, 4)
    x0[:, 1] = torch.tensor([math.pi / 6, math.pi / 3, math.pi, -0.3, 0.5, -1.0, 2.0, -2.5])[:states]
    space = ParameterSpace(ctl, ["input_connection.kernel.values", "representation.kernel.values"])
    return RolloutProblem(ClosedLoop(ctl, CartPole(), t_end=t_end, dt=dt), x0, lambda s, a, h: stability_f1(s, h),
                          space=space)


def generation(*, population: int, states: int, t_end: float, dt: float, loop_individuals: int,
               repeats: int = 1) -> dict:
    """The batched generation and the loop (over ``loop_individuals``, scaled), timed in turn."""
    problem = make_problem(t_end, dt, states)
    pop = problem.space.get() + 0.3 * torch.randn(population, problem.dim, generator=torch.Generator().manual_seed(1))
    m = min(loop_individuals, population)
    diff = float((problem.evaluate(pop).fitness[:m] - problem.evaluate_loop(pop[:m]).fitness).abs().max())
    t_batched, t_loop = medians([lambda: problem.evaluate(pop), lambda: problem.evaluate_loop(pop[:m])],
                                repeats=repeats, target=0.0, warmup=0)
    speedup = t_loop * population / m / t_batched
    return {"case": f"generation P={population} x K={states}, {round(t_end / dt)} steps", "batched_s": t_batched,
            "loop_s": t_loop * population / m, "speedup": speedup, "max_fitness_difference": diff,
            "target": ">= 20x", "met": speedup >= 20}


def wall_time(case: str, main: Callable[[list[str]], object], argv: list[str], limit_s: float | None = None) -> dict:
    """Seconds one run of a command's ``main(argv + ["--out", tmp])`` takes."""
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        main([*argv, "--out", out])
        seconds = time.perf_counter() - start
    return {"case": case, "wall_s": seconds, "target": None if limit_s is None else f"<= {limit_s:g} s",
            "met": None if limit_s is None else seconds <= limit_s}


def run(quick: bool = False) -> dict:
    if quick:
        return {"name": "population evaluation", "notes": ["quick run: a small generation; no thesis-sized runs"],
                "rows": [generation(population=16, states=2, t_end=2.0, dt=0.025, loop_individuals=4)]}
    from train.cartpole.__main__ import main as cartpole_main
    from train.walker.__main__ import main as walker_main

    rows = [generation(population=64, states=4, t_end=10.0, dt=0.025, loop_individuals=16, repeats=3),
            wall_time("cart-pole evolve (HAEA 150 gen x 32, 21 starts)", cartpole_main,
                      ["evolve", "--generations", "150", "--population", "32", "--starts", "grid"]),
            wall_time("walker kmap (bisection, 289 nodes, 30 s walks, 12 steps)", walker_main,
                      ["kmap", "--t-walk", "30", "--iterations", "12"], limit_s=300)]
    return {"name": "population evaluation and thesis-sized runs", "rows": rows,
            "notes": ["the loop is timed on a subset of the individuals and scaled to the population"]}
