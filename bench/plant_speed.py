#!/usr/bin/env python
"""Time the batched plants: walker strides against scipy, and the closed-loop cart-pole.

**Walker.** ``SimplestWalker(gamma=0.009)`` (passive, float64). A batch of ``--walker-batch``
(1024) Poincare points ``v* + 1e-3 randn`` (seeded) around Garcia's stable fixed point is
mapped through one stride, ``walker.stride(v, dt=DT)``, for each RK4 step ``DT`` in ``--dt``
(default 0.2 0.1 0.05 0.02 0.01). The walker locates each heel strike inside its RK4 step by
a cubic-Hermite starting guess (``hermite_root``) refined by safeguarded Newton on the RK4 map
(``newton_root``), both in ``plants/events.py``.

The reference is a Python loop over the first ``--scipy-states`` (32) of the same points, each
integrated by ``scipy.integrate.solve_ivp`` to a terminal heel-strike event, then the
heel-strike map, in six configurations: DOP853 and RK45 (solve_ivp's default method) each at
rtol 1e-6, 1e-8 and 1e-10, with atol = rtol * 1e-2. The event is ``phi - 2 theta`` rising,
counted only with the swing foot ahead: it returns ``+1`` while ``theta >= 0``, so the start
(which lies on the surface, with ``g`` rising) and the mid-stance scuff cannot trigger it. The
scheme is verified on a few states against a dense scan of the solution.

Accuracy: the fixed-point error ``|P(v*) - v*|_inf`` of each torch dt and each scipy
configuration, at the fixed point ``v*`` of the continuous map, found here by Newton on the
scipy map at rtol 1e-12 (Garcia's 8-digit values are only good to ~2e-8); also the max abs
difference per sample from an rtol-1e-12 DOP853 reference on the scipy subset, and between the
batched torch results and the DOP853 rtol-1e-10 loop.

Target: torch strides/s over scipy strides/s >= 100 at a fixed-point error below 1e-6, judged
under three comparisons, each ratio from torch timed interleaved with that scipy loop (so both
see the same machine load): (a) the headline DOP853 rtol 1e-10 loop; (b) RK45 rtol 1e-10; (c)
accuracy-matched: the fastest scipy configuration (by its standalone timing) whose fixed-point
error is no worse than that torch dt's (if none is that accurate, the most accurate one, which
makes the ratio a lower bound). The headline runs with ``torch.set_num_threads(1)``
(``--threads``; with two threads a co-tenant on the other core was seen to stall steps
~100-fold on a shared 2-core machine); with ``--threads N > 1`` each config is also timed at
one thread. A batch sweep (1 to 16384, one thread) shows how strides/s grows with the batch.
The walker is built under a float64 default dtype: built under float32 and ``.double()``-ed,
its ``gamma`` is the float32 0.009, which alone moves the fixed point by ~2e-9 (recorded).

**Cart-pole.** ``CartPole()`` (float32) driven by a ``LayeredController``: a 21-cell field
(recurrent ``WizardHat(0.3, 2, 0.1)``, tau 0.1, rest -0.5), input connection
``WizardHat(2, 2, 0.1)``, ``VectorCoder(21, -1, 1, weights=[0, 1, 0, 0.5])`` coding
``theta + 0.5 omega``, action connection ``WizardHat(1, 2, 0)``, ``ArgmaxDecoder`` over
``[-10, 10]`` N, control period 0.025 s. One step = ``controller.act`` + ``plant.step(dt=0.025,
rk4)``; the plant step and the controller step are also timed alone, at batches 1, 256, 4096,
inside ``torch.no_grad()`` and ``torchfield.no_validation()``.

Timing: a warm-up call, then inner iterations chosen so one measurement takes ~``--target``
s; the median of ``--repeats`` measurements (``time.perf_counter``). The machine may be
shared: measurements start once other processes keep at most 0.3 cores busy (bounded waits),
and samples during which they used more are set aside and retried. If the walker misses the
100x target under any comparison (or with ``--profile``), one stride per extreme ``dt`` is
profiled: cProfile, plus a split of its time into bulk RK4 steps, the Hermite guess, the
Newton refinement (with its trial RK4 steps), strike re-steps and the rest.

Usage::

    python bench/plant_speed.py                      # -> bench/results/plant_speed.json
    python bench/plant_speed.py --quick --out /tmp/plants.json
    python bench/plant_speed.py --dt 0.05 0.02 --profile
"""
from __future__ import annotations

import argparse
import cProfile
import gc
import json
import math
import pstats
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np  # noqa: E402
import scipy  # noqa: E402
import torch  # noqa: E402

try:
    from bench.machine import CpuMeter, machine_info  # noqa: E402
except ImportError:
    from machine import CpuMeter, machine_info  # noqa: E402  # run as a script

from scipy.integrate import solve_ivp  # noqa: E402

from plants import CartPole, SimplestWalker  # noqa: E402
from torchfield import (  # noqa: E402
    ArgmaxDecoder,
    Connection,
    LayeredController,
    NeuralField,
    VectorCoder,
    WizardHat,
    no_validation,
)

GAMMA = 0.009
GARCIA_V_STAR = (0.20031090, -0.19983247)  # Garcia et al. 1998, gamma = 0.009 (8 digits)
RTOL, ATOL = 1e-10, 1e-12  # the headline scipy tolerances (event check, torch-vs-scipy differences)
RTOL_STAR, ATOL_STAR = 1e-12, 1e-14  # for the fixed point of the continuous map
SCIPY_METHODS = ("DOP853", "RK45")
SCIPY_RTOLS = (1e-6, 1e-8, 1e-10)
ATOL_PER_RTOL = 1e-2  # atol = rtol * 1e-2
HEADLINE_METHOD = "DOP853"


def config_name(method: str, rtol: float) -> str:
    return f"{method} rtol={rtol:g}"


HEADLINE_CONFIG = config_name(HEADLINE_METHOD, RTOL)  # (a)
DEFAULT_METHOD_CONFIG = config_name("RK45", RTOL)  # (b) solve_ivp's default method
COMPARISONS = {
    "a_dop853_rtol1e-10": "scipy DOP853 rtol 1e-10 loop (headline), timed interleaved with torch",
    "b_rk45_rtol1e-10": "scipy RK45 (solve_ivp's default method) rtol 1e-10 loop, timed interleaved with torch",
    "c_accuracy_matched": "accuracy-matched: the fastest scipy config (standalone timing) whose fixed-point error "
                          "is <= that torch dt's, timed interleaved with torch. The rtol grid is coarse (1e-6, 1e-8, "
                          "1e-10), so the matched config is often more accurate, hence slower, than an exact match "
                          "would be: the ratio then overstates torch's lead (it is an upper bound); where no config "
                          "is as accurate as torch, it is taken against the most accurate one (a lower bound)",
}
RATIO_TARGET = 100.0
FP_ERROR_TARGET = 1e-6
CONTROL_DT = 0.025


