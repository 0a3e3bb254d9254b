"""The chapter-4 experiments: one walk, the comparison from v0, basins and closed-loop stability."""

from __future__ import annotations

import math
import time

import torch

from plants import SimplestWalker, WalkRecord, fixed_point, full_fixed_point
from torchfield import no_validation

from .controllers import walker as make_walker
from .kmap import GAMMA

V0 = (0.02, -0.39)  # the thesis's start, near the most demanding corner of the map
CONVERGED = 1e-3  # |v_n - v_final| below this counts as at the fixed point


def step_gains(record: WalkRecord, b: int = 0) -> list[float]:
    """The gain in force at each step of sample ``b``: at t = 0, then just after each heel strike."""
    dt = float(record.t[1] - record.t[0])
    n = int(record.strikes[b])
    idx = [0] + [min(int(math.floor(float(t) / dt)) + 1, record.t.numel() - 1) for t in record.strike_times[b, :n]]
    return [float(record.gain[i, b]) for i in idx]


def _window_mean(t: torch.Tensor, torque2: torch.Tensor, start: float, end: float) -> float | None:
    """Mean of ``T^2`` over ``(start, end]`` by the right-endpoint rule on the grid (each step once)."""
    keep = (t[1:] > start + 1e-9) & (t[1:] <= end + 1e-9)
    if not bool(keep.any()):
        return None
    dt = float(t[1] - t[0])
    return float(torque2[1:][keep].sum() * dt / (int(keep.sum()) * dt))


def summarise(record: WalkRecord, v0: torch.Tensor, b: int = 0, v_star: torch.Tensor | None = None) -> dict:
    """The issue's JSON keys for sample ``b``, and the measures the thesis's claims are judged by.

    ``v_star``: the closed-loop fixed point (see :func:`gait`). Convergence is the first heel
    strike from which every later Poincare point lies within ``CONVERGED`` of it (``None`` if the
    walk never gets there, or without ``v_star``).
    """
    n = int(record.strikes[b])
    points = record.poincare[b, :n]
    final = points[-1] if n else v0[b]
    gains = step_gains(record, b)
    changes = [b_ - a for a, b_ in zip(gains, gains[1:])]
    settle = None
    if v_star is not None and not bool(record.fallen[b]):
        path = torch.cat([v0[b:b + 1], points])  # v0, then after each strike
        far = ((path - v_star.to(path)).norm(dim=1) >= CONVERGED).nonzero()
        settle = int(far[-1]) + 1 if far.numel() else 0
        settle = settle if settle <= n else None
    t = record.t
    torque2 = record.torque[:, b] ** 2
    end = float(t[-1])
    return {
        "walked": not bool(record.fallen[b]),
        "steps": n,
        "integral_tau2": float(record.effort[b]),
        "final_poincare": [float(x) for x in final],
        "k_phi": gains,
        "fall_time": None if not bool(record.fallen[b]) else float(record.fall_time[b]),
        "step_rises": sum(1 for c in changes if c > 1e-9),
        "largest_rise": max([0.0] + changes),
        "largest_step_change": max([0.0] + [abs(c) for c in changes]),
        "largest_jump_per_dt": float(record.gain[:, b].diff().abs().max()) if t.numel() > 1 else 0.0,
        "fixed_point": None if v_star is None else [float(x) for x in v_star],
        "final_distance_to_fixed_point": None if v_star is None else float((final - v_star.to(final)).norm()),
        "steps_to_converge": settle,
        "time_to_converge": None if settle is None else (0.0 if settle == 0
                                                          else float(record.strike_times[b, settle - 1])),
        "mean_tau2_first_20s": _window_mean(t, torque2, 0.0, min(20.0, end)),
        "mean_tau2_last_20s": _window_mean(t, torque2, end - 20.0, end) if end >= 20.0 else None,
    }


