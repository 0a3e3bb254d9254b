"""A Gymnasium environment as a problem the evolution trainers solve: fitness is the mean episode return.

A population of P candidate parameter vectors plays its P x E episodes (``episodes`` = E per
candidate) in lockstep, one env per episode: each step is one controller call for all of them,
the P parameter sets stacked (:meth:`~train.problems.params.ParameterSpace.stacked`) and the controller
mapped over them with ``torch.func.vmap`` of ``functional_call``
(:class:`PopulationController`), seen through :class:`~plants.envs.ControllerPolicy`. The same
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
from torchfield.controller import ControllerStep
from torchfield.validation import check_count

from ..runs.cli import SEED_MAX
from .params import ParameterSpace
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


class _Calls(nn.Module):
    """``controller``'s ``initial_state`` / ``act`` (or ``forward``) as this module's ``forward``,
    so that ``functional_call`` can swap its parameters for any of them."""

    def __init__(self, controller: nn.Module) -> None:
        super().__init__()
        self.controller = controller

    def forward(self, state, observation: torch.Tensor | None, batch: int = 0):
        ctl = self.controller
        if observation is None:
            return ctl.initial_state(batch)
        if not (hasattr(ctl, "act") and hasattr(ctl, "initial_state")):
            return None, ctl(observation)
        step = ctl.act(state, observation)
        return step.state, step.action


class PopulationController(nn.Module):
    """P parameter sets of one controller acting side by side on ``(P E, n)`` observations:
    row ``b`` belongs to individual ``b // E``, and each individual's E rows are one batch of its
    own controller. ``initial_state(P E)`` and ``act(state, obs)`` map the controller over the
    parameter sets with ``torch.func.vmap`` (noise, if any, drawn once for all of them).

    Args:
        controller: the module (with ``initial_state``/``act``, or a stateless ``forward``).
        params: ``{name: (P, *shape)}``, names as in ``controller.named_parameters()``; the
            parameters it does not name keep the module's values.
    """

    def __init__(self, controller: nn.Module, params: dict[str, torch.Tensor]) -> None:
        super().__init__()
        self.calls = _Calls(controller)
        self.params = {f"controller.{k}": v for k, v in params.items()}
        self.size = next(iter(params.values())).shape[0]

    def _rows(self, batch: int) -> int:
        if batch % self.size:
            raise ValueError(f"`batch` must be a multiple of the population size {self.size}, got {batch}")
        return batch // self.size

    def initial_state(self, batch_size: int):
        rows = self._rows(batch_size)

        def one(p):
            return torch.func.functional_call(self.calls, p, (None, None, rows))

        first = one({k: v[0] for k, v in self.params.items()})
        if first is None:  # a stateless controller (the direct variant) stays stateless
            return None
        return torch.func.vmap(one, randomness="same")(self.params)

    def act(self, state, observation: torch.Tensor) -> ControllerStep:
        obs = observation.reshape(self.size, self._rows(observation.shape[0]), *observation.shape[1:])
        if state is None:
            def one(p, o):
                return torch.func.functional_call(self.calls, p, (None, o))[1]

            action = torch.func.vmap(one, randomness="same")(self.params, obs)
        else:
            def one(p, s, o):
                return torch.func.functional_call(self.calls, p, (s, o))

            state, action = torch.func.vmap(one, randomness="same")(self.params, state, obs)
        action = action.reshape(observation.shape[0], *action.shape[2:])
        return ControllerStep(action, state, observation, observation)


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
