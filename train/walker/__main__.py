"""Chapter-4 walker experiments: the optimal-gain map and the SF, OSM and SMNF controllers.

    python -m train.walker kmap --out out/walker
    python -m train.walker evaluate --controller smnf --theta0 0.02 --theta-dot0 -0.39 --json run.json
    python -m train.walker compare --t-end 100 --out out/walker
    python -m train.walker basin --controller osm --grid 20
    python -m train.walker stability --controller smnf
    python -m train.walker tune --generations 12
    python -m train.walker gradients --t-end 5 30 --firing 10 heaviside
    python -m train.walker curves out/walker/tune out/walker/tune-bptt --out out/walker
    python -m train.walker nodes --controller osm smnf smnf-wide
    python -m train.walker tune-front --w-basin 10 --out out/walker/front/b10
    python -m train.walker pareto --runs out/walker/front/b10 --out out/walker

Every command runs in float64 (the walker's events and maps need it); the caller's default
dtype is restored after.
"""

from __future__ import annotations

import argparse
import contextlib
import json
from collections.abc import Iterator
from pathlib import Path

import torch

from ..runs.cli import (
    CommandLine,
    Option,
    at_least,
    finite,
    firing_rate,
    non_negative,
    option,
    positive,
    positive_at_most,
    ray_workers,
    seed,
    tensorboard,
    writable_file,
    writable_folder,
)
from ..runs.report import write_json
from .controllers import NAMES


@contextlib.contextmanager
def double_precision() -> Iterator[None]:
    """The walker's events and maps run in float64; the caller's default dtype is restored after."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        yield
    finally:
        torch.set_default_dtype(previous)


cli = CommandLine("python -m train.walker", __doc__.splitlines()[0], context=double_precision)
main = cli.main

OUT = option("--out", type=Path, default=Path("out/walker"), help="folder for the JSON and figures")
CONTROLLER = option("--controller", choices=NAMES, required=True, help="the swing-leg controller")
KMAP = option("--kmap", type=Path, default=None,
              help="a kmap.json to use instead of the shipped map (for osm-wide and smnf-wide a wide map, "
                   "kmap --nodes 25, instead of the shipped wide one)")


def _t_end(default: float, help: str = "length of the walk (s)") -> Option:
    return option("--t-end", type=positive, default=default, help=help)


class _Given(argparse.Action):
    """Stores the value and notes that the option was given (``args.<dest>_given``)."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        setattr(namespace, self.dest, values)
        setattr(namespace, f"{self.dest}_given", True)


WALK_DT_MAX = 0.1  # s: the walker environment's longest control period; RK4 on a field's walk past it is
# far off (dt 0.5 gave 12 times the effort of dt 0.01)


def _dt(default: float) -> Option:
    return option("--dt", type=positive_at_most(WALK_DT_MAX), default=default, action=_Given,
                  help=f"integration step (s), at most {WALK_DT_MAX:g} (as the walker environment; --tol "
                       "chooses longer steps where they are accurate)")


TOL = option("--tol", type=positive, default=None,
             help="instead of --dt, the largest step whose stride error (by step halving from v0 on the "
                  "controller's walker) is within TOL, e.g. 1e-8")


def _chosen_step(args: argparse.Namespace) -> None:
    """``--tol``: ``args.dt`` becomes the step :func:`plants.accuracy.choose_step` picks on the
    controller's walker from v0 (the chapter's start)."""
    if args.tol is None:
        return
    if getattr(args, "dt_given", False):
        raise ValueError("give --dt or --tol, not both")
    from plants.accuracy import choose_step

    from .experiments import V0, make_walker

    walker = make_walker(args.controller, _gain_map(args))
    args.dt = choose_step(walker, torch.tensor([list(V0)], dtype=torch.float64), args.tol)


def _walk_length(args: argparse.Namespace) -> None:
    if args.t_end < args.dt:
        raise ValueError(f"--t-end ({args.t_end}) must be at least one step --dt ({args.dt})")


def _outputs(args: argparse.Namespace) -> None:
    """``--out`` and ``--json`` checked before any walk, so a bad path costs no work."""
    if getattr(args, "out", None) is not None:
        writable_folder(args.out)
    if getattr(args, "json", None) is not None:
        writable_file(args.json)


