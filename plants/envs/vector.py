"""Many cart-poles as one Gymnasium vector environment: every step is one batched torch step.

The sub-environments are the rows of one ``(N, 4)`` state tensor, stepped together by
:class:`~plants.envs.cartpole.CartPoleTask` (the same task the single env runs), so 4096
cart-poles cost one RK4 step on a ``(4096, 4)`` tensor rather than 4096 Python steps.

Autoreset is Gymnasium's next-step mode: the step after a sub-environment terminates or is
truncated ignores its action and resets it, returning its first observation with reward 0
and ``terminated = truncated = False``.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .cartpole import CartPoleTask
from .checks import check_action, check_options, check_start, check_steps


class CartPoleVectorEnv(VectorEnv):
    """``num_envs`` thesis cart-poles (reward, termination and start as in :class:`~plants.envs.CartPoleEnv`).

    Args:
        num_envs: how many cart-poles.
        max_episode_steps: each sub-environment is truncated after this many steps (400 = 10 s).
        device: where the state lives (``"cpu"``, ``"cuda"``); observations come back as numpy.
        force_limit, termination, init_range: as for :class:`~plants.envs.cartpole.CartPoleTask`.

    Shapes: observations ``(N, 4)`` float32; actions ``(N, 1)`` in ``[-force_limit, force_limit]``;
    rewards ``(N,)`` float64; terminations and truncations ``(N,)`` bool.

    ``reset(options={"state": (N, 4) array})`` starts from given states; ``options={"reset_mask":
    (N,) bool}`` resets only those sub-environments (the others keep their state).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int, *, max_episode_steps: int = 400, force_limit: float = 10.0,
                 termination: str | None = None, init_range: float = 0.05, device: str | torch.device = "cpu") -> None:
        self.num_envs = check_steps(num_envs, "num_envs")
        self.max_episode_steps = check_steps(max_episode_steps, "max_episode_steps")
        self.task = CartPoleTask(force_limit=force_limit, termination=termination, init_range=init_range,
                                 device=device)
        self.single_observation_space, self.single_action_space = self.task.spaces()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._state: torch.Tensor | None = None
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = check_options(options, ("state", "reset_mask"))
        mask = self._reset_mask(options.get("reset_mask"))
        if "state" in options:
            start = self._given_states(options["state"])
        else:
            start = self.task.start(self.np_random, self.num_envs)
        if self._state is None or mask.all():
            self._state = start
        else:
            keep = torch.as_tensor(mask, device=self.task.device)[:, None]
            self._state = torch.where(keep, start, self._state)
        self._steps[mask] = 0
        self._autoreset[mask] = False
        return self._observations(), {}

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("call `reset()` before `step()`")
        low, high = self.action_space.low, self.action_space.high
        a = check_action(actions, low, high)
        force = torch.as_tensor(a[:, 0], dtype=self.task.dtype, device=self.task.device)
        state, reward, terminated = self.task.step(self._state, force)
        # next-step autoreset: the sub-environments that ended last step start again instead
        again = self._autoreset
        if again.any():
            fresh = torch.as_tensor(again, device=self.task.device)
            state = torch.where(fresh[:, None], self.task.start(self.np_random, self.num_envs), state)
            reward = torch.where(fresh, torch.zeros_like(reward), reward)
            terminated = terminated & ~fresh
        self._state = state
        self._steps = np.where(again, 0, self._steps + 1)
        terminated = terminated.cpu().numpy()
        truncated = (self._steps >= self.max_episode_steps) & ~again
        self._autoreset = terminated | truncated
        return self._observations(), reward.cpu().numpy(), terminated, truncated, {}

    @property
    def state(self) -> torch.Tensor:
        """The simulated states ``(N, 4)`` (float64, on ``device``); a copy."""
        return self._state.clone()

    def _reset_mask(self, mask: object) -> np.ndarray:
        if mask is None:
            return np.ones(self.num_envs, dtype=bool)
        if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
            raise ValueError(f"`options['reset_mask']` must be a numpy bool array of shape ({self.num_envs},), "
                             f"got {mask!r}")
        return mask

    def _given_states(self, states: object) -> torch.Tensor:
        s = np.asarray(states, dtype=np.float64)
        if s.shape != (self.num_envs, 4):
            raise ValueError(f"`options['state']` must have shape ({self.num_envs}, 4), got {s.shape}")
        rows = [check_start(row, "state", 4) for row in s]
        return torch.as_tensor(np.stack(rows), dtype=self.task.dtype, device=self.task.device)

    def _observations(self) -> np.ndarray:
        return self._state.cpu().numpy().astype(np.float32)
