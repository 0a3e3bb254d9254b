"""The chapter-4 experiments: the gain map, one walk, the comparison from v0, basins and closed-loop stability.

The command line is ``python -m train.walker`` (``__main__.py``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from plants import SimplestWalker, WalkRecord, fixed_point, full_fixed_point
from plants.walker import V0
from torchfield import no_validation
from torchfield.validation import check_finite

from ..problems.problem import Evaluation, Problem
from ..runs.distributed import workers_for
from ..runs.report import write_json
from .controllers import COMPARED, SMNF_NAMES, WIDE_NAMES, hip, settings_hash
from .controllers import walker as make_walker
from .kmap import GAMMA, NODES, bisect_gains, disagreement, grid, haea_gains, monotonicity
from .smnf import SMNFSettings

CONVERGED = 1e-3  # |v_n - v_final| below this counts as at the fixed point
# the thesis's table, the literal map reading beside it, and the controllers on the wide map
WALKED_IN_COMPARE = (*COMPARED, "osm-shift", *WIDE_NAMES)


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
    """The summary of sample ``b`` that ``evaluate`` reports, with the measures the thesis's claims are judged by.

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


def evaluate(name: str, v0: Sequence[float] = V0, *, t_end: float = 100.0, dt: float = 0.01,
             record_hip: bool = False, kmap: torch.Tensor | None = None, settings: SMNFSettings | None = None,
             fixed_point: bool = False,
             multipliers: bool = True) -> tuple[dict, WalkRecord]:
    """Walk controller ``name`` from Poincare point ``v0`` for ``t_end``; ``(summary, record)``.

    ``fixed_point=True`` also finds the gait the walk settles on (:func:`gait`), for the
    convergence measures and the ``gait`` entry of the summary.
    """
    if not t_end >= dt:
        raise ValueError(f"`t_end` ({t_end}) must be at least one step `dt` ({dt})")
    walker = make_walker(name, kmap, settings)
    v = torch.tensor([list(v0)], dtype=walker.gamma.dtype)
    check_finite(v, "v0", always=True, fix="start from a finite Poincare point (theta+, theta_dot+)")
    with torch.no_grad(), no_validation():  # checked once here, not at every step
        record = walker.rollout(v, t_end=t_end, dt=dt, record_hip=record_hip or fixed_point)
    found = gait(walker, record, dt=dt, multipliers=multipliers) if fixed_point else None
    summary = summarise(record, v, v_star=None if found is None or not found["converged"]
                        else torch.tensor(found["fixed_point"], dtype=v.dtype))
    if found is not None:
        summary["gait"] = found
    return summary, record


def _rounded(kmap: torch.Tensor) -> list[list[float | None]]:
    """The map's rows for JSON: gains to 4 decimals, ``None`` where no gain walks."""
    return [[None if v != v else round(float(v), 4) for v in row] for row in kmap]


def gain_map(out: Path, *, t_walk: float = 30.0, dt: float = 0.02, k_max: float = 400.0, iterations: int = 12,
             haea_generations: int = 0, nodes: int = NODES) -> tuple[dict, torch.Tensor]:
    """The ``nodes x nodes`` optimal-gain map (default 17 x 17) by batched bisection, and with
    ``haea_generations > 0`` by HAEA too.

    Writes ``out/kmap.json`` (the format :func:`~train.walker.gainmap.load_map` reads) and
    returns ``(report, kmap)``; ``report["haea"]`` says where HAEA's map differs from
    bisection's by more than 5%.
    """
    start = time.perf_counter()
    points = grid(nodes=nodes)
    gains, walkable = bisect_gains(points, k_max=k_max, iterations=iterations, t_walk=t_walk, dt=dt)
    seconds = time.perf_counter() - start
    kmap = gains.reshape(nodes, nodes)
    report = {"t_walk": t_walk, "dt": dt, "k_max": k_max, "iterations": iterations, "nodes": nodes,
              "bisection_seconds": round(seconds, 1), "walkable_nodes": int(walkable.sum()),
              "monotonicity": monotonicity(kmap), "kmap": _rounded(kmap)}
    if haea_generations > 0:
        start = time.perf_counter()
        haea, _ = haea_gains(points, generations=haea_generations, k_max=k_max, t_walk=t_walk, dt=dt)
        differ = disagreement(haea, gains).reshape(nodes, nodes)
        report["haea"] = {"generations": haea_generations, "seconds": round(time.perf_counter() - start, 1),
                          "nodes_differing_over_5pct": int(differ.sum()), "where": differ.nonzero().tolist(),
                          "kmap": _rounded(haea.reshape(nodes, nodes))}
    write_json(out / "kmap.json", report, indent=1)
    return report, kmap