def _gain_map(args: argparse.Namespace) -> torch.Tensor | None:
    """The map ``--kmap`` names (a wide one for osm-wide and smnf-wide), else the shipped 17 x 17 map;
    ``None`` where the controller's own default is meant: the wide map for osm-wide and smnf-wide,
    no map for SF (a ``--kmap`` given with SF is still checked, so a mistyped path is not silently
    ignored)."""
    from .controllers import WIDE_NAMES
    from .gainmap import load_map

    controller = getattr(args, "controller", None)
    if args.kmap is None and controller in ("sf", *WIDE_NAMES):  # their own default map, or none
        return None
    kmap = load_map(args.kmap, nodes=None if controller in WIDE_NAMES else 17)
    return None if controller == "sf" else kmap


@cli.command("kmap", "the 17 x 17 optimal-gain map by batched bisection (and HAEA)",
             option("--t-walk", type=positive, default=30.0, help="seconds a gain must keep the walker up"),
             _dt(0.02),
             option("--k-max", type=positive, default=400.0, help="largest gain searched"),
             option("--iterations", type=at_least(1), default=12, help="bisection steps"),
             option("--haea-generations", type=at_least(0), default=0,
                    help="also search the map with HAEA (population 8 per node, all in one batch) and report "
                         "where it differs from bisection by more than 5%%; 0 skips it"),
             option("--nodes", type=at_least(2), default=17,
                    help="nodes per axis at spacing 0.025: 17 spans the map's region [0, 0.4] x [-0.4, 0], "
                         "25 the basin grid's [0, 0.6] x [-0.6, 0] (the wide map)"),
             OUT, tensorboard(), *ray_workers())
def _kmap(args: argparse.Namespace) -> dict:
    from .experiments import gain_map
    from .figures import kmap_heat_map

    _outputs(args)

    report, kmap = gain_map(args.out, t_walk=args.t_walk, dt=args.dt, k_max=args.k_max, iterations=args.iterations,
                            haea_generations=args.haea_generations, nodes=args.nodes)
    kmap_heat_map(kmap, args.out / "fig4-1_kmap.png", args.t_walk)
    summary = {k: v for k, v in report.items() if k not in ("kmap", "haea")}
    if "haea" in report:
        summary["haea_nodes_differing"] = report["haea"]["nodes_differing_over_5pct"]
        summary["haea_seconds"] = report["haea"]["seconds"]
    print(json.dumps(summary))
    return report


@cli.command("evaluate", "walk one controller from one Poincare point",
             CONTROLLER,
             option("--theta0", type=finite, default=0.02, help="stance angle just after heel strike (rad)"),
             option("--theta-dot0", type=finite, default=-0.39, help="its rate just after heel strike (rad/s)"),
             _t_end(100.0),
             option("--json", type=Path, default=None, help="write the full result here"),
             option("--gait", action="store_true", help="also find the fixed point the walk settles on, "
                                                         "its multipliers and the time to converge to it"),
             _dt(0.01), TOL, KMAP)
def _evaluate(args: argparse.Namespace) -> dict:
    from .experiments import evaluate

    _outputs(args)
    _chosen_step(args)
    _walk_length(args)
    summary, _ = evaluate(args.controller, (args.theta0, args.theta_dot0), t_end=args.t_end, dt=args.dt,
                          kmap=_gain_map(args), fixed_point=args.gait)
    if args.tol is not None:
        summary |= {"tol": args.tol, "dt": args.dt}
    if args.json:
        write_json(args.json, summary, indent=1)
    print(json.dumps({k: v for k, v in summary.items() if k != "k_phi"}))
    return summary


@cli.command("compare", "every controller from v0 = (0.02, -0.39): table and figures 4-3 to 4-6 "
                        "(--kmap applies to the 17 x 17 map controllers; the wide ones read the wide map)",
             _t_end(100.0), OUT, _dt(0.01), KMAP)
def _compare(args: argparse.Namespace) -> dict:
    from .experiments import WALKED_IN_COMPARE, compare

    _outputs(args)
    _walk_length(args)
    report = compare(args.out, _gain_map(args), t_end=args.t_end, dt=args.dt)
    shown = {n: {k: report[n][k] for k in ("walked", "steps", "integral_tau2")} for n in WALKED_IN_COMPARE}
    print(json.dumps(shown | {k: report[k] for k in ("effort_ratio_sf_over", "seconds")}))
    return report


@cli.command("basin", "fraction of a grid of starts (the map's region and beyond) that walks",
             CONTROLLER,
             option("--grid", type=at_least(2), default=20,
                    help="points per axis over theta0 in [0, 0.6], theta_dot0 in [-0.6, 0]"),
             option("--settings", type=Path, default=None,
                    help="smnf, smnf-tuned, smnf-wide: the SMNF's settings from this smnf_tuned.json or "
                         "smnf_wide.json (a tune or tune-front run's result)"),
             _t_end(100.0), OUT, _dt(0.02), TOL, KMAP, *ray_workers())
