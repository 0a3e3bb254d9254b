"""Chapter-4 walker experiments: the optimal-gain map and the SF, OSM and SMNF controllers.

    python -m train.walker kmap --out out/walker
    python -m train.walker evaluate --controller smnf --theta0 0.02 --theta-dot0 -0.39 --json run.json
    python -m train.walker compare --t-end 100 --out out/walker
    python -m train.walker basin --controller osm --grid 20
    python -m train.walker stability --controller smnf
    python -m train.walker tune --generations 12
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from pathlib import Path

import torch

from torchfield.allocator import reuse_freed_memory

from .controllers import COMPARED, NAMES
from .kmap import NODES, STEP, bisect_gains, disagreement, grid, haea_gains, monotonicity


def heat_map(kmap: torch.Tensor, path: Path, t_walk: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.6, 4.6))
    edge = (NODES - 0.5) * STEP
    image = ax.imshow(kmap.numpy(), origin="lower", cmap="viridis", extent=(0.0125, -edge, -0.0125, edge),
                      aspect="auto")
    fig.colorbar(image, ax=ax, label="smallest walking k_phi")
    ax.set(xlabel="theta_dot0 (rad/s)", ylabel="theta0 (rad)",
           title=f"Smallest walking gain (gamma 0.004, {t_walk:g} s)\nblank: no gain walks")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@contextlib.contextmanager
def double_precision():
    """The walker's events and maps run in float64; the caller's default dtype is restored after."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        yield
    finally:
        torch.set_default_dtype(previous)


def _kmap(args) -> dict:
    if not args.t_walk > 0 or not args.dt > 0 or args.iterations < 1:
        raise SystemExit("--t-walk and --dt must be positive and --iterations >= 1")
    start = time.perf_counter()
    with double_precision():
        gains, walkable = bisect_gains(grid(), k_max=args.k_max, iterations=args.iterations, t_walk=args.t_walk,
                                       dt=args.dt)
        seconds = time.perf_counter() - start
        haea, haea_seconds = None, None
        if args.haea_generations > 0:
            start = time.perf_counter()
            haea, _ = haea_gains(grid(), generations=args.haea_generations, k_max=args.k_max, t_walk=args.t_walk,
                                 dt=args.dt)
            haea_seconds = round(time.perf_counter() - start, 1)
    kmap = gains.reshape(NODES, NODES)
    args.out.mkdir(parents=True, exist_ok=True)
    report = {"t_walk": args.t_walk, "dt": args.dt, "k_max": args.k_max, "iterations": args.iterations,
              "bisection_seconds": round(seconds, 1), "walkable_nodes": int(walkable.sum()),
              "monotonicity": monotonicity(kmap),
              "kmap": [[None if v != v else round(float(v), 4) for v in row] for row in kmap]}
    if haea is not None:
        differ = disagreement(haea, gains).reshape(NODES, NODES)
        report["haea"] = {"generations": args.haea_generations, "seconds": haea_seconds,
                          "nodes_differing_over_5pct": int(differ.sum()),
                          "where": differ.nonzero().tolist(),
                          "kmap": [[None if v != v else round(float(v), 4) for v in row]
                                   for row in haea.reshape(NODES, NODES)]}
    (args.out / "kmap.json").write_text(json.dumps(report, indent=1) + "\n")
    heat_map(kmap, args.out / "fig4-1_kmap.png", args.t_walk)
    summary = {k: v for k, v in report.items() if k not in ("kmap", "haea")}
    if haea is not None:
        summary["haea_nodes_differing"] = report["haea"]["nodes_differing_over_5pct"]
        summary["haea_seconds"] = haea_seconds
    print(json.dumps(summary))
    return report


def _map_arg(args):
    from .gainmap import load_map

    return load_map(args.kmap) if getattr(args, "kmap", None) else None


