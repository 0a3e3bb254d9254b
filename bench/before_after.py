"""The closed-loop jobs against an older checkout of the library (default ``../base``), side by side.

Each workload of :mod:`bench.workloads` runs in a fresh process, alternately in the older tree
and in this one (older, new, new, older, ...), and the best of the repeats is compared. The
figures both trees compute (efforts, gradients, basin fractions, best F1) must agree before a
ratio is reported. Where this tree can also compile the walker's step (``compiled=True``), that
variant is timed too.

    git worktree add ../base <baseline commit>
    python -m bench --only before_after
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve()
ROOT = HERE.parents[1]
BASE = Path(os.environ.get("TORCHFIELD_BASE", ROOT.parent / "base"))
AGREE_RTOL = 1e-9

# (case, workload arguments, target ratio, figures that must agree)
CASES = [
    ("SMNF step, no autograd, batch 1", ["smnf", "--batch", "1", "--t-end", "1"], 10.0, ["effort"]),
    # the 100 s walk `evaluate` runs; its target is at most 1.0 s, about 27x the older tree here
    ("SMNF 100 s walk, no autograd, batch 1", ["smnf", "--batch", "1", "--t-end", "100", "--repeats", "1"], 27.0,
     ["effort"]),
    ("SMNF step, no autograd, batch 400", ["smnf", "--batch", "400", "--t-end", "0.3"], 4.0, ["effort"]),
    ("SMNF step, autograd forward, batch 1", ["smnf", "--mode", "grad", "--batch", "1", "--t-end", "0.5"], 10.0,
     ["effort"]),
    ("SMNF step, autograd forward, batch 400", ["smnf", "--mode", "grad", "--batch", "400", "--t-end", "0.2"], 10.0,
     ["effort"]),
]
FULL_CASES = [
    ("walker basin, SMNF, 400 starts, 100 s", ["basin", "--grid", "20", "--t-end", "100"], 10.0, ["fraction"]),
    ("walker tune, CMA-ES 1 x 8, 20 s walks", ["tune", "--generations", "1", "--population", "8", "--t-end", "20",
                                               "--t-check", "10"], 10.0, ["hand_effort"]),
    ("cart-pole evolve, HAEA 150 x 32, 21 starts", ["evolve", "--generations", "150", "--population", "32"], 3.0,
     ["best_f1"]),
]
QUICK_CASES = [
    ("walker basin, SMNF, 100 starts, 5 s", ["basin", "--grid", "10", "--t-end", "5"], 10.0, ["fraction"]),
    ("walker tune, CMA-ES 1 x 4, 3 s walks", ["tune", "--generations", "1", "--population", "4", "--t-end", "3",
                                              "--t-check", "2"], 10.0, ["hand_effort"]),
    ("cart-pole evolve, HAEA 3 x 16, 21 starts", ["evolve", "--generations", "3", "--population", "16"], 3.0,
     ["best_f1"]),
]


def _run(tree: Path, args: list[str], threads: int) -> dict:
    proc = subprocess.run([sys.executable, str(HERE.with_name("workloads.py")), *args, "--threads", str(threads)],
                          cwd=tree, capture_output=True, text=True, timeout=3600,
                          env={**os.environ, "PYTHONPATH": str(tree)})
    if proc.returncode != 0:
        raise RuntimeError(f"workload {' '.join(args)} failed in {tree}: {proc.stderr.strip()[-500:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _agree(a: dict, b: dict, keys: list[str]) -> bool:
    return all(math.isclose(a[k], b[k], rel_tol=AGREE_RTOL, abs_tol=1e-12) for k in keys)


def compare(case: str, args: list[str], target: float, keys: list[str], *, repeats: int, threads: int) -> list[dict]:
    """Rows for one workload: this tree eager (and compiled, for walker workloads) against the old tree."""
    variants = {"base": (BASE, []), "eager": (ROOT, [])}
    if args[0] in ("smnf", "basin"):
        variants["compiled"] = (ROOT, ["--compiled"])
    if args[0] == "evolve":  # this tree compiles long evolutions by default: time both choices
        variants = {"base": (BASE, []), "eager": (ROOT, ["--compile", "off"]), "compiled": (ROOT, ["--compile", "on"])}
    results: dict[str, list[dict]] = {name: [] for name in variants}
    for r in range(repeats):
        order = list(variants) if r % 2 == 0 else list(reversed(variants))
        for name in order:
            tree, extra = variants[name]
            results[name].append(_run(tree, [*args, *extra], threads))
    key = "ms_per_step" if args[0] == "smnf" else "seconds"
    best = {name: min(runs, key=lambda x: x[key]) for name, runs in results.items()}
    rows = []
    for name in variants:
        if name == "base":
            continue
        ratio = best["base"][key] / best[name][key]
        row = {"case": f"{case} ({name})", f"before_{key}": best["base"][key], f"now_{key}": best[name][key],
               "speedup": ratio, "agree": _agree(best["base"], best[name], keys), "target": f">= {target:g}x",
               "met": ratio >= target and _agree(best["base"], best[name], keys)}
        for k in keys:  # the figures themselves, so a disagreement shows its size
            row[f"before_{k}"], row[f"now_{k}"] = best["base"][k], best[name][k]
        if "grad_l1" in best[name]:  # the older tree's event-time gradient was O(dt) off: compare within this one
            row["grad_agrees_with_eager"] = math.isclose(best[name]["grad_l1"], best["eager"]["grad_l1"], rel_tol=1e-9)
        if "backward_ms_per_step" in best[name]:
            row["before_backward_ms"] = best["base"]["backward_ms_per_step"]
            row["now_backward_ms"] = best[name]["backward_ms_per_step"]
            row["backward_speedup"] = row["before_backward_ms"] / row["now_backward_ms"]
        rows.append(row)
    return rows


def run(quick: bool = False, threads: int = 0) -> dict:
    """Every case in fresh processes, each with ``threads`` torch threads (default: this process's)."""
    import torch

    threads = threads or torch.get_num_threads()
    if not (BASE / "train").is_dir():
        return {"name": "closed-loop jobs against the older tree", "skipped":
                f"no older tree at {BASE}: check the baseline commit out there (`git worktree add ../base "
                f"<commit>`) or set TORCHFIELD_BASE"}
    cases = [c for c in CASES if not quick or "batch 400" not in c[0]] + (QUICK_CASES if quick else FULL_CASES)
    rows = []
    for case, args, target, keys in cases:
        rows += compare(case, args, target, keys, repeats=1 if quick else 2, threads=threads)
    return {"name": "closed-loop jobs against the older tree", "rows": rows,
            "notes": [f"older tree: {BASE}; each run in a fresh process, torch threads "
                      f"{threads}; best of the repeats; "
                      "'compiled' builds the walkers with compiled=True (first-walk compile time included "
                      "in basin, excluded from the per-step rows)"]}