def _basin(args: argparse.Namespace) -> dict:
    from .controllers import SMNF_NAMES, load_tuned
    from .experiments import basin
    from .figures import basin_picture

    if args.settings is not None and args.controller not in SMNF_NAMES:
        raise ValueError(f"--settings sets an SMNF's settings; the {args.controller} controller has none "
                         "(pick --controller smnf-tuned, or leave --settings out)")
    settings = None if args.settings is None else load_tuned(args.settings)
    _outputs(args)
    _chosen_step(args)
    _walk_length(args)
    result = basin(args.controller, n=args.grid, t_end=args.t_end, dt=args.dt, kmap=_gain_map(args),
                   settings=settings)
    if args.settings is not None:
        result["settings"] = str(args.settings)
    write_json(args.out / f"basin_{args.controller}.json", result, indent=None)
    basin_picture(result, args.out / f"basin_{args.controller}.png")
    print(json.dumps({k: v for k, v in result.items() if k not in ("points", "walked")}))
    return result


@cli.command("stability", "closed-loop fixed point and Floquet multipliers (and the passive gait's)",
             CONTROLLER, option("--json", type=Path, default=None, help="also write the result here"),
             _dt(0.01), TOL, KMAP)
def _stability(args: argparse.Namespace) -> dict:
    from .experiments import stability

    _outputs(args)
    _chosen_step(args)

    result = stability(args.controller, dt=args.dt, kmap=_gain_map(args))
    if args.json:
        write_json(args.json, result, indent=1)
    print(json.dumps(result))
    return result


@cli.command("tune", "tune the SMNF's time constant and kernels by CMA-ES or by gradient (minimal effort from v0, "
                     "no start lost)",
             option("--method", choices=("cmaes", "bptt"), default="cmaes",
                    help="cmaes: evolution; bptt: Adam on the effort's gradient through heel strikes"),
             option("--generations", type=at_least(0), default=12,
                    help="CMA-ES generations or gradient steps (0: keep the hand-set)"),
             option("--lr", type=positive, default=0.1, help="bptt: Adam step, relative to each setting"),
             option("--population", type=at_least(2), default=8, help="CMA-ES candidates per generation"),
             option("--sigma", type=positive, default=0.4, help="initial CMA-ES step in log-parameter space"),
             option("--seed", type=seed, default=0, help="seeds CMA-ES"),
             _t_end(100.0, "length of the walk from v0 whose effort is minimised (s)"),
             option("--t-check", type=positive, default=30.0, help="length of the walks from the check grid (s)"),
             option("--out", type=Path, default=Path("out/walker/tune"), help="log, checkpoint, smnf_tuned.json"),
             option("--resume", action="store_true", help="continue the run in --out from its checkpoint"),
             option("--overwrite", action="store_true", help="replace the run already in --out"),
             option("--start", type=Path, default=None,
                    help="start from these settings (an smnf_tuned.json) instead of the hand-set ones"),
             _dt(0.02), KMAP, tensorboard(), *ray_workers())
def _tune(args: argparse.Namespace) -> dict:
    from ..runs.rundir import check_run_folder
    from .tuning import tune

    _walk_length(args)
    # before the check walks: the folder is checked here, and again (under its lock) by the runner
    check_run_folder(args.out, resume=args.resume, overwrite=args.overwrite)
    start = None
    if args.start is not None:
        from .controllers import load_tuned

        start = load_tuned(args.start)
    result = tune(_gain_map(args), generations=args.generations, population=args.population, sigma=args.sigma,
                  seed=args.seed, t_end=args.t_end, t_check=args.t_check, dt=args.dt, method=args.method,
                  lr=args.lr, out=args.out, resume=args.resume, overwrite=args.overwrite, start=start)
    print(json.dumps({k: v for k, v in result.items() if k != "settings"}))
    return result


@cli.command("curves", "best cost against wall time for finished or interrupted tuning runs",
             option("runs", type=Path, nargs="+", help="tuning run folders (each with a log.jsonl)"),
             option("--hand-set", type=positive, default=None,
                    help="the hand-set cost, drawn as a line (default: read from a finished run's smnf_tuned.json)"),
             option("--out", type=Path, default=Path("out/walker"), help="folder for tuning_curves.png"))