def _evaluate(args) -> dict:
    from .experiments import evaluate

    with double_precision():
        summary, _ = evaluate(args.controller, (args.theta0, args.theta_dot0), t_end=args.t_end, dt=args.dt,
                              kmap=_map_arg(args), fixed_point=args.gait)
    text = json.dumps(summary, indent=1)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    print(json.dumps({k: v for k, v in summary.items() if k != "k_phi"}))
    return summary


def _compare(args) -> dict:
    from . import figures
    from .experiments import V0, evaluate
    from .gainmap import load_map

    names = list(COMPARED) + ["osm-shift"]
    table, records, seconds = {}, {}, {}
    with double_precision():
        kmap = load_map(args.kmap) if args.kmap else load_map()
        for name in names:
            start = time.perf_counter()
            table[name], records[name] = evaluate(name, V0, t_end=args.t_end, dt=args.dt, kmap=kmap,
                                                  record_hip=name == "smnf", fixed_point=True, multipliers=False)
            seconds[name] = round(time.perf_counter() - start, 2)
        sf = table["sf"]["integral_tau2"]
        ratios = {name: round(sf / table[name]["integral_tau2"], 2) for name in COMPARED if table[name]["walked"]}
        report = {"v0": list(V0), "t_end": args.t_end, "dt": args.dt, **table,
                  "effort_ratio_sf_over": ratios, "seconds": seconds}
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "compare.json").write_text(json.dumps(report, indent=1) + "\n")
        from .controllers import hip

        shown = {n: records[n] for n in COMPARED}
        figures.field_snapshots(records["smnf"], hip("smnf", kmap).schedule, args.out / "fig4-3_field.png")
        figures.gains_and_effort(records, args.out / "fig4-4_gain_effort.png")
        figures.poincare_sections(shown, kmap, args.out / "fig4-5_poincare.png")
        figures.states_after_strike(shown, args.out / "fig4-6_states.png")
        figures.gait_strip(records["smnf"], args.out / "gait_smnf.png", title="SMNF gait, first 8 s (colour: time)")
    print(json.dumps({n: {k: table[n][k] for k in ("walked", "steps", "integral_tau2")} for n in names}
                     | {"effort_ratio_sf_over": ratios, "seconds": seconds}))
    return report


def _basin(args) -> dict:
    from .experiments import basin
    from .figures import basin_picture

    with double_precision():
        result = basin(args.controller, n=args.grid, t_end=args.t_end, dt=args.dt, kmap=_map_arg(args))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"basin_{args.controller}.json").write_text(json.dumps(result) + "\n")
    basin_picture(result, args.out / f"basin_{args.controller}.png")
    print(json.dumps({k: v for k, v in result.items() if k not in ("points", "walked")}))
    return result


def _stability(args) -> dict:
    from .experiments import stability

    with double_precision():
        result = stability(args.controller, dt=args.dt, kmap=_map_arg(args))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result))
    return result


