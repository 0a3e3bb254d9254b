"""Chapter-3 cart-pole experiments (issue 5, in progress).

    python -m train.cartpole evaluate --controller handtuned --theta0 0.5236 --t-end 10 --json out/run.json
    python -m train.cartpole compare --out out/cartpole
    python -m train.cartpole evolve --generations 500 --population 48 --out out/cartpole-evolve [--resume]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from torchfield.allocator import reuse_freed_memory

from .experiments import (  # noqa: F401  (re-exported for tests and users)
    PARAMS,
    available,
    compare,
    evaluate,
    evolve,
    goal,
    robustness,
    simulate,
    train_bptt,
)


def _report(result: dict, path: Path | None) -> dict:
    """Print ``result`` as JSON and, with ``path``, write it there too."""
    print(json.dumps(result, indent=2))
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2) + "\n")
    return result


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m train.cartpole", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    ev = sub.add_parser("evaluate", help="metrics of one run",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ev.add_argument("--controller", choices=available(), required=True)
    ev.add_argument("--theta0", type=float, default=math.pi / 6, help="initial pole angle (rad, from upright)")
    ev.add_argument("--omega0", type=float, default=0.0, help="initial pole angular velocity (rad/s)")
    ev.add_argument("--x0", type=float, default=0.0, help="initial cart position (m)")
    ev.add_argument("--t-end", type=float, default=10.0, help="duration (s)")
    ev.add_argument("--json", type=Path, default=None, help="also write the metrics to this file")
    evo = sub.add_parser("evolve", help="evolve the free kernels with HAEA on F1",
                         formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    evo.add_argument("--generations", type=int, default=100)
    evo.add_argument("--population", type=int, default=32)
    evo.add_argument("--seed", type=int, default=0)
    evo.add_argument("--t-end", type=float, default=10.0, help="rollout length (s)")
    evo.add_argument("--out", type=Path, default=Path("out/cartpole-evolve"), help="log, checkpoints, result")
    evo.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    evo.add_argument("--starts", choices=("thesis", "grid"), default="thesis", help="initial states evolved on")
    evo.add_argument("--controller", choices=("field", "rnn", "rnn-positioning"), default="field",
                     help="the field's kernels (HAEA), the RNN stability expert, or its positioning expert "
                          "(evolved second, with the shipped stability expert fixed; the thesis's simple EA)")
    evo.add_argument("--no-progress", action="store_true")
    cmp = sub.add_parser("compare", help="every controller from pi/6, pi/3, pi: JSON table and figures",
                         formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    cmp.add_argument("--out", type=Path, default=Path("out/cartpole"), help="folder for compare.json and figures")
    cmp.add_argument("--t-end", type=float, default=10.0, help="duration of each run (s)")
    bp = sub.add_parser("bptt", help="train the field by backprop through the rollout",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    bp.add_argument("--iterations", type=int, default=100)
    bp.add_argument("--lr", type=float, default=0.02)
    bp.add_argument("--seed", type=int, default=0)
    bp.add_argument("--t-end", type=float, default=10.0)
    bp.add_argument("--out", type=Path, default=Path("out/cartpole-bptt"))
    bp.add_argument("--truncate", type=int, default=40, help="truncated BPTT window in steps (0: none)")
    bp.add_argument("--resume", action="store_true")
    bp.add_argument("--no-progress", action="store_true")
    gl = sub.add_parser("goal", help="carry the cart to --x-goal with the pole up (planning layer)",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    gl.add_argument("--controller", required=True,
                    choices=available() + (["rnn-experts"] if (PARAMS / "rnn_positioning.pt").exists() else []))
    gl.add_argument("--x-goal", type=float, default=2.0)
    gl.add_argument("--t-end", type=float, default=10.0)
    gl.add_argument("--json", type=Path, default=None)
    rob = sub.add_parser("robustness", help="success rates over a grid of starts and +-20%% pole mass and length",
                         formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    rob.add_argument("--t-end", type=float, default=10.0)
    rob.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    reuse_freed_memory()  # keep freed tensor memory: batched steps run 1.5-3x faster (torchfield.allocator)
    if not (args.t_end > 0 and math.isfinite(args.t_end)):
        parser.error("--t-end must be a positive number of seconds")
    if args.command == "goal":
        return _report(goal(args.controller, args.x_goal, args.t_end), args.json)
    if args.command == "bptt":
        if args.iterations < 1 or not args.lr > 0:
            parser.error("--iterations must be >= 1 and --lr positive")
        summary = train_bptt(args.iterations, args.lr, args.seed, args.out, args.resume, args.t_end,
                             progress=not args.no_progress, truncate=args.truncate or None)
        print(json.dumps(summary))
        return summary
    if args.command == "robustness":
        return _report(robustness([n for n in available() if n != "evolvable"], t_end=args.t_end), args.json)
    if args.command == "compare":
        return _report(compare(args.out, args.t_end), None)
    if args.command == "evolve":
        if args.generations < 1 or args.population < 4:
            parser.error("--generations must be >= 1 and --population >= 4")
        summary = evolve(args.generations, args.population, args.seed, args.out, args.resume, args.t_end,
                         progress=not args.no_progress, starts=args.starts, controller_name=args.controller)
        print(json.dumps(summary))
        return summary
    return _report(evaluate(args.controller, args.theta0, args.omega0, args.x0, args.t_end), args.json)


if __name__ == "__main__":
    main()
