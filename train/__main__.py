"""Train a neural-field cart-pole controller on the thesis's F1 fitness with any trainer.

    python -m train --method haea --generations 50 --out out/train
    python -m train --method haea --generations 100 --out out/train --resume   # carry on

A small, self-contained run of the training machinery (the chapter-3 experiment itself is
``python -m train.cartpole``, a later issue). Writes ``log.jsonl``, ``checkpoint.pt``,
``learning_curve.png`` and ``result.json`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch

import torchfield as tf
from plants import CartPole
from torchfield.allocator import reuse_freed_memory

from .fitness import stability_f1
from .params import ParameterSpace
from .problem import RolloutProblem
from .runner import METHODS, make_trainer, run


def build_problem(t_end: float, dt: float, smooth: bool) -> RolloutProblem:
    """The processing-field architecture with free input and recurrence kernels (thesis 3.4)."""
    g = torch.Generator().manual_seed(0)
    n = 21
    coder = tf.VectorCoder(n, -1.0, 1.0, weights=[0.0, 1.0, 0.0, 0.5], mode="soft" if smooth else "hard")
    activation = tf.Sigmoid(4.0) if smooth else tf.Heaviside()
    field = tf.NeuralField(n, tf.ArrayKernel(0.3 * torch.randn(11, generator=g)), tau=0.1, rest=-0.5,
                           activation=activation)
    inp = tf.Connection(n, tf.ArrayKernel(0.3 * torch.randn(11, generator=g)))
    act = tf.Connection(n, tf.WizardHat(1.0, 2.0, 0.0, radius=10))
    decoder = tf.CentroidDecoder(n, -10.0, 10.0) if smooth else tf.ArgmaxDecoder(n, -10.0, 10.0)
    ctl = tf.LayeredController(coder, field, decoder, input_connection=inp, action_connection=act, dt=dt)
    x0 = torch.tensor([[0.0, math.pi / 6, 0, 0], [0.0, math.pi / 3, 0, 0], [0.0, math.pi, 0, 0], [0.0, -0.3, 0, 0]])
    space = ParameterSpace(ctl, ["input_connection.kernel.values", "representation.kernel.values"])
    return RolloutProblem(ctl, CartPole(), x0, t_end=t_end, dt=dt, fitness=lambda s, a, h: stability_f1(s, h),
                          space=space)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(prog="python -m train", description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--method", choices=METHODS, default="haea", help="trainer")
    p.add_argument("--generations", type=int, default=30, help="generations (or BPTT iterations)")
    p.add_argument("--population", type=int, default=32, help="population size (evolution)")
    p.add_argument("--sigma", type=float, default=0.3, help="mutation / CMA-ES step size")
    p.add_argument("--lr", type=float, default=0.02, help="BPTT learning rate")
    p.add_argument("--t-end", type=float, default=5.0, help="rollout length (s)")
    p.add_argument("--dt", type=float, default=0.025, help="control and integration step (s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("out/train"), help="run folder")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    reuse_freed_memory()  # keep freed tensor memory: batched steps run 1.5-3x faster (torchfield.allocator)
    if args.generations < 1 or args.population < 4:
        p.error("--generations must be >= 1 and --population >= 4")
    smooth = args.method == "bptt"  # BPTT trains the smooth variant (sigmoid firing, soft coding)
    problem = build_problem(args.t_end, args.dt, smooth)
    config = {k: v for k, v in vars(args).items() if k not in ("generations", "resume", "no_progress", "out")}
    trainer = make_trainer(problem, args.method, seed=args.seed, population=args.population, sigma=args.sigma,
                           lr=args.lr)
    result = run(trainer, generations=args.generations, out=args.out, config=config, resume=args.resume,
                 progress=not args.no_progress)
    summary = {"method": args.method, "generations": result["generation"], "best_fitness": result["best"],
               "interrupted": result["interrupted"]}
    (args.out / "result.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
