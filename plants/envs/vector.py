"""Many plants as one Gymnasium vector environment: every step is one batched torch step.

The sub-environments are the rows of one state tensor, stepped together by the task the single
env runs (:class:`~plants.envs.cartpole.CartPoleTask`, :class:`~plants.envs.walker_task.WalkerTorqueTask`),
so 4096 cart-poles cost one RK4 step on a ``(4096, 4)`` tensor rather than 4096 Python steps.

Autoreset is Gymnasium's next-step mode: the step after a sub-environment terminates or is
truncated ignores its action and resets it, returning its first observation with reward 0
and ``terminated = truncated = False``.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from torchfield.validation import check_action, check_count, check_options, check_seed, check_start

from .cartpole import CartPoleTask
from .rendering import RENDER_MODES, check_render_mode, frame
from .walker_task import WalkerTorqueTask

MAX_ENVS = 2**24  # environments a vector holds at most (their states alone pass a GB beyond)


class TaskVectorEnv(VectorEnv):
    """``num_envs`` copies of a batched task (one with ``spaces``, ``start``, ``given``, ``observe``, ``step``).

    Shapes: observations ``(N, *obs)`` float32; actions ``(N, 1)`` inside the single action Box;
    rewards ``(N,)`` float64; terminations and truncations ``(N,)`` bool.

    ``reset(options={"state": (N, obs) array})`` starts from given plant states; ``options={"reset_mask":
    (N,) bool}`` resets only those sub-environments (the others keep their state).

    ``render_mode="rgb_array"``: :meth:`render` returns one ``(400, 600, 3)`` uint8 frame per
    sub-environment, a tuple of ``N`` (as Gymnasium's ``SyncVectorEnv`` does), drawn by the task.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": list(RENDER_MODES)}

    def __init__(self, task, num_envs: int, max_episode_steps: int, render_mode: str | None = None) -> None:
        self.render_mode = check_render_mode(render_mode)
        self.task = task
        self.num_envs = check_count(num_envs, "num_envs", 1, MAX_ENVS,
                                    fix="split a larger batch into several environments")
        self.max_episode_steps = check_count(max_episode_steps, "max_episode_steps", 1)
        self.single_observation_space, self.single_action_space = task.spaces()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._state: torch.Tensor | None = None
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=check_seed(seed))
        options = check_options(options, ("state", "reset_mask"))
        mask = self._reset_mask(options.get("reset_mask"))
        start = self._given_states(options["state"]) if "state" in options else self.task.start(
            self.np_random, self.num_envs)
        if self._state is None or mask.all():
            self._state = start
        else:
            self._state = torch.where(torch.as_tensor(mask, device=self.task.device)[:, None], start, self._state)
        self._steps[mask] = 0
        self._autoreset[mask] = False
        return self._observations(), {}

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("call `reset()` before `step()`")
        a = check_action(actions, self.action_space.low, self.action_space.high)
        action = torch.as_tensor(a[:, 0], dtype=self.task.dtype, device=self.task.device)
        again = self._autoreset
        state = self._state
        if again.any():  # next-step autoreset: the ones that ended last step start again instead
            fresh = torch.as_tensor(again, device=self.task.device)
            start = torch.where(fresh[:, None], self.task.start(self.np_random, self.num_envs), state)
            state = start  # a fallen state is never stepped again
        stepped, reward, terminated = self.task.step(state, action)
        if again.any():
            stepped = torch.where(fresh[:, None], start, stepped)
            reward = torch.where(fresh, torch.zeros_like(reward), reward)
            terminated = terminated & ~fresh
        self._state = stepped
        self._steps = np.where(again, 0, self._steps + 1)
        terminated = terminated.cpu().numpy()
        truncated = (self._steps >= self.max_episode_steps) & ~again
        self._autoreset = terminated | truncated
        return self._observations(), reward.cpu().numpy(), terminated, truncated, {}

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One frame per sub-environment (``render_mode="rgb_array"``), else None."""
        return frame(self.render_mode, self._state is not None,
                     lambda: tuple(self.task.draw(row) for row in self._state.cpu().numpy()))

    @property
    def state(self) -> torch.Tensor:
        """The simulated task states ``(N, S)`` (float64, on the task's device); a copy."""
        return self._state.clone()

    def _reset_mask(self, mask: object) -> np.ndarray:
        if mask is None:
            return np.ones(self.num_envs, dtype=bool)
        if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
            raise ValueError(f"`options['reset_mask']` must be a numpy bool array of shape ({self.num_envs},), "
                             f"got {mask!r}")
        return mask

    def _given_states(self, states: object) -> torch.Tensor:
        size = self.single_observation_space.shape[0]
        s = np.asarray(states, dtype=np.float64)
        if s.shape != (self.num_envs, size):
            raise ValueError(f"`options['state']` must have shape ({self.num_envs}, {size}), got {s.shape}")
        return self.task.given(np.stack([check_start(row, "state", size) for row in s]))

    def _observations(self) -> np.ndarray:
        return self.task.observe(self._state).cpu().numpy().astype(np.float32)


class CartPoleVectorEnv(TaskVectorEnv):
    """``num_envs`` thesis cart-poles (reward, termination and start as in :class:`~plants.envs.CartPoleEnv`).

    Args:
        num_envs: how many cart-poles.
        max_episode_steps: each sub-environment is truncated after this many steps (400 = 10 s).
        device: where the state lives (``"cpu"``, ``"cuda"``); observations come back as numpy.
        force_limit: as for :class:`~plants.envs.cartpole.CartPoleTask`.
        termination: as for :class:`~plants.envs.cartpole.CartPoleTask`.
        init_range: as for :class:`~plants.envs.cartpole.CartPoleTask`.
        render_mode: None or ``"rgb_array"`` (see :class:`TaskVectorEnv`).
    """

    metadata = {**TaskVectorEnv.metadata, "render_fps": 40}

    def __init__(self, num_envs: int, *, max_episode_steps: int = 400, force_limit: float = 10.0,
                 termination: str | None = None, init_range: float = 0.05, device: str | torch.device = "cpu",
                 render_mode: str | None = None) -> None:
        task = CartPoleTask(force_limit=force_limit, termination=termination, init_range=init_range, device=device)
        super().__init__(task, num_envs, max_episode_steps, render_mode)


class WalkerVectorEnv(TaskVectorEnv):
    """``num_envs`` simplest walkers under a hip torque per step (as :class:`~plants.envs.WalkerEnv`);
    a fall terminates. ``max_episode_steps`` defaults to 2000 (20 s at ``dt = 0.01``). A gain per
    stride ends each walker's step at its own heel strike, so :class:`~plants.envs.WalkerStrideEnv`
    is vectorised with ``gymnasium.vector.SyncVectorEnv``.

    Args: ``gamma, dt, max_torque, effort_weight, spread, device`` as for
    :class:`~plants.envs.walker_task.WalkerTorqueTask`; ``render_mode``: None or ``"rgb_array"``.
    """

    metadata = {**TaskVectorEnv.metadata, "render_fps": 100}

    def __init__(self, num_envs: int, *, max_episode_steps: int = 2000, gamma: float = 0.009,
                 dt: float = 0.01, max_torque: float = 100.0, effort_weight: float = 1e-3, spread: float = 0.01,
                 device: str | torch.device = "cpu", render_mode: str | None = None) -> None:
        task = WalkerTorqueTask(gamma=gamma, dt=dt, max_torque=max_torque, effort_weight=effort_weight,
                                spread=spread, device=device)
        super().__init__(task, num_envs, max_episode_steps, render_mode)
