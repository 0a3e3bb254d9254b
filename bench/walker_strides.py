"""Walker strides: the batched ``SimplestWalker.stride`` against scipy's ``solve_ivp`` and torchdiffeq.

One stride is one step of the Poincare map ``P: v -> v'`` of Garcia's passive walker (gamma
0.009, float64), ``v = (theta, theta_dot)`` just after a heel strike. The state ``y = (theta,
phi, theta_dot, phi_dot)`` starts at ``(theta, 2 theta, theta_dot, (1 - cos 2 theta) theta_dot)``
and follows

    theta_dd = sin(theta - gamma),   phi_dd = sin(theta - gamma) + sin(phi) (theta_dot^2 - cos(theta - gamma))

until the heel strike, ``g = phi - 2 theta`` crossing zero rising with ``theta < 0``; then
``v' = (-theta, cos(2 theta) theta_dot)``. ``g`` is zero at the start and crosses zero once
more, falling, near mid-stance (the swing foot scuffs, at ``theta`` of either sign): neither is
a strike.

Accuracy is the fixed-point error ``|P(v*) - v*|_inf`` of each configuration, ``v*`` the fixed
point of the continuous map (Newton on scipy DOP853 at rtol 1e-12), and the per-sample
difference from that tight reference. All configurations are timed in turn in one run; each
ratio is ours (strides/s over a batch) over the peer's (a loop over the first few states).
Target: 100x at a fixed-point error below 1e-6.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.integrate import solve_ivp

from plants import SimplestWalker
from plants.accuracy import DEFAULT_TOL, choose
from torchfield import no_validation

from .timing import medians, threads, top_ops

NAME = "walker strides vs scipy and torchdiffeq"
GAMMA = 0.009
GARCIA_V_STAR = (0.20031090, -0.19983247)  # Garcia et al. 1998, 8 digits
DTS = (0.2, 0.1, 0.05)
SCIPY = tuple((method, rtol) for method in ("DOP853", "RK45") for rtol in (1e-6, 1e-8, 1e-10)) + (("RK45", 1e-9),)
DEFAULT_PEER, DEFAULT_TARGET = "RK45 rtol=1e-09", 100.0  # the default stride() against this loop
TDE_RTOLS = (1e-6, 1e-7, 1e-8, 1e-9, 1e-10)  # dopri5; atol = rtol * 1e-2 on every peer
REF_RTOL = 1e-12  # the tight scipy reference (DOP853)
ERROR_TARGET, RATIO_TARGET = 1e-6, 100.0
AGREEMENT_TOL = 1e-8  # torchdiffeq at rtol 1e-10 against the reference, per component of v'
LATE_SCUFF_STATE = (0.19726432, -0.20043075)  # its scuff falls at theta = -0.0037, after mid-stance


def post_impact(v) -> list[float]:
    """The full state just after a heel strike at the Poincare point ``v = (theta, theta_dot)``."""
    theta, theta_dot = float(v[0]), float(v[1])
    return [theta, 2.0 * theta, theta_dot, (1.0 - math.cos(2.0 * theta)) * theta_dot]


def _rhs(t: float, y) -> list[float]:
    theta, phi, theta_dot, phi_dot = y
    s = math.sin(theta - GAMMA)
    return [theta_dot, phi_dot, s, s + math.sin(phi) * (theta_dot * theta_dot - math.cos(theta - GAMMA))]


def _strike(t: float, y) -> float:
    """``phi - 2 theta`` with the swing foot ahead; ``+1`` (no event) while ``theta >= 0``, so the
    start and the mid-stance scuff cannot trigger it."""
    return y[1] - 2.0 * y[0] if y[0] < 0.0 else 1.0


_strike.terminal, _strike.direction = True, 1


def scipy_stride(v, method: str = "DOP853", rtol: float = REF_RTOL) -> np.ndarray:
    """One stride by ``solve_ivp`` with a terminal event: ``v'`` ``(2,)``, NaN if no strike within 10 s."""
    sol = solve_ivp(_rhs, (0.0, 10.0), post_impact(v), method=method, events=_strike, rtol=rtol, atol=rtol * 1e-2)
    if sol.status != 1:
        return np.full(2, np.nan)
    theta, theta_dot = sol.y_events[0][0][0], sol.y_events[0][0][2]
    return np.array([-theta, math.cos(2.0 * theta) * theta_dot])