def compare(out: Path, kmap: torch.Tensor, *, t_end: float = 100.0, dt: float = 0.01) -> dict:
    """Every controller of :data:`WALKED_IN_COMPARE` from ``V0`` (``kmap`` for those that read the 17 x 17
    map; the wide ones read the shipped wide map).

    Writes ``out/compare.json`` (each controller's summary, the effort ratios SF / controller,
    seconds per walk) and figures 4-3 to 4-6 and the SMNF's gait strip; returns the JSON's content.
    """
    from . import figures

    table, records, seconds = {}, {}, {}
    for name in WALKED_IN_COMPARE:
        start = time.perf_counter()
        table[name], records[name] = evaluate(name, V0, t_end=t_end, dt=dt, kmap=None if name in WIDE_NAMES else kmap,
                                              record_hip=name == "smnf", fixed_point=True, multipliers=False)
        seconds[name] = round(time.perf_counter() - start, 2)
    sf = table["sf"]["integral_tau2"]
    ratios = {name: round(sf / table[name]["integral_tau2"], 2) for name in (*COMPARED, *WIDE_NAMES)
              if table[name]["walked"]}
    report = {"v0": list(V0), "t_end": t_end, "dt": dt, **table, "effort_ratio_sf_over": ratios, "seconds": seconds}
    write_json(out / "compare.json", report, indent=1)
    shown = {n: records[n] for n in (*COMPARED, *WIDE_NAMES)}
    figures.field_snapshots(records["smnf"], hip("smnf", kmap).law, out / "fig4-3_field.png")
    figures.gains_and_effort(records, out / "fig4-4_gain_effort.png")
    figures.poincare_sections(shown, kmap, out / "fig4-5_poincare.png")
    figures.states_after_strike(shown, out / "fig4-6_states.png")
    figures.gait_strip(records["smnf"], out / "gait_smnf.png", title="SMNF gait, first 8 s (colour: time)")
    return report


def basin_grid(n: int, theta_max: float = 0.6, theta_dot_min: float = -0.6) -> torch.Tensor:
    """An ``n x n`` grid of Poincare points over ``[0, theta_max] x [theta_dot_min, 0]`` (1.5 times
    the map's region each way by default), ``(n*n, 2)`` row-major over theta0."""
    return torch.cartesian_prod(torch.linspace(0.0, theta_max, n, dtype=torch.float64),
                                torch.linspace(0.0, theta_dot_min, n, dtype=torch.float64))


class Walks(Problem):
    """Whether ``walker`` walks ``t_end`` seconds from each of a batch of Poincare points ``(P, 2)``:
    fitness 1 where it does, 0 where it falls. Each point walks on its own, so the batch can be
    split (Ray workers evaluate a basin's starts as they evaluate a population)."""

    dim = 2

    def __init__(self, walker: SimplestWalker, *, t_end: float, dt: float) -> None:
        self.walker, self.t_end, self.dt = walker, t_end, dt

    def evaluate(self, population: torch.Tensor) -> Evaluation:
        with torch.no_grad(), no_validation():
            fallen = self.walker.rollout(population, t_end=self.t_end, dt=self.dt).fallen
        return Evaluation((~fallen).to(population.dtype), torch.zeros_like(fallen))


