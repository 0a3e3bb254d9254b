"""Train a neural-field cart-pole controller on the thesis's F1 fitness with any trainer.

    python -m train --method haea --generations 50 --out out/train
    python -m train --method haea --generations 100 --out out/train --resume   # carry on

A small, self-contained run of the training machinery; the chapter-3 experiments are
``python -m train.cartpole``. Writes ``log.jsonl``, ``checkpoint.pt``, ``learning_curve.png``
and ``result.json`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch

import torchfield as tf

from .cartpole.problem import cartpole_problem
from .problems.problem import RolloutProblem
from .runs.cli import CommandLine, at_least, option, positive, ray_workers, run_folder, seed
from .runs.methods import METHODS, make_trainer
from .runs.report import write_json
from .runs.rundir import check_run_folder
from .runs.runner import run_in_folder

cli = CommandLine("python -m train", __doc__.splitlines()[0])
main = cli.main


def build_problem(t_end: float, dt: float, smooth: bool) -> RolloutProblem:
    """The processing-field architecture with free input and recurrence kernels (thesis 3.4).

    ``smooth``: sigmoid firing, soft coding and a centroid readout (what BPTT trains) in place
    of Heaviside firing, hard coding and the argmax readout.
    """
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
    return cartpole_problem(ctl, x0, t_end=t_end, dt=dt)


@cli.command(None, "train the controller",
             option("--method", choices=METHODS, default="haea", help="trainer"),
             option("--generations", type=at_least(0), default=30,
                    help="generations (or BPTT iterations); 0 evaluates the starting controller only"),
             option("--population", type=at_least(4), default=32, help="population size (evolution)"),
             option("--sigma", type=positive, default=0.3, help="mutation / CMA-ES step size"),
             option("--lr", type=positive, default=0.02, help="BPTT learning rate"),
             option("--t-end", type=positive, default=5.0, help="rollout length (s)"),
             option("--dt", type=positive, default=0.025, help="control and integration step (s)"),
             option("--seed", type=seed, default=0, help="seeds the initial population and the trainer"),
             *run_folder(Path("out/train")), *ray_workers())
def _train(args: argparse.Namespace) -> dict:
    check_run_folder(args.out, resume=args.resume, overwrite=args.overwrite)  # before any work
    smooth = args.method == "bptt"  # BPTT trains the smooth variant
    problem = build_problem(args.t_end, args.dt, smooth)
    config = {k: getattr(args, k) for k in ("method", "population", "sigma", "lr", "t_end", "dt", "seed")}

    def summarise(result: dict) -> None:  # written inside the run's lock, with the last checkpoint
        if result["evaluate_only"]:  # nothing trained: report the starting controller's own fitness
            fitness = float(problem.evaluate(problem.space.get().to(torch.float64)[None]).fitness[0])
            summary.update(method=args.method, generations=0, evaluate_only=True, fitness=fitness)
        else:
            summary.update(method=args.method, generations=result["generation"], best_fitness=result["best"],
                           interrupted=result["interrupted"])
        write_json(args.out / "result.json", summary, indent=2)

    summary: dict = {}
    trainer = make_trainer(problem, args.method, seed=args.seed, population=args.population, sigma=args.sigma,
                           lr=args.lr)
    run_in_folder(trainer, args, config=config, finish=summarise)
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