def _curves(args: argparse.Namespace) -> dict:
    from .figures import tuning_curves

    _outputs(args)
    runs, hand = {}, None
    for folder in args.runs:
        log_path = folder / "log.jsonl"
        if not log_path.is_file():
            raise ValueError(f"{folder} holds no log.jsonl; pass the --out folder of a tuning run")
        log = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()]
        log = [e for e in log if "generation" in e]
        report, checkpoint = folder / "smnf_tuned.json", folder / "checkpoint.pt"
        if report.is_file():
            data = json.loads(report.read_text())
            method, hand = data["config"]["method"], data["hand_set"]["cost"]
        elif checkpoint.is_file():  # an interrupted run
            from ..runs.checkpoint import load_checkpoint

            method = load_checkpoint(checkpoint)["config"].get("method", folder.name)
        else:
            method = folder.name
        runs[f"{method} ({folder.name})"] = log
    args.out.mkdir(parents=True, exist_ok=True)
    tuning_curves(runs, args.out / "tuning_curves.png", hand_set=args.hand_set or hand)
    summary = {label: {"generations": len(log), "minutes": round(sum(e["seconds"] for e in log) / 60, 2),
                       "best_cost": -log[-1]["best"] if log else None} for label, log in runs.items()}
    print(json.dumps(summary))
    return summary


@cli.command("gradients", "the SMNF's effort gradient by backprop through heel strikes, against central differences",
             option("--t-end", type=positive, nargs="+", default=[5.0, 30.0], help="walk lengths from v0 (s)"),
             option("--firing", type=firing_rate, nargs="+", default=[10.0, None],
                    help="'heaviside' (surrogate gradient) or a sigmoid steepness (exact gradient), one or more"),
             option("--rel-step", type=positive, default=1e-5,
                    help="central-difference step, relative to each setting"),
             _dt(0.01), KMAP, OUT)
def _gradients(args: argparse.Namespace) -> dict:
    from .figures import gradient_check_figure
    from .gradients import check

    _outputs(args)
    for t_end in args.t_end:
        if t_end < args.dt:
            raise ValueError(f"--t-end ({t_end}) must be at least one step --dt ({args.dt})")
    result = check(args.t_end, args.firing, _gain_map(args), dt=args.dt, rel_step=args.rel_step)
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "gradients.json", result, indent=1)
    gradient_check_figure(result, args.out / "gradients.png")
    summary = [{k: r[k] for k in ("firing", "t_end", "strikes", "effort", "norm", "max_relative_difference")}
               for r in result["runs"]]
    print(json.dumps(summary))
    return result


@cli.command("nodes", "does each controller walk from every map node from which a constant gain walks?",
             option("--controller", choices=NAMES, nargs="+", default=["osm", "smnf", "smnf-tuned", "osm-wide",
                                                                        "smnf-wide"], help="controllers to check"),
             option("--every", type=at_least(1), default=1, help="check every n-th map node along each axis"),
             option("--t-walk", type=positive, default=100.0, help="seconds a walk must last"),
             option("--k-max", type=positive, default=400.0, help="the largest constant gain tried"),
             option("--json", type=Path, default=None, help="write the result here"),
             _dt(0.02), KMAP)
def _nodes(args: argparse.Namespace) -> dict:
    from .gainmap import load_map
    from .nodes import node_check

    _outputs(args)
    if args.t_walk < args.dt:
        raise ValueError(f"--t-walk ({args.t_walk}) must be at least one step --dt ({args.dt})")
    result = node_check(args.controller, kmap=load_map(args.kmap), every=args.every, t_walk=args.t_walk,
                        dt=args.dt, k_max=args.k_max)
    if args.json:
        write_json(args.json, result, indent=1)
    print(json.dumps({"constant_walks": result["constant_walks"], "by_gain": result["by_gain"]}
                     | {n: f"{c['walks']}/{c['of']}" for n, c in result["controllers"].items()}))
    return result


