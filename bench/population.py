#!/usr/bin/env python
"""One generation of population fitness: batched (one vmapped simulation) against a per-individual loop.

P controllers x K initial states over a T-second cart-pole rollout at step h (defaults: the
thesis's P = 64, K = 4, T = 10 s, h = 0.025), timed side by side in one run; the two must
give the same fitness. Writes JSON.

    python bench/population.py --out bench/results/population.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import torch

import torchfield as tf
from plants import CartPole
from train.fitness import stability_f1
from train.params import ParameterSpace
from train.problem import RolloutProblem


def make_problem(t_end: float, dt: float, k: int) -> RolloutProblem:
    g = torch.Generator().manual_seed(0)
    n = 21
    coder = tf.VectorCoder(n, -1.0, 1.0, weights=[0.0, 1.0, 0.0, 0.5])
    field = tf.NeuralField(n, tf.ArrayKernel(0.3 * torch.randn(11, generator=g)), tau=0.1, rest=-0.5)
    inp = tf.Connection(n, tf.ArrayKernel(0.3 * torch.randn(11, generator=g)))
    act = tf.Connection(n, tf.WizardHat(1.0, 2.0, 0.0, radius=10))
    ctl = tf.LayeredController(coder, field, tf.ArgmaxDecoder(n, -10.0, 10.0), input_connection=inp,
                               action_connection=act, dt=dt)
    angles = torch.tensor([math.pi / 6, math.pi / 3, math.pi, -0.3, 0.5, -1.0, 2.0, -2.5])[:k]
    x0 = torch.zeros(k, 4)
    x0[:, 1] = angles
    space = ParameterSpace(ctl, ["input_connection.kernel.values", "representation.kernel.values"])
    return RolloutProblem(ctl, CartPole(), x0, t_end=t_end, dt=dt, fitness=lambda s, a, h: stability_f1(s, h),
                          space=space)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("bench/results/population.json"))
    p.add_argument("--population", type=int, default=64)
    p.add_argument("--states", type=int, default=4)
    p.add_argument("--t-end", type=float, default=10.0)
    p.add_argument("--dt", type=float, default=0.025)
    p.add_argument("--loop-individuals", type=int, default=16,
                   help="individuals timed in the loop (its time is scaled to the population)")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    problem = make_problem(args.t_end, args.dt, args.states)
    g = torch.Generator().manual_seed(1)
    pop = problem.space.get() + 0.3 * torch.randn(args.population, problem.dim, generator=g)
    problem.evaluate(pop[:2])  # warm-up
    t0 = time.perf_counter()
    batched = problem.evaluate(pop)
    t_batched = time.perf_counter() - t0
    m = min(args.loop_individuals, args.population)
    t0 = time.perf_counter()
    loop = problem.evaluate_loop(pop[:m])
    t_loop = (time.perf_counter() - t0) * args.population / m
    diff = float((batched.fitness[:m] - loop.fitness).abs().max())
    result = {
        "benchmark": "population", "torch": torch.__version__, "threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(), "platform": platform.platform(),
        "population": args.population, "states": args.states, "t_end": args.t_end, "dt": args.dt,
        "steps": round(args.t_end / args.dt), "batched_s": t_batched, "loop_s": t_loop,
        "loop_measured_individuals": m, "speedup": t_loop / t_batched, "max_fitness_difference": diff,
        "target_speedup": 20.0,
    }
    print(f"P={args.population} x K={args.states}, {result['steps']} steps: batched {t_batched:.2f} s, "
          f"loop {t_loop:.2f} s ({m} individuals timed) -> {t_loop / t_batched:.1f}x; "
          f"max |fitness difference| {diff:.2e}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