def evaluate(name: str, v0=V0, *, t_end: float = 100.0, dt: float = 0.01, record_hip: bool = False,
             kmap: torch.Tensor | None = None, settings=None, fixed_point: bool = False,
             multipliers: bool = True) -> tuple[dict, WalkRecord]:
    """Walk controller ``name`` from Poincare point ``v0`` for ``t_end``; ``(summary, record)``.

    ``fixed_point=True`` also finds the gait the walk settles on (:func:`gait`), for the
    convergence measures and the ``gait`` entry of the summary.
    """
    if not t_end >= dt:
        raise ValueError(f"`t_end` ({t_end}) must be at least one step `dt` ({dt})")
    walker = make_walker(name, kmap, settings)
    v = torch.tensor([list(v0)], dtype=walker.gamma.dtype)
    with torch.no_grad(), no_validation():
        record = walker.rollout(v, t_end=t_end, dt=dt, record_hip=record_hip or fixed_point)
    found = gait(walker, record, dt=dt, multipliers=multipliers) if fixed_point else None
    summary = summarise(record, v, v_star=None if found is None or not found["converged"]
                        else torch.tensor(found["fixed_point"], dtype=v.dtype))
    if found is not None:
        summary["gait"] = found
    return summary, record


def basin_grid(n: int, theta_max: float = 0.6, theta_dot_min: float = -0.6) -> torch.Tensor:
    """An ``n x n`` grid of Poincare points over ``[0, theta_max] x [theta_dot_min, 0]`` (1.5 times
    the map's region each way by default), ``(n*n, 2)`` row-major over theta0."""
    return torch.cartesian_prod(torch.linspace(0.0, theta_max, n, dtype=torch.float64),
                                torch.linspace(0.0, theta_dot_min, n, dtype=torch.float64))


def basin(name: str, *, n: int = 20, t_end: float = 100.0, dt: float = 0.02, chunk: int = 400,
          kmap: torch.Tensor | None = None, settings=None) -> dict:
    """Whether controller ``name`` walks ``t_end`` from each point of :func:`basin_grid` ``(n)``."""
    start = time.perf_counter()
    points = basin_grid(n)
    walker = make_walker(name, kmap, settings)
    walked = []
    with torch.no_grad(), no_validation():
        for part in points.split(chunk):
            walked.append(~walker.rollout(part, t_end=t_end, dt=dt).fallen)
    ok = torch.cat(walked)
    in_map = (points[:, 0] <= 0.4 + 1e-9) & (points[:, 1] >= -0.4 - 1e-9)
    return {"controller": name, "grid": n, "t_end": t_end, "dt": dt, "fraction": float(ok.double().mean()),
            "fraction_in_map_region": float(ok[in_map].double().mean()),
            "seconds": round(time.perf_counter() - start, 1), "points": points.tolist(), "walked": ok.tolist()}


def _passive_fixed_point(dt: float) -> dict:
    walker = SimplestWalker(gamma=GAMMA)
    with torch.no_grad():
        guess = walker.rollout(torch.tensor([[0.16, -0.16]], dtype=torch.float64), t_end=400.0, dt=0.02)
    n = int(guess.strikes[0])
    start = guess.poincare[:, n - 1] if n and not bool(guess.fallen[0]) else torch.tensor([[0.16, -0.16]])
    fp = fixed_point(walker, start.to(torch.float64), dt=dt)
    return _fp_dict(fp.v[0], float(fp.step_time[0]), fp.multipliers[0], float(fp.residual[0]), bool(fp.converged[0]))


def _fp_dict(v, period, multipliers, residual, converged, **extra) -> dict:
    mods = multipliers.abs()
    return {"fixed_point": [float(x) for x in v], "step_time": period,
            "multipliers": [[float(m.real), float(m.imag)] for m in multipliers[:4]],
            "spectral_radius": float(mods.max()), "stable": bool(mods.max() < 1), "residual": residual,
            "converged": converged, **extra}


