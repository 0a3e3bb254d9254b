r"""PPO (stable-baselines3) against the evolved field on the thesis's cart-pole, at equal env steps.

One environment step is one control step (0.025 s) of one episode on one plant, for both:

* evolution (HAEA, the ``robust`` controller family from its untrained kernels) spends
  ``generations x population x starts x plants x 400`` steps;
* PPO spends the steps its vector environment takes, ``num_envs`` per call.

Both train on the same starts and plants, and PPO's reward is F1's integrand, so an episode's
return is its F1 times ``400 / 100``:

.. math::
    r_t = 1 - \frac{\mathrm{wrap}(\theta_{t+1})^4 + |x_{t+1}| / 10}{\pi^4 + 2}, \qquad
    F_1 = \frac{100}{400} \sum_{t=0}^{399} r_t

Both are then scored by the chapter's own evaluation: :func:`train.cartpole.experiments.evaluate`
for F1 from theta0 = pi/6 (its default) and from pi, :func:`~train.cartpole.experiments.robustness`
for the held-out 60 x 5 test with the angle wrapped: PPO's deterministic actor becomes a batched controller
(:class:`PPOController`), handed to both by name (their ``given``).

    python -m train.cartpole.ppo --steps 1920000 --seed 0 1 --out out/ppo
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces

try:
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecEnv
except ImportError as error:  # pragma: no cover - depends on the installation
    raise ImportError('the PPO comparison needs stable-baselines3: pip install "torchfield[bench]"') from error
from torch import nn

from plants import CartPole
from plants.cartpole import DT
from plants.envs import CartPoleTask, TaskVectorEnv
from torchfield.controller import ControllerStep

from ..problems.fitness import F1_WORST, f1_cost
from ..runs import runner
from ..runs.cli import CommandLine, at_least, option, writable_folder
from ..runs.cli import seed as seed_number
from ..runs.report import machine, pyplot, save_figure, write_json
from ..search.evolution import Evolution
from ..search.haea import HAEA
from .controllers import robust
from .experiments import COMPILE_FROM, available, evaluate, robustness
from .problem import PLANT_KINDS, START_KINDS, cartpole_problem, start_states, training_plants

NAME = "PPO vs evolved field on the cart-pole"
EPISODE = 400  # steps of 0.025 s: the thesis's 10 s run
FORCE = 10.0  # N
SCALE = (2.4, 1.0, 1.0, 5.0, 10.0)  # of (x, cos theta, sin theta, x_dot, theta_dot): PPO's inputs of order one
SHIPPED = {"generations": 300, "population": 32, "starts": "wide", "plants": "randomised"}  # the shipped robust run
F1_STARTS = {"f1_pi6": math.pi / 6, "f1_pi": math.pi}  # evaluate's default start, and hanging down


def evolution_steps(generations: int, population: int, starts: int, plants: int, steps: int = EPISODE) -> int:
    """Environment steps of an evolution run: every individual of every generation runs every start on every plant."""
    return generations * population * starts * plants * steps


def features(state: torch.Tensor) -> torch.Tensor:
    """PPO's observation of cart-pole states ``(B, 4)``: ``(x, cos theta, sin theta, x_dot, theta_dot)``
    divided by :data:`SCALE`, ``(B, 5)``; the angle enters through its cosine and sine, so it is read
    wrapped whatever the sensor gives."""
    x, theta, v, omega = state.unbind(dim=1)
    scale = torch.as_tensor(SCALE, dtype=state.dtype, device=state.device)
    return torch.stack([x, torch.cos(theta), torch.sin(theta), v, omega], dim=1) / scale


class F1Task(CartPoleTask):
    """The cart-pole task PPO trains on: one plant, episodes from a fixed set of starts, F1's integrand as reward.

    Args:
        plant: the cart-pole (its pole mass and length may differ from the thesis's).
        starts: ``(K, 4)`` start states; each episode begins at one drawn uniformly.

    The action is the force over ``FORCE``, in ``[-1, 1]``; the observation is :func:`features`.
    """

    def __init__(self, plant: CartPole, starts: torch.Tensor) -> None:
        super().__init__(force_limit=float(plant.force_limit), dtype=torch.float32)
        self.plant = plant.to(dtype=torch.float32)
        self.starts = starts.to(torch.float32)

    def start(self, rng: np.random.Generator, batch: int) -> torch.Tensor:
        return self.starts[torch.as_tensor(rng.integers(self.starts.shape[0], size=batch))]

    def observe(self, state: torch.Tensor) -> torch.Tensor:
        return features(state)

    def step(self, state: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return super().step(state, action * self.force_limit)

    def reward(self, state: torch.Tensor) -> torch.Tensor:
        return 1 - f1_cost(state) / F1_WORST

    def spaces(self) -> tuple[spaces.Box, spaces.Box]:
        obs = spaces.Box(-np.inf, np.inf, shape=(len(SCALE),), dtype=np.float32)
        return obs, spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)


class PlantsVecEnv(VecEnv):
    """Several batched cart-pole vector envs, one per plant, as one stable-baselines3 ``VecEnv``.

    stable-baselines3 resets an episode in the step that ends it and passes the last observation
    in ``info["terminal_observation"]`` (with ``"TimeLimit.truncated"``, so that PPO bootstraps
    the value of a truncated episode); each call steps every plant once, ``num_envs`` env steps
    in all, counted in :attr:`steps`.
    """

    def __init__(self, envs: Sequence[TaskVectorEnv], seed: int = 0) -> None:
        self.envs = list(envs)
        self.sizes = [e.num_envs for e in self.envs]
        first = self.envs[0]
        super().__init__(sum(self.sizes), first.single_observation_space, first.single_action_space)
        self.steps = 0
        self._seed = seed
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        obs = [e.reset(seed=self._seed + 1000 * i)[0] for i, e in enumerate(self.envs)]
        self._seed += 1  # a second reset draws other starts
        return np.concatenate(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, 1)

    def step_wait(self):
        parts = np.split(self._actions, np.cumsum(self.sizes)[:-1])
        obs, rewards, dones, infos = [], [], [], []
        for env, action in zip(self.envs, parts):
            o, r, terminated, truncated, _ = env.step(action)
            done = terminated | truncated
            info = [{} for _ in range(env.num_envs)]
            if done.any():
                for i in np.flatnonzero(done):
                    info[i] = {"terminal_observation": o[i],
                               "TimeLimit.truncated": bool(truncated[i] and not terminated[i])}
                o = np.where(done[:, None], env.reset(options={"reset_mask": done})[0], o)
            obs.append(o)
            rewards.append(r)
            dones.append(done)
            infos.extend(info)
        self.steps += self.num_envs
        return np.concatenate(obs), np.concatenate(rewards).astype(np.float32), np.concatenate(dones), infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices=None) -> list:
        return [getattr(self, attr_name, None)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: object, indices=None) -> None:
        raise AttributeError("PlantsVecEnv has no per-env attributes to set")

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list:
        raise AttributeError(f"PlantsVecEnv has no per-env method {method_name!r}")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)


def plants_env(starts: torch.Tensor, plants: Sequence[CartPole], envs_per_plant: int, seed: int) -> PlantsVecEnv:
    """The training env: ``envs_per_plant`` episodes at a time on each plant, from ``starts``."""
    return PlantsVecEnv([TaskVectorEnv(F1Task(p, starts), envs_per_plant, EPISODE) for p in plants], seed=seed)


class PPOController(nn.Module):
    """A stable-baselines3 actor-critic policy as a batched cart-pole controller: its deterministic
    action (the Gaussian's mean), clipped to ``[-1, 1]``, times ``force_limit``.

    ``act(None, observation (B, 4)) -> ControllerStep`` with the force ``(B,)``; the policy reads
    :func:`features` of the observation. It has no state (``initial_state`` is ``None``).
    """

    def __init__(self, policy: nn.Module, force_limit: float = FORCE) -> None:
        super().__init__()
        self.policy = policy
        self.force_limit = float(force_limit)

    def initial_state(self, batch_size: int) -> None:
        return None

    def act(self, state: None, observation: torch.Tensor) -> ControllerStep:
        obs = features(observation).to(torch.float32)
        mean = self.policy.get_distribution(obs).get_actions(deterministic=True)
        force = (mean.clamp(-1.0, 1.0) * self.force_limit).reshape(-1).to(observation.dtype)
        return ControllerStep(force, None, obs, mean)


def policy_copy(model: PPO) -> nn.Module:
    """A fresh policy of ``model``'s kind holding its current parameters (a deep copy of the live
    policy would carry the last training batch's distribution, graph included)."""
    policy = model.policy_class(model.observation_space, model.action_space, model.lr_schedule, **model.policy_kwargs)
    policy.load_state_dict(model.policy.state_dict())
    return policy.eval()


def score(controllers: dict[str, Callable[[], nn.Module]] | Sequence[str]) -> dict[str, dict]:
    """F1 from pi/6 and from pi (``evaluate``), and the held-out robustness with the angle wrapped
    (``robustness``), of each controller: builders of the caller's own (handed to both as
    ``given``, under names the library does not use), or names already available."""
    builders = controllers if isinstance(controllers, dict) else {}
    taken = [n for n in builders if n in available()]
    if taken:
        raise ValueError(f"controller names {taken} are the library's; pick others")
    given = {name: build() for name, build in builders.items()}
    names = list(controllers)
    rob = robustness(names, wrap_angle=True, given=given)
    out = {}
    for name in names:
        f1 = {k: evaluate(name, theta0, wrap_angle=True, given=given)["f1"] for k, theta0 in F1_STARTS.items()}
        out[name] = {**f1, "robustness": rob["success"][name]["overall"],
                     "robustness_on_track": rob["success_on_track"][name]["overall"]}
    return out


def _checkpoints(total: int, unit: int, count: int) -> list[int]:
    """About ``count`` evenly spaced multiples of ``unit`` up to ``total`` (0 and ``total`` included)."""
    n = total // unit
    return sorted({round(k * n / count) * unit for k in range(count + 1)})


class _Curve(BaseCallback):
    """Scores the policy before each rollout whose start passes a checkpoint, and keeps the time it took."""

    def __init__(self, marks: list[int], force_limit: float) -> None:
        super().__init__()
        self.marks, self.force_limit = list(marks), force_limit
        self.points: list[dict] = []
        self.scoring_seconds = 0.0

    def record(self) -> None:
        t0 = time.perf_counter()
        policy = policy_copy(self.model)
        self.points.append({"steps": int(self.model.num_timesteps),
                            **score({"ppo-now": lambda: PPOController(policy, self.force_limit)})["ppo-now"]})
        self.scoring_seconds += time.perf_counter() - t0

    def _on_rollout_start(self) -> None:
        while self.marks and self.model.num_timesteps >= self.marks[0]:
            self.marks.pop(0)
            if not self.points or self.points[-1]["steps"] != self.model.num_timesteps:
                self.record()

    def _on_step(self) -> bool:
        return True


def train_ppo(steps: int, seed: int, starts: torch.Tensor, plants: Sequence[CartPole], *, envs_per_plant: int,
              n_steps: int = EPISODE, batch_size: int = 400, n_epochs: int = 10, points: int = 10,
              out: Path | None = None) -> dict:
    """PPO for at least ``steps`` env steps (whole rollouts of ``n_steps`` per env); the learning curve,
    the steps taken (counted by the env), and the training wall time less the scoring's."""
    env = plants_env(starts, plants, envs_per_plant, seed)
    model = PPO("MlpPolicy", env, n_steps=n_steps, batch_size=batch_size, n_epochs=n_epochs, gamma=0.99,
                gae_lambda=0.95, learning_rate=3e-4, seed=seed, device="cpu", verbose=0)
    rollout = n_steps * env.num_envs
    total = -(-steps // rollout) * rollout
    curve = _Curve(_checkpoints(total, rollout, points), FORCE)
    load0, t0 = os.getloadavg()[0], time.perf_counter()
    model.learn(total_timesteps=total, callback=curve)
    wall = time.perf_counter() - t0 - curve.scoring_seconds
    load1 = os.getloadavg()[0]
    curve.record()
    if out is not None:
        model.save(out / f"ppo_seed{seed}.zip")
    return {"model": model, "env_steps": env.steps, "learned_steps": int(model.num_timesteps),
            "train_seconds": wall, "load": [load0, load1], "curve": curve.points,
            "config": {"num_envs": env.num_envs, "n_steps": n_steps, "batch_size": batch_size, "n_epochs": n_epochs,
                       "gamma": 0.99, "gae_lambda": 0.95, "learning_rate": 3e-4, "policy": "MlpPolicy (64, 64 tanh)"}}


class CountedProblem:
    """A training problem that counts the env steps its evaluations take: ``P`` individuals cost
    ``P x episodes x 400``, where ``episodes`` is the starts times the plants of one individual."""

    def __init__(self, problem, episodes: int) -> None:
        self.problem, self.episodes, self.env_steps = problem, episodes, 0

    def evaluate(self, population: torch.Tensor):
        self.env_steps += population.shape[0] * self.episodes * EPISODE
        return self.problem.evaluate(population)

    def __getattr__(self, name: str):
        return getattr(self.problem, name)


def train_field(generations: int, population: int, seed: int, starts: torch.Tensor, plants: Sequence[CartPole], *,
                points: int = 10, out: Path | None = None) -> dict:
    """HAEA on F1 (the library's trainer) for the ``robust`` controller from its untrained kernels,
    run in pieces so that the best individual is scored along the way (the scoring is not timed)."""
    torch.manual_seed(seed)
    controller = robust(seed=seed)
    problem = CountedProblem(cartpole_problem(controller, starts, t_end=EPISODE * DT,
                                              compiled=generations >= COMPILE_FROM, plants=list(plants)),
                             starts.shape[0] * len(plants))
    trainer = Evolution(problem, HAEA.around(problem.space, population=population, sigma=0.3, seed=seed))
    untrained = score({"field-untrained": lambda: robust(seed=seed)})["field-untrained"]
    evaluated, wall, curve = 0, 0.0, [{"steps": 0, **untrained}]
    load0 = os.getloadavg()[0]
    for mark in _checkpoints(generations, 1, points)[1:]:
        t0 = time.perf_counter()
        result = runner.run(trainer, generations=mark - evaluated, out=None, progress=False)
        wall += time.perf_counter() - t0
        evaluated = mark
        problem.space.set(result["best_vector"])
        snapshot = copy.deepcopy(controller)
        curve.append({"steps": problem.env_steps, "best_training_f1": result["best"],
                      **score({"field-now": lambda s=snapshot: s})["field-now"]})
    load1 = os.getloadavg()[0]
    if out is not None:
        torch.save(controller.state_dict(), out / f"field_seed{seed}.pt")
    return {"controller": controller, "env_steps": problem.env_steps, "generations": generations,
            "population": population, "train_seconds": wall, "load": [load0, load1], "curve": curve}


def shipped_steps() -> int:
    """Env steps of the shipped ``robust`` run (:data:`SHIPPED`)."""
    return evolution_steps(SHIPPED["generations"], SHIPPED["population"], start_states(SHIPPED["starts"]).shape[0],
                           len(training_plants(SHIPPED["plants"])))


def compare(steps: int, seeds: Sequence[int], out: Path, *, population: int = 16, starts: str = "thesis",
            plants: str = "randomised", num_envs: int = 20, points: int = 10, batch_size: int = 400,
            n_epochs: int = 10) -> dict:
    """PPO and HAEA from the same starts on the same plants, each for the same env steps, per seed;
    ``steps`` is cut to whole generations of evolution, and PPO gets the same count (it steps in
    whole rollouts of ``num_envs x 400``, so choose ``steps`` to be a multiple of both)."""
    start_set = start_states(starts)
    per_generation = evolution_steps(1, population, start_set.shape[0], len(training_plants(plants)))
    generations = steps // per_generation
    if generations < 1:
        raise ValueError(f"`steps` must be at least one generation of evolution, {per_generation} env steps "
                         f"({population} individuals x {start_set.shape[0]} starts x {len(training_plants(plants))} "
                         f"plants x {EPISODE} steps); got {steps}")
    plant_count = len(training_plants(plants))
    seeds = list(seeds)
    if not seeds or any(isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < 2**32 for s in seeds):
        raise ValueError(f"`seeds` (--seed) must be whole numbers in [0, 2**32), which PPO's numpy seeding takes, "
                         f"got {seeds}")
    if len(set(seeds)) < len(seeds):  # a seed's second run would replace its first's files and curves
        raise ValueError(f"`seeds` (--seed) must each be given once, got {seeds}")
    if batch_size < 2:
        raise ValueError(f"`batch_size` (--batch-size) must be at least 2 (PPO normalises each minibatch's "
                         f"advantages), got {batch_size}")
    if num_envs % plant_count:
        raise ValueError(f"`num_envs` must be a multiple of the {plant_count} training plants, got {num_envs}")
    out.mkdir(parents=True, exist_ok=True)
    budget = generations * per_generation
    rows, curves = [], {"ppo": {}, "field": {}}
    reference = score(["robust"])["robust"]
    for seed in seeds:
        on = training_plants(plants, seed=seed)
        field = train_field(generations, population, seed, start_set, on, points=points, out=out)
        ppo = train_ppo(budget, seed, start_set, on, envs_per_plant=num_envs // len(on), points=points, out=out,
                        batch_size=batch_size, n_epochs=n_epochs)
        curves["field"][seed], curves["ppo"][seed] = field["curve"], ppo["curve"]
        rows.append({"controller": "PPO (sb3)", "seed": seed, "env_steps": ppo["env_steps"],
                     **_scores(ppo["curve"][-1]), "train_seconds": ppo["train_seconds"], "load": ppo["load"]})
        rows.append({"controller": "field (robust family, HAEA)", "seed": seed, "env_steps": field["env_steps"],
                     **_scores(field["curve"][-1]), "train_seconds": field["train_seconds"], "load": field["load"]})
        rows.append({"controller": "field, untrained kernels", "seed": seed, "env_steps": 0,
                     **_scores(field["curve"][0]), "train_seconds": 0.0, "load": None})
        ppo_config = ppo["config"]
    rows.append({"controller": "shipped robust (reference)", "seed": 0, "env_steps": shipped_steps(), **reference,
                 "train_seconds": 750.0, "load": None})
    result = {"name": NAME, "budget": {"env_steps": budget, "generations": generations, "population": population,
                                       "starts": starts, "start_count": int(start_set.shape[0]), "plants": plants,
                                       "plant_count": len(training_plants(plants)), "episode_steps": EPISODE,
                                       "ppo_rollout": num_envs * EPISODE},
              "ppo": ppo_config, "seeds": list(seeds), "rows": rows, "curves": curves,
              "machine": _machine(), "notes": _notes(budget, generations, population, start_set.shape[0],
                                                     len(training_plants(plants)))}
    write_json(out / "ppo.json", result, indent=1)
    (out / "ppo.md").write_text(page(result) + "\n")
    figure(result, out / "ppo.png")
    return result


def _scores(point: dict) -> dict:
    return {k: point[k] for k in ("f1_pi6", "f1_pi", "robustness", "robustness_on_track")}


def _machine() -> dict:
    return {**machine(), "omp_num_threads": os.environ.get("OMP_NUM_THREADS")}


def _notes(budget: int, generations: int, population: int, starts: int, plants: int) -> list[str]:
    return [f"budget: {generations} generations x {population} individuals x {starts} starts x {plants} plants x "
            f"{EPISODE} steps = {budget:,} env steps for HAEA; PPO takes the same number of steps of its "
            "vector env (every plant step of every episode counted once)",
            f"shipped robust: {SHIPPED['generations']} generations x {SHIPPED['population']} x 48 starts x 5 plants "
            f"x {EPISODE} = {shipped_steps():,} env steps; its 750 s is the recorded time of that run (one thread), "
            "not measured here",
            "F1: `evaluate` from theta0 = pi/6 (the standard start) and from pi; robustness: `robustness` "
            "(60 starts x 5 plants, |theta| < 0.1 rad over the final 2 s), angle wrapped; on track: the cart "
            "also stays within 2.4 m",
            "train_seconds: wall time of training alone (scoring along the learning curve excluded); load: the "
            "machine's 1-minute load average at the start and the end"]


def _cell(value: object, key: str) -> str:
    if value is None:
        return ""
    if key == "env_steps":
        return f"{value:,}"
    if key in ("robustness", "robustness_on_track"):
        return f"{100 * value:.1f}%"
    if key == "load":
        return " → ".join(f"{v:.2f}" for v in value)
    return f"{value:.1f}" if isinstance(value, float) else str(value)


COLUMNS = {"controller": "controller", "seed": "seed", "env_steps": "env steps", "f1_pi6": "F1 from π/6",
           "f1_pi": "F1 from π", "robustness": "robustness (wrapped)", "robustness_on_track": "on track",
           "train_seconds": "training wall (s)", "load": "load"}


def table(result: dict) -> str:
    """The Markdown table of ``result["rows"]`` and its notes."""
    lines = ["| " + " | ".join(COLUMNS.values()) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_cell(row[k], k) for k in COLUMNS) + " |" for row in result["rows"]]
    return "\n".join(lines + [""] + [f"- {n}" for n in result["notes"]])


def command(result: dict) -> str:
    """The command line that reproduces ``result``."""
    b = result["budget"]
    return (f"python -m train.cartpole.ppo --steps {b['env_steps']} --seed {' '.join(map(str, result['seeds']))} "
            f"--population {b['population']} --starts {b['starts']} --plants {b['plants']} "
            f"--num-envs {result['ppo']['num_envs']} --batch-size {result['ppo']['batch_size']} "
            f"--epochs {result['ppo']['n_epochs']}")


def page(result: dict) -> str:
    """``ppo.md``: the command, the table with its notes, PPO's settings and the figure."""
    ppo = ", ".join(f"{k} {v}" for k, v in result["ppo"].items())
    m = result["machine"]
    return "\n".join([
        f"# {NAME}", "", "Written by", "", f"    {command(result)}", "",
        f"on {m['cpu']} ({m['cpu_count']} cores, torch threads {m['torch_threads']}, torch {m['torch']}).", "",
        table(result), f"- PPO: {ppo}; reward F1's integrand, observation (x, cos θ, sin θ, ẋ, θ̇) scaled by "
        f"{SCALE}, action the force over {FORCE:g} N", "", "![F1 and held-out success against env steps](ppo.png)"])


def figure(result: dict, path: Path) -> None:
    """F1 from pi/6 and held-out robustness against env steps, PPO and the field per seed, the
    shipped ``robust`` as a line."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    shipped = next(r for r in result["rows"] if r["controller"].startswith("shipped"))
    for ax, key, label in ((axes[0], "f1_pi6", "F1 from θ0 = π/6"), (axes[1], "robustness", "held-out success")):
        for method, colour, name in (("ppo", "C0", "PPO"), ("field", "C3", "field (HAEA)")):
            for i, (seed, points) in enumerate(result["curves"][method].items()):
                ax.plot([p["steps"] for p in points], [p[key] for p in points], color=colour, marker="o",
                        markersize=3, linestyle=("-", "--", ":")[i % 3], label=f"{name}, seed {seed}")
        ax.axhline(shipped[key], color="0.5", linestyle="--",
                   label=f"shipped robust ({shipped['env_steps']:.2g} steps)")
        ax.set(xlabel="env steps", ylabel=label)
        ax.grid(alpha=0.3)
    axes[1].set_ylim(-0.02, 1.02)
    axes[1].legend(fontsize=7, loc="best")
    fig.suptitle(f"Cart-pole, equal budget of {result['budget']['env_steps']:,} env steps "
                 f"({result['budget']['starts']} starts, {result['budget']['plants']} plants)", fontsize=10)
    save_figure(fig, path)


cli = CommandLine("python -m train.cartpole.ppo", __doc__.splitlines()[0])


@cli.command(None, "PPO against the evolved field at an equal budget of env steps",
             option("--steps", type=at_least(1), default=1_920_000,
                    help="env steps of each method (cut to whole generations of evolution)"),
             option("--seed", type=seed_number, nargs="+", default=[0], help="seeds; each trains both methods"),
             option("--out", type=Path, default=Path("out/ppo"), help="folder for ppo.json, ppo.md, ppo.png"),
             option("--population", type=at_least(2), default=16, help="HAEA's population"),
             option("--starts", choices=START_KINDS, default="thesis", help="the starts both train on"),
             option("--plants", choices=PLANT_KINDS, default="randomised", help="the plants both train on"),
             option("--num-envs", type=at_least(1), default=20,
                    help="PPO's parallel episodes (a multiple of the plants); a rollout is this x 400 steps"),
             option("--batch-size", type=at_least(1), default=400, help="PPO's minibatch"),
             option("--epochs", type=at_least(1), default=10, help="PPO's epochs per rollout"),
             option("--points", type=at_least(1), default=10, help="points of each learning curve"))
def _main(args: argparse.Namespace) -> dict:
    if args.device != "cpu":
        raise ValueError(f"the comparison's timings are of the CPU; leave out --device (got {args.device!r})")
    writable_folder(args.out)
    result = compare(args.steps, args.seed, args.out, population=args.population, starts=args.starts,
                     plants=args.plants, num_envs=args.num_envs, points=args.points, batch_size=args.batch_size,
                     n_epochs=args.epochs)
    print(table(result))
    return {k: result[k] for k in ("budget", "rows")}


main = cli.main


if __name__ == "__main__":
    main()
