"""Ray workers against one process: a cart-pole evolve generation at workers = none, 1 and 2.

The population is that of ``python -m train.cartpole evolve --starts grid`` (HAEA on the field's
kernels, P = 32 individuals x K = 21 starts, 10 s at h = 0.025: 400 steps), evaluated eagerly.
Generations are timed in turn in one run (:func:`bench.timing.medians`): in this process at one
and at two torch threads, and on a :class:`~train.distributed.RayEvaluation` of 1 and of 2
workers (one thread each). Every mode must give the same fitness, bit for bit.

The overhead is split into: starting Ray (``ray.init`` of a local session), starting the actors
and shipping the problem to them (the first generation's extra cost: each worker imports torch
and unpickles the problem), and, per generation, what is not the workers' own compute
(pickling slices and results, scheduling, waiting for the slower slice): the generation's wall
time less the longest slice's time inside ``problem.evaluate``.
"""

from __future__ import annotations

import pickle
import statistics
import time

import torch

from train.cartpole.controllers import evolvable
from train.cartpole.problem import cartpole_problem, start_states
from train.problem import Problem

from .timing import medians, threads


def make_problem(starts: str, t_end: float) -> Problem:
    """The evolve command's problem: the evolvable field on ``starts``, eager (not compiled)."""
    return cartpole_problem(evolvable(seed=0), start_states(starts), t_end=t_end)


def _population(problem: Problem, size: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(1)
    x0 = problem.space.get().to(torch.float64)
    return x0 + 0.3 * torch.randn(size, problem.dim, generator=g, dtype=torch.float64)


def run(quick: bool = False) -> dict:
    import ray

    from train.distributed import RayEvaluation

    size, starts, t_end, repeats = (8, "thesis", 2.0, 3) if quick else (32, "grid", 10.0, 5)
    problem = make_problem(starts, t_end)
    pop = _population(problem, size)
    shipped_bytes = len(ray.cloudpickle.dumps(problem, protocol=pickle.HIGHEST_PROTOCOL))

    start = time.perf_counter()
    ray.init(num_cpus=3, include_dashboard=False, log_to_driver=False, configure_logging=False)
    ray_start = time.perf_counter() - start  # 3 logical CPUs: the 1- and 2-worker evaluations side by side
    try:
        start = time.perf_counter()
        ray.get(ray.put(problem))  # into the object store and back: what shipping costs this process
        put_s = time.perf_counter() - start
        evaluations = {}
        first = {}
        for n in (1, 2):
            evaluations[n] = RayEvaluation(make_problem(starts, t_end), workers=n)
            start = time.perf_counter()
            evaluations[n].evaluate(pop)
            first[n] = time.perf_counter() - start
        with threads(1):
            reference = problem.evaluate(pop).fitness
        for n, evaluation in evaluations.items():
            if not torch.equal(evaluation.evaluate(pop).fitness, reference):
                raise AssertionError(f"{n} Ray workers gave a fitness other than this process's")
        with threads(2):
            two_threads_equal = torch.equal(problem.evaluate(pop).fitness, reference)
        compute: dict[int, list[float]] = {1: [], 2: []}
        walls: dict[int, list[float]] = {1: [], 2: []}

        def on_workers(n: int):
            def generation() -> None:
                t0 = time.perf_counter()
                evaluations[n].evaluate(pop)
                walls[n].append(time.perf_counter() - t0)
                compute[n].append(max(evaluations[n].compute_seconds))
            return generation

        def in_process(n_threads: int):
            def generation() -> None:
                with threads(n_threads):
                    problem.evaluate(pop)
            return generation

        one, two, w1, w2 = medians([in_process(1), in_process(2), on_workers(1), on_workers(2)],
                                   repeats=repeats, target=0.0, warmup=1)
        overhead = {n: statistics.median(w - c for w, c in zip(walls[n], compute[n])) for n in (1, 2)}
        inside = {n: statistics.median(compute[n]) for n in (1, 2)}
        for evaluation in evaluations.values():
            evaluation.close()
    finally:
        start = time.perf_counter()
        ray.shutdown()
        ray_stop = time.perf_counter() - start

    case = f"P={size} x K={start_states(starts).shape[0]}, {round(t_end / 0.025)} steps"
    rows = [
        {"mode": "this process, 1 thread", "case": case, "generation_s": one, "speedup_vs_1_thread": 1.0},
        {"mode": "this process, 2 threads", "case": case, "generation_s": two, "speedup_vs_1_thread": one / two},
        {"mode": "Ray, 1 worker", "case": case, "generation_s": w1, "speedup_vs_1_thread": one / w1,
         "slowest_slice_compute_s": inside[1], "transfer_and_latency_s": overhead[1],
         "first_generation_extra_s": first[1] - w1},
        {"mode": "Ray, 2 workers", "case": case, "generation_s": w2, "speedup_vs_1_thread": one / w2,
         "slowest_slice_compute_s": inside[2], "transfer_and_latency_s": overhead[2],
         "first_generation_extra_s": first[2] - w2},
    ]
    return {"name": "Ray workers against one process (cart-pole evolve generation)", "rows": rows,
            "check": {"fitness equal at 1 and 2 workers": True, "fitness equal at 2 threads": two_threads_equal},
            "notes": [f"Ray start-up (ray.init, local session): {ray_start:.2f} s; shutdown {ray_stop:.2f} s",
                      f"problem shipped once: {shipped_bytes / 1024:.0f} KiB pickled, {put_s * 1000:.0f} ms to put "
                      "and get it; first_generation_extra_s is starting the actors (each imports torch) and "
                      "unpickling it",
                      "transfer_and_latency_s: a generation's wall time less its slowest slice's compute "
                      "(pickling slices, scheduling, results)",
                      f"1 -> 2 workers: {w1 / w2:.2f}x per generation"]}

