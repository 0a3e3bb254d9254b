"""Run every benchmark side by side with its peer and write one JSON file and a Markdown table.

    python -m bench                      # full run -> bench/results/bench.json, bench/results/bench.md
    python -m bench --quick              # under 2 minutes on 2 cores
    python -m bench --only roofline compiled --json /tmp/b.json

Each figure is a median over repeated samples after a warm-up; each comparison is a ratio of
medians sampled alternately in the same run, because absolute times drift on a shared
machine. A benchmark whose peer is not installed (the ``bench`` extra:
``pip install -e ".[bench]"``) is recorded as skipped with the reason.
"""

from __future__ import annotations

import argparse
import importlib
import json
import time
import traceback
from pathlib import Path

import torch

from torchfield.allocator import reuse_freed_memory

BENCHMARKS = {
    "field_vs_neuralfields": "bench.peers.neuralfields_step",
    "cartpole_vs_gymnasium": "bench.peers.gym_cartpole",
    "walker_strides": "bench.peers.walker_strides",
    "roofline": "bench.roofline",
    "population": "bench.generation",
    "compiled": "bench.compiled",
    "allocator": "bench.allocator_effect",
}


def _cell(value) -> str:
    if isinstance(value, bool):
        return "yes" if value else "**no**"
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) < 1e4 else f"{value:,.0f}"
    return "" if value is None else str(value)


def markdown(results: dict) -> str:
    """One table per benchmark: its rows' keys as columns, in order of first appearance."""
    lines = [f"Machine: {results['machine'].get('cpu', '?')}, {results['machine'].get('torch_threads', '?')} torch "
             f"threads, torch {results['machine'].get('torch', '?')}; "
             f"{'quick' if results['quick'] else 'full'} run of {results['seconds']:.0f} s.", ""]
    for key, res in results["benchmarks"].items():
        lines.append(f"**{res.get('name', key)}**" + (f" (skipped: {res['skipped']})" if "skipped" in res else ""))
        lines.append("")
        rows = res.get("rows", [])
        if rows:
            cols: list[str] = []
            for row in rows:
                cols += [c for c in row if c not in cols]
            lines.append("| " + " | ".join(cols) + " |")
            lines.append("|" + "---|" * len(cols))
            for row in rows:
                lines.append("| " + " | ".join(_cell(row.get(c)) for c in cols) + " |")
            lines.append("")
        for note in res.get("notes", []):
            lines.append(f"- {note}")
        if res.get("notes"):
            lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer repeats and sizes (under 2 minutes)")
    parser.add_argument("--json", type=Path, default=Path("bench/results/bench.json"))
    parser.add_argument("--markdown", type=Path, default=None, help="default: the --json path with .md")
    parser.add_argument("--only", nargs="+", choices=sorted(BENCHMARKS), default=None)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    args = parser.parse_args(argv)
    reuse_freed_memory()  # keep freed tensor memory: batched steps run 1.5-3x faster (torchfield.allocator)
    from .machine import machine_info

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    start = time.perf_counter()
    results: dict = {"quick": args.quick, "machine": {**machine_info(), "torch_threads": torch.get_num_threads()},
                     "benchmarks": {}}
    for key in args.only or BENCHMARKS:
        t0 = time.perf_counter()
        print(f"[bench] {key} ...", flush=True)
        try:
            module = importlib.import_module(BENCHMARKS[key])
            res = module.run(quick=args.quick)
        except ModuleNotFoundError as err:
            res = {"name": key, "skipped": f"{err.name} is not installed (pip install -e '.[bench]')", "rows": []}
        except Exception as err:  # one failing benchmark must not lose the others' results
            res = {"name": key, "skipped": f"failed: {type(err).__name__}: {err}", "rows": [],
                   "traceback": traceback.format_exc()}
        res["seconds"] = round(time.perf_counter() - t0, 1)
        results["benchmarks"][key] = res
        print(f"[bench] {key} done in {res['seconds']} s", flush=True)
    results["seconds"] = time.perf_counter() - start
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=1, default=str) + "\n")
    md = markdown(results)
    (args.markdown or args.json.with_suffix(".md")).write_text(md + "\n")
    print(md)
    return results


if __name__ == "__main__":
    main()
