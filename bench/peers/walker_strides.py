#!/usr/bin/env python
"""Walker strides: the batched ``plants.SimplestWalker.stride`` against scipy and torchdiffeq.

One stride is one step of the Poincare map ``P: v -> v'`` of Garcia's simplest walker
(gamma 0.009, float64), ``v = (theta, theta_dot)`` just after a heel strike. From ``v`` the
state ``y = (theta, phi, theta_dot, phi_dot)`` starts at ``(theta, 2 theta, theta_dot,
(1 - cos 2 theta) theta_dot)`` and follows

    theta_dd = sin(theta - gamma),   phi_dd = sin(theta - gamma) + sin(phi) (theta_dot^2 - cos(theta - gamma))

until the heel strike, ``g = phi - 2 theta`` crossing zero rising with ``theta < 0``; then
``v' = (-theta, cos(2 theta) theta_dot)``. ``g`` is zero at the start (rising) and crosses zero
once more, falling, near mid-stance (the swing foot scuffs; ``theta`` there is -0.004 to +0.03 for
``v* + 1e-3 randn``): both are no strike.

Sides, all at a fixed-point error ``|P(v*) - v*|_inf`` below 1e-6, ``v*`` the fixed point of the
continuous map (Newton on scipy DOP853 rtol 1e-12, ``bench.plant_speed.newton_fixed_point``):

* ours: ``walker.stride(v, dt)`` on a batch ``(B, 2)`` (1024), RK4 with in-step event location;
  ``dt`` is the largest of 0.2, 0.1, 0.05 whose fixed-point error is below 1e-6.
* scipy: ``bench.plant_speed.scipy_stride`` (``solve_ivp`` with a terminal event) looped over
  the first ``scipy_states`` points; DOP853 and RK45 at rtol 1e-10, and the accuracy-matched
  config (the fastest of DOP853/RK45 x rtol 1e-6/1e-8/1e-10 whose fixed-point error is no worse
  than ours; ``bench.plant_speed.accuracy_matched``).
* torchdiffeq: ``odeint_event`` with dopri5, one sample at a time over ``tde_states`` points.
  Its events cannot be per sample in a batch (a vector event function is reduced to one scalar,
  ``min(c * sign(c(t0)))``, so the first sample's event stops the whole batch). The event scheme
  is :func:`strike_event` (see there), checked against scipy; tolerances: the loosest ``rtol`` (atol = rtol 1e-2) on a
  grid whose fixed-point error is no worse than ours, and rtol 1e-10.

Timing: one torch thread, ``torch.no_grad()``, ``no_validation()``; each ratio from ours and the
peer sampled alternately (``bench.timing.median_pair``), so both see the same machine load.

Usage::

    python -m bench.peers.walker_strides [--quick]     # JSON on stdout
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.plant_speed import ATOL_PER_RTOL as SCIPY_ATOL_PER_RTOL  # noqa: E402
from bench.plant_speed import (  # noqa: E402
    GAMMA,
    GARCIA_V_STAR,
    RTOL_STAR,
    SCIPY_METHODS,
    SCIPY_RTOLS,
    _stride_error,
    accuracy_matched,
    config_name,
    make_walker,
    newton_fixed_point,
    post_impact,
    scipy_stride,
    walker_states,
)
from bench.timing import median_pair, median_time  # noqa: E402
from torchfield import no_validation  # noqa: E402

NAME = "walker strides vs scipy and torchdiffeq"
TORCH_DTS = (0.2, 0.1, 0.05)
FP_ERROR_TARGET = 1e-6
RATIO_TARGET = 100.0
TDE_METHOD = "dopri5"
TDE_RTOLS = (1e-6, 1e-7, 1e-8, 1e-9, 1e-10)  # searched loosest first for the accuracy-matched tolerance
TDE_TIGHT_RTOL = 1e-10  # also timed; and the tolerance of the agreement check against scipy
TDE_ATOL_PER_RTOL = 1e-2
AGREEMENT_TOL = 1e-8  # torchdiffeq (rtol 1e-10) against scipy DOP853 rtol 1e-12, per component of v'
# row 83 of walker_states(1024): its scuff falls at theta = -0.0037, after mid-stance (checked besides the first rows)
LATE_SCUFF_STATE = (0.19726432, -0.20043075)


# --------------------------------------------------------------------------------------
# torchdiffeq stride
# --------------------------------------------------------------------------------------
def walker_rhs(t: torch.Tensor, y: torch.Tensor, gamma: float = GAMMA) -> torch.Tensor:
    """``dy/dt`` of the passive walker; ``y = (theta, phi, theta_dot, phi_dot)``, shape ``(4,)``."""
    theta, phi, theta_dot, phi_dot = y.unbind(-1)
    s = torch.sin(theta - gamma)
    return torch.stack([theta_dot, phi_dot, s, s + torch.sin(phi) * (theta_dot * theta_dot - torch.cos(theta - gamma))])


def strike_event(t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Heel-strike event for ``odeint_event``: ``g = phi - 2 theta`` where ``theta < 0`` and
    ``g_dot = phi_dot - 2 theta_dot > 0``, else ``-1``.

    torchdiffeq stops at the first step end where the event's sign differs from its sign at the
    start, in either direction, then bisects on the step's interpolant (to ``atol`` in time);
    an event exactly zero at the start returns at once. Along a stride ``g`` starts at zero,
    rising, peaks, falls through zero at the scuff (near mid-stance, ``theta`` of either sign:
    -0.004 to +0.03 for ``v* + 1e-3 randn``), reaches its minimum and rises through zero at the
    strike. The guarded event is ``-1`` up to that minimum (nonzero at the start, blind to the
    scuff wherever ``theta`` is), then ``g < 0``: one sign change, ``g`` rising through zero with
    ``theta < 0``, the strike. (Guarding by ``theta < 0`` alone fails when the scuff comes after
    ``theta = 0``: the guard's switch from ``-1`` to ``g > 0`` would be a false event.)
    """
    g = y[1] - 2.0 * y[0]
    g_dot = y[3] - 2.0 * y[2]
    return torch.where((y[0] < 0.0) & (g_dot > 0.0), g, -torch.ones_like(g))


