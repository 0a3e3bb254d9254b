r"""The simplest walker as a Gymnasium environment, a hip torque per control step.

Each step holds the hip torque ``T`` for ``dt`` (0.01 by default) on
:class:`~plants.SimplestWalker`, heel strikes located inside the step. The observation is the
state ``(theta, phi, theta_dot, phi_dot)`` and the reward is survival time minus effort,

.. math:: r_t = (1 - w\,T_t^2)\,\Delta t,

so a return is the time walked less ``w`` times ``\int T^2 dt`` (the thesis's effort). The
episode terminates at a fall: ``|theta| > fall_angle`` (pi/2), a state that is not finite, or
no heel strike within ``max_step_time`` (10 s) of the last. A gain per stride is the other
env, :class:`~plants.envs.walker_stride.WalkerStrideEnv`.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from torchfield.validation import check_action, check_options, check_seed, check_start

from .rendering import RENDER_MODES, check_render_mode, frame
from .walker_task import V0, WalkerTorqueTask


class WalkerEnv(gym.Env):
    """The simplest walker on slope ``gamma`` under a hip torque per step (see the module docstring).

    Args:
        gamma: the slope (rad), in (-0.1, 0.1); the thesis's 0.009 by default.
        dt: the control period and integration step (s).
        max_torque: the torque Box is ``[-max_torque, max_torque]``; Wisse's state feedback
            (``k_phi = 100``) peaks near 60 just after a heel strike.
        effort_weight: ``w`` of the reward (1e-3: 10 s of the state-feedback walker, effort
            about 2000, returns about 8).
        spread: a reset without options draws the start Poincare point from
            ``v0 + U(-spread, spread)``, ``v0 = (0.02, -0.39)`` (the thesis's start).
        render_mode: None or ``"rgb_array"``.

    ``render_mode="rgb_array"``: :meth:`render` draws the walker, its stance foot fixed in the
    picture (:func:`~plants.envs.rendering.draw_walker`), as a ``(400, 600, 3)`` uint8 image.

    ``reset(options={"v": (theta+, theta_dot+)})`` starts from that Poincare point (just after a
    heel strike, on the strike surface); ``options={"state": (theta, phi, theta_dot, phi_dot)}``
    from any state.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 100}

    def __init__(self, *, gamma: float = 0.009, dt: float = 0.01, max_torque: float = 100.0,
                 effort_weight: float = 1e-3, spread: float = 0.01, render_mode: str | None = None) -> None:
        self.render_mode = check_render_mode(render_mode)
        self.task = WalkerTorqueTask(gamma=gamma, dt=dt, max_torque=max_torque, effort_weight=effort_weight,
                                     spread=spread)
        self.dt, self.spread, self.walker = self.task.dt, self.task.spread, self.task.walker
        self.metadata = {**type(self).metadata, "render_fps": max(1, round(1 / self.dt))}  # a frame a step
        self.observation_space, self.action_space = self.task.spaces()
        self._state: torch.Tensor | None = None  # the task state (1, 5): the walker's and the strike clock

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=check_seed(seed))
        options = check_options(options, ("v", "state"))
        if "v" in options and "state" in options:
            raise ValueError("`options` may give `v` or `state`, not both")
        if "state" in options:
            self._state = self.task.given(check_start(options["state"], "state", 4)[None])
        else:
            self._state = self.task.from_poincare(start_point(self, options))
        return self._observation(), {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call `reset()` before `step()`")
        torque = float(check_action(action, self.action_space.low, self.action_space.high)[0])
        self._state, reward, fallen = self.task.step(self._state, torch.tensor([torque], dtype=torch.float64))
        return self._observation(), float(reward[0]), bool(fallen[0]), False, {"heel_strike": bool(self.task.struck[0])}

    def render(self) -> np.ndarray | None:
        """The walker as a ``(400, 600, 3)`` uint8 image (``render_mode="rgb_array"``), else None."""
        return frame(self.render_mode, self._state is not None, lambda: self.task.draw(self.state))

    @property
    def state(self) -> np.ndarray:
        """The walker's state ``(theta, phi, theta_dot, phi_dot)``, float64."""
        return self._state[0, :4].numpy().copy()

    def _observation(self) -> np.ndarray:
        return self._state[0, :4].numpy().astype(np.float32)


def start_point(env: gym.Env, options: dict) -> torch.Tensor:
    """The Poincare point ``(1, 2)`` a walker env starts from: ``options["v"]``, or ``v0`` plus
    ``U(-spread, spread)`` drawn from the env's generator."""
    v = check_start(options["v"], "v", 2) if "v" in options else (
        np.asarray(V0) + env.np_random.uniform(-env.spread, env.spread, size=2))
    return torch.as_tensor(v, dtype=torch.float64)[None]