def gait(walker, record: WalkRecord, *, dt: float, multipliers: bool = True, max_strides: int = 400) -> dict | None:
    """The closed-loop fixed point that the walk in ``record`` (sample 0) settles on, with its
    Floquet multipliers: Newton on the 2-D stride map, or on the full return map (Poincare
    point plus the gain schedule's state) for a gain with a state. ``None`` before any strike.

    With ``multipliers=False`` a gain with a state is instead followed stride by stride (no
    gradients) until a stride moves the state by under 1e-6 (within about 1e-5 of the point, at
    the SMNF's contraction of 0.87 per stride): far cheaper than
    Newton's 291-dimensional Jacobians, but without the multipliers."""
    n = int(record.strikes[0])
    if n == 0 or bool(record.fallen[0]):
        return None
    v_last = record.poincare[0, n - 1]
    if walker.hip is None or walker.hip.state_size == 0:
        fp = fixed_point(walker, v_last[None], dt=dt)
        gain = 0.0 if walker.hip is None else float(walker.hip.gain(fp.v)[0])
        return _fp_dict(fp.v[0], float(fp.step_time[0]), fp.multipliers[0], float(fp.residual[0]),
                        bool(fp.converged[0]), gain=gain)
    # the schedule's state just after the last strike, then a few strides of the full return map
    i = min(int(math.floor(float(record.strike_times[0, n - 1]) / dt)) + 1, record.t.numel() - 1)
    v, z = v_last, record.hip_states[i, 0]
    with torch.no_grad(), no_validation():
        followed = 0
        for _ in range(5 if multipliers else max_strides):
            followed += 1
            v_next, z_next, period, fallen = walker.return_map(v[None], z[None], dt=dt)
            if bool(fallen.any()):
                return None
            moved = float(torch.cat([v_next[0] - v, z_next[0] - z]).norm())
            v, z = v_next[0], z_next[0]
            if not multipliers and moved < 1e-6:
                break
    if not multipliers:
        c = walker.hip.schedule.context(v[None])
        return {"fixed_point": [float(x) for x in v], "step_time": float(period[0]), "residual": moved,
                "converged": moved < 1e-5, "strides_followed": followed, "method": "followed the return map",
                "gain": float(walker.hip.current_gain(z[None], c)[0])}
    with exact_firing(walker):
        fp = full_fixed_point(walker, v, z, dt=dt)
    c = walker.hip.schedule.context(fp.v[None])
    return _fp_dict(fp.v, fp.step_time, fp.multipliers, fp.residual, fp.converged,
                    state_dimension=int(fp.jacobian.shape[0]), gain=float(walker.hip.current_gain(fp.z[None], c)[0]))


def stability(name: str, *, dt: float = 0.01, kmap: torch.Tensor | None = None, settings=None) -> dict:
    """The closed-loop gait that controller ``name`` settles on from v0, its Floquet multipliers
    (eigenvalues of the return map's Jacobian, by autograd), and the passive walker's gait."""
    summary, _ = evaluate(name, t_end=100.0, dt=dt, kmap=kmap, settings=settings, fixed_point=True)
    if summary.get("gait") is None:
        return {"controller": name, "error": "the controller falls before it settles on a gait",
                "passive": _passive_fixed_point(dt)}
    return {"controller": name, "closed_loop": summary["gait"], "passive": _passive_fixed_point(dt),
            "final_poincare_100s": summary["final_poincare"],
            "final_distance_to_fixed_point": summary["final_distance_to_fixed_point"]}


class exact_firing:
    """Within the block, Heaviside units of ``module`` have (almost exactly) zero derivative: the
    surrogate is made steep enough to vanish off threshold. A lattice field's firing pattern does
    not change under a small perturbation unless a cell sits exactly at threshold, so this is
    the true linearisation of its flow, which a smooth surrogate would distort."""

    def __init__(self, module: torch.nn.Module, beta: float = 1e12) -> None:
        from torchfield import Heaviside

        self.units = [m for m in module.modules() if isinstance(m, Heaviside)]
        self.beta = beta

    def __enter__(self):
        self.saved = [u.beta for u in self.units]
        for u in self.units:
            u.beta = self.beta
        return self

    def __exit__(self, *exc):
        for u, b in zip(self.units, self.saved):
            u.beta = b
        return False
