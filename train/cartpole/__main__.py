"""Chapter-3 cart-pole experiments (issue 5, in progress): ``evaluate`` one controller run.

    python -m train.cartpole evaluate --controller handtuned --theta0 0.5236 --t-end 10 --json out/run.json
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch

from plants import CartPole
from torchfield import no_validation

from ..rollout import ClosedLoop
from .controllers import CONTROLLERS, DT
from .metrics import run_metrics


def evaluate(name: str, theta0: float, omega0: float = 0.0, x0: float = 0.0, t_end: float = 10.0) -> dict:
    controller = CONTROLLERS[name]()
    plant = CartPole()
    loop = ClosedLoop(controller, plant, dt=DT, steps=round(t_end / DT))
    start = torch.tensor([[x0, theta0, 0.0, omega0]])
    with torch.no_grad(), no_validation():
        states, actions = loop(start)
    forces = actions[:, 0].clamp(-plant.force_limit, plant.force_limit)  # what the plant applied
    return {"controller": name, "theta0": theta0, "omega0": omega0, "x0": x0, "t_end": t_end,
            **run_metrics(states[:, 0], forces, DT)}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m train.cartpole", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    ev = sub.add_parser("evaluate", help="metrics of one run",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ev.add_argument("--controller", choices=sorted(CONTROLLERS), required=True)
    ev.add_argument("--theta0", type=float, default=math.pi / 6, help="initial pole angle (rad, from upright)")
    ev.add_argument("--omega0", type=float, default=0.0, help="initial pole angular velocity (rad/s)")
    ev.add_argument("--x0", type=float, default=0.0, help="initial cart position (m)")
    ev.add_argument("--t-end", type=float, default=10.0, help="duration (s)")
    ev.add_argument("--json", type=Path, default=None, help="also write the metrics to this file")
    args = parser.parse_args(argv)
    if not (args.t_end > 0 and math.isfinite(args.t_end)):
        parser.error("--t-end must be a positive number of seconds")
    metrics = evaluate(args.controller, args.theta0, args.omega0, args.x0, args.t_end)
    print(json.dumps(metrics, indent=2))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


if __name__ == "__main__":
    main()
