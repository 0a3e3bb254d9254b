"""Evolve a neural-field controller for Gymnasium's Pendulum-v1 swing-up through the policy adapter.

    python -m train.pendulum --generations 60 --out out/gym-pendulum
    python -m train.pendulum --generations 100 --out out/gym-pendulum --resume   # carry on

The controller is the thesis's input-field architecture (:meth:`~torchfield.LayeredController.direct`):
the pendulum's angle ``theta = atan2(sin, cos)`` (periodic) and angular velocity ``omega`` are
coded, scaled to ``(theta / pi, omega / 8)``, as a soft bump on a ``grid x grid`` input field,
and the torque is read out of it by a value map (eq. 4-7), ``T = sum_x W(x) a(x) / sum_x a(x)``,
clipped to Pendulum's [-2, 2] N m. The map ``W`` is what evolves, on the mean return of
``--episodes`` episodes.

``--start energy`` (the default) starts the search from the map that best reproduces, in the
least-squares sense over the whole ``(theta, omega)`` box, an energy-shaping swing-up with a
PD catch at the top (:func:`swing_up_torque`); ``--start zero`` starts from no torque. Writes
``log.jsonl``, ``checkpoint.pt``, ``learning_curve.png``, ``episodes.png`` (held-out episodes'
angle over time) and ``result.json`` (the held-out mean return of the trained controller, of
the starting one, of the zero map and of a random policy) to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import torch

import torchfield as tf
from torchfield.validation import check_count

from ..problems.gym_problem import GymProblem, random_returns
from ..problems.params import ParameterSpace
from ..runs.cli import CommandLine, at_least, between, option, positive, ray_workers, run_folder, seed
from ..runs.methods import make_trainer
from ..runs.report import write_json
from ..runs.rundir import check_run_folder
from ..runs.runner import run_in_folder

ENV_ID = "Pendulum-v1"
MAX_SPEED = 8.0  # rad/s, Pendulum's observation bound
MAX_TORQUE = 2.0  # N m, Pendulum's action bound
HELD_OUT = 1000  # the held-out episodes' seeds start here, apart from the training seeds
WIDTH = 0.7  # the input bump's width, in cell pitches: wide enough to interpolate, narrow enough for the catch
BOUND = 20.0  # |W| <= BOUND: the least-squares start needs values beyond the torque limit between cells
STARTS = ("energy", "zero")
GRID_MAX = 48  # cells per axis: 2,304 values searched, a CMA-ES covariance of 42 MB (grid 1000 asked for terabytes)


def scaled_angle_and_speed(obs: torch.Tensor) -> torch.Tensor:
    """``(B, 3)`` Pendulum observations ``(cos, sin, omega)`` -> ``(B, 2)`` ``(theta / pi, omega / 8)``,
    both in ``[-1, 1]``, ``theta = atan2(sin, cos)`` (0 upright)."""
    return torch.stack([torch.atan2(obs[:, 1], obs[:, 0]) / math.pi, obs[:, 2] / MAX_SPEED], dim=1)


def swing_up_torque(theta: torch.Tensor, omega: torch.Tensor, *, catch: float = 0.6, kp: float = 10.0,
                    kd: float = 2.0) -> torch.Tensor:
    r"""An energy-shaping swing-up that a PD law catches at the top, for Pendulum-v1's rod.

    .. math::
        E = \tfrac{1}{6}\omega^2 + 5(\cos\theta - 1), \qquad
        T = \begin{cases} \mathrm{clip}(-k_p \theta - k_d \omega) & \cos\theta > \cos c \\
                          \mathrm{clip}(-E\,\omega) & \text{otherwise} \end{cases}

    ``E`` is the rod's energy per unit mass relative to resting upright (inertia ``m l^2 / 3 =
    1/3``, centre of mass at ``l / 2``, ``g = 10``), so ``dE/dt = T omega``: away from the top the
    torque pushes with the swing while the energy is short of the top's and brakes once it is
    beyond it, and within ``c`` of upright the PD law holds the rod. Torques are clipped to
    ``+-2`` N m.

    Args:
        theta: angle from upright (rad), any shape.
        omega: angular velocity (rad/s), the same shape.
        catch: ``c``, the PD law's half-width around upright (rad).
        kp: the PD law's angle gain (N m / rad).
        kd: the PD law's speed gain (N m s / rad).

    Returns:
        The torque, the shape of ``theta``.
    """
    energy = omega**2 / 6 + 5 * (torch.cos(theta) - 1)
    pump = (-energy * omega).clamp(-MAX_TORQUE, MAX_TORQUE)
    hold = (-(kp * theta + kd * omega)).clamp(-MAX_TORQUE, MAX_TORQUE)
    return torch.where(torch.cos(theta) > math.cos(catch), hold, pump)


def pendulum_controller(grid: int = 13, dtype: torch.dtype = torch.float64) -> tf.LayeredController:
    """The direct field controller over ``(theta / pi, omega / 8)``, its value map ``W`` zero (no torque).

    The bump does not wrap round the grid's ends: the cells at ``theta = pi`` and ``-pi`` are
    apart, so a map is continuous across hanging down only where those two columns agree.
    """
    if isinstance(grid, bool) or not isinstance(grid, int) or grid < 2:
        raise ValueError(f"`grid` must be a whole number >= 2 (cells per axis), got {grid!r}")
    coder = tf.VectorCoder((grid, grid), (-1.0, -1.0), (1.0, 1.0), periods=(2.0, None), mode="soft",
                           width=WIDTH * 2 / (grid - 1), dtype=dtype)
    decoder = tf.ValueMapDecoder(torch.zeros(grid, grid, dtype=dtype), learnable=True)
    return tf.LayeredController.direct(coder, decoder)


def energy_shaped(controller: tf.LayeredController, *, samples: int = 20_000, ridge: float = 1e-3,
                  seed: int = 0) -> float:
    r"""Set the value map ``W`` to the least-squares fit of :func:`swing_up_torque`.

    The readout is linear in ``W``: ``T(s) = n(s) \cdot W`` with ``n = a / \sum a`` the normalised
    input activity. Over ``samples`` states ``s_i`` drawn uniformly from the box ``|theta| <= pi``,
    ``|omega| <= 8``, ``W = (N^T N + \lambda I)^{-1} N^T T^*``, ``T^*`` the swing-up torques.

    Args:
        controller: a :func:`pendulum_controller`.
        samples: how many states the fit uses.
        ridge: ``\lambda``, which keeps ``W`` moderate where cells overlap.
        seed: seeds the sampled states.

    Returns:
        The fit's root-mean-square torque error (N m) over the samples.
    """
    samples = check_count(samples, "samples", 1)
    if isinstance(ridge, bool) or not isinstance(ridge, (int, float)) or not ridge >= 0 or not math.isfinite(ridge):
        raise ValueError(f"`ridge` must be a finite number >= 0, got {ridge!r}")
    g = torch.Generator().manual_seed(seed)
    dtype = controller.decoder.values.dtype
    theta = (2 * torch.rand(samples, generator=g, dtype=dtype) - 1) * math.pi
    omega = (2 * torch.rand(samples, generator=g, dtype=dtype) - 1) * MAX_SPEED
    obs = torch.stack([torch.cos(theta), torch.sin(theta), omega], dim=1)
    with torch.no_grad():
        activity = controller.coder(scaled_angle_and_speed(obs)).reshape(samples, -1)
        n = activity / activity.sum(dim=1, keepdim=True)
        target = swing_up_torque(theta, omega)
        w = torch.linalg.solve(n.T @ n + ridge * torch.eye(n.shape[1], dtype=dtype), n.T @ target)
        controller.decoder.values.copy_(w.reshape(controller.decoder.values.shape).clamp(-BOUND, BOUND))
        fitted = n @ controller.decoder.values.reshape(-1)
    return float((fitted.clamp(-MAX_TORQUE, MAX_TORQUE) - target).pow(2).mean().sqrt())


def make_env():
    import gymnasium

    return gymnasium.make(ENV_ID)


def pendulum_problem(grid: int, episodes: int, max_steps: int, seed: int, start: str = "energy") -> GymProblem:
    """The Pendulum problem over a fresh :func:`pendulum_controller`'s value map, bounded to ``+-BOUND``,
    starting from the energy-shaped map (``start="energy"``) or from zero (``"zero"``)."""
    if start not in STARTS:
        raise ValueError(f"`start` must be one of {STARTS}, got {start!r}")
    ctl = pendulum_controller(grid)
    if start == "energy":
        energy_shaped(ctl)
    space = ParameterSpace(ctl, ["decoder.values"], bounds={"decoder.values": (-BOUND, BOUND)})
    return GymProblem(ctl, make_env, space=space, episodes=episodes, max_steps=max_steps, seed=seed,
                      features=scaled_angle_and_speed)


def _summary(returns: np.ndarray) -> dict:
    return {"mean": float(returns.mean()), "std": float(returns.std()), "episodes": int(returns.size)}


cli = CommandLine("python -m train.pendulum", __doc__.splitlines()[0])
main = cli.main


def episode_angles(problem: GymProblem, x: torch.Tensor, seeds: range) -> np.ndarray:
    """``(T + 1, E)`` the angle from upright (rad) over each held-out episode of parameters ``x``."""
    problem.space.set(x)
    envs = [make_env() for _ in seeds]
    obs = np.stack([env.reset(seed=int(s))[0] for env, s in zip(envs, seeds)])
    problem.policy.reset(len(envs))
    angles = [np.arctan2(obs[:, 1], obs[:, 0])]
    for _ in range(problem.max_steps):
        actions = problem.policy(obs)
        obs = np.stack([env.step(a)[0] for env, a in zip(envs, actions)])
        angles.append(np.arctan2(obs[:, 1], obs[:, 0]))
    return np.stack(angles)


def plot_episodes(angles: np.ndarray, path: Path, dt: float = 0.05) -> None:
    """``|theta|`` over time of every held-out episode (``angles`` from :func:`episode_angles`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(angles.shape[0]) * dt
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot(t, np.abs(angles), lw=0.8, alpha=0.7)
    ax.axhline(0.1, color="k", lw=0.6, ls="--")
    ax.set(xlabel="time (s)", ylabel="|angle from upright| (rad)", ylim=(0, math.pi),
           title=f"{angles.shape[1]} held-out Pendulum-v1 episodes")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@cli.command(None, "evolve the controller on Pendulum-v1",
             option("--method", choices=("cmaes", "haea", "ea"), default="cmaes", help="trainer"),
             option("--generations", type=at_least(0), default=60,
                    help="generations; 0 evaluates the starting controller only"),
             option("--population", type=at_least(4), default=16, help="population size"),
             option("--sigma", type=positive, default=0.3, help="mutation / CMA-ES step size (N m)"),
             option("--grid", type=between(3, GRID_MAX), default=13,
                    help=f"input field cells per axis (at most {GRID_MAX}: CMA-ES holds grid^4 numbers)"),
             option("--start", choices=STARTS, default="energy",
                    help="the value map the search starts from: the energy-shaped fit or zero"),
             option("--episodes", type=at_least(1), default=8, help="training episodes per candidate"),
             option("--eval-episodes", type=at_least(1), default=50, help="held-out episodes for result.json"),
             option("--max-steps", type=at_least(1), default=200, help="steps per episode (Pendulum's limit: 200)"),
             option("--seed", type=seed, default=0, help="seeds the training episodes and the trainer"),
             *run_folder(Path("out/gym-pendulum")), *ray_workers())
def _evolve(args: argparse.Namespace) -> dict:
    check_run_folder(args.out, resume=args.resume, overwrite=args.overwrite)  # before any work
    problem = pendulum_problem(args.grid, args.episodes, args.max_steps, args.seed, args.start)
    config = {k: getattr(args, k)
              for k in ("method", "population", "sigma", "grid", "start", "episodes", "max_steps", "seed")}
    trainer = make_trainer(problem, args.method, seed=args.seed, population=args.population, sigma=args.sigma)
    start = problem.space.get().clone()
    held_out = range(HELD_OUT, HELD_OUT + args.eval_episodes)
    summary: dict = {}

    def summarise(result: dict) -> None:  # written inside the run's lock, with the last checkpoint
        best = result["best_vector"] if result["best_vector"] is not None else start
        trained = problem.returns(best, held_out)
        summary.update(env=ENV_ID, method=args.method, start=args.start, grid=args.grid,
                       generations=result["generation"], interrupted=result["interrupted"],
                       best_training_fitness=result["best"], trained=_summary(trained),
                       trained_median=float(np.median(trained)), untrained=_summary(problem.returns(start, held_out)),
                       zero_map=_summary(problem.returns(torch.zeros_like(start), held_out)),
                       random=_summary(random_returns(make_env, list(held_out), args.max_steps)),
                       evaluations=result["generation"] * args.population * args.episodes)
        angles = episode_angles(problem, best, held_out)
        summary["held_up"] = float((np.abs(angles[-40:]) < 0.1).all(axis=0).mean())  # upright for the last 2 s
        plot_episodes(angles, args.out / "episodes.png")
        problem.space.set(best)
        write_json(args.out / "result.json", summary, indent=2)
        torch.save(problem.controller.state_dict(), args.out / "controller.pt")

    run_in_folder(trainer, args, config=config, finish=summarise)
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
