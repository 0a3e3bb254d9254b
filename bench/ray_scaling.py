"""Ray workers against one process: generations of cart-pole evolve and walker tune at workers = none, 1 and 2.

Three populations, each evaluated eagerly in turn in one run (:func:`bench.timing.medians`): in
this process at one torch thread (and, for the cart-pole, two), and on a
:class:`~train.runs.distributed.RayEvaluation` of 1 and of 2 workers (one thread each). Every mode
must give the same fitness, bit for bit.

* ``python -m train.cartpole evolve --starts grid``: HAEA's P = 32 field controllers x K = 21
  starts, 10 s at h = 0.025 (400 steps), one vmapped batch;
* the same at P = 128;
* ``python -m train.walker tune``: P = 4 SMNF settings, each walked from v0 and from 25 check
  points (4 s and 2 s here), individual after individual.

The overhead is split into: starting Ray (``ray.init`` of a local session), shipping the problem
(``ray.put``, once) and starting the actors (the first generation's extra cost: each worker
imports torch and unpickles the problem), and, per generation, what is not the workers' own
compute (pickling slices and results, scheduling): the generation's wall time less the longest
slice's time inside ``problem.evaluate``.
"""

from __future__ import annotations

import contextlib
import pickle
import statistics
import time
from collections.abc import Callable

import torch

from train.cartpole.controllers import evolvable
from train.cartpole.problem import cartpole_problem, start_states
from train.problems.problem import Problem

from .timing import medians, threads


def cartpole(starts: str, t_end: float) -> Problem:
    """The evolve command's problem: the evolvable field on ``starts``, eager (not compiled)."""
    return cartpole_problem(evolvable(seed=0), start_states(starts), t_end=t_end)


def walker_tune(t_end: float, t_check: float) -> Problem:
    """The tune command's problem (effort from v0 plus lost check points), every 4th map node checked."""
    from train.walker import tuning
    from train.walker.gainmap import load_map

    kmap = load_map()
    points = tuning.check_points(4)
    required, _ = tuning.walks_from(tuning.SMNFSettings(), kmap, points, t_end=t_check, dt=0.02)
    return tuning.problem(kmap, required, points, t_end=t_end, t_check=t_check, dt=0.02)


def _population(problem: Problem, size: int, sigma: float) -> torch.Tensor:
    g = torch.Generator().manual_seed(1)
    x0 = problem.space.get().to(torch.float64)
    return x0 + sigma * torch.randn(size, problem.dim, generator=g, dtype=torch.float64)


def _case(label: str, make: Callable[[], Problem], size: int, sigma: float, *, repeats: int,
          two_threads: bool) -> tuple[list[dict], dict]:
    """One population's rows (one per mode) and what was checked."""
    from train.runs.distributed import RayEvaluation

    problem = make()
    pop = _population(problem, size, sigma)
    with threads(1):
        reference = problem.evaluate(pop).fitness
    evaluations, first = {}, {}
    for n in (1, 2):
        evaluations[n] = RayEvaluation(make(), workers=n)
        start = time.perf_counter()
        fitness = evaluations[n].evaluate(pop).fitness
        first[n] = time.perf_counter() - start
        if not torch.equal(fitness, reference):
            raise AssertionError(f"{label}: {n} Ray workers gave a fitness other than this process's")
    walls: dict[int, list[float]] = {1: [], 2: []}
    compute: dict[int, list[float]] = {1: [], 2: []}

    def on_workers(n: int) -> Callable[[], None]:
        def generation() -> None:
            t0 = time.perf_counter()
            evaluations[n].evaluate(pop)
            walls[n].append(time.perf_counter() - t0)
            compute[n].append(max(evaluations[n].compute_seconds))
        return generation

    def in_process(n_threads: int) -> Callable[[], None]:
        def generation() -> None:
            with threads(n_threads):
                problem.evaluate(pop)
        return generation

    modes = {"this process, 1 thread": in_process(1)}
    if two_threads:
        modes["this process, 2 threads"] = in_process(2)
    modes |= {"Ray, 1 worker": on_workers(1), "Ray, 2 workers": on_workers(2)}
    times = dict(zip(modes, medians(list(modes.values()), repeats=repeats, target=0.0, warmup=1)))
    check = {f"{label}: fitness equal at 1 and 2 workers": True}
    if two_threads:
        with threads(2):
            check[f"{label}: fitness equal at 2 threads"] = torch.equal(problem.evaluate(pop).fitness, reference)
    for evaluation in evaluations.values():
        evaluation.close()
    one = times["this process, 1 thread"]
    rows = []
    for mode, seconds in times.items():
        row = {"case": label, "mode": mode, "generation_s": seconds, "speedup_vs_1_thread": one / seconds}
        if mode.startswith("Ray"):
            n = 1 if "1 worker" in mode else 2
            row |= {"slowest_slice_compute_s": statistics.median(compute[n]),
                    "transfer_and_latency_s": statistics.median(w - c for w, c in zip(walls[n], compute[n])),
                    "first_generation_extra_s": first[n] - seconds}
        rows.append(row)
    return rows, check