# --------------------------------------------------------------------------------------
# timing (contention-aware, as in bench/field_step.py)
# --------------------------------------------------------------------------------------
METER = CpuMeter()
MAX_FOREIGN_CORES = 0.3
SETTLE_S = 0.5
MAX_WAIT_S = 8.0  # longest wait for a quiet machine before one measurement
TOTAL_WAIT_S = 60.0  # waiting budget for the whole run; past it, measurements go ahead regardless
WAITED = {"s": 0.0, "waits": 0}


def wait_quiet(window: float = 0.25) -> float:
    """Sleep until other processes keep at most ``MAX_FOREIGN_CORES`` busy (bounded waits).

    With two OpenMP threads, a co-tenant holding one core was seen to stall steps ~100-fold,
    so measurements start only once the machine is quiet. Returns the last foreign load seen.
    """
    deadline = time.perf_counter() + min(MAX_WAIT_S, max(0.0, TOTAL_WAIT_S - WAITED["s"]))
    t0 = time.perf_counter()
    while True:
        mark = METER.start()
        time.sleep(window)
        foreign = METER.foreign_cores(mark)
        if foreign <= MAX_FOREIGN_CORES or time.perf_counter() >= deadline:
            break
    waited = time.perf_counter() - t0
    if waited > 2 * window:
        WAITED["s"] += waited
        WAITED["waits"] += 1
    return foreign


def _calibrate(fn: Callable[[], object], target: float) -> int:
    """Inner iterations so that one measurement of ``fn`` takes about ``target`` seconds."""
    fn()  # warm-up
    wait_quiet()
    t0 = time.perf_counter()
    fn()
    per_call = time.perf_counter() - t0
    if per_call < target / 2:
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
    return max(1, min(1 << 17, round(target / max(per_call, 1e-9))))


def _sample(fn: Callable[[], object], inner: int) -> tuple[float, float]:
    """Seconds per call over ``inner`` calls, and the cores other processes kept busy meanwhile."""
    mark = METER.start()
    t0 = time.perf_counter()
    for _ in range(inner):
        fn()
    seconds = (time.perf_counter() - t0) / inner
    return seconds, METER.foreign_cores(mark)


