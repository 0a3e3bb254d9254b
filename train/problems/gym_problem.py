"""A Gymnasium environment as a problem the evolution trainers solve: fitness is the mean episode return.

A population of P candidate parameter vectors plays its P x E episodes (``episodes`` = E per
candidate) in lockstep, one env per episode: each step is one controller call for all of them,
the P parameter sets stacked (:meth:`~train.problems.params.ParameterSpace.stacked`) and the controller
mapped over them with ``torch.func.vmap`` of ``functional_call``
(:class:`~train.problems.population.PopulationController`), seen through
:class:`~plants.envs.ControllerPolicy`. The same
env seeds serve every candidate and every generation, so candidates are ranked on equal terms.
:meth:`GymProblem.evaluate_loop` plays the candidates one after another through the module
itself, the reference the batched path equals.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import nn

from plants.hybrid import MAX_STEPS
from torchfield.validation import SEED_MAX, check_count

from .params import ParameterSpace
from .population import PopulationController
from .problem import Evaluation, Problem, _check_population, _combine

MAX_EPISODES = 2**16  # envs a problem builds for one candidate (each is an object of its own)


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
        from plants.envs import ControllerPolicy  # needs gymnasium, as the envs do

        if not isinstance(controller, nn.Module):
            raise TypeError(f"`controller` must be an nn.Module (with act, or forward), "
                            f"got {type(controller).__name__}")
        if not callable(make_env):
            raise TypeError(f"`make_env` must be a callable that builds one env (e.g. lambda: gymnasium.make(...)), "
                            f"got {type(make_env).__name__}")
        episodes = check_count(episodes, "episodes", 1, MAX_EPISODES)
        max_steps = check_count(max_steps, "max_steps", 1, MAX_STEPS)
        seed = check_count(seed, "seed", 0, SEED_MAX)
        self.controller, self.make_env = controller, make_env
        self.space = space if space is not None else ParameterSpace(controller)
        self.dim = self.space.dim
        self.envs = [make_env() for _ in range(episodes)]
        self.seeds = [seed + i for i in range(episodes)]
        self.max_steps, self.features = max_steps, features
        env = self.envs[0]
        self.policy = ControllerPolicy(controller, env.observation_space, env.action_space, features=features)

    def returns(self, x: torch.Tensor, seeds: Sequence[int] | None = None) -> np.ndarray:
        """The episode returns ``(E,)`` of parameter vector ``x`` ``(D,)``, one per seed (the
        problem's seeds by default); the controller keeps ``x`` afterwards."""
        seeds = self.seeds if seeds is None else [int(s) for s in seeds]
        self._grow(len(seeds))
        self.space.set(x)
        return episode_returns(self.policy, self.envs[: len(seeds)], seeds, self.max_steps, reset=self.policy.reset)

    def evaluate(self, population: torch.Tensor) -> Evaluation:
        """Mean return of each of the ``(P, D)`` candidates, all ``P x episodes`` episodes played in
        lockstep with one controller call per step (see the module docstring). A candidate with
        a NaN or inf parameter, or a non-finite return, is diverged and scores ``-inf``."""
        from plants.envs import ControllerPolicy

        _check_population(population, self.dim)
        finite = torch.isfinite(population).all(dim=1)
        # a diverged candidate's parameters are never played: its episodes use the module's own
        safe = torch.where(finite[:, None], population, self.space.get().to(population)[None])
        count, episodes = population.shape[0], len(self.seeds)
        self._grow(count * episodes)
        crowd = PopulationController(self.controller, self.space.stacked(safe))
        env = self.envs[0]
        policy = ControllerPolicy(crowd, env.observation_space, env.action_space, features=self.features)
        returns = episode_returns(policy, self.envs[: count * episodes], self.seeds * count, self.max_steps,
                                  reset=policy.reset)
        return _combine(torch.as_tensor(returns, dtype=torch.float64).reshape(count, episodes), "mean", population)

    def evaluate_loop(self, population: torch.Tensor) -> Evaluation:
        """The same, one candidate at a time through the module itself (the reference for :meth:`evaluate`)."""
        _check_population(population, self.dim)
        finite = torch.isfinite(population).all(dim=1)
        before = self.space.get()
        unplayed = torch.full((len(self.seeds),), math.nan, dtype=torch.float64)
        try:
            returns = torch.stack([torch.as_tensor(self.returns(x), dtype=torch.float64) if ok else unplayed
                                   for x, ok in zip(population, finite.tolist())])
        finally:
            self.space.set(before)
        return _combine(returns, "mean", population)

    def _grow(self, count: int) -> None:
        while len(self.envs) < count:
            self.envs.append(self.make_env())


def random_returns(make_env: Callable[[], object], seeds: Sequence[int], max_steps: int) -> np.ndarray:
    """The returns of uniformly random actions (each env's action space seeded with its env seed)."""
    envs = [make_env() for _ in seeds]
    for env, s in zip(envs, seeds):
        env.action_space.seed(int(s))
    return episode_returns(lambda obs: np.stack([env.action_space.sample() for env in envs]), envs, seeds, max_steps)