def _tune(args) -> dict:
    from .gainmap import load_map
    from .tuning import tune

    with double_precision():
        result = tune(load_map(args.kmap) if args.kmap else load_map(), generations=args.generations,
                      population=args.population, sigma=args.sigma, seed=args.seed, t_end=args.t_end,
                      t_check=args.t_check, dt=args.dt, out=args.out, resume=args.resume)
    print(json.dumps({k: v for k, v in result.items() if k != "settings"}))
    return result


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m train.walker", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    fmt = argparse.ArgumentDefaultsHelpFormatter

    km = sub.add_parser("kmap", help="the 17 x 17 optimal-gain map by batched bisection (and HAEA)",
                        formatter_class=fmt)
    km.add_argument("--t-walk", type=float, default=30.0, help="seconds a gain must keep the walker up")
    km.add_argument("--dt", type=float, default=0.02, help="RK4 step")
    km.add_argument("--k-max", type=float, default=400.0, help="largest gain searched")
    km.add_argument("--iterations", type=int, default=12, help="bisection steps")
    km.add_argument("--haea-generations", type=int, default=0,
                    help="also search the map with HAEA (population 8 per node, all in one batch) and report "
                         "where it differs from bisection by more than 5%%; 0 skips it")
    km.add_argument("--out", type=Path, default=Path("out/walker"))
    km.set_defaults(run=_kmap)

    def controller_args(p, default_dt):
        p.add_argument("--dt", type=float, default=default_dt, help="RK4 step")
        p.add_argument("--kmap", type=Path, default=None, help="a kmap.json to use instead of the shipped map")

    ev = sub.add_parser("evaluate", help="walk one controller from one Poincare point", formatter_class=fmt)
    ev.add_argument("--controller", choices=NAMES, required=True)
    ev.add_argument("--theta0", type=float, default=0.02)
    ev.add_argument("--theta-dot0", type=float, default=-0.39)
    ev.add_argument("--t-end", type=float, default=100.0)
    ev.add_argument("--json", type=Path, default=None, help="write the full result here")
    ev.add_argument("--gait", action="store_true", help="also find the fixed point the walk settles on, "
                                                        "its multipliers and the time to converge to it")
    controller_args(ev, 0.01)
    ev.set_defaults(run=_evaluate)

    cp = sub.add_parser("compare", help="every controller from v0 = (0.02, -0.39): table and figures 4-3 to 4-6",
                        formatter_class=fmt)
    cp.add_argument("--t-end", type=float, default=100.0)
    cp.add_argument("--out", type=Path, default=Path("out/walker"))
    controller_args(cp, 0.01)
    cp.set_defaults(run=_compare)

    ba = sub.add_parser("basin", help="fraction of a grid of starts (the map's region and beyond) that walks",
                        formatter_class=fmt)
    ba.add_argument("--controller", choices=NAMES, required=True)
    ba.add_argument("--grid", type=int, default=20, help="points per axis over theta0 in [0, 0.6], "
                                                          "theta_dot0 in [-0.6, 0]")
    ba.add_argument("--t-end", type=float, default=100.0)
    ba.add_argument("--out", type=Path, default=Path("out/walker"))
    controller_args(ba, 0.02)
    ba.set_defaults(run=_basin)

    st = sub.add_parser("stability", help="closed-loop fixed point and Floquet multipliers (and the passive gait's)",
                        formatter_class=fmt)
    st.add_argument("--controller", choices=NAMES, required=True)
    st.add_argument("--json", type=Path, default=None)
    controller_args(st, 0.01)
    st.set_defaults(run=_stability)

    tu = sub.add_parser("tune", help="tune the SMNF's time constant and kernels by CMA-ES (minimal effort from v0, "
                                     "no start lost)", formatter_class=fmt)
    tu.add_argument("--generations", type=int, default=12)
    tu.add_argument("--population", type=int, default=8)
    tu.add_argument("--sigma", type=float, default=0.4, help="initial CMA-ES step in log-parameter space")
    tu.add_argument("--seed", type=int, default=0)
    tu.add_argument("--t-end", type=float, default=100.0, help="length of the walk from v0 whose effort is minimised")
    tu.add_argument("--t-check", type=float, default=30.0, help="length of the walks from the check grid")
    tu.add_argument("--out", type=Path, default=Path("out/walker/tune"))
    tu.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    controller_args(tu, 0.02)
    tu.set_defaults(run=_tune)

    args = parser.parse_args(argv)
    reuse_freed_memory()  # keep freed tensor memory: batched steps run 1.5-3x faster (torchfield.allocator)
    for name in ("dt", "t_end", "t_walk"):
        if hasattr(args, name) and not getattr(args, name) > 0:
            parser.error(f"--{name.replace('_', '-')} must be positive")
    if hasattr(args, "t_end") and args.t_end < args.dt:
        parser.error(f"--t-end ({args.t_end}) must be at least one step --dt ({args.dt})")
    if getattr(args, "grid", 2) < 2:
        parser.error("--grid must be at least 2")
    return args.run(args)


if __name__ == "__main__":
    main()
