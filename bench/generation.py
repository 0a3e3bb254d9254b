"""Population evaluation: a batched generation against a per-individual loop, and thesis-sized runs.

* One generation of P = 64 cart-pole field controllers x K = 4 starts over 10 s at h = 0.025
  (the thesis's sizes): ``RolloutProblem.evaluate`` (one vmapped simulation) against
  ``evaluate_loop`` (one individual at a time, timed on a subset and scaled). Both must give
  the same fitness. Target (issue 4): 20x.
* Wall times of the thesis-sized runs (full mode only): the evolved cart-pole controller
  (``python -m train.cartpole evolve``, HAEA, 150 generations of 32 on 21 starts, as shipped)
  and the walker's optimal-gain map by bisection (``python -m train.walker kmap``, 289 nodes,
  30 s walks, 12 bisection steps). Quick mode runs each at a small size to keep it alive.
"""

from __future__ import annotations

import tempfile
import time

import torch

from .population import make_problem


def generation_case(*, population: int, states: int, t_end: float, dt: float, loop_individuals: int) -> dict:
    problem = make_problem(t_end, dt, states)
    g = torch.Generator().manual_seed(1)
    pop = problem.space.get() + 0.3 * torch.randn(population, problem.dim, generator=g)
    problem.evaluate(pop[:2])  # warm-up
    t0 = time.perf_counter()
    batched = problem.evaluate(pop)
    t_batched = time.perf_counter() - t0
    m = min(loop_individuals, population)
    t0 = time.perf_counter()
    loop = problem.evaluate_loop(pop[:m])
    t_loop = (time.perf_counter() - t0) * population / m
    diff = float((batched.fitness[:m] - loop.fitness).abs().max())
    speedup = t_loop / t_batched
    return {"case": f"generation P={population} x K={states}, {round(t_end / dt)} steps", "batched_s": t_batched,
            "loop_s": t_loop, "speedup": speedup, "max_fitness_difference": diff, "target": ">= 20x",
            "met": bool(speedup >= 20)}


def cartpole_evolve_case(quick: bool) -> dict:
    from train.cartpole.__main__ import main as cartpole_main

    gens, pop = (2, 8) if quick else (150, 32)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        cartpole_main(["evolve", "--generations", str(gens), "--population", str(pop), "--starts", "grid",
                       "--out", out])
        seconds = time.perf_counter() - t0
    return {"case": f"cart-pole evolve (HAEA {gens} gen x {pop}, 21 starts)", "wall_s": seconds,
            "target": None, "met": None}


def kmap_case(quick: bool) -> dict:
    from train.walker.__main__ import main as walker_main

    t_walk, iterations = (2.0, 2) if quick else (30.0, 12)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        walker_main(["kmap", "--t-walk", str(t_walk), "--iterations", str(iterations), "--out", out])
        seconds = time.perf_counter() - t0
    return {"case": f"walker kmap (bisection, 289 nodes, {t_walk:g} s walks, {iterations} steps)",
            "wall_s": seconds, "target": "<= 300 s" if not quick else None,
            "met": bool(seconds <= 300) if not quick else None}


def run(quick: bool = False) -> dict:
    if quick:
        rows = [generation_case(population=16, states=2, t_end=2.0, dt=0.025, loop_individuals=4)]
    else:
        rows = [generation_case(population=64, states=4, t_end=10.0, dt=0.025, loop_individuals=16)]
    rows += [cartpole_evolve_case(quick), kmap_case(quick)]
    return {"name": "population evaluation and thesis-sized runs", "check": {}, "rows": rows,
            "notes": ["the loop is timed on a subset of the individuals and scaled to the population",
                      "quick mode runs the thesis-sized commands at toy sizes only, to keep them from rotting"]}
