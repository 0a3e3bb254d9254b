"""Run the registered benchmarks and write one JSON file and a Markdown table.

    python -m bench                      # full run -> bench/results/bench.json, bench/results/bench.md
    python -m bench --quick              # every comparison at small sizes
    python -m bench --only roofline compiled --json /tmp/b.json

Every benchmark is a module in :data:`BENCHMARKS` with ``run(quick: bool) -> dict``, returning
``name``, ``rows`` (one dict per table row), ``notes`` and, for a comparison, ``check`` (what
was verified before timing, with ``passed``). A benchmark whose peer is not installed (the
``bench`` extra: ``pip install -e ".[bench]"``) is recorded as skipped with the reason.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import time
import traceback
from pathlib import Path

import torch

from train.runs.cli import CommandLine, at_least, option, writable_file
from train.runs.report import machine

BENCHMARKS = {
    "field_vs_neuralfields": "bench.field_vs_neuralfields",
    "cartpole_vs_gymnasium": "bench.cartpole_vs_gymnasium",
    "walker_strides": "bench.walker_strides",
    "roofline": "bench.roofline",
    "lateral_cost": "bench.lateral_cost",
    "population": "bench.population",
    "compiled": "bench.compiled",
    "allocator": "bench.allocator",
    "before_after": "bench.before_after",
    "walker_vs_diffrax": "bench.walker_vs_diffrax",
    "ray_scaling": "bench.ray_scaling",
    "dft": "bench.dft",
    "dft_fit": "bench.dft_fit",
    "explore": "bench.explore",
}


def _busy_seconds() -> float:
    """CPU seconds the whole machine has spent busy (``/proc/stat``), or 0 where there is none."""
    if not os.path.exists("/proc/stat"):
        return 0.0
    with open("/proc/stat") as fh:
        ticks = [int(x) for x in fh.readline().split()[1:8]]
    return (sum(ticks) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")


def run_one(key: str, quick: bool) -> dict:
    """One benchmark's result, with its wall time and the cores other processes kept busy meanwhile
    (a busy co-tenant stalls OpenMP threads, so such figures are unreliable)."""
    busy0, own0, wall0 = _busy_seconds(), time.process_time(), time.perf_counter()
    try:
        res = importlib.import_module(BENCHMARKS[key]).run(quick=quick)
    except ModuleNotFoundError as err:
        res = {"name": key, "skipped": f"{err.name} is not installed (pip install -e '.[bench]')"}
    except Exception as err:  # one failing benchmark must not lose the others' results
        res = {"name": key, "skipped": f"failed: {type(err).__name__}: {err}", "traceback": traceback.format_exc()}
    wall = time.perf_counter() - wall0
    foreign = (_busy_seconds() - busy0) - (time.process_time() - own0)
    return {**res, "seconds": round(wall, 1), "other_processes_cores": round(max(0.0, foreign) / wall, 2)}


def _cell(value: object) -> str:
    if isinstance(value, bool):
        return "yes" if value else "**no**"
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) < 1e4 else f"{value:,.0f}"
    return "" if value is None else str(value)


def markdown(results: dict) -> str:
    """One table per benchmark (its rows' keys as columns, in order of first appearance), its
    checks and its notes."""
    m = results["machine"]
    lines = [f"Machine: {m['cpu']}, {m['cpu_count']} cores, torch {m['torch']} (threads: {m['torch_threads']}); "
             f"{'quick' if results['quick'] else 'full'} run of {results['seconds']:.0f} s.", ""]
    for key, res in results["benchmarks"].items():
        skipped = f" (skipped: {res['skipped']})" if "skipped" in res else ""
        lines += [f"**{res.get('name', key)}** (`{key}`, {res['seconds']} s; other processes kept "
                  f"{res['other_processes_cores']} cores busy){skipped}", ""]
        rows = res.get("rows", [])
        cols = list(dict.fromkeys(c for row in rows for c in row))
        if rows:
            lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
            lines += ["| " + " | ".join(_cell(row.get(c)) for c in cols) + " |" for row in rows]
            lines.append("")
        checks = [f"{k} {_cell(v)}" for k, v in res.get("check", {}).items()]
        notes = ([f"check: {', '.join(checks)}"] if checks else []) + res.get("notes", [])
        lines += [f"- {note}" for note in notes] + ([""] if notes else [])
    return "\n".join(lines)


cli = CommandLine("python -m bench", __doc__.splitlines()[0])
main = cli.main


@cli.command(None, "run the benchmarks",
             option("--quick", action="store_true", help="every comparison at small sizes"),
             option("--json", type=Path, default=Path("bench/results/bench.json"),
                    help="where the results go (and the Markdown table, beside it as .md)"),
             option("--only", nargs="+", choices=sorted(BENCHMARKS), default=None, help="these benchmarks only"),
             option("--threads", type=at_least(1), default=None, help="torch threads; left out, torch's choice"))
def _bench(args: argparse.Namespace) -> dict:
    # before any benchmark runs: where the results go must take them
    writable_file(args.json)
    writable_file(args.json.with_suffix(".md"), "--json's .md")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    start = time.perf_counter()
    results: dict = {"quick": args.quick, "machine": machine(), "benchmarks": {}}
    results["machine"]["device"] = args.device  # the default device of the tensors the benchmarks make
    for key in args.only or BENCHMARKS:
        print(f"[bench] {key} ...", flush=True)
        results["benchmarks"][key] = run_one(key, args.quick)
        print(f"[bench] {key} done in {results['benchmarks'][key]['seconds']} s", flush=True)
    results["seconds"] = time.perf_counter() - start
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=1, default=str) + "\n")
    text = markdown(results)
    args.json.with_suffix(".md").write_text(text + "\n")
    print(text)
    return results


if __name__ == "__main__":
    main()