def _summary(samples: list[float], contended: list[float], inner: int, repeats: int) -> dict:
    clean = len(samples) >= max(1, (repeats + 1) // 2)
    used = samples if clean else samples + contended
    return {"median_s": statistics.median(used), "min_s": min(used), "inner": inner, "samples_s": used,
            "contended_samples": len(contended), "clean": clean}


def measure(fn: Callable[[], object], *, repeats: int, target: float) -> dict:
    """Median seconds per call of ``fn`` over ``repeats`` measurements of ~``target`` s.

    A measurement during which other processes kept more than ``MAX_FOREIGN_CORES`` busy is
    set aside and retried, at most ``repeats`` times in all; if too few clean ones remain the
    contended ones are used too and the record says ``clean: false``.
    """
    inner = _calibrate(fn, target)
    samples, contended = [], []
    gc_was = gc.isenabled()
    gc.disable()
    try:
        while len(samples) < repeats and len(contended) <= repeats:
            seconds, foreign = _sample(fn, inner)
            if foreign > MAX_FOREIGN_CORES:
                contended.append(seconds)
                time.sleep(SETTLE_S)
                wait_quiet()
            else:
                samples.append(seconds)
    finally:
        if gc_was:
            gc.enable()
    return _summary(samples, contended, inner, repeats)


def measure_pair(fn_a: Callable[[], object], fn_b: Callable[[], object], *, repeats: int, target: float) -> dict:
    """Interleaved measurements of two functions, so their ratio sees the same machine load.

    Returns ``{"a": ..., "b": ..., "ratio_b_over_a": median over rounds of t_b / t_a, "ratios": [...]}``
    (``t`` seconds per call); the order alternates from round to round.
    """
    inner_a, inner_b = _calibrate(fn_a, target), _calibrate(fn_b, target)
    res = {"a": ([], []), "b": ([], [])}
    ratios, ratios_all = [], []
    gc_was = gc.isenabled()
    gc.disable()
    try:
        rounds = 0
        while len(ratios) < repeats and rounds < 2 * repeats:
            order = ("a", "b") if rounds % 2 == 0 else ("b", "a")
            got = {}
            for key in order:
                seconds, foreign = _sample(fn_a if key == "a" else fn_b, inner_a if key == "a" else inner_b)
                got[key] = (seconds, foreign)
                res[key][0 if foreign <= MAX_FOREIGN_CORES else 1].append(seconds)
            ratio = got["b"][0] / got["a"][0]
            ratios_all.append(ratio)
            if max(got["a"][1], got["b"][1]) <= MAX_FOREIGN_CORES:
                ratios.append(ratio)
            else:
                time.sleep(SETTLE_S)
                wait_quiet()
            rounds += 1
    finally:
        if gc_was:
            gc.enable()
    clean = len(ratios) >= max(1, (repeats + 1) // 2)
    used = ratios if clean else ratios_all
    return {"a": _summary(*res["a"], inner_a, repeats), "b": _summary(*res["b"], inner_b, repeats),
            "ratio_b_over_a": statistics.median(used), "ratios": used, "clean": clean}


class threads:
    """``with threads(n):`` runs the block with ``torch.set_num_threads(n)`` (``None``: unchanged)."""

    def __init__(self, n: int | None) -> None:
        self.n = n

    def __enter__(self) -> int:
        self.previous = torch.get_num_threads()
        if self.n is not None:
            torch.set_num_threads(self.n)
        return torch.get_num_threads()

    def __exit__(self, *exc) -> None:
        torch.set_num_threads(self.previous)


# --------------------------------------------------------------------------------------
# scipy reference walker
# --------------------------------------------------------------------------------------
def _rhs(t: float, y, gamma: float = GAMMA) -> list[float]:
    theta, phi, theta_dot, phi_dot = y
    s = math.sin(theta - gamma)
    return [theta_dot, phi_dot, s, s + math.sin(phi) * (theta_dot * theta_dot - math.cos(theta - gamma))]


def _heel_strike(t: float, y) -> float:
    """``phi - 2 theta`` with the swing foot ahead (``theta < 0``); ``+1`` (no event) otherwise."""
    return y[1] - 2.0 * y[0] if y[0] < 0.0 else 1.0


_heel_strike.terminal = True
_heel_strike.direction = 1


def post_impact(v) -> list[float]:
    theta, theta_dot = float(v[0]), float(v[1])
    return [theta, 2.0 * theta, theta_dot, (1.0 - math.cos(2.0 * theta)) * theta_dot]


def scipy_stride(v, *, method: str = HEADLINE_METHOD, rtol: float = RTOL, atol: float = ATOL,
                 t_max: float = 10.0, dense: bool = False):
    """One stride by ``solve_ivp``: ``(v_next (2,), step_time, nfev, sol)``; NaNs if no strike by ``t_max``."""
    sol = solve_ivp(_rhs, (0.0, t_max), post_impact(v), method=method, events=_heel_strike,
                    rtol=rtol, atol=atol, dense_output=dense)
    if sol.status != 1 or len(sol.t_events[0]) == 0:
        return np.full(2, np.nan), float("nan"), sol.nfev, sol
    te, ye = float(sol.t_events[0][0]), sol.y_events[0][0]
    theta_m, theta_dot_m = ye[0], ye[2]
    return np.array([-theta_m, math.cos(2.0 * theta_m) * theta_dot_m]), te, sol.nfev, sol


def newton_fixed_point(guess, *, tol: float = 1e-12, h: float = 1e-6, max_iter: int = 8) -> dict:
    """Fixed point of the continuous stride map: Newton on the scipy map at rtol 1e-12, central-difference Jacobian."""
    v = np.array(guess, dtype=float)

    def P(x):
        return scipy_stride(x, method="DOP853", rtol=RTOL_STAR, atol=ATOL_STAR)[0]

    history = []
    for _ in range(max_iter):
        r = P(v) - v
        history.append(float(np.abs(r).max()))
        if history[-1] < tol:
            break
        jac = np.empty((2, 2))
        for j in range(2):
            e = np.zeros(2)
            e[j] = h
            jac[:, j] = (P(v + e) - P(v - e)) / (2 * h)
        v = v - np.linalg.solve(jac - np.eye(2), r)
    r = P(v) - v
    _, step_time, _, _ = scipy_stride(v, method="DOP853", rtol=RTOL_STAR, atol=ATOL_STAR)
    jac = np.empty((2, 2))
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        jac[:, j] = (P(v + e) - P(v - e)) / (2 * h)
    mult = np.linalg.eigvals(jac)
    return {"v_star": v.tolist(), "residual_inf": float(np.abs(r).max()), "newton_residuals": history,
            "step_time": step_time, "multipliers_abs": np.abs(mult).tolist(),
            "garcia_values": list(GARCIA_V_STAR),
            "garcia_minus_newton": (np.array(GARCIA_V_STAR) - v).tolist(),
            "method": f"Newton on the DOP853 stride map, rtol {RTOL_STAR:g}, atol {ATOL_STAR:g}, "
                      f"central-difference Jacobian h={h:g}"}


def verify_event(states: np.ndarray, *, points: int = 40_000) -> dict:
    """Check the event scheme: on a dense scan of each solution (no terminal event), the first
    rising crossing of ``phi - 2 theta`` with ``theta < 0`` is where ``solve_ivp`` stopped."""
    worst, rows = 0.0, []
    for v in states:
        _, te, _, _ = scipy_stride(v)
        sol = solve_ivp(_rhs, (0.0, te + 0.5), post_impact(v), method="DOP853", rtol=RTOL, atol=ATOL,
                        dense_output=True)
        t = np.linspace(0.0, te + 0.5, points)
        y = sol.sol(t)
        g = y[1] - 2 * y[0]
        rising = np.nonzero((g[:-1] < 0) & (g[1:] >= 0) & (y[0, 1:] < 0))[0]
        # the mid-stance (scuff) crossing, falling, for the record
        falling = np.nonzero((g[:-1] > 0) & (g[1:] <= 0))[0]
        first = float(t[rising[0] + 1]) if len(rising) else float("nan")
        err = abs(first - te)
        worst = max(worst, err)
        rows.append({"event_time": te, "scan_first_rising_theta_neg": first,
                     "scan_falling_crossings": [round(float(t[i + 1]), 4) for i in falling],
                     "theta_at_event": float(sol.sol(te)[0])})
    pitch = (rows[0]["event_time"] + 0.5) / (points - 1) if rows else float("nan")
    return {"states": len(states), "scan_points": points, "scan_pitch_s": pitch, "max_time_diff_s": worst,
            "ok": bool(worst <= 2 * pitch), "rows": rows}


# --------------------------------------------------------------------------------------
# walker benchmark
# --------------------------------------------------------------------------------------
def walker_states(batch: int, seed: int = 0) -> torch.Tensor:
    """Garcia's ``v* + 1e-3 randn`` (seeded), float64, ``(batch, 2)``; the first rows do not depend on ``batch``."""
    g = torch.Generator().manual_seed(seed)
    centre = torch.tensor([GARCIA_V_STAR], dtype=torch.float64)
    return centre + 1e-3 * torch.randn(batch, 2, generator=g, dtype=torch.float64)


def make_walker() -> SimplestWalker:
    """The passive walker in float64, *built* under a float64 default dtype.

    ``SimplestWalker(gamma=0.009)`` stores ``gamma`` as ``torch.tensor(0.009)`` in the default
    dtype; built under float32 and then ``.double()``-ed, it carries 0.0089999996 (the float32
    rounding), which moves the fixed point by ~1e-9 (recorded as ``gamma_float32_effect``).
    """
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        return SimplestWalker(gamma=GAMMA)
    finally:
        torch.set_default_dtype(previous)


def _stride_error(walker: SimplestWalker, v_star: torch.Tensor, dt: float) -> float:
    with torch.no_grad(), no_validation():
        return float((walker.stride(v_star, dt=dt)[0] - v_star).abs().max())


def accuracy_matched(scipy_out: dict[str, dict], error: float) -> tuple[str, bool]:
    """The fastest scipy config whose fixed-point error is ``<= error``: ``(name, True)``; if none
    is that accurate, the most accurate one, ``(name, False)`` (the ratio is then a lower bound)."""
    ok = [name for name, r in scipy_out.items() if r["fixed_point_error"] <= error]
    if ok:
        return max(ok, key=lambda name: scipy_out[name]["strides_per_s"]), True
    return min(scipy_out, key=lambda name: scipy_out[name]["fixed_point_error"]), False


def run_walker(args, log) -> dict:
    log("[walker] fixed point of the continuous map (scipy Newton) ...")
    t0 = time.perf_counter()
    fp = newton_fixed_point(GARCIA_V_STAR)
    log(f"  v* = ({fp['v_star'][0]:.14f}, {fp['v_star'][1]:.14f}), residual {fp['residual_inf']:.1e}, "
        f"step time {fp['step_time']:.10f}, |multipliers| {', '.join(f'{m:.4f}' for m in fp['multipliers_abs'])}, "
        f"Garcia - v* = {fp['garcia_minus_newton'][0]:+.1e}, {fp['garcia_minus_newton'][1]:+.1e} "
        f"({time.perf_counter() - t0:.1f} s)")
    v_star_np = np.array(fp["v_star"])
    v_star = torch.tensor([fp["v_star"]], dtype=torch.float64)
    garcia = torch.tensor([GARCIA_V_STAR], dtype=torch.float64)

    v = walker_states(args.walker_batch)
    subset = v[: args.scipy_states].numpy()
    k = len(subset)

    # -- the rtol-1e-12 reference on the scipy subset (per-sample accuracy) --------------
    ref12 = [scipy_stride(x, method="DOP853", rtol=RTOL_STAR, atol=ATOL_STAR) for x in subset]
    ref12_v, ref12_t = np.stack([r[0] for r in ref12]), np.array([r[1] for r in ref12])

    # -- scipy configurations: accuracy, and a standalone timing of each -----------------
    scipy_out: dict[str, dict] = {}
    loops: dict[str, Callable[[], None]] = {}
    ref_v = ref_t = None
    for method in SCIPY_METHODS:
        for rtol in SCIPY_RTOLS:
            atol = rtol * ATOL_PER_RTOL
            name = config_name(method, rtol)
            results = [scipy_stride(x, method=method, rtol=rtol, atol=atol) for x in subset]
            vn = np.stack([r[0] for r in results])
            tn = np.array([r[1] for r in results])
            nfev = [r[2] for r in results]

            def loop(method=method, rtol=rtol, atol=atol) -> None:
                for x in subset:
                    scipy_stride(x, method=method, rtol=rtol, atol=atol)

            loops[name] = loop
            timing = measure(loop, repeats=args.scipy_repeats, target=args.target)
            per_stride = timing["median_s"] / k
            p_star = scipy_stride(v_star_np, method=method, rtol=rtol, atol=atol)[0]
            rec = {"config": name, "method": method, "rtol": rtol, "atol": atol, "states": k,
                   "strides_per_s": 1.0 / per_stride, "ms_per_stride": per_stride * 1e3,
                   "nfev_mean": float(np.mean(nfev)),
                   "fixed_point_error": float(np.abs(p_star - v_star_np).max()),
                   "max_abs_diff_vs_rtol1e-12_v": float(np.abs(vn - ref12_v).max()),
                   "max_abs_diff_vs_rtol1e-12_step_time": float(np.abs(tn - ref12_t).max()),
                   "failed": int(np.isnan(tn).sum()), "timing": timing}
            scipy_out[name] = rec
            log(f"  scipy {name:<18} {rec['strides_per_s']:9.1f} strides/s ({rec['ms_per_stride']:.3f} ms, "
                f"{rec['nfev_mean']:5.0f} f-evals), fixed-point error {rec['fixed_point_error']:.1e}, "
                f"max|v - v_ref| {rec['max_abs_diff_vs_rtol1e-12_v']:.1e}"
                + ("" if timing["clean"] else "  (contended)"))
            if name == HEADLINE_CONFIG:
                ref_v, ref_t = vn, tn
    event_check = verify_event(subset[: args.event_checks])
    log(f"  event scheme check on {event_check['states']} states: max |t_scan - t_event| "
        f"{event_check['max_time_diff_s']:.1e} s (scan pitch {event_check['scan_pitch_s']:.1e} s) -> "
        f"{'ok' if event_check['ok'] else 'MISMATCH'}")

    # -- torch, each config timed interleaved with each scipy loop it is compared with ----
    walker = make_walker()
    torch_rows = []
    thread_settings = ([] if args.no_thread_sweep or torch.get_num_threads() == 1 else [1]) + [None]
    for dt in args.dt:
        with torch.no_grad(), no_validation():
            v_next, step_time, fallen = walker.stride(v, dt=dt)
        fp_err = _stride_error(walker, v_star, dt)
        fp_err_garcia = _stride_error(walker, garcia, dt)
        dv = float(np.abs(v_next[:k].numpy() - ref_v).max())
        dtime = float(np.abs(step_time[:k].numpy() - ref_t).max())
        dv12 = float(np.abs(v_next[:k].numpy() - ref12_v).max())
        matched, as_accurate = accuracy_matched(scipy_out, fp_err)
        refs = {"a_dop853_rtol1e-10": HEADLINE_CONFIG, "b_rk45_rtol1e-10": DEFAULT_METHOD_CONFIG,
                "c_accuracy_matched": matched}
        for n_threads in thread_settings:
            pairs = {}
            with threads(n_threads) as used, torch.no_grad(), no_validation():
                for name in dict.fromkeys(refs.values()):  # each distinct scipy config once
                    pairs[name] = measure_pair(lambda dt=dt: walker.stride(v, dt=dt), loops[name],
                                               repeats=args.repeats, target=args.target)
            head = pairs[HEADLINE_CONFIG]
            timing = head["a"]
            sps = v.shape[0] / timing["median_s"]
            # ratio_b_over_a = t_scipy_loop / t_torch_batch, so (B / t_torch) / (k / t_scipy) = it * B / k
            ratio_of = {name: p["ratio_b_over_a"] * v.shape[0] / k for name, p in pairs.items()}
            ratios = {key: ratio_of[name] for key, name in refs.items()}
            rec = {"dt": dt, "batch": v.shape[0], "threads": used,
                   "threads_setting": "default" if n_threads is None else n_threads,
                   "strides_per_s": sps, "s_per_call": timing["median_s"],
                   "rk4_steps_per_stride": math.ceil(fp["step_time"] / dt),
                   "fixed_point_error": fp_err, "fixed_point_error_at_garcia_8_digits": fp_err_garcia,
                   "below_error_target": fp_err < FP_ERROR_TARGET,
                   "max_abs_diff_vs_scipy_v": dv, "max_abs_diff_vs_scipy_step_time": dtime,
                   "max_abs_diff_vs_rtol1e-12_v": dv12,
                   "fallen": int(fallen.sum()),
                   "ratios": ratios,
                   "ratio_configs": refs,
                   "accuracy_matched_config": matched,
                   "accuracy_matched_as_accurate": as_accurate,
                   "accuracy_matched_note": (
                       f"{matched}: fastest scipy config with fixed-point error "
                       f"{scipy_out[matched]['fixed_point_error']:.1e} <= torch's {fp_err:.1e} (an upper bound on "
                       "the ratio to an exactly matched tolerance)" if as_accurate else
                       f"no scipy config is as accurate as torch ({fp_err:.1e}); against the most accurate, "
                       f"{matched} ({scipy_out[matched]['fixed_point_error']:.1e}): a lower bound on the matched "
                       "ratio"),
                   "ratio_vs_dop853_paired": ratios["a_dop853_rtol1e-10"],
                   "ratio_vs_scipy_standalone": {m: sps / r["strides_per_s"] for m, r in scipy_out.items()},
                   "paired": {name: {"torch_strides_per_s": v.shape[0] / p["a"]["median_s"],
                                     "scipy_strides_per_s": k / p["b"]["median_s"],
                                     "ratio": ratio_of[name], "ratios_per_round": [
                                         r * v.shape[0] / k for r in p["ratios"]],
                                     "clean": p["clean"], "torch_timing": p["a"], "scipy_timing": p["b"]}
                              for name, p in pairs.items()},
                   "timing": timing,
                   "pair_clean": all(p["clean"] for p in pairs.values())}
            torch_rows.append(rec)
            log(f"  torch dt={dt:<5g} threads={used}  {sps:10.1f} strides/s ({timing['median_s'] * 1e3:7.1f} ms "
                f"per batch of {v.shape[0]}); fixed-point error {fp_err:.1e}; x{ratios['a_dop853_rtol1e-10']:.1f} "
                f"DOP853 1e-10, x{ratios['b_rk45_rtol1e-10']:.1f} RK45 1e-10, x{ratios['c_accuracy_matched']:.1f} "
                f"{matched}{'' if as_accurate else ' (none as accurate)'}; max|torch - scipy| v {dv:.1e} "
                f"t {dtime:.1e}" + ("" if rec["pair_clean"] else "  (contended)"))

    # -- how strides/s grows with the batch (per-step cost is mostly fixed overhead), 1 thread
    scaling = []
    for dt in (max(args.dt), min(args.dt)):
        for batch in args.scaling_batches:
            vb = walker_states(batch)
            # one thread: with two, a co-tenant on the other core has stalled a stride 100-fold here
            with threads(1), torch.no_grad(), no_validation():
                t0 = time.perf_counter()
                walker.stride(vb, dt=dt)
                once = time.perf_counter() - t0
                timing = measure(lambda vb=vb, dt=dt: walker.stride(vb, dt=dt),
                                 repeats=3 if once < 1.0 else 1, target=args.target)
            rec = {"dt": dt, "batch": batch, "threads": 1,
                   "strides_per_s": batch / timing["median_s"], "s_per_call": timing["median_s"], "timing": timing}
            scaling.append(rec)
            log(f"  scaling dt={dt:<5g} B={batch:<6} {rec['strides_per_s']:10.1f} strides/s "
                f"({timing['median_s'] * 1e3:8.1f} ms per call)" + ("" if timing["clean"] else "  (contended)"))
        if dt == min(args.dt):
            break

    # -- the float32-gamma pitfall --------------------------------------------------------
    w32 = SimplestWalker(gamma=GAMMA).double()  # built under the float32 default, then cast
    gamma_effect = {"gamma_stored_when_built_under_float32": float(w32.gamma),
                    "fixed_point_error": {str(dt): _stride_error(w32, v_star, dt) for dt in args.dt},
                    "note": "SimplestWalker(gamma=0.009).double() built under a float32 default dtype"}
    log(f"  pitfall: SimplestWalker(gamma=0.009).double() under a float32 default stores gamma = "
        f"{gamma_effect['gamma_stored_when_built_under_float32']!r}; fixed-point error then "
        + ", ".join(f"{e:.1e} (dt {d})" for d, e in gamma_effect["fixed_point_error"].items()))

    return {"fixed_point": fp, "scipy": scipy_out, "event_check": event_check, "torch": torch_rows,
            "batch_scaling": scaling, "gamma_float32_effect": gamma_effect,
            "verdict": make_verdict(torch_rows),
            "batch": v.shape[0], "scipy_states": k,
            "scipy_reference_rtol1e-12": {"method": "DOP853", "rtol": RTOL_STAR, "atol": ATOL_STAR,
                                          "use": "max_abs_diff_vs_rtol1e-12_* of the scipy configs and torch"},
            "initial_states": "Garcia's v* + 1e-3 * randn (torch.Generator seed 0), float64; scipy gets the first "
                              f"{k}"}


def make_verdict(torch_rows: list[dict]) -> dict:
    """The ">= 100x at fixed-point error < 1e-6" target under each comparison, on the headline
    (one-thread) rows."""
    head = [r for r in torch_rows if r["threads"] == 1] or [r for r in torch_rows if r["threads_setting"] == "default"]
    threads_used = head[0]["threads"] if head else None
    eligible = [r for r in head if r["fixed_point_error"] < FP_ERROR_TARGET]
    out = {"target_ratio": RATIO_TARGET, "target_fixed_point_error": FP_ERROR_TARGET, "threads": threads_used,
           "eligible_dts": [r["dt"] for r in eligible],
           "ineligible_dts": {str(r["dt"]): r["fixed_point_error"] for r in head if r not in eligible},
           "comparisons": {}}
    for key, what in COMPARISONS.items():
        passing = [r for r in eligible if r["ratios"][key] >= RATIO_TARGET]
        top = max(eligible, key=lambda r: r["ratios"][key], default=None)
        rec = {"reference": what, "met": bool(passing), "passing_dts": sorted(r["dt"] for r in passing),
               "ratio_per_eligible_dt": {str(r["dt"]): r["ratios"][key] for r in eligible},
               "best_ratio": None if top is None else top["ratios"][key],
               "best_dt": None if top is None else top["dt"],
               "best_against": None if top is None else top["ratio_configs"][key]}
        if top is None:
            rec["statement"] = f"NOT MET: no torch dt has fixed-point error < {FP_ERROR_TARGET:g}"
        elif passing:
            rec["statement"] = (f"MET: >= {RATIO_TARGET:g}x at fixed-point error < {FP_ERROR_TARGET:g} at dt "
                                + ", ".join(f"{r['dt']:g} (x{r['ratios'][key]:.1f})" for r in passing))
        else:
            rec["statement"] = (f"NOT MET: best x{top['ratios'][key]:.1f} at dt {top['dt']:g} "
                                f"(fixed-point error {top['fixed_point_error']:.1e}, against "
                                f"{top['ratio_configs'][key]}); {RATIO_TARGET / top['ratios'][key]:.1f}x short")
        out["comparisons"][key] = rec
    out["met_all"] = all(c["met"] for c in out["comparisons"].values())
    out["met_any"] = any(c["met"] for c in out["comparisons"].values())
    return out


def stride_breakdown(walker: SimplestWalker, v: torch.Tensor, dt: float, strides: int = 3) -> dict:
    """Split one stride's time with timers around the walker's RK4 steps and its event location.

    ``RK4.step`` called with a float step is the bulk step of every live sample; with a tensor
    step (one per struck sample) outside ``newton_root`` it re-steps to the event and past it;
    inside ``newton_root`` it is a trial step of the Newton iteration (whose other cost is the
    condition's rate, the safeguard and the convergence sync). ``hermite_root`` is the cubic
    starting guess (pure tensor arithmetic; the two rates it needs are computed just before it,
    in "the rest"). Everything else is "the rest".
    """
    import plants.walker as pw

    keys = ("bulk", "strike", "in_newton", "newton", "hermite")
    acc = dict.fromkeys(keys, 0.0)
    calls = dict.fromkeys(keys, 0)
    inside = [False]
    rk4, step, newton, hermite = pw._RK4, pw._RK4.step, pw.newton_root, pw.hermite_root

    def timed_step(f, t, y, h):
        t0 = time.perf_counter()
        out = step(f, t, y, h)
        key = "in_newton" if inside[0] else "bulk" if isinstance(h, float) else "strike"
        acc[key] += time.perf_counter() - t0
        calls[key] += 1
        return out

    def timed_newton(*a, **kw):
        inside[0] = True
        t0 = time.perf_counter()
        try:
            return newton(*a, **kw)
        finally:
            acc["newton"] += time.perf_counter() - t0
            calls["newton"] += 1
            inside[0] = False

    def timed_hermite(*a, **kw):
        t0 = time.perf_counter()
        try:
            return hermite(*a, **kw)
        finally:
            acc["hermite"] += time.perf_counter() - t0
            calls["hermite"] += 1

    with torch.no_grad(), no_validation():
        walker.stride(v, dt=dt)
        rk4.step, pw.newton_root, pw.hermite_root = timed_step, timed_newton, timed_hermite
        try:
            t0 = time.perf_counter()
            for _ in range(strides):
                walker.stride(v, dt=dt)
            total = (time.perf_counter() - t0) / strides
        finally:
            del rk4.step  # the instance attribute; the class method shows through again
            pw.newton_root, pw.hermite_root = newton, hermite
    per = {key: x / strides for key, x in acc.items()}
    n = {key: c // strides for key, c in calls.items()}
    other = total - per["bulk"] - per["newton"] - per["hermite"] - per["strike"]
    return {
        "strides_timed": strides, "stride_ms": total * 1e3,
        "bulk_rk4_ms": per["bulk"] * 1e3, "bulk_rk4_pct": 100 * per["bulk"] / total, "bulk_rk4_steps": n["bulk"],
        "bulk_rk4_us_each": per["bulk"] / max(n["bulk"], 1) * 1e6,
        "hermite_ms": per["hermite"] * 1e3, "hermite_pct": 100 * per["hermite"] / total,
        "hermite_calls": n["hermite"],
        "newton_ms": per["newton"] * 1e3, "newton_pct": 100 * per["newton"] / total, "newton_calls": n["newton"],
        "newton_rk4_steps": n["in_newton"], "newton_rk4_ms": per["in_newton"] * 1e3,
        "newton_rk4_steps_per_call": n["in_newton"] / max(n["newton"], 1),
        "event_location_ms": (per["hermite"] + per["newton"]) * 1e3,
        "event_location_pct": 100 * (per["hermite"] + per["newton"]) / total,
        "strike_rk4_ms": per["strike"] * 1e3, "strike_rk4_pct": 100 * per["strike"] / total,
        "strike_rk4_steps": n["strike"],
        "other_ms": other * 1e3, "other_pct": 100 * other / total,
    }


def profile_stride(args, dt: float, log) -> dict:
    """cProfile of one ``stride`` of the walker batch; the top functions by cumulative and own time."""
    walker = make_walker()
    v = walker_states(args.walker_batch)
    with torch.no_grad(), no_validation():
        walker.stride(v, dt=dt)
        prof = cProfile.Profile()
        t0 = time.perf_counter()
        prof.enable()
        walker.stride(v, dt=dt)
        prof.disable()
        wall = time.perf_counter() - t0
    stats = pstats.Stats(prof)
    total = stats.total_tt
    rows = []
    for (file, line, name), (_, nc, tt, ct, _) in stats.stats.items():
        short = f"{Path(file).parent.name}/{Path(file).name}:{line}({name})" if file != "~" else name
        rows.append({"function": short, "calls": nc, "own_s": tt, "cum_s": ct})
    by_cum = sorted(rows, key=lambda r: r["cum_s"], reverse=True)
    by_own = sorted(rows, key=lambda r: r["own_s"], reverse=True)
    ours = [r for r in by_cum if ("plants/" in r["function"] or "torchfield/" in r["function"])]
    log(f"\nprofile: one stride, batch {v.shape[0]}, dt={dt:g}: {wall * 1e3:.1f} ms under cProfile "
        f"({total * 1e3:.1f} ms profiled)")
    log("  by cumulative time (plants/ and torchfield/ functions):")
    for r in ours[:14]:
        log(f"    {r['function']:<58} {r['calls']:7d} calls  cum {r['cum_s'] * 1e3:8.1f} ms "
            f"({100 * r['cum_s'] / total:5.1f}%)")
    log("  by own time (all functions, incl. torch ops):")
    for r in by_own[:12]:
        log(f"    {r['function']:<58} {r['calls']:7d} calls  own {r['own_s'] * 1e3:8.1f} ms "
            f"({100 * r['own_s'] / total:5.1f}%)")

    breakdown = stride_breakdown(walker, v, dt)
    breakdown["threads"] = torch.get_num_threads()
    b = breakdown
    log(f"  breakdown (no profiler, {b['threads']} thread(s); timers around RK4.step, hermite_root and newton_root, "
        f"{b['strides_timed']} strides): {b['stride_ms']:.1f} ms per stride = bulk RK4 steps "
        f"{b['bulk_rk4_ms']:.1f} ms ({b['bulk_rk4_pct']:.0f}%; {b['bulk_rk4_steps']} steps of "
        f"{b['bulk_rk4_us_each']:.0f} us) + Hermite guess {b['hermite_ms']:.1f} ms ({b['hermite_pct']:.0f}%; "
        f"{b['hermite_calls']} steps with strikes) + Newton {b['newton_ms']:.1f} ms ({b['newton_pct']:.0f}%; "
        f"{b['newton_rk4_steps']} trial RK4 steps, {b['newton_rk4_steps_per_call']:.1f} per call, "
        f"{b['newton_rk4_ms']:.1f} ms) + strike re-steps {b['strike_rk4_ms']:.1f} ms ({b['strike_rk4_pct']:.0f}%; "
        f"{b['strike_rk4_steps']} RK4 steps) + the rest (masks, where, index_put, rates, bool syncs) "
        f"{b['other_ms']:.1f} ms ({b['other_pct']:.0f}%)")
    return {"dt": dt, "batch": v.shape[0], "wall_s": wall, "profiled_s": total, "breakdown": breakdown,
            "top_cumulative_ours": ours[:20], "top_own": by_own[:20]}


# --------------------------------------------------------------------------------------
# cart-pole benchmark
# --------------------------------------------------------------------------------------
def make_controller() -> LayeredController:
    coder = VectorCoder(21, -1.0, 1.0, weights=[0.0, 1.0, 0.0, 0.5])  # theta + 0.5 omega from (x, theta, x_dot, omega)
    field = NeuralField(21, WizardHat(k=0.3, delta=2.0, h0=0.1), tau=0.1, rest=-0.5)
    return LayeredController(
        coder, field, ArgmaxDecoder(21, -10.0, 10.0),
        input_connection=Connection(21, WizardHat(k=2.0, delta=2.0, h0=0.1)),
        action_connection=Connection(21, WizardHat(k=1.0, delta=2.0, h0=0.0)),
        dt=CONTROL_DT, method="rk4",
    )


def run_cartpole(args, log) -> list[dict]:
    plant = CartPole()
    ctrl = make_controller()
    rows = []
    thread_settings = ([] if args.no_thread_sweep or torch.get_num_threads() == 1 else [1]) + [None]
    for batch in args.batches:
        g = torch.Generator().manual_seed(batch)
        x0 = plant.initial_state(batch, theta=0.2 * (torch.rand(batch, generator=g) - 0.5))
        force = 20.0 * (torch.rand(batch, generator=g) - 0.5)
        u0 = ctrl.initial_state(batch)
        # a 5 s closed-loop run from x0 for a sanity record (finite; how many stay upright)
        with threads(1), torch.no_grad(), no_validation():
            x, u = x0.clone(), u0.clone()
            for _ in range(200):
                step = ctrl.act(u, x)
                u, x = step.state, plant.step(x, step.action, dt=CONTROL_DT, method="rk4")
        sanity = {"finite": bool(torch.isfinite(x).all()),
                  "upright_fraction": float((x[:, 1].abs() < 0.5).float().mean())}
        for n_threads in thread_settings:
            with threads(n_threads) as used, torch.no_grad(), no_validation():
                state = {"x": x0.clone(), "u": u0.clone()}

                def closed_loop(state=state) -> None:
                    step = ctrl.act(state["u"], state["x"])
                    state["u"] = step.state
                    state["x"] = plant.step(state["x"], step.action, dt=CONTROL_DT, method="rk4")

                loop = measure(closed_loop, repeats=args.repeats, target=args.target)
                plant_only = measure(lambda x0=x0, force=force: plant.step(x0, force, dt=CONTROL_DT, method="rk4"),
                                     repeats=args.repeats, target=args.target)
                ctrl_only = measure(lambda u0=u0, x0=x0: ctrl.act(u0, x0), repeats=args.repeats, target=args.target)
            rec = {"batch": batch, "threads": used, "threads_setting": "default" if n_threads is None else n_threads,
                   "closed_loop_steps_per_s": 1.0 / loop["median_s"],
                   "closed_loop_us_per_step": loop["median_s"] * 1e6,
                   "closed_loop_sample_steps_per_s": batch / loop["median_s"],
                   "plant_steps_per_s": 1.0 / plant_only["median_s"], "plant_us_per_step": plant_only["median_s"] * 1e6,
                   "controller_steps_per_s": 1.0 / ctrl_only["median_s"],
                   "controller_us_per_step": ctrl_only["median_s"] * 1e6,
                   "after_5s": sanity,
                   "timing": {"closed_loop": loop, "plant": plant_only, "controller": ctrl_only}}
            rows.append(rec)
            clean = loop["clean"] and plant_only["clean"] and ctrl_only["clean"]
            log(f"  cart-pole B={batch:<5} threads={used}  closed loop {rec['closed_loop_steps_per_s']:9.0f} steps/s "
                f"({rec['closed_loop_us_per_step']:7.1f} us; "
                f"{rec['closed_loop_sample_steps_per_s']:.3g} sample-steps/s)"
                f"  plant {rec['plant_us_per_step']:6.1f} us  controller {rec['controller_us_per_step']:6.1f} us"
                + ("" if clean else "  (contended)"))
    return rows


# --------------------------------------------------------------------------------------
# reporting
# --------------------------------------------------------------------------------------
def print_summary(walker: dict, cart: list[dict], log) -> None:
    fp = walker["fixed_point"]
    log("\n" + "=" * 110)
    log(f"WALKER  gamma={GAMMA}, batch {walker['batch']} (torch) / {walker['scipy_states']} states (scipy loop), "
        f"v* = ({fp['v_star'][0]:.10f}, {fp['v_star'][1]:.10f})")
    log("\nscipy solve_ivp loop (atol = rtol * 1e-2), standalone timing; max|v - v_ref| against DOP853 rtol 1e-12")
    header = (f"{'config':<20} {'strides/s':>10} {'ms/stride':>10} {'f-evals':>8} {'|P(v*)-v*|':>11} "
              f"{'max|v-v_ref|':>13}")
    log(header)
    log("-" * len(header))
    for name, rec in walker["scipy"].items():
        log(f"{name:<20} {rec['strides_per_s']:10.1f} {rec['ms_per_stride']:10.3f} {rec['nfev_mean']:8.0f} "
            f"{rec['fixed_point_error']:11.1e} {rec['max_abs_diff_vs_rtol1e-12_v']:13.1e}")
    log("\ntorch rk4 (batched), each ratio = torch strides/s over scipy strides/s, timed interleaved; "
        "(a) DOP853 rtol 1e-10, (b) RK45 rtol 1e-10, (c) accuracy-matched (config named)")
    header = f"{'dt':>5} {'thr':>3} {'strides/s':>10} {'|P(v*)-v*|':>11} {'<1e-6':>5} {'(a) xDOP853':>11} " \
             f"{'(b) xRK45':>9} {'(c) x matched':>13}  {'matched config':<22} {'max|dv|':>8} {'max|dT|':>8}"
    log(header)
    log("-" * len(header))
    for rec in walker["torch"]:
        r = rec["ratios"]
        matched = rec["accuracy_matched_config"] + ("" if rec["accuracy_matched_as_accurate"] else " (*)")
        log(f"{rec['dt']:>5g} {rec['threads']:>3} {rec['strides_per_s']:10.1f} {rec['fixed_point_error']:11.1e} "
            f"{'yes' if rec['below_error_target'] else 'no':>5} {r['a_dop853_rtol1e-10']:11.1f} "
            f"{r['b_rk45_rtol1e-10']:9.1f} {r['c_accuracy_matched']:13.1f}  {matched:<22} "
            f"{rec['max_abs_diff_vs_scipy_v']:8.1e} {rec['max_abs_diff_vs_scipy_step_time']:8.1e}"
            + ("" if rec["pair_clean"] else "  (contended)"))
    if not all(rec["accuracy_matched_as_accurate"] for rec in walker["torch"]):
        log("  (*) no scipy config is as accurate as this dt: against the most accurate one, a lower bound")
    log("  (c) on the coarse rtol grid the matched config is at least as accurate as torch, often ~10x more, hence "
        "slower: (c) is an upper bound on the ratio to an exactly matched tolerance (lower bound where (*))")
    log("  max|dv|, max|dT|: torch against the scipy DOP853 rtol 1e-10 loop, per sample (Poincare point, step time)")
    v = walker["verdict"]
    log(f"\nTARGET >= {v['target_ratio']:g}x at fixed-point error < {v['target_fixed_point_error']:g} "
        f"({v['threads']} torch thread(s); eligible dt: {', '.join(f'{d:g}' for d in v['eligible_dts']) or 'none'}):")
    for key, c in v["comparisons"].items():
        log(f"  ({key[0]}) {c['reference']}: {c['statement']}")
    if walker["batch_scaling"]:
        log("torch strides/s by batch (1 thread): " + "; ".join(
            f"dt {r['dt']:g} B={r['batch']}: {r['strides_per_s']:.0f}" for r in walker["batch_scaling"]))
    log("\nCART-POLE  closed loop = LayeredController.act + CartPole.step (rk4, dt 0.025), float32")
    header = f"{'batch':>6} {'threads':>7} {'loop steps/s':>13} {'loop us':>9} {'sample-steps/s':>15} " \
             f"{'plant steps/s':>14} {'ctrl steps/s':>13}"
    log(header)
    log("-" * len(header))
    for rec in cart:
        log(f"{rec['batch']:>6} {rec['threads']:>7} {rec['closed_loop_steps_per_s']:13.0f} "
            f"{rec['closed_loop_us_per_step']:9.1f} {rec['closed_loop_sample_steps_per_s']:15.3g} "
            f"{rec['plant_steps_per_s']:14.0f} {rec['controller_steps_per_s']:13.0f}")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description="Walker strides/s (torch, batched) against scipy solve_ivp loops at several tolerances, and "
                    "closed-loop cart-pole steps/s under a LayeredController.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--out", type=Path, default=Path("bench/results/plant_speed.json"), help="JSON output file")
    p.add_argument("--quick", action="store_true",
                   help="smoke run: walker batch 256, 8 scipy states, cart-pole batches 1 and 256, fewer repeats")
    p.add_argument("--dt", type=float, nargs="+", default=None,
                   help="walker RK4 steps (default 0.2 0.1 0.05 0.02 0.01; --quick: 0.1 0.01)")
    p.add_argument("--walker-batch", type=int, default=None, help="walker batch (default 1024; --quick 256)")
    p.add_argument("--scipy-states", type=int, default=None, help="states in the scipy loop (default 32; --quick 8)")
    p.add_argument("--batches", type=int, nargs="+", default=None,
                   help="cart-pole batches (default 1 256 4096; --quick 1 256)")
    p.add_argument("--repeats", type=int, default=None, help="measurements per torch config (default 5; --quick 3)")
    p.add_argument("--target", type=float, default=None, help="seconds per measurement (default 0.2; --quick 0.1)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch.set_num_threads for the headline; with N > 1 each config is also timed at 1 thread")
    p.add_argument("--no-thread-sweep", action="store_true", help="with --threads N > 1: skip the 1-thread timing")
    p.add_argument("--profile", action="store_true", help="profile one stride even if the target is met")
    p.add_argument("--skip-cartpole", action="store_true", help="walker only")
    args = p.parse_args(argv)
    q = args.quick
    args.dt = args.dt or ([0.1, 0.01] if q else [0.2, 0.1, 0.05, 0.02, 0.01])
    args.walker_batch = args.walker_batch or (256 if q else 1024)
    args.scipy_states = min(args.scipy_states or (8 if q else 32), args.walker_batch)
    args.batches = args.batches or ([1, 256] if q else [1, 256, 4096])
    args.repeats = args.repeats or (3 if q else 5)
    args.scipy_repeats = 3
    args.target = args.target or (0.1 if q else 0.2)
    args.event_checks = 2 if q else 4
    args.scaling_batches = [1, 1024, 4096] if q else [1, 1024, 4096, 16384]
    if any(dt <= 0 for dt in args.dt):
        p.error("--dt values must be positive")
    if min(args.batches) < 1 or args.walker_batch < 1 or args.scipy_states < 1:
        p.error("batches and state counts must be >= 1")
    if args.threads < 1:
        p.error("--threads must be >= 1")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.set_default_dtype(torch.float32)
    log = lambda msg="": print(msg, flush=True)  # noqa: E731
    info = machine_info(scipy=scipy.__version__, numpy=np.__version__)
    log(f"torch {info['torch']}, scipy {info['scipy']}, {info['threads']} threads, {info['cpu_count']} CPUs "
        f"({info['cpu']}), load {info['loadavg_at_start']}")
    start = time.perf_counter()

    walker = run_walker(args, log)
    profile = None
    if args.profile or not walker["verdict"]["met_all"]:
        profile = [profile_stride(args, dt, log) for dt in (min(args.dt), max(args.dt))]
    log("\n[cart-pole]")
    cart = [] if args.skip_cartpole else run_cartpole(args, log)
    elapsed = time.perf_counter() - start

    print_summary(walker, cart, log)
    measured = [p[side] for r in walker["torch"] for p in r["paired"].values()
                for side in ("torch_timing", "scipy_timing")] + \
        [r["timing"] for r in walker["scipy"].values()] + [t for r in cart for t in r["timing"].values()]
    log(f"\ncontended samples discarded: {sum(t['contended_samples'] for t in measured)}; "
        f"measurements without enough clean samples: {sum(not t['clean'] for t in measured)}")
    log(f"total time {elapsed:.1f} s")

    result = {
        "benchmark": "plants", "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "command": " ".join([Path(sys.executable).name] + sys.argv),
        "machine": info,
        "settings": {"quick": args.quick, "walker_dt": args.dt, "walker_batch": args.walker_batch,
                     "walker_dtype": "float64", "gamma": GAMMA, "scipy_states": args.scipy_states,
                     "scipy_configs": list(walker["scipy"]), "scipy_methods": list(SCIPY_METHODS),
                     "scipy_rtols": list(SCIPY_RTOLS), "scipy_atol": "rtol * 1e-2",
                     "scipy_event": "phi - 2 theta, direction +1, terminal; returns +1 while theta >= 0",
                     "walker_event_location": "plants.events.hermite_root (cubic Hermite guess) + newton_root "
                                              "(safeguarded Newton on the RK4 map)",
                     "comparisons": COMPARISONS, "headline_threads": args.threads,
                     "cartpole_batches": args.batches,
                     "cartpole_dtype": "float32", "control_dt": CONTROL_DT, "plant_method": "rk4",
                     "controller": "LayeredController: VectorCoder(21, -1, 1, weights=[0, 1, 0, 0.5]); "
                                   "NeuralField(21, WizardHat(0.3, 2, 0.1), tau=0.1, rest=-0.5); input "
                                   "Connection WizardHat(2, 2, 0.1); action Connection WizardHat(1, 2, 0); "
                                   "ArgmaxDecoder(21, -10, 10); dt 0.025, rk4",
                     "repeats": args.repeats, "scipy_repeats": args.scipy_repeats, "target_s": args.target,
                     "no_grad": True, "no_validation": True},
        "elapsed_s": elapsed,
        "contention": {"max_foreign_cores": MAX_FOREIGN_CORES, "settle_s": SETTLE_S, "max_wait_s": MAX_WAIT_S,
                       "total_wait_budget_s": TOTAL_WAIT_S, "waited_s": WAITED["s"], "waits": WAITED["waits"],
                       "note": "samples during which other processes used more CPU are set aside and retried "
                               "after waiting for a quiet machine"},
        "target": {key: c["statement"] for key, c in walker["verdict"]["comparisons"].items()},
        "walker": walker,
        "walker_profile": profile,
        "cartpole": cart,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    log(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