@cli.command("tune-front", "tune smnf-wide by CMA-ES for one weighting of effort from v0, a basin proxy and "
                           "the gain's smoothness (one point of the Pareto front)",
             option("--w-basin", type=non_negative, default=10.0, help="cost of each proxy start that falls"),
             option("--w-smooth", type=non_negative, default=100.0,
                    help="cost per unit of the largest gain change per 0.01 s above --free-change"),
             option("--free-change", type=non_negative, default=2.5,
                    help="largest gain change per 0.01 s that costs nothing"),
             option("--tau-min", type=positive, default=0.1, help="floor on the field's time constant (s)"),
             option("--proxy-grid", type=at_least(2), default=6,
                    help="proxy starts per axis over theta0 in [0, 0.6], theta_dot0 in [-0.6, 0]"),
             option("--t-proxy", type=positive, default=30.0, help="length of the proxy walks (s)"),
             option("--generations", type=at_least(1), default=8, help="CMA-ES generations"),
             option("--population", type=at_least(2), default=8, help="CMA-ES candidates per generation"),
             option("--sigma", type=positive, default=0.3, help="initial CMA-ES step in log-parameter space"),
             option("--seed", type=seed, default=0, help="seeds CMA-ES"),
             _t_end(100.0, "length of the walk from v0 whose effort is costed (s)"),
             option("--dt-v0", type=positive, default=0.02, help="integration step of the walk from v0 (s)"),
             option("--start", type=Path, default=None,
                    help="start from these settings (an smnf_tuned.json or smnf_wide.json) instead of the "
                         "shipped tuned SMNF's"),
             option("--out", type=Path, default=Path("out/walker/front"), help="log, checkpoint, smnf_wide.json"),
             option("--resume", action="store_true", help="continue the run in --out from its checkpoint"),
             option("--overwrite", action="store_true", help="replace the run already in --out"),
             _dt(0.02), option("--kmap", type=Path, default=None, help="a wide kmap.json (kmap --nodes 25) to use "
                                                                      "instead of the shipped wide map"),
             tensorboard(), *ray_workers())
def _tune_front(args: argparse.Namespace) -> dict:
    from ..runs.rundir import check_run_folder
    from .controllers import load_tuned
    from .gainmap import load_map
    from .objectives import tune_front_point

    if args.t_end < args.dt_v0:
        raise ValueError(f"--t-end ({args.t_end}) must be at least one step --dt-v0 ({args.dt_v0})")
    if args.t_proxy < args.dt:
        raise ValueError(f"--t-proxy ({args.t_proxy}) must be at least one step --dt ({args.dt})")
    check_run_folder(args.out, resume=args.resume, overwrite=args.overwrite)
    kmap = None if args.kmap is None else load_map(args.kmap, nodes=None)
    start = None if args.start is None else load_tuned(args.start)
    result = tune_front_point(w_basin=args.w_basin, w_smooth=args.w_smooth, free_change=args.free_change,
                              tau_min=args.tau_min, generations=args.generations, population=args.population,
                              sigma=args.sigma, seed=args.seed, proxy_grid=args.proxy_grid, t_end=args.t_end,
                              dt_v0=args.dt_v0, t_proxy=args.t_proxy, dt=args.dt, kmap=kmap, start=start,
                              out=args.out, resume=args.resume, overwrite=args.overwrite)
    print(json.dumps({k: v for k, v in result.items() if k not in ("settings", "config")}))
    return result


@cli.command("pareto", "effort from v0 against the basin for each controller and tune-front run, and the front",
             option("--runs", type=Path, nargs="*", default=[], help="tune-front output folders (smnf_wide.json)"),
             option("--controller", choices=NAMES, nargs="*",
                    default=["sf", "osm", "smnf", "smnf-tuned", "osm-wide", "smnf-wide"], help="named controllers"),
             option("--grid", type=at_least(2), default=20,
                    help="basin starts per axis over theta0 in [0, 0.6], theta_dot0 in [-0.6, 0]"),
             _t_end(100.0, "length of the walk from v0 and of each basin walk (s)"),
             _dt(0.01), option("--dt-basin", type=positive, default=0.02, help="integration step of the basin walks"),
             OUT, *ray_workers())
def _pareto(args: argparse.Namespace) -> dict:
    from .pareto import front

    _outputs(args)
    if args.t_end < max(args.dt, args.dt_basin):
        raise ValueError(f"--t-end ({args.t_end}) must be at least one step --dt ({args.dt}) and --dt-basin "
                         f"({args.dt_basin})")
    if not args.controller and not args.runs:
        raise ValueError("nothing to measure: pass --controller NAME ... or --runs FOLDER ...")
    report = front(args.out, runs=args.runs, controllers=args.controller, grid=args.grid, t_end=args.t_end,
                   dt=args.dt, dt_basin=args.dt_basin)
    print(json.dumps([{k: p[k] for k in ("label", "effort", "basin", "largest_jump_per_dt", "on_front")}
                      for p in report["points"]]))
    return report


if __name__ == "__main__":
    main()
