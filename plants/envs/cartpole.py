r"""The thesis's cart-pole as a Gymnasium environment, over a batched task the vector env shares.

Each step holds the force ``F`` for ``dt = 0.025`` s (the thesis's control period) and
integrates :class:`~plants.CartPole` (point-mass pole, RK4). The reward is

.. math::
    r_t = \mathbb{1}\left[\,|\mathrm{wrap}(\theta_{t+1})| \le 12^\circ\right]

one per step that ends with the pole within 12 degrees of upright, so a return counts the steps
spent balanced (from a hanging start it rewards the swing-up and the balance after it).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import torch

from torchfield.validation import check_action, check_number, check_options, check_positive, check_seed, check_start

from ..cartpole import DT, TRACK, CartPole, wrap_angle
from .rendering import RENDER_MODES, check_render_mode, draw_cartpole, frame

TERMINATIONS = (None, "track", "balance")
ANGLE_LIMIT = 12 * math.pi / 180  # rad, Gymnasium's balance limit and the reward's band


class CartPoleTask:
    """The batched cart-pole task: start states, one step, reward and termination on ``(B, 4)`` tensors.

    Args:
        force_limit: ``|F| <= force_limit`` (N); the action space's bounds.
        termination: ``None`` (the thesis: the episode only ends by truncation), ``"track"``
            (ends when ``|x| > 2.4`` m, Gymnasium's track) or ``"balance"`` (also when
            ``|theta| > 12`` degrees, Gymnasium's balance task).
        init_range: a reset without options draws each state component from ``U(-r, r)``
            (Gymnasium's 0.05 by default).
        dtype: of the simulated state (float64 by default).
        device: of the simulated state (the CPU by default).
    """

    def __init__(self, *, force_limit: float = 10.0, termination: str | None = None, init_range: float = 0.05,
                 dtype: torch.dtype = torch.float64, device: str | torch.device = "cpu") -> None:
        self.force_limit = float(check_positive(force_limit, "force_limit"))
        if termination not in TERMINATIONS:
            raise ValueError(f"`termination` must be one of {TERMINATIONS}, got {termination!r}")
        self.termination = termination
        self.init_range = float(check_number(init_range, "init_range", minimum=0.0, maximum=math.pi))
        if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
            raise TypeError(f"`dtype` must be a floating torch dtype such as torch.float64, got {dtype!r}")
        self.plant = CartPole(force_limit=self.force_limit).to(device=device, dtype=dtype)
        self.dtype, self.device = dtype, torch.device(device)

    def start(self, rng: np.random.Generator, batch: int) -> torch.Tensor:
        """``(batch, 4)`` start states drawn from ``U(-init_range, init_range)`` with ``rng``."""
        draw = rng.uniform(-self.init_range, self.init_range, size=(batch, 4))
        return torch.as_tensor(draw, dtype=self.dtype, device=self.device)

    def given(self, states: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Task states from cart-pole states ``(B, 4)`` (the same)."""
        return torch.as_tensor(states, dtype=self.dtype, device=self.device)

    def observe(self, state: torch.Tensor) -> torch.Tensor:
        """What an agent sees of the state: all of it."""
        return state

    def step(self, state: torch.Tensor, force: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(next_state (B, 4), reward (B,), terminated (B,) bool)`` under forces ``(B,)``. No graph is
        kept: an env hands out numbers (differentiate through :class:`~plants.CartPole` itself)."""
        with torch.no_grad():
            nxt = self.plant.step(state, force, dt=DT)
        return nxt, self.reward(nxt), self.terminated(nxt)

    def reward(self, state: torch.Tensor) -> torch.Tensor:
        """1 where the pole is within 12 degrees of upright, else 0; ``(B,)``."""
        return (wrap_angle(state[:, 1]).abs() <= ANGLE_LIMIT).to(state.dtype)

    def terminated(self, state: torch.Tensor) -> torch.Tensor:
        """``(B,)`` bool by the chosen ``termination`` (always where the state is not finite)."""
        done = ~torch.isfinite(state).all(dim=1)
        if self.termination is not None:
            done = done | (state[:, 0].abs() > TRACK)
        if self.termination == "balance":
            done = done | (wrap_angle(state[:, 1]).abs() > ANGLE_LIMIT)
        return done

    def draw(self, state: np.ndarray) -> np.ndarray:
        """A ``(400, 600, 3)`` uint8 picture of one state ``(4,)`` (:func:`~plants.envs.rendering.draw_cartpole`)."""
        plant = self.plant
        length = float(plant.l) * (2.0 if plant.pole == "rod" else 1.0)
        return draw_cartpole(float(state[0]), float(state[1]), pole_length=length, track_limit=TRACK)

    def spaces(self) -> tuple[gym.spaces.Box, gym.spaces.Box]:
        """``(observation_space, action_space)`` of one cart-pole."""
        obs = gym.spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32)
        act = gym.spaces.Box(-self.force_limit, self.force_limit, shape=(1,), dtype=np.float32)
        return obs, act


class CartPoleEnv(gym.Env):
    """One thesis cart-pole (see the module docstring for the dynamics and the reward).

    Observation ``(x, theta, x_dot, theta_dot)`` float32, ``theta`` from upright, unwrapped.
    Action: the force, a ``(1,)`` float32 Box in ``[-force_limit, force_limit]``; an action of
    another shape or outside the box raises ``ValueError``. Truncation comes from the
    registered ``TimeLimit`` (``max_episode_steps``, 400 steps = 10 s for ``torchfield/CartPole-v0``).

    ``reset(seed=..., options=...)``: ``options={"state": (x, theta, x_dot, theta_dot)}`` starts
    there, ``options={"theta": a}`` starts at rest at angle ``a`` (the thesis's pi/6, pi/3, pi);
    otherwise the start is drawn with the env's generator (see :class:`CartPoleTask`).

    ``render_mode="rgb_array"``: :meth:`render` draws the cart-pole as a ``(400, 600, 3)`` uint8
    image; ``gymnasium.make(id, render_mode="human")`` shows those frames in a window (with pygame).

    Args: those of :class:`CartPoleTask`, and ``render_mode``: None or ``"rgb_array"``.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": int(1 / DT)}

    def __init__(self, *, force_limit: float = 10.0, termination: str | None = None, init_range: float = 0.05,
                 render_mode: str | None = None) -> None:
        self.render_mode = check_render_mode(render_mode)
        self.task = CartPoleTask(force_limit=force_limit, termination=termination, init_range=init_range)
        self.observation_space, self.action_space = self.task.spaces()
        self._state: torch.Tensor | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=check_seed(seed))
        options = check_options(options, ("state", "theta"))
        if "state" in options and "theta" in options:
            raise ValueError("`options` may give `state` or `theta`, not both")
        if "state" in options:
            start = torch.as_tensor(check_start(options["state"], "state", 4), dtype=self.task.dtype)[None]
        elif "theta" in options:
            start = self.task.plant.initial_state(1, theta=float(check_number(options["theta"], "theta")))
        else:
            start = self.task.start(self.np_random, 1)
        self._state = start
        return self._observation(), {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call `reset()` before `step()`")
        a = check_action(action, self.action_space.low, self.action_space.high)
        force = torch.as_tensor(a, dtype=self.task.dtype)
        self._state, reward, terminated = self.task.step(self._state, force)
        return self._observation(), float(reward[0]), bool(terminated[0]), False, {}

    def render(self) -> np.ndarray | None:
        """The current state as a ``(400, 600, 3)`` uint8 image (``render_mode="rgb_array"``), else None."""
        return frame(self.render_mode, self._state is not None, lambda: self.task.draw(self.state))

    @property
    def state(self) -> np.ndarray:
        """The simulated state ``(4,)`` in float64 (the observation is its float32 copy)."""
        return self._state[0].cpu().numpy().copy()

    def _observation(self) -> np.ndarray:
        return self._state[0].cpu().numpy().astype(np.float32)
