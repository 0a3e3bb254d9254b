"""Chapter-3 cart-pole experiments: evaluate, compare, robustness, goal, evolve, bptt, gradients and race.

    python -m train.cartpole evaluate --controller handtuned --theta0 0.5236 --t-end 10 --json out/run.json
    python -m train.cartpole compare --out out/cartpole
    python -m train.cartpole evolve --generations 500 --population 48 --out out/cartpole-evolve [--resume]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from ..runs.cli import (
    CommandLine,
    at_least,
    finite,
    firing_rate,
    non_negative,
    option,
    positive,
    ray_workers,
    seed,
    tensorboard,
    writable_file,
    writable_folder,
)
from ..runs.report import write_json
from ..runs.rundir import check_run_folder
from .experiments import EVOLVED, PARAMS, available, compare, evaluate, evolve, goal, robustness, train_bptt
from .problem import PLANT_KINDS, START_KINDS

cli = CommandLine("python -m train.cartpole", __doc__.splitlines()[0])
main = cli.main

T_END = option("--t-end", type=positive, default=10.0, help="duration of each run (s)")
JSON = option("--json", type=Path, default=None, help="also write the result to this file")
RESUME = option("--resume", action="store_true", help="continue from the checkpoint in --out")
OVERWRITE = option("--overwrite", action="store_true", help="replace the run already in --out")
NO_PROGRESS = option("--no-progress", action="store_true", help="no progress bar")
SEED = option("--seed", type=seed, default=0, help="seeds the initial kernels and the trainer")
WRAP = option("--wrap-angle", action="store_true",
              help="give every controller the pole angle wrapped into [-pi, pi], as an angle sensor reads it")


def _json_target(args: argparse.Namespace) -> None:
    """``--json`` checked before the run, so a bad path costs no work."""
    if args.json is not None:
        writable_file(args.json)


def _report(result: dict, path: Path | None) -> dict:
    """Print ``result`` as indented JSON and, with ``path``, write it there too."""
    print(json.dumps(result, indent=2))
    if path is not None:
        write_json(path, result, indent=2)
    return result


@cli.command("evaluate", "metrics of one run",
             option("--controller", choices=available(), required=True, help="the controller to run"),
             option("--theta0", type=finite, default=math.pi / 6, help="initial pole angle (rad, from upright)"),
             option("--omega0", type=finite, default=0.0, help="initial pole angular velocity (rad/s)"),
             option("--x0", type=finite, default=0.0, help="initial cart position (m)"),
             WRAP, T_END, JSON)
def _evaluate(args: argparse.Namespace) -> dict:
    _json_target(args)
    return _report(evaluate(args.controller, args.theta0, args.omega0, args.x0, args.t_end, args.wrap_angle),
                   args.json)


@cli.command("compare", "every controller from pi/6, pi/3, pi: JSON table and figures",
             option("--out", type=Path, default=Path("out/cartpole"), help="folder for compare.json and figures"),
             WRAP, T_END)
def _compare(args: argparse.Namespace) -> dict:
    writable_folder(args.out)
    return _report(compare(args.out, args.t_end, wrap_angle=args.wrap_angle), None)


@cli.command("robustness", "success rates over a grid of starts and +-20%% pole mass and length", WRAP, T_END, JSON,
             option("--figure", type=Path, default=None, help="also draw the success of each start (PNG)"),
             *ray_workers())
def _robustness(args: argparse.Namespace) -> dict:
    _json_target(args)
    if args.figure is not None:
        writable_file(args.figure)
    names = [n for n in available() if n != "evolvable"]
    return _report(robustness(names, t_end=args.t_end, wrap_angle=args.wrap_angle, figure=args.figure), args.json)


def _goal_controllers() -> list[str]:
    return available() + (["rnn-experts"] if (PARAMS / "rnn_positioning.pt").exists() else [])


@cli.command("goal", "carry the cart to --x-goal with the pole up (planning layer)",
             option("--controller", choices=_goal_controllers(), required=True,
                    help="the stabiliser under the planning layer, or the two-expert RNN"),
             option("--x-goal", type=finite, default=2.0, help="where the cart should come to rest (m)"),
             T_END, JSON)
def _goal(args: argparse.Namespace) -> dict:
    _json_target(args)
    return _report(goal(args.controller, args.x_goal, args.t_end), args.json)


@cli.command("evolve", "evolve the free kernels with HAEA on F1",
             option("--generations", type=at_least(1), default=100, help="generations to evolve"),
             option("--population", type=at_least(4), default=32, help="individuals per generation"),
             SEED,
             T_END,
             option("--out", type=Path, default=Path("out/cartpole-evolve"), help="log, checkpoints, result"),
             RESUME, OVERWRITE,
             option("--starts", choices=START_KINDS, default="thesis",
                    help="initial states evolved on: thesis (5), grid (21), wide (48, none a robustness start)"),
             option("--controller", choices=EVOLVED, default="field",
                    help="the field's kernels (HAEA); robust: the same field reading the pole angle wrapped "
                         "(HAEA); tracking: the robust field coding the cart too, under a planning layer with learned gains, "
                         "evolved to keep the pole up with the cart on a 2.4 m track (HAEA); the RNN stability "
                         "expert, or its positioning expert (evolved second, with the shipped stability expert "
                         "fixed; the thesis's simple EA)"),
             option("--plants", choices=PLANT_KINDS, default="nominal",
                    help="nominal: the thesis's cart-pole; randomised: it and 4 with pole mass and length "
                         "drawn within +-25%% (the fitness is the mean over them)"),
             option("--compile", choices=("auto", "on", "off"), default="auto",
                    help="run each generation's rollouts as one stack in compiled chunks, compiled once a "
                         "population size and cached (auto: from 20 generations on)"),
             NO_PROGRESS, tensorboard(), *ray_workers())
def _evolve(args: argparse.Namespace) -> dict:
    check_run_folder(args.out, resume=args.resume, overwrite=args.overwrite)  # before any work
    summary = evolve(args.generations, args.population, args.seed, args.out, args.resume, args.t_end,
                     progress=not args.no_progress, starts=args.starts, controller_name=args.controller,
                     overwrite=args.overwrite, compiled={"auto": None, "on": True, "off": False}[args.compile],
                     plants=args.plants)
    print(json.dumps(summary))
    return summary


@cli.command("bptt", "train the field by backprop through the rollout",
             option("--iterations", type=at_least(1), default=100, help="Adam steps"),
             option("--lr", type=positive, default=0.02, help="Adam learning rate"),
             SEED,
             T_END,
             option("--out", type=Path, default=Path("out/cartpole-bptt"), help="log, checkpoints, result"),
             option("--truncate", type=at_least(0), default=40, help="truncated BPTT window in steps (0: none)"),
             option("--coder", choices=("hard", "soft"), default="hard",
                    help="hard: the one-hot code (no gradient from state to force); soft: a Gaussian bump"),
             option("--starts", choices=START_KINDS, default="thesis",
                    help="thesis: its 5 starts; grid: those and 16 more (21); wide: 48, none a robustness start"),
             RESUME, OVERWRITE, NO_PROGRESS, tensorboard())
def _bptt(args: argparse.Namespace) -> dict:
    check_run_folder(args.out, resume=args.resume, overwrite=args.overwrite)
    summary = train_bptt(args.iterations, args.lr, args.seed, args.out, args.resume, args.t_end,
                         progress=not args.no_progress, truncate=args.truncate or None, overwrite=args.overwrite,
                         coder=args.coder, starts=args.starts)
    print(json.dumps(summary))
    return summary


@cli.command("gradients", "gradient norm of -F1 against rollout length, per kernel, where the loop passes none, "
             "and F1 along the gradient against its prediction",
             option("--t-end", type=positive, nargs="+", default=[0.5, 1.0, 2.0, 5.0, 10.0],
                    help="rollout lengths (s)"),
             option("--truncate", type=at_least(0), default=0, help="truncated BPTT window in steps (0: none)"),
             option("--firing", type=firing_rate, default=None,
                    help="the field's firing: 'heaviside' (surrogate gradient, the default) or a sigmoid's steepness"),
             option("--steps", type=positive, nargs="*", default=[1e-4, 1e-2, 1e-1],
                    help="steps along the unit gradient at which F1 is measured against the gradient's prediction"),
             SEED, JSON)
def _gradients(args: argparse.Namespace) -> dict:
    from .gradients import horizon_norms

    _json_target(args)
    return _report(horizon_norms(args.t_end, truncate=args.truncate or None, seed=args.seed, steps=args.steps,
                                 firing=args.firing), args.json)


@cli.command("race", "HAEA against BPTT at equal wall time on the same starts: best F1 against seconds",
             option("--seconds", type=positive, default=136.0, help="wall-time budget of each method (s)"),
             T_END,
             option("--starts", choices=START_KINDS, default="grid",
                    help="thesis: its 5 starts; grid: those and 16 more (21); wide: 48, none a robustness start"),
             option("--population", type=at_least(2), default=32, help="HAEA's population"),
             option("--horizons", type=positive, nargs="+", default=[1.0, 2.0, 4.0, 10.0],
                    help="BPTT's curriculum: rollout lengths (s), the budget split evenly over them"),
             option("--truncate", type=at_least(1), default=40, help="BPTT's truncation window (steps)"),
             option("--lr", type=positive, default=0.02, help="BPTT's Adam learning rate"),
             option("--width", type=positive, default=None, help="the soft coder's bump width (default: one cell)"),
             option("--firing", type=firing_rate, default=None,
                    help="BPTT's field firing: 'heaviside' (surrogate gradient, the default) or a sigmoid's steepness"),
             option("--energy", type=non_negative, default=0.0,
                    help="BPTT's loss: F1 less this weight times the pole's mean squared energy error (0: F1)"),
             option("--same-architecture", action="store_true",
                    help="HAEA evolves BPTT's architecture (soft coder, centroid readout, same firing)"),
             option("--compile", choices=("on", "off"), default="on", help="HAEA's generations compiled"),
             option("--threads", type=at_least(1), default=1, help="torch threads for both"),
             SEED,
             option("--out", type=Path, default=Path("out/cartpole-race"), help="race.json and race.png"),
             OVERWRITE)
def _race(args: argparse.Namespace) -> dict:
    import torch

    from .race import race

    check_run_folder(args.out, overwrite=args.overwrite)
    threads = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    try:
        result = race(args.seconds, args.out, t_end=args.t_end, starts=args.starts, population=args.population,
                      horizons=args.horizons, truncate=args.truncate, lr=args.lr, width=args.width, seed=args.seed,
                      compiled=args.compile == "on", firing=args.firing, energy=args.energy,
                      same_architecture=args.same_architecture, overwrite=args.overwrite)
    finally:
        torch.set_num_threads(threads)
    summary = {"seconds": args.seconds, "haea_best_f1": result["haea"]["best"],
               "haea_generations": result["haea"]["generations"], "bptt_best_f1": result["bptt"]["best"],
               "out": str(args.out)}
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