def continuous_fixed_point(guess=GARCIA_V_STAR, h: float = 1e-6) -> tuple[np.ndarray, float]:
    """``v*`` of the continuous map by Newton on :func:`scipy_stride` at rtol 1e-12 (central-difference
    Jacobian), and its residual ``|P(v*) - v*|_inf``."""
    v = np.array(guess, dtype=float)
    for _ in range(6):
        r = scipy_stride(v) - v
        if np.abs(r).max() < 1e-13:
            break
        jac = np.stack([(scipy_stride(v + e) - scipy_stride(v - e)) / (2 * h) for e in np.eye(2) * h], axis=1)
        v = v - np.linalg.solve(jac - np.eye(2), r)
    return v, float(np.abs(scipy_stride(v) - v).max())


def walker_rhs(t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``dy/dt`` of the passive walker for torchdiffeq, ``y`` of shape ``(4,)``."""
    theta, phi, theta_dot, phi_dot = y.unbind(-1)
    s = torch.sin(theta - GAMMA)
    return torch.stack([theta_dot, phi_dot, s, s + torch.sin(phi) * (theta_dot * theta_dot - torch.cos(theta - GAMMA))])


def strike_event(t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``g = phi - 2 theta`` where ``theta < 0`` and ``g`` rises, else ``-1``.

    ``odeint_event`` stops at the first sign change of the event from its sign at the start, in
    either direction, and returns at once if it is zero there. Along a stride ``g`` starts at
    zero, rises, falls through zero at the scuff, reaches a minimum and rises through zero at the
    strike; the guarded event is ``-1`` up to that minimum, then ``g < 0``, so its one sign
    change is the strike. (A guard on ``theta < 0`` alone fails when the scuff comes after
    ``theta = 0``: the switch from ``-1`` to ``g > 0`` would be an event.)
    """
    g, g_dot = y[1] - 2.0 * y[0], y[3] - 2.0 * y[2]
    return torch.where((y[0] < 0.0) & (g_dot > 0.0), g, -torch.ones_like(g))


def tde_stride(v, rtol: float) -> np.ndarray:
    """One stride by ``torchdiffeq.odeint_event`` (dopri5), one sample: ``v'`` ``(2,)``.

    A batched ``odeint_event`` would stop every sample at the first sample's event.
    """
    from torchdiffeq import odeint_event

    y0 = torch.tensor(post_impact(v), dtype=torch.float64)
    _, sol = odeint_event(walker_rhs, y0, torch.zeros((), dtype=torch.float64), event_fn=strike_event,
                          method="dopri5", rtol=rtol, atol=rtol * 1e-2)
    theta, theta_dot = float(sol[-1, 0]), float(sol[-1, 2])
    return np.array([-theta, math.cos(2.0 * theta) * theta_dot])


def make_walker(method: str | None = "rk4") -> SimplestWalker:
    """The passive walker, built under a float64 default dtype (built in float32 and then cast, its
    gamma would be float32's 0.0089999996, which moves the fixed point by about 1e-9)."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        return SimplestWalker(gamma=GAMMA, method=method)
    finally:
        torch.set_default_dtype(previous)


def walker_states(batch: int, seed: int = 0) -> torch.Tensor:
    """Garcia's ``v* + 1e-3 randn`` (seeded), ``(batch, 2)`` float64; the first rows do not depend on ``batch``."""
    noise = torch.randn(batch, 2, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return torch.tensor([GARCIA_V_STAR], dtype=torch.float64) + 1e-3 * noise


def _configs(walker: SimplestWalker, batches: tuple[int, ...], dts: tuple[float, ...], n_sc: int, n_tde: int,
             v_star: np.ndarray) -> list[dict]:
    """Every configuration: a label, its timed function, states per call, and its accuracy."""
    points = walker_states(max(batches)).numpy()
    ref = np.stack([scipy_stride(x) for x in points[:n_sc]])
    out = []
    for dt in dts:
        for batch in batches if dt == max(dts) else batches[:1]:
            v = torch.from_numpy(points[:batch])
            v_next, _, fallen = walker.stride(v, dt=dt)
            p_star = walker.stride(torch.from_numpy(v_star[None]), dt=dt)[0][0].numpy()
            out.append({"side": "ours", "config": f"rk4 dt={dt:g} B={batch}", "dt": dt, "states": batch,
                        "fn": lambda v=v, dt=dt: walker.stride(v, dt=dt), "fallen": int(fallen.sum()),
                        "error": float(np.abs(p_star - v_star).max()),
                        "diff": float(np.abs(v_next[:n_sc].numpy() - ref).max())})
    v = torch.from_numpy(points[:batches[0]])  # the default: method and step chosen for plants.accuracy.DEFAULT_TOL
    default = make_walker(None)
    v_next, _, fallen = default.stride(v)
    integrator, dt = choose(default, v, DEFAULT_TOL)
    p_star = default.stride(torch.from_numpy(v_star[None]))[0][0].numpy()
    out.append({"side": "ours", "config": f"default stride() ({integrator.name}, tol {DEFAULT_TOL:g}: dt={dt:g}) "
                f"B={batches[0]}", "dt": dt, "states": batches[0], "fn": lambda v=v: default.stride(v),
                "fallen": int(fallen.sum()),
                "error": float(np.abs(p_star - v_star).max()), "default": True,
                "diff": float(np.abs(v_next[:n_sc].numpy() - ref).max())})
    for method, rtol in SCIPY:
        sub = points[:n_sc]
        out.append({"side": "scipy", "config": f"{method} rtol={rtol:g}", "states": n_sc,
                    "fn": lambda m=method, r=rtol, sub=sub: [scipy_stride(x, m, r) for x in sub],
                    "error": float(np.abs(scipy_stride(v_star, method, rtol) - v_star).max()),
                    "diff": float(np.abs(np.stack([scipy_stride(x, method, rtol) for x in sub]) - ref).max())})
    for rtol in TDE_RTOLS:
        sub = points[:n_tde]
        out.append({"side": "torchdiffeq", "config": f"dopri5 rtol={rtol:g}", "states": n_tde,
                    "fn": lambda r=rtol, sub=sub: [tde_stride(x, r) for x in sub],
                    "error": float(np.abs(tde_stride(v_star, rtol) - v_star).max()),
                    "diff": float(np.abs(np.stack([tde_stride(x, rtol) for x in sub]) - ref[:n_tde]).max())})
    return out


def _matched(configs: list[dict], side: str, error: float) -> tuple[dict, bool]:
    """The fastest ``side`` configuration at least as accurate as ``error``, and True; if there is
    none, the most accurate one, and False (a ratio against it is then a lower bound)."""
    peers = [c for c in configs if c["side"] == side]
    ok = [c for c in peers if c["error"] <= error]
    if ok:
        return max(ok, key=lambda c: c["rate"]), True
    return min(peers, key=lambda c: c["error"]), False


def _row(c: dict, timed: list[dict]) -> dict:
    """A table row; ours carry the ratios to scipy's two rtol-1e-10 loops and to the matched peers."""
    row = {"side": c["side"], "config": c["config"], "strides_per_s": c["rate"], "fixed_point_error": c["error"],
           "max_abs_diff_vs_ref": c["diff"]}
    if c["side"] != "ours":
        return row
    rate = {p["config"]: p["rate"] for p in timed}
    if c.get("default"):
        ratio = c["rate"] / rate[DEFAULT_PEER]
        return {**row, f"x {DEFAULT_PEER}": ratio, "target": f">= {DEFAULT_TARGET:g}x {DEFAULT_PEER}",
                "met": ratio >= DEFAULT_TARGET and c["error"] <= DEFAULT_TOL}
    matched, as_accurate = _matched(timed, "scipy", c["error"])
    tde_matched, _ = _matched(timed, "torchdiffeq", c["error"])
    return {**row, **{f"x {name}": c["rate"] / rate[name] for name in ("DOP853 rtol=1e-10", "RK45 rtol=1e-10")},
            "x matched scipy": c["rate"] / matched["rate"],
            "matched scipy": matched["config"] + ("" if as_accurate else " (less accurate)"),
            "x matched torchdiffeq": c["rate"] / tde_matched["rate"],
            "target": f">= {RATIO_TARGET:g}x matched, error < {ERROR_TARGET:g}",
            "met": c["error"] < ERROR_TARGET and c["rate"] / matched["rate"] >= RATIO_TARGET}


def run(quick: bool = False, batches: tuple[int, ...] = (1024, 4096), dts: tuple[float, ...] = DTS,
        scipy_states: int | None = None, tde_states: int | None = None) -> dict:
    """Check the references, then time every configuration in turn (one torch thread, no grad, no
    validation); rows for ours carry the side-by-side ratios."""
    n_sc = min(scipy_states or (8 if quick else 32), min(batches))
    n_tde = min(tde_states or (2 if quick else 8), n_sc)
    repeats, target = (3, 0.03) if quick else (7, 0.15)
    v_star, residual = continuous_fixed_point()
    with threads(1), torch.no_grad(), no_validation():
        walker = make_walker()
        configs = _configs(walker, batches, dts, n_sc, n_tde, v_star)
        # the torchdiffeq event against the reference, on a state whose scuff falls at theta < 0 too
        checked = np.concatenate([walker_states(2).numpy(), [LATE_SCUFF_STATE]])
        agreement = max(np.abs(tde_stride(x, 1e-10) - scipy_stride(x)).max() for x in checked)
        # of torchdiffeq, the rtol matched to the headline dt and the tightest are timed
        ours = [c for c in configs if c["side"] == "ours"]
        eligible = [c for c in ours if c["error"] < ERROR_TARGET and c["states"] == batches[0] and not c.get("default")]
        head = max(eligible, key=lambda c: c["dt"]) if eligible else ours[-1]
        tde = [c for c in configs if c["side"] == "torchdiffeq"]
        fit = [c for c in tde if c["error"] <= head["error"]]
        tde_timed = [max(fit, key=lambda c: c["error"]) if fit else tde[-1]]  # the loosest as accurate as ours
        tde_timed += [tde[-1]] if tde_timed[0] is not tde[-1] else []
        timed = [c for c in configs if c["side"] != "torchdiffeq"] + tde_timed
        for c, seconds in zip(timed, medians([c["fn"] for c in timed], repeats=repeats, target=target)):
            c["rate"] = c["states"] / seconds
        profile = top_ops(head["fn"], calls=1)
    rows = [_row(c, timed) for c in timed]
    check = {"v_star_residual": residual, "v_star_vs_garcia": float(np.abs(v_star - GARCIA_V_STAR).max()),
             "torchdiffeq_vs_ref": float(agreement), "ours_fallen": sum(c["fallen"] for c in ours),
             "headline_dt": head["dt"], "headline_error": head["error"]}
    check["passed"] = (residual < 1e-10 and check["v_star_vs_garcia"] < 1e-7 and agreement < AGREEMENT_TOL
                       and check["ours_fallen"] == 0 and head["error"] < ERROR_TARGET)
    notes = [
        f"ours: SimplestWalker.stride, RK4 with in-step event location, float64; scipy: solve_ivp with a terminal "
        f"event over {n_sc} states; torchdiffeq: odeint_event one sample at a time over {n_tde} states (a "
        "batched call stops every sample at the first event), with the guarded event of strike_event",
        "matched = the fastest peer configuration whose fixed-point error is no worse than ours (on the coarse "
        "rtol grid it is often more accurate, so the ratio leans in ours' favour); max_abs_diff_vs_ref is per "
        f"sample against scipy DOP853 rtol {REF_RTOL:g} on the scipy states",
        f"one stride at dt {head['dt']:g}, batch {head['states']}: {profile}",
    ]
    return {"name": NAME, "check": check, "rows": rows, "notes": notes}
