"""A Gymnasium environment as a problem the evolution trainers solve: fitness is the mean episode return.

Each candidate parameter vector is written into the controller, which then plays ``episodes``
episodes in lockstep (one batched controller call per step, one env per episode) through
:class:`~plants.envs.ControllerPolicy`; the same env seeds serve every candidate and every
generation, so candidates are ranked on equal terms.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import nn

from .params import ParameterSpace
from .problem import Evaluation, Problem


def episode_returns(act: Callable[[np.ndarray], np.ndarray], envs: Sequence, seeds: Sequence[int],
                    max_steps: int, *, reset: Callable[[int], None] | None = None) -> np.ndarray:
    """The return ``sum_t r_t`` of one episode per env, ``envs[i]`` reset with ``seeds[i]``, all
    stepped together: ``act`` maps the ``(E, *obs_shape)`` observations of the running episodes to
    their ``(E, *act_shape)`` actions. An episode ends at termination, truncation or ``max_steps``.

    ``reset(E)`` (if given) is called first, e.g. a stateful policy's ``reset``. Returns ``(E,)``.
    """
    obs = np.stack([env.reset(seed=int(s))[0] for env, s in zip(envs, seeds)])
    if reset is not None:
        reset(len(envs))
    total = np.zeros(len(envs))
    running = np.ones(len(envs), dtype=bool)
    for _ in range(max_steps):
        actions = act(obs)
        for i in np.flatnonzero(running):
            o, r, terminated, truncated, _ = envs[i].step(actions[i])
            obs[i] = o
            total[i] += r
            running[i] = not (terminated or truncated)
        if not running.any():
            break
    return total


class GymProblem(Problem):
    """Tune ``space``'s parameters of ``controller`` for the mean return on ``make_env()`` episodes.

    Args:
        controller: any module :class:`~plants.envs.ControllerPolicy` accepts.
        make_env: builds one env (called ``episodes`` times, once).
        space: the tuned parameters (default: all of the controller's).
        episodes: episodes per candidate; the env seeds are ``seed, seed + 1, ...``.
        max_steps: the longest episode (the env's own time limit may end it sooner).
        features: the policy's observation map (see :class:`~plants.envs.ControllerPolicy`).
    """

    def __init__(self, controller: nn.Module, make_env: Callable[[], object], *, space: ParameterSpace | None = None,
                 episodes: int = 4, max_steps: int = 200, seed: int = 0,
                 features: Callable[[torch.Tensor], torch.Tensor] | None = None) -> None:
        from plants.envs import ControllerPolicy

        for name, value in (("episodes", episodes), ("max_steps", max_steps)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"`{name}` must be a whole number >= 1, got {value!r}")
        self.controller, self.make_env = controller, make_env
        self.space = space if space is not None else ParameterSpace(controller)
        self.dim = self.space.dim
        self.envs = [make_env() for _ in range(episodes)]
        self.seeds = [seed + i for i in range(episodes)]
        self.max_steps = max_steps
        env = self.envs[0]
        self.policy = ControllerPolicy(controller, env.observation_space, env.action_space, features=features)

    def returns(self, x: torch.Tensor, seeds: Sequence[int] | None = None) -> np.ndarray:
        """The episode returns ``(E,)`` of parameter vector ``x`` ``(D,)``, one per seed (the
        problem's seeds by default); the controller keeps ``x`` afterwards."""
        seeds = self.seeds if seeds is None else [int(s) for s in seeds]
        while len(self.envs) < len(seeds):
            self.envs.append(self.make_env())
        self.space.set(x)
        return episode_returns(self.policy, self.envs[: len(seeds)], seeds, self.max_steps, reset=self.policy.reset)

    def evaluate(self, population: torch.Tensor) -> Evaluation:
        before = self.space.get()
        try:
            fitness = torch.tensor([float(self.returns(x).mean()) for x in population], dtype=torch.float64)
        finally:
            self.space.set(before)
        bad = ~torch.isfinite(fitness)
        return Evaluation(torch.where(bad, torch.full_like(fitness, -math.inf), fitness), bad)


def random_returns(make_env: Callable[[], object], seeds: Sequence[int], max_steps: int) -> np.ndarray:
    """The returns of uniformly random actions (each env's action space seeded with its env seed)."""
    envs = [make_env() for _ in seeds]
    for env, s in zip(envs, seeds):
        env.action_space.seed(int(s))
    return episode_returns(lambda obs: np.stack([env.action_space.sample() for env in envs]), envs, seeds, max_steps)
