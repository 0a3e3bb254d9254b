"""Evolve a neural-field controller for Gymnasium's Pendulum-v1 swing-up through the policy adapter.

    python -m train.gym_pendulum --generations 150 --out out/gym-pendulum
    python -m train.gym_pendulum --generations 200 --out out/gym-pendulum --resume   # carry on

The controller is the thesis's input-field architecture (:meth:`~torchfield.LayeredController.direct`):
the pendulum's angle ``atan2(sin, cos)`` (periodic) and angular velocity are coded as a soft
bump on a ``grid x grid`` input field, and the torque is read out of it by a value map
(eq. 4-7), ``T = sum_x W(x) a(x) / sum_x a(x)``, clipped to Pendulum's [-2, 2] N m. The map
``W`` is what evolves, on the mean return of ``--episodes`` episodes. Writes ``log.jsonl``,
``checkpoint.pt``, ``learning_curve.png`` and ``result.json`` (the held-out mean return of the
trained controller, of the starting one and of a random policy) to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import torch

import torchfield as tf

from .cli import CommandLine, at_least, option, positive, run_folder
from .gym_problem import GymProblem, random_returns
from .params import ParameterSpace
from .report import write_json
from .rundir import check_run_folder
from .runner import make_trainer, run_in_folder

ENV_ID = "Pendulum-v1"
MAX_SPEED = 8.0  # rad/s, Pendulum's observation bound
HELD_OUT = 1000  # the held-out episodes' seeds start here, apart from the training seeds

cli = CommandLine("python -m train.gym_pendulum", __doc__.splitlines()[0])
main = cli.main


def angle_and_speed(obs: torch.Tensor) -> torch.Tensor:
    """``(B, 3)`` Pendulum observations ``(cos, sin, theta_dot)`` -> ``(B, 2)`` ``(theta, theta_dot)``."""
    return torch.stack([torch.atan2(obs[:, 1], obs[:, 0]), obs[:, 2]], dim=1)


def pendulum_controller(grid: int = 9, dtype: torch.dtype = torch.float64) -> tf.LayeredController:
    """The direct field controller over ``(theta, theta_dot)``, its value map ``W`` zero (no torque)."""
    coder = tf.VectorCoder((grid, grid), (-math.pi, -MAX_SPEED), (math.pi, MAX_SPEED), periods=(2 * math.pi, None),
                           mode="soft", dtype=dtype)
    decoder = tf.ValueMapDecoder(torch.zeros(grid, grid, dtype=dtype), learnable=True)
    return tf.LayeredController.direct(coder, decoder)


def make_env():
    import gymnasium

    return gymnasium.make(ENV_ID)


def pendulum_problem(grid: int, episodes: int, max_steps: int, seed: int) -> GymProblem:
    ctl = pendulum_controller(grid)
    space = ParameterSpace(ctl, ["decoder.values"], bounds={"decoder.values": (-2.0, 2.0)})
    return GymProblem(ctl, make_env, space=space, episodes=episodes, max_steps=max_steps, seed=seed,
                      features=angle_and_speed)


def _summary(returns: np.ndarray) -> dict:
    return {"mean": float(returns.mean()), "std": float(returns.std()), "episodes": int(returns.size)}


@cli.command(None, "evolve the controller on Pendulum-v1",
             option("--method", choices=("cmaes", "haea", "ea"), default="cmaes", help="trainer"),
             option("--generations", type=at_least(0), default=150,
                    help="generations; 0 evaluates the starting controller only"),
             option("--population", type=at_least(4), default=16, help="population size"),
             option("--sigma", type=positive, default=1.0, help="mutation / CMA-ES step size (N m)"),
             option("--grid", type=at_least(3), default=9, help="input field cells per axis"),
             option("--episodes", type=at_least(1), default=4, help="training episodes per candidate"),
             option("--eval-episodes", type=at_least(1), default=20, help="held-out episodes for result.json"),
             option("--max-steps", type=at_least(1), default=200, help="steps per episode (Pendulum's limit: 200)"),
             option("--seed", type=int, default=0, help="seeds the training episodes and the trainer"),
             *run_folder(Path("out/gym-pendulum")))
def _evolve(args: argparse.Namespace) -> dict:
    check_run_folder(args.out, resume=args.resume, overwrite=args.overwrite)  # before any work
    problem = pendulum_problem(args.grid, args.episodes, args.max_steps, args.seed)
    config = {k: getattr(args, k) for k in ("method", "population", "sigma", "grid", "episodes", "max_steps", "seed")}
    trainer = make_trainer(problem, args.method, seed=args.seed, population=args.population, sigma=args.sigma)
    start = problem.space.get().clone()
    held_out = range(HELD_OUT, HELD_OUT + args.eval_episodes)
    summary: dict = {}

    def summarise(result: dict) -> None:  # written inside the run's lock, with the last checkpoint
        best = result["best_vector"] if result["best_vector"] is not None else start
        summary.update(env=ENV_ID, method=args.method, generations=result["generation"],
                       interrupted=result["interrupted"], best_training_fitness=result["best"],
                       trained=_summary(problem.returns(best, held_out)),
                       untrained=_summary(problem.returns(start, held_out)),
                       random=_summary(random_returns(make_env, list(held_out), args.max_steps)),
                       evaluations=result["generation"] * args.population * args.episodes)
        problem.space.set(best)
        write_json(args.out / "result.json", summary, indent=2)
        torch.save(problem.controller.state_dict(), args.out / "controller.pt")

    run_in_folder(trainer, args, config=config, finish=summarise)
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