def scuff_event(t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """The mid-stance scuff for ``odeint_event``: ``g`` where ``g_dot < 0``, else ``+1`` (so the
    zero at the start, ``g`` rising, is no event); used only to record where the scuff falls."""
    g = y[1] - 2.0 * y[0]
    return torch.where(y[3] - 2.0 * y[2] < 0.0, g, torch.ones_like(g))


def _start_state(v) -> torch.Tensor:
    return torch.tensor(post_impact(v), dtype=torch.float64)


def tde_stride(v, *, rtol: float = TDE_TIGHT_RTOL, atol: float | None = None,
               method: str = TDE_METHOD) -> tuple[np.ndarray, float, float]:
    """One stride by ``torchdiffeq.odeint_event``: ``(v_next (2,), step_time, g at the event)``.

    ``v`` is one Poincare point ``(theta, theta_dot)``; NaNs if the located event is not a strike
    (``theta >= 0`` or ``|g| > 1e-6``).
    """
    from torchdiffeq import odeint_event

    atol = rtol * TDE_ATOL_PER_RTOL if atol is None else atol
    t0 = torch.zeros((), dtype=torch.float64)
    t_event, sol = odeint_event(walker_rhs, _start_state(v), t0, event_fn=strike_event,
                                method=method, rtol=rtol, atol=atol)
    theta, phi, theta_dot = (float(x) for x in sol[-1, :3])
    g = phi - 2.0 * theta
    if not (theta < 0.0 and abs(g) <= 1e-6):
        return np.full(2, np.nan), float("nan"), g
    return np.array([-theta, math.cos(2.0 * theta) * theta_dot]), float(t_event), g


def scuff_theta(v, *, rtol: float = TDE_TIGHT_RTOL) -> float:
    """``theta`` at the mid-stance scuff (``odeint_event`` on :func:`scuff_event`), for the record."""
    from torchdiffeq import odeint_event

    t0 = torch.zeros((), dtype=torch.float64)
    _, sol = odeint_event(walker_rhs, _start_state(v), t0, event_fn=scuff_event,
                          method=TDE_METHOD, rtol=rtol, atol=rtol * TDE_ATOL_PER_RTOL)
    return float(sol[-1, 0])


# --------------------------------------------------------------------------------------
# harness
# --------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=1)
def fixed_point() -> dict:
    """``newton_fixed_point`` from Garcia's values, once per process."""
    return newton_fixed_point(GARCIA_V_STAR)


def _fp_error(p_star: np.ndarray, v_star: np.ndarray) -> float:
    return float(np.abs(np.asarray(p_star) - v_star).max())


def _row(case: str, ours_sps: float, peer_sps: float, err_ours: float, err_peer: float, *, target: bool,
         **extra) -> dict:
    speedup = ours_sps / peer_sps
    met = bool(speedup >= RATIO_TARGET and err_ours < FP_ERROR_TARGET) if target else None
    return {"case": case, "ours_strides_per_s": ours_sps, "peer_strides_per_s": peer_sps, "speedup": speedup,
            "fixed_point_error_ours": err_ours, "fixed_point_error_peer": err_peer,
            "target": f">= {RATIO_TARGET:g}x" if target else None, "met": met, **extra}


def run(quick: bool = False, *, batch: int = 1024, scipy_states: int | None = None, tde_states: int | None = None,
        check_states: int | None = None, repeats: int | None = None, target: float | None = None,
        dts: tuple[float, ...] = TORCH_DTS, log: Callable[[str], None] | None = None) -> dict:
    """Run the benchmark; see the module docstring. Returns ``{"name", "check", "rows", "notes"}``.

    ``scipy_states`` / ``tde_states``: points in the peers' loops (default 32 / 8; quick 8 / 2);
    ``check_states``: first points of the torchdiffeq-vs-scipy agreement check (default 4; quick 2),
    which also takes ``LATE_SCUFF_STATE`` (a scuff at ``theta < 0``);
    ``repeats`` and ``target`` (seconds per sample) go to ``median_pair`` / ``median_time``.
    """
    from torchdiffeq import odeint_event  # noqa: F401  (fail early if the peer is missing)

    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    scipy_states = scipy_states or (8 if quick else 32)
    tde_states = tde_states or (2 if quick else 8)
    check_states = check_states or (2 if quick else 4)
    repeats = repeats or (5 if quick else 7)
    target = target or (0.05 if quick else 0.15)
    started = time.perf_counter()
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _run(batch, scipy_states, tde_states, check_states, repeats, target, dts, log, started)
    finally:
        torch.set_num_threads(previous_threads)


def _run(batch: int, scipy_states: int, tde_states: int, check_states: int, repeats: int, target: float,
         dts: tuple[float, ...], log: Callable[[str], None], started: float) -> dict:
    fp = fixed_point()
    v_star_np = np.array(fp["v_star"])
    v_star = torch.tensor([fp["v_star"]], dtype=torch.float64)
    v = walker_states(batch)
    points = v.numpy()
    n_sc, n_tde = min(scipy_states, batch), min(tde_states, batch)
    sc_subset, tde_subset = points[:n_sc], points[:n_tde]
    log(f"v* = ({v_star_np[0]:.14f}, {v_star_np[1]:.14f}), residual {fp['residual_inf']:.1e}")

    # -- ours: fixed-point error per dt, the headline dt --------------------------------
    walker = make_walker()
    torch_err = {dt: _stride_error(walker, v_star, dt) for dt in dts}
    eligible = [dt for dt in dts if torch_err[dt] < FP_ERROR_TARGET]
    dt = max(eligible) if eligible else min(dts)
    err_ours = torch_err[dt]

    def ours() -> None:
        with torch.no_grad(), no_validation():
            walker.stride(v, dt=dt)

    with torch.no_grad(), no_validation():
        v_next_t, step_time_t, fallen = walker.stride(v, dt=dt)
    log(f"ours: dt {dt:g} (fixed-point error {err_ours:.1e}); errors " +
        ", ".join(f"dt {d:g}: {e:.1e}" for d, e in torch_err.items()))

    # -- scipy: accuracy and standalone timing of each config ---------------------------
    scipy_out: dict[str, dict] = {}
    loops: dict[str, Callable[[], None]] = {}
    for method in SCIPY_METHODS:
        for rtol in SCIPY_RTOLS:
            atol = rtol * SCIPY_ATOL_PER_RTOL
            name = config_name(method, rtol)

            def loop(method: str = method, rtol: float = rtol, atol: float = atol) -> None:
                for x in sc_subset:
                    scipy_stride(x, method=method, rtol=rtol, atol=atol)

            loops[name] = loop
            seconds = median_time(loop, repeats=3, target=target, warmup=1)
            err = _fp_error(scipy_stride(v_star_np, method=method, rtol=rtol, atol=atol)[0], v_star_np)
            scipy_out[name] = {"method": method, "rtol": rtol, "atol": atol, "strides_per_s": n_sc / seconds,
                               "fixed_point_error": err}
            log(f"scipy {name}: {n_sc / seconds:.0f} strides/s standalone, fixed-point error {err:.1e}")
    matched, as_accurate = accuracy_matched(scipy_out, err_ours)
    ref12 = [scipy_stride(x, method="DOP853", rtol=RTOL_STAR, atol=RTOL_STAR * 1e-2) for x in points[:max(n_sc, 1)]]
    ref12_v = np.stack([r[0] for r in ref12])
    torch_vs_ref12 = float(np.abs(v_next_t[: len(ref12)].numpy() - ref12_v).max())

    # -- torchdiffeq: the event scheme against scipy; the tolerance matched to ours ------
    with torch.no_grad():
        check_pts = np.concatenate([points[:check_states], np.array([LATE_SCUFF_STATE])])
        tde_check = [tde_stride(x, rtol=TDE_TIGHT_RTOL) for x in check_pts]
        sc_check = [scipy_stride(x, method="DOP853", rtol=RTOL_STAR, atol=RTOL_STAR * 1e-2) for x in check_pts]
        dv = float(max(np.abs(a[0] - b[0]).max() for a, b in zip(tde_check, sc_check)))
        dtime = float(max(abs(a[1] - b[1]) for a, b in zip(tde_check, sc_check)))
        th_scuff = [scuff_theta(x) for x in check_pts]
        tde_err = {rtol: _fp_error(tde_stride(v_star_np, rtol=rtol)[0], v_star_np) for rtol in TDE_RTOLS}
        tde_ok = [r for r in TDE_RTOLS if tde_err[r] <= err_ours]
        tde_rtol = max(tde_ok) if tde_ok else min(TDE_RTOLS)
        tde_at_matched = [tde_stride(x, rtol=tde_rtol) for x in check_pts]
        dv_matched = float(max(np.abs(a[0] - b[0]).max() for a, b in zip(tde_at_matched, sc_check)))
    agreement = {"states": len(check_pts), "torchdiffeq": f"{TDE_METHOD} rtol {TDE_TIGHT_RTOL:g}",
                 "scipy": f"DOP853 rtol {RTOL_STAR:g}", "max_abs_diff_v": dv, "max_abs_diff_step_time": dtime,
                 "max_abs_g_at_event": float(max(abs(r[2]) for r in tde_check)),
                 "theta_at_scuff": th_scuff, "includes_scuff_at_negative_theta": bool(min(th_scuff) < 0),
                 f"max_abs_diff_v_at_rtol_{tde_rtol:g}": dv_matched,
                 "ok": bool(dv <= AGREEMENT_TOL and min(th_scuff) < 0)}
    log(f"torchdiffeq vs scipy on {len(check_pts)} states: max|dv| {dv:.1e}, max|dT| {dtime:.1e}; "
        f"theta at scuff: {', '.join(f'{t:+.4f}' for t in th_scuff)}; matched rtol {tde_rtol:g} "
        f"(fixed-point error {tde_err[tde_rtol]:.1e})")

    # -- paired timings ----------------------------------------------------------------
    rows = []
    scipy_refs = {"DOP853 rtol 1e-10": config_name("DOP853", 1e-10), "RK45 rtol 1e-10": config_name("RK45", 1e-10),
                  "accuracy-matched": matched}
    pair_cache: dict[str, tuple[float, float]] = {}
    for label, name in scipy_refs.items():
        if name not in pair_cache:
            pair_cache[name] = median_pair(ours, loops[name], repeats=repeats, target=target, warmup=1)
        t_ours, t_peer = pair_cache[name]
        case = f"ours dt={dt:g} B={batch} vs scipy {label}" + (f" ({name})" if label == "accuracy-matched" else "")
        rows.append(_row(case, batch / t_ours, n_sc / t_peer, err_ours, scipy_out[name]["fixed_point_error"],
                         target=True, peer="scipy", peer_config=name, peer_states=n_sc, dt=dt, batch=batch,
                         **({"peer_as_accurate": as_accurate} if label == "accuracy-matched" else {})))
        log(f"{case}: {rows[-1]['speedup']:.1f}x ({rows[-1]['ours_strides_per_s']:.0f} vs "
            f"{rows[-1]['peer_strides_per_s']:.0f} strides/s)")
    for label, rtol in (("accuracy-matched", tde_rtol), ("tight", TDE_TIGHT_RTOL)):
        if label == "tight" and rtol == tde_rtol:
            continue

        def tde_loop(rtol: float = rtol) -> None:
            with torch.no_grad():
                for x in tde_subset:
                    tde_stride(x, rtol=rtol)

        t_ours, t_peer = median_pair(ours, tde_loop, repeats=max(3, repeats - 2), target=target, warmup=1)
        config = f"{TDE_METHOD} rtol={rtol:g} atol={rtol * TDE_ATOL_PER_RTOL:g}"
        case = f"ours dt={dt:g} B={batch} vs torchdiffeq {label} ({config}, one sample at a time)"
        rows.append(_row(case, batch / t_ours, n_tde / t_peer, err_ours, tde_err[rtol], target=False,
                         peer="torchdiffeq", peer_config=config, peer_states=n_tde, dt=dt, batch=batch))
        log(f"{case}: {rows[-1]['speedup']:.1f}x ({rows[-1]['ours_strides_per_s']:.0f} vs "
            f"{rows[-1]['peer_strides_per_s']:.1f} strides/s)")

    check = {
        "fixed_point": {"v_star": fp["v_star"], "residual_inf": fp["residual_inf"], "method": fp["method"]},
        "fixed_point_error": {
            "ours": {f"dt={d:g}": e for d, e in torch_err.items()},
            "scipy": {name: r["fixed_point_error"] for name, r in scipy_out.items()},
            "torchdiffeq": {f"{TDE_METHOD} rtol={r:g}": e for r, e in tde_err.items()},
        },
        "headline_dt": dt, "headline_dt_below_target": bool(err_ours < FP_ERROR_TARGET),
        "accuracy_matched_scipy": {"config": matched, "as_accurate_as_ours": as_accurate},
        "accuracy_matched_torchdiffeq_rtol": tde_rtol,
        "torchdiffeq_vs_scipy": agreement,
        "ours_vs_scipy_dop853_rtol1e-12_max_abs_diff_v": torch_vs_ref12,
        "ours_fallen": int(fallen.sum()),
        "scipy_standalone_strides_per_s": {name: r["strides_per_s"] for name, r in scipy_out.items()},
        "elapsed_s": time.perf_counter() - started,
    }
    notes = [
        f"one stride = one step of the Poincare map; ours: plants.SimplestWalker.stride, RK4 dt {dt:g} (largest of "
        f"{', '.join(f'{d:g}' for d in dts)} with fixed-point error < {FP_ERROR_TARGET:g}), batch {batch}, float64, "
        "1 torch thread, no_grad, no_validation",
        f"scipy: solve_ivp + terminal event ('phi - 2 theta' rising, +1 while theta >= 0) looped over {n_sc} states, "
        "atol = rtol * 1e-2; the accuracy-matched config is the fastest (standalone timing) whose fixed-point error is "
        "<= ours; on the coarse rtol grid it is usually more accurate than ours, so that ratio is an upper bound",
        f"torchdiffeq: odeint_event, {TDE_METHOD}, one sample at a time over {n_tde} states (a batched odeint_event "
        "stops every sample at the first sample's event); event phi - 2 theta where theta < 0 and "
        "(phi - 2 theta)' > 0, else -1: nonzero at the start (an event that is zero there returns at once), blind "
        "to the mid-stance scuff (theta of either sign there), one sign change, at the strike; verified against "
        "scipy DOP853 rtol 1e-12, including a state whose scuff falls at theta < 0",
        "ratios come from ours and the peer sampled alternately (bench.timing.median_pair); the machine is shared, "
        "so absolute strides/s are provisional",
    ]
    return {"name": NAME, "check": check, "rows": rows, "notes": notes}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=NAME)
    p.add_argument("--quick", action="store_true", help="fewer states and repeats (under ~30 s)")
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--scipy-states", type=int, default=None)
    p.add_argument("--tde-states", type=int, default=None)
    args = p.parse_args(argv)
    result = run(args.quick, batch=args.batch, scipy_states=args.scipy_states, tde_states=args.tde_states)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
