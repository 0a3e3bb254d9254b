#!/usr/bin/env python
"""Time one ``NeuralField.step`` against an elementwise add over the same state.

For each field shape, kernel radius and batch size the script times one step of a
float32 Heaviside field with a :class:`~torchfield.kernels.WizardHat` kernel, for the
integrators ``"euler"`` and ``"rk4"`` and the lateral paths ``"direct"``, ``"fft"`` and
``"matrix"``, and records what ``conv="auto"`` picks at that batch size (the cost model
``torchfield.convolution.COST``).
Every step time is also given in *add passes*: multiples of one out-of-place
``torch.add(a, b)`` over two tensors of the state's size, timed in the same run. The
target is an RK4 step of at most 20 add passes at batch 4096.

Steps run inside ``torch.no_grad()`` and ``torchfield.no_validation()``; a few configs are
timed once more with validation on to report its overhead. A crossover sweep (1D n=1024,
2D 64x64, several radii) locates the stencil size from which the FFT beats the direct
convolution at batch 256 and 4096.

Timing: warm-up calls, then the number of inner iterations is chosen so one measurement
takes about ``--target`` seconds (0.1 s); the reported time is the median over
``--repeats`` measurements of ``time.perf_counter``. Configs whose state exceeds 64 Mi
floats, or whose step is estimated (linearly in the batch, from the previous batch size)
to take more than 2 s, are recorded as skipped with the reason.

Usage::

    python bench/field_step.py                 # full sweep -> bench/results/field_step.json
    python bench/field_step.py --quick --out /tmp/smoke.json
    python bench/field_step.py --profile       # also profile RK4 steps at batch 4096
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
from machine import CpuMeter, machine_info  # bench/ is on the path when run as a script

from torchfield import Heaviside, NeuralField, WizardHat, no_validation
from torchfield.convolution import COST, MATRIX_MAX_CELLS, Lateral

DT = 0.025
MAX_FLOATS = 64 * 2**20  # state elements (B * cells) above which a config is skipped
MAX_STEP_S = 2.0  # estimated single-step time above which a config is skipped
METHODS = ("euler", "rk4")
CONVS = ("direct", "fft", "matrix")
PASS_TARGET = 20.0  # rk4 at batch 4096 should cost at most this many add passes


# --------------------------------------------------------------------------------------
# sweeps
# --------------------------------------------------------------------------------------
def main_cases(quick: bool) -> list[dict]:
    """(shape, radius) of the main sweep; radius = min(n - 1, 16), plus one wide kernel per dim."""
    if quick:
        shapes = [((21,), None), ((256,), None), ((1024,), 128), ((17, 17), None), ((64, 64), 16)]
    else:
        shapes = [
            ((21,), None), ((256,), None), ((4096,), None), ((4096,), 256),
            ((17, 17), 8), ((128, 128), None), ((128, 128), 40),
        ]
    cases = []
    for shape, radius in shapes:
        r = min(max(shape) - 1, 16) if radius is None else radius
        cases.append({"suite": "main", "shape": shape, "radius": r})
    return cases


def crossover_cases(quick: bool) -> list[dict]:
    """Extra radii to locate the FFT/direct crossover in stencil size (Euler steps: one convolution each)."""
    if quick:
        one_d, two_d = [2, 8, 32], [1, 2, 6]
    else:
        one_d, two_d = [1, 2, 4, 8, 16, 24, 32, 64, 128], [1, 2, 3, 4, 5, 6, 8, 12, 16]
    cases = [{"suite": "crossover", "shape": (1024,), "radius": r} for r in one_d]
    cases += [{"suite": "crossover", "shape": (64, 64), "radius": r} for r in two_d]
    for case in cases:
        case["methods"] = ("euler",)
    return cases


def stencil_size(ndim: int, radius: int) -> int:
    return (2 * radius + 1) ** ndim


def make_field(shape: tuple[int, ...], radius: int, conv: str) -> NeuralField:
    kernel = WizardHat(k=2.0, delta=3.0, h0=0.2, radius=radius)
    spec = shape[0] if len(shape) == 1 else shape
    return NeuralField(spec, kernel, rest=-0.5, activation=Heaviside(), conv=conv).float()


def auto_choice(shape: tuple[int, ...], radius: int, batch: int) -> str:
    field = make_field(shape, radius, "auto")
    with torch.no_grad():
        weight = field.kernel.weight(field.ndim, field.spacing, field.radius)
    return Lateral(weight, field.shape, field.boundary, "auto").choose(batch)


# --------------------------------------------------------------------------------------
# timing
# --------------------------------------------------------------------------------------
METER = CpuMeter()
MAX_FOREIGN_CORES = 0.3  # a sample during which others used more CPU than this is retried
SETTLE_S = 0.5  # pause before retrying a contended sample


def measure(fn: Callable[[], object], *, repeats: int, target: float) -> dict:
    """Median seconds per call of ``fn`` over ``repeats`` uncontended measurements of ~``target`` s."""
    fn()  # warm-up: first call allocates, picks kernels, plans FFTs
    t0 = time.perf_counter()
    fn()
    per_call = time.perf_counter() - t0
    if per_call < target / 2:
        # calibrate: double the loop until it takes >= target / 4 (the best of a few tries, against noise)
        for _ in range(3):
            inner = 1
            while True:
                t0 = time.perf_counter()
                for _ in range(inner):
                    fn()
                elapsed = time.perf_counter() - t0
                if elapsed >= target / 4 or inner >= 1 << 16:
                    break
                inner *= 2
            per_call = min(per_call, elapsed / inner)
    inner = max(1, min(1 << 17, round(target / max(per_call, 1e-9))))
    max_attempts = 4 * repeats
    if per_call > 0.5:  # slow steps: a few repeats (and retries) are plenty
        repeats = min(repeats, 3)
        max_attempts = 2 * repeats
    samples, contended, attempts = [], [], 0
    gc_was = gc.isenabled()
    gc.disable()
    try:
        while len(samples) < repeats and attempts < max_attempts:
            attempts += 1
            mark = METER.start()
            t0 = time.perf_counter()
            for _ in range(inner):
                fn()
            seconds = (time.perf_counter() - t0) / inner
            if METER.foreign_cores(mark) > MAX_FOREIGN_CORES:
                contended.append(seconds)
                time.sleep(SETTLE_S)
            else:
                samples.append(seconds)
    finally:
        if gc_was:
            gc.enable()
    clean = len(samples) >= max(1, (repeats + 1) // 2)
    used = samples if clean else samples + contended
    return {"median_s": statistics.median(used), "inner": inner, "samples_s": used,
            "contended_samples": len(contended), "clean": clean}


def make_inputs(field: NeuralField, batch: int, stimulus: str, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    u = -0.5 + 0.6 * torch.randn((batch,) + field.shape, generator=g)  # part of the field fires
    s = 0.1 * torch.randn((batch,) + field.shape, generator=g) if stimulus == "full" else None
    return u, s


def time_add(shape: tuple[int, ...], batch: int, args) -> dict:
    g = torch.Generator().manual_seed(1)
    a = torch.randn((batch,) + shape, generator=g)
    b = torch.randn((batch,) + shape, generator=g)
    with torch.no_grad():
        result = measure(lambda: torch.add(a, b), repeats=args.repeats, target=args.target)
    return result


def time_step(field: NeuralField, batch: int, method: str, args, *, validate: bool = False) -> dict:
    u, s = make_inputs(field, batch, args.stimulus)

    def step() -> torch.Tensor:
        return field.step(u, s, dt=DT, method=method)

    with torch.no_grad():
        if validate:
            return measure(step, repeats=args.repeats, target=args.target)
        with no_validation():
            return measure(step, repeats=args.repeats, target=args.target)


# --------------------------------------------------------------------------------------
# sweep driver
# --------------------------------------------------------------------------------------
def run_case(case: dict, batches: list[int], args, add_cache: dict, log) -> list[dict]:
    shape, radius = case["shape"], case["radius"]
    ndim = len(shape)
    cells = math.prod(shape)
    records = []
    for conv in CONVS:
        field = make_field(shape, radius, conv)
        for method in case.get("methods", METHODS):
            prev: tuple[int, float] | None = None  # (batch, seconds) of the last measured batch
            for batch in batches:
                rec = {
                    "suite": case["suite"], "ndim": ndim, "shape": list(shape), "radius": radius,
                    "stencil": stencil_size(ndim, radius), "batch": batch, "method": method, "conv": conv,
                    "auto_choice": auto_choice(shape, radius, batch),
                    "step_us": None, "add_us": None, "add_passes": None,
                    "skipped": False, "reason": None,
                }
                floats = batch * cells
                estimate = None if prev is None else prev[1] * batch / prev[0]
                if conv == "matrix" and cells > MATRIX_MAX_CELLS:
                    rec.update(skipped=True, reason=f"{cells} cells: dense matrix over {MATRIX_MAX_CELLS} cells")
                elif floats > MAX_FLOATS:
                    rec.update(skipped=True, reason=f"state of {floats:,} floats exceeds {MAX_FLOATS:,}")
                elif estimate is not None and estimate > MAX_STEP_S:
                    rec.update(skipped=True, reason=f"estimated step {estimate:.2f} s > {MAX_STEP_S:g} s "
                               f"(linear in batch from batch {prev[0]})")
                if rec["skipped"]:
                    log(f"  skip {fmt_shape(shape)} r={radius} B={batch} {method}/{conv}: {rec['reason']}")
                    records.append(rec)
                    continue
                key = (shape, batch)
                if key not in add_cache:
                    add_cache[key] = time_add(shape, batch, args)
                add = add_cache[key]
                add_s = add["median_s"]
                t_case = time.perf_counter()
                result = time_step(field, batch, method, args)
                step_s = result["median_s"]
                prev = (batch, step_s)
                rec.update(step_us=step_s * 1e6, add_us=add_s * 1e6, add_passes=step_s / add_s,
                           inner=result["inner"], samples_us=[x * 1e6 for x in result["samples_s"]],
                           contended_samples=result["contended_samples"] + add["contended_samples"],
                           clean=result["clean"] and add["clean"], wall_s=time.perf_counter() - t_case)
                log(f"  {fmt_shape(shape):>9} r={radius:<3} B={batch:<5} {method:<5} {conv:<6} "
                    f"step {step_s * 1e6:12.1f} us  add {add_s * 1e6:10.1f} us  = {step_s / add_s:8.1f} passes"
                    + ("" if rec["clean"] else "  (contended)"))
                records.append(rec)
    return records


def run_validation_overhead(args, log) -> list[dict]:
    """Time a few configs with validation on vs off."""
    configs = [((4096,), 16, "direct", 1), ((1024,), 16, "fft", 256), ((64, 64), 8, "fft", 256)]
    if not args.quick:
        configs.append(((1024,), 16, "fft", 4096))
    out = []
    for shape, radius, conv, batch in configs:
        field = make_field(shape, radius, conv)
        off = time_step(field, batch, "rk4", args)["median_s"]
        on = time_step(field, batch, "rk4", args, validate=True)["median_s"]
        rec = {"shape": list(shape), "radius": radius, "conv": conv, "batch": batch, "method": "rk4",
               "stimulus": args.stimulus, "step_us_no_validation": off * 1e6, "step_us_validation": on * 1e6,
               "overhead_us": (on - off) * 1e6, "overhead_pct": 100.0 * (on - off) / off}
        log(f"  validation {fmt_shape(shape)} r={radius} B={batch} rk4/{conv}: off {off * 1e6:.1f} us, "
            f"on {on * 1e6:.1f} us ({rec['overhead_pct']:+.1f}%)")
        out.append(rec)
    return out


def run_profiles(args, log) -> list[dict]:
    """torch.profiler op breakdown of RK4 steps at batch 4096."""
    from torch.profiler import ProfilerActivity, profile

    configs = [((4096,), 16, "direct"), ((4096,), 16, "fft"), ((64, 64), 8, "fft")]
    batch = 4096 if not args.quick else 256
    out = []
    for shape, radius, conv in configs:
        if batch * math.prod(shape) > MAX_FLOATS:
            continue
        field = make_field(shape, radius, conv)
        u, s = make_inputs(field, batch, args.stimulus)
        with torch.no_grad(), no_validation():
            t0 = time.perf_counter()
            field.step(u, s, dt=DT, method="rk4")
            n = 1 if time.perf_counter() - t0 > 0.5 else 3
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                for _ in range(n):
                    field.step(u, s, dt=DT, method="rk4")
        events = prof.key_averages()
        total = sum(e.self_cpu_time_total for e in events)
        ops = sorted(events, key=lambda e: e.self_cpu_time_total, reverse=True)
        rows = [
            {"op": e.key, "calls_per_step": e.count / n, "self_us_per_step": e.self_cpu_time_total / n,
             "self_pct": 100.0 * e.self_cpu_time_total / total if total else 0.0}
            for e in ops if e.self_cpu_time_total > 0
        ][:15]
        rec = {"shape": list(shape), "radius": radius, "conv": conv, "batch": batch, "method": "rk4",
               "self_us_per_step_total": total / n, "top_ops": rows}
        log(f"\nprofile rk4 {fmt_shape(shape)} r={radius} B={batch} conv={conv} "
            f"(self CPU per step {total / n:.0f} us)")
        for row in rows[:10]:
            log(f"  {row['op']:<32} {row['calls_per_step']:5.1f} calls  {row['self_us_per_step']:11.1f} us  "
                f"{row['self_pct']:5.1f}%")
        out.append(rec)
    return out


# --------------------------------------------------------------------------------------
# analysis and reporting
# --------------------------------------------------------------------------------------
def fmt_shape(shape) -> str:
    return "x".join(map(str, shape))


def crossovers(records: list[dict]) -> list[dict]:
    """Per (ndim, shape, batch, method): the smallest stencil from which the FFT wins at every larger one."""
    groups: dict[tuple, dict[int, dict[str, float]]] = {}
    for rec in records:
        if rec["skipped"]:
            continue
        key = (rec["ndim"], tuple(rec["shape"]), rec["batch"], rec["method"])
        groups.setdefault(key, {}).setdefault(rec["stencil"], {})[rec["conv"]] = rec["step_us"]
    out = []
    for (ndim, shape, batch, method), by_stencil in sorted(groups.items()):
        pairs = sorted((st, t["direct"], t["fft"]) for st, t in by_stencil.items() if "direct" in t and "fft" in t)
        if len(pairs) < 2:
            continue
        fft_from = None
        for i, (st, _, _) in enumerate(pairs):
            if all(f < d for _, d, f in pairs[i:]):
                fft_from = st
                break
        last_direct = max((st for st, d, f in pairs if d <= f and (fft_from is None or st < fft_from)), default=None)
        out.append({
            "ndim": ndim, "shape": list(shape), "batch": batch, "method": method,
            "stencils": [p[0] for p in pairs], "fft_over_direct": [round(f / d, 3) for _, d, f in pairs],
            "fft_wins_from_stencil": fft_from, "direct_wins_up_to_stencil": last_direct,
        })
    return out


def print_table(records: list[dict], log) -> None:
    rows: dict[tuple, dict] = {}
    for rec in records:
        key = (rec["suite"], rec["ndim"], tuple(rec["shape"]), rec["radius"], rec["batch"], rec["method"])
        row = rows.setdefault(key, {"auto": rec["auto_choice"], "stencil": rec["stencil"]})
        row[rec["conv"]] = rec
    header = (f"{'suite':<9} {'shape':>9} {'r':>4} {'batch':>5} {'method':<5} "
              + "".join(f"{c + ' us':>12}" for c in CONVS) + f" {'add us':>9} "
              + "".join(f"{c[:3] + ' pass':>9}" for c in CONVS) + f"  {'auto':<6} {'best':<6} auto/best")
    log("\n" + header)
    log("-" * len(header))
    for (suite, _, shape, radius, batch, method), row in rows.items():
        measured = {c: row[c] for c in CONVS if c in row and not row[c]["skipped"]}
        times = {c: r["step_us"] for c, r in measured.items()}
        add = next((r["add_us"] for r in measured.values()), None)
        best = min(times, key=times.get) if times else "-"
        ratio = times[row["auto"]] / times[best] if row["auto"] in times else float("nan")
        cells_t = "".join(f"{times[c]:12.1f}" if c in times else f"{'skip':>12}" for c in CONVS)
        cells_p = "".join(f"{measured[c]['add_passes']:9.1f}" if c in measured else f"{'-':>9}" for c in CONVS)
        log(f"{suite:<9} {fmt_shape(shape):>9} {radius:>4} {batch:>5} {method:<5} {cells_t} "
            f"{'-' if add is None else format(add, '9.1f'):>9} {cells_p}  {row['auto']:<6} {best:<6} {ratio:6.2f}")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description="Time one NeuralField.step (euler/rk4, direct/fft convolution) against an elementwise add "
                    "over the same state, and locate the FFT/direct crossover.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--out", type=Path, default=Path("bench/results/field_step.json"), help="JSON output file")
    p.add_argument("--quick", action="store_true", help="small sweep for smoke runs (batches 1, 256)")
    p.add_argument("--repeats", type=int, default=5, help="measurements per config (median reported)")
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: leave as is)")
    p.add_argument("--target", type=float, default=0.1, help="seconds per measurement (sets inner iterations)")
    p.add_argument("--batches", type=int, nargs="+", default=None, help="batch sizes (default 1 256 4096)")
    p.add_argument("--stimulus", choices=("full", "none"), default="full",
                   help="pass a (B, *shape) stimulus to each step, or none")
    p.add_argument("--no-crossover", action="store_true", help="skip the extra-radii crossover sweep")
    p.add_argument("--profile", action="store_true", help="torch.profiler breakdown of rk4 steps at batch 4096")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error("--repeats must be >= 1")
    if args.threads is not None and args.threads < 1:
        p.error("--threads must be >= 1")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    torch.set_default_dtype(torch.float32)
    batches = args.batches or ([1, 256] if args.quick else [1, 256, 4096])
    log = lambda msg="": print(msg, flush=True)  # noqa: E731
    info = machine_info()
    log(f"torch {info['torch']}, {info['threads']} threads, {info['cpu_count']} CPUs ({info['cpu']}), "
        f"stimulus={args.stimulus}")
    start = time.perf_counter()

    cases = main_cases(args.quick) + ([] if args.no_crossover else crossover_cases(args.quick))
    add_cache: dict = {}
    records: list[dict] = []
    for case in cases:
        log(f"[{case['suite']}] {fmt_shape(case['shape'])} radius {case['radius']}")
        records += run_case(case, batches, args, add_cache, log)
    log("\n[validation overhead]")
    validation = run_validation_overhead(args, log)
    profiles = run_profiles(args, log) if args.profile else []
    elapsed = time.perf_counter() - start

    print_table(records, log)
    cross = crossovers(records)
    log("\nFFT/direct crossover (smallest stencil from which fft wins at every larger measured stencil):")
    for c in cross:
        if len(c["stencils"]) < 3:
            continue
        log(f"  {c['ndim']}D {fmt_shape(c['shape']):>7} B={c['batch']:<5} {c['method']:<5} "
            f"fft wins from {c['fft_wins_from_stencil']} (direct up to {c['direct_wins_up_to_stencil']}); "
            "fft/direct = "
            + ", ".join(f"{s}:{r}" for s, r in zip(c["stencils"], c["fft_over_direct"], strict=True)))
    over = [r for r in records if not r["skipped"] and r["method"] == "rk4" and r["batch"] == 4096
            and r["add_passes"] > PASS_TARGET]
    log(f"\nrk4 at batch 4096 above {PASS_TARGET:g} add passes: {len(over)} config(s)")
    measured = [r for r in records if not r["skipped"]]
    log(f"contended samples discarded: {sum(r['contended_samples'] for r in measured)}; "
        f"records without enough clean samples: {sum(not r['clean'] for r in measured)}")
    log(f"total time {elapsed:.1f} s")

    result = {
        "benchmark": "field_step", "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "command": " ".join([Path(sys.executable).name] + sys.argv),
        "machine": info,
        "settings": {"dtype": "float32", "dt": DT, "activation": "Heaviside", "kernel": "WizardHat(2, 3, 0.2)",
                     "rest": -0.5, "boundary": "zero", "stimulus": args.stimulus, "batches": batches,
                     "repeats": args.repeats, "target_s": args.target, "quick": args.quick,
                     "max_floats": MAX_FLOATS, "max_step_s": MAX_STEP_S, "auto_cost_model": COST,
                     "pass_target_rk4_batch4096": PASS_TARGET, "no_grad": True, "no_validation": True},
        "elapsed_s": elapsed,
        "contention": {"max_foreign_cores": MAX_FOREIGN_CORES, "settle_s": SETTLE_S,
                       "note": "samples during which other processes used more CPU are discarded and retried"},
        "records": records,
        "crossover": cross,
        "validation_overhead": validation,
        "profiles": profiles,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    log(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