def run(quick: bool = False) -> dict:
    import ray

    from train.walker.__main__ import double_precision

    if quick:
        cases = [("cart-pole P=8 x K=5, 80 steps", lambda: cartpole("thesis", 2.0), 8, 0.3, True,
                  contextlib.nullcontext)]
        repeats = 3
    else:
        cases = [("cart-pole evolve P=32 x K=21, 400 steps", lambda: cartpole("grid", 10.0), 32, 0.3, True,
                  contextlib.nullcontext),
                 ("cart-pole P=128 x K=21, 400 steps", lambda: cartpole("grid", 10.0), 128, 0.3, False,
                  contextlib.nullcontext),
                 ("walker tune P=4 x (1 + 25 walks)", lambda: walker_tune(4.0, 2.0), 4, 0.05, False,
                  double_precision)]
        repeats = 5
    shipped = cartpole("grid", 10.0)
    shipped_bytes = len(ray.cloudpickle.dumps(shipped, protocol=pickle.HIGHEST_PROTOCOL))
    start = time.perf_counter()
    # 3 logical CPUs: the 1- and 2-worker evaluations are alive side by side, and sampled in turn
    ray.init(num_cpus=3, include_dashboard=False, log_to_driver=False, configure_logging=False)
    ray_start = time.perf_counter() - start
    rows, check = [], {}
    try:
        start = time.perf_counter()
        ray.get(ray.put(shipped))  # into the object store and back: what shipping costs this process
        put_s = time.perf_counter() - start
        for label, make, size, sigma, two_threads, context in cases:
            with context():
                case_rows, case_check = _case(label, make, size, sigma, repeats=repeats, two_threads=two_threads)
            rows += case_rows
            check |= case_check
    finally:
        start = time.perf_counter()
        ray.shutdown()
        ray_stop = time.perf_counter() - start
    scaling = [f"{r['case']}: 1 -> 2 workers {w1['generation_s'] / r['generation_s']:.2f}x per generation"
               for w1, r in zip(rows, rows[1:]) if w1["mode"] == "Ray, 1 worker" and r["mode"] == "Ray, 2 workers"]
    return {"name": "Ray workers against one process (cart-pole evolve, walker tune)", "rows": rows, "check": check,
            "notes": [f"Ray start-up (ray.init, local session): {ray_start:.2f} s; shutdown {ray_stop:.2f} s",
                      f"the cart-pole problem pickles to {shipped_bytes / 1024:.0f} KiB, {put_s * 1000:.0f} ms to "
                      "put in the object store and get back; first_generation_extra_s is starting the actors "
                      "(each imports torch) and loading the problem",
                      "transfer_and_latency_s: a generation's wall time less its slowest slice's compute "
                      "(pickling slices, scheduling, results)", *scaling]}