def basin(name: str, *, n: int = 20, t_end: float = 100.0, dt: float = 0.02, chunk: int = 400,
          kmap: torch.Tensor | None = None, settings: SMNFSettings | None = None) -> dict:
    """Whether controller ``name`` walks ``t_end`` from each point of :func:`basin_grid` ``(n)``,
    ``chunk`` points at a time (split over the Ray workers of :func:`train.runs.distributed.evaluate_on`)."""
    start = time.perf_counter()
    points = basin_grid(n)
    walker = make_walker(name, kmap, settings)
    with workers_for(Walks(walker, t_end=t_end, dt=dt)) as walks:
        ok = torch.cat([walks.evaluate(part).fitness > 0 for part in points.split(chunk)])
    in_map = (points[:, 0] <= 0.4 + 1e-9) & (points[:, 1] >= -0.4 - 1e-9)
    used = walker.hip.law.settings if name in SMNF_NAMES else None
    return {"controller": name, "grid": n, "t_end": t_end, "dt": dt, "settings_hash": settings_hash(used),
            "fraction": float(ok.double().mean()),
            "fraction_in_map_region": float(ok[in_map].double().mean()),
            "seconds": round(time.perf_counter() - start, 1), "points": points.tolist(), "walked": ok.tolist()}


def _passive_fixed_point(dt: float) -> dict:
    """The passive walker's gait on the chapter's slope (no hip torque), found from a long walk."""
    walker = SimplestWalker(gamma=GAMMA)
    with torch.no_grad():
        guess = walker.rollout(torch.tensor([[0.16, -0.16]], dtype=torch.float64), t_end=400.0, dt=0.02)
    n = int(guess.strikes[0])
    start = guess.poincare[:, n - 1] if n and not bool(guess.fallen[0]) else torch.tensor([[0.16, -0.16]])
    fp = fixed_point(walker, start.to(torch.float64), dt=dt)
    return _fp_dict(fp.v[0], float(fp.step_time[0]), fp.multipliers[0], float(fp.residual[0]), bool(fp.converged[0]))


def _fp_dict(v: torch.Tensor, period: float, multipliers: torch.Tensor, residual: float, converged: bool,
             **extra: Any) -> dict:
    """A fixed point, its step time and leading Floquet multipliers (as ``[real, imag]``) for JSON."""
    mods = multipliers.abs()
    return {"fixed_point": [float(x) for x in v], "step_time": period,
            "multipliers": [[float(m.real), float(m.imag)] for m in multipliers[:4]],
            "spectral_radius": float(mods.max()), "stable": bool(mods.max() < 1), "residual": residual,
            "converged": converged, **extra}


def gait(walker: SimplestWalker, record: WalkRecord, *, dt: float, multipliers: bool = True,
         max_strides: int = 400) -> dict | None:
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
        c = walker.hip.law.context(v[None])
        return {"fixed_point": [float(x) for x in v], "step_time": float(period[0]), "residual": moved,
                "converged": moved < 1e-5, "strides_followed": followed, "method": "followed the return map",
                "gain": float(walker.hip.current_gain(z[None], c)[0])}
    with exact_firing(walker):
        fp = full_fixed_point(walker, v, z, dt=dt)
    c = walker.hip.law.context(fp.v[None])
    return _fp_dict(fp.v, fp.step_time, fp.multipliers, fp.residual, fp.converged,
                    state_dimension=int(fp.jacobian.shape[0]), gain=float(walker.hip.current_gain(fp.z[None], c)[0]))


def stability(name: str, *, dt: float = 0.01, kmap: torch.Tensor | None = None,
              settings: SMNFSettings | None = None) -> dict:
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

    def __enter__(self) -> exact_firing:
        self.saved = [u.beta for u in self.units]
        for u in self.units:
            u.beta = self.beta
        return self

    def __exit__(self, *exc: object) -> bool:
        for u, b in zip(self.units, self.saved):
            u.beta = b
        return False
