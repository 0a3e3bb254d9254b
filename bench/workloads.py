"""Workloads timed in this tree and in an older checkout of the library, each in a fresh process.

    python bench/workloads.py smnf --batch 400 --mode nograd [--compiled]

Run by path with the tree to time as the working folder (``bench.before_after`` does this), the
file uses only what both trees have: ``train.walker.controllers.walker``, ``SimplestWalker.rollout``,
``train.walker.experiments.basin``, ``train.walker.tuning.tune`` and
``train.cartpole.experiments.evolve``. It prints one JSON object: the timing, and the figures
the two trees must agree on.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path.cwd()))  # the tree being timed, ahead of any installed copy

try:  # started as its commands start, where the timed tree has it (the allocator's settings, the frozen heap)
    from train.runs.starting import ready, starting
except ImportError:
    ready = starting = None
else:
    starting()

import torch  # noqa: E402


def _best(fn, repeats: int) -> tuple[float, object]:
    fn()  # warm-up (and compilation, where the walker compiles)
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return min(times), out


def smnf(batch: int, mode: str, t_end: float, compiled: bool, repeats: int) -> dict:
    """ms per closed-loop step of the SMNF walker (17 x 17 field, RK4, dt 0.01) from v0."""
    from torchfield import no_validation
    from train.walker.controllers import walker

    torch.set_default_dtype(torch.float64)
    w = walker("smnf")
    if compiled:
        w.compiled = True
    v = torch.tensor([[0.02, -0.39]]).repeat(batch, 1) + torch.linspace(0.0, 0.01, batch)[:, None]
    steps = round(t_end / 0.01)
    if mode == "nograd":
        def go():
            with torch.no_grad(), no_validation():
                return w.rollout(v, t_end, dt=0.01)
        seconds, record = _best(go, repeats)
        return {"ms_per_step": seconds / steps * 1e3, "effort": float(record.effort.sum())}
    for p in w.parameters():
        p.requires_grad_(True)
    forward, backward = [], []
    for _ in range(repeats + 1):
        start = time.perf_counter()
        record = w.rollout(v, t_end, dt=0.01)
        loss = record.effort.sum()
        middle = time.perf_counter()
        loss.backward()
        forward.append(middle - start)
        backward.append(time.perf_counter() - middle)
    grad = sum(float(p.grad.abs().sum()) for p in w.parameters() if p.grad is not None)
    return {"ms_per_step": min(forward[1:]) / steps * 1e3, "backward_ms_per_step": min(backward[1:]) / steps * 1e3,
            "effort": float(loss.detach()), "grad_l1": grad}


def basin(grid: int, t_end: float, compiled: bool) -> dict:
    """Seconds of ``basin`` for the SMNF over a ``grid x grid`` set of starts."""
    from train.walker import experiments

    torch.set_default_dtype(torch.float64)
    if compiled:
        make = experiments.make_walker

        def compiled_walker(*args, **kwargs):
            w = make(*args, **kwargs)
            w.compiled = True
            return w

        experiments.make_walker = compiled_walker
    start = time.perf_counter()
    result = experiments.basin("smnf", n=grid, t_end=t_end)
    return {"seconds": time.perf_counter() - start, "fraction": result["fraction"]}


def tune(generations: int, population: int, t_end: float, t_check: float) -> dict:
    """Seconds of the SMNF's CMA-ES tuning (the hand-set settings evaluated, then the generations)."""
    from train.walker.gainmap import load_map
    from train.walker.tuning import tune as run_tuning

    torch.set_default_dtype(torch.float64)
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        result = run_tuning(load_map(), generations=generations, population=population, t_end=t_end,
                            t_check=t_check, out=Path(out), progress=False)
        seconds = time.perf_counter() - start
    tuned = result.get("tuned") or result["hand_set"]
    return {"seconds": seconds, "hand_effort": float(result["hand_set"]["effort"]), "best_cost": float(tuned["cost"])}


def evolve(generations: int, population: int, compiled: str | None = None) -> dict:
    """Seconds of the cart-pole evolution (HAEA on F1 from the 21 grid starts, 10 s runs);
    ``compiled`` ``"on"``/``"off"`` where the tree has the choice (``None``: its default)."""
    from train.cartpole.experiments import evolve as run_evolution

    choice = {} if compiled is None else {"compiled": compiled == "on"}
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        result = run_evolution(generations, population, 0, Path(out), False, 10.0, progress=False, starts="grid",
                               **choice)
        return {"seconds": time.perf_counter() - start, "best_f1": result["best_f1"]}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("workload", choices=("smnf", "basin", "tune", "evolve"))
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--mode", choices=("nograd", "grad"), default="nograd")
    parser.add_argument("--t-end", type=float, default=1.0)
    parser.add_argument("--grid", type=int, default=20)
    parser.add_argument("--t-check", type=float, default=10.0)
    parser.add_argument("--generations", type=int, default=150)
    parser.add_argument("--population", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: as torch sets them)")
    parser.add_argument("--compiled", action="store_true", help="walkers built with compiled=True")
    parser.add_argument("--compile", choices=("on", "off"), help="evolve: the population stack compiled or not")
    args = parser.parse_args(argv)
    try:
        from train.runs.allocator import reuse_freed_memory
    except ImportError:  # the baseline tree keeps it in torchfield
        from torchfield.allocator import reuse_freed_memory

    reuse_freed_memory()  # as the experiment commands do (both trees have it)
    if ready is not None:
        ready()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.workload == "smnf":
        result = smnf(args.batch, args.mode, args.t_end, args.compiled, args.repeats)
    elif args.workload == "basin":
        result = basin(args.grid, args.t_end, args.compiled)
    elif args.workload == "tune":
        result = tune(args.generations, args.population, args.t_end, args.t_check)
    else:
        result = evolve(args.generations, args.population, args.compile)
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
