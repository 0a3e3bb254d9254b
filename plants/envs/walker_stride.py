"""The simplest walker as a Gymnasium environment, a swing-leg gain per stride.

Each step is one stride, heel strike to heel strike, under Wisse's swing-leg PD with the
chosen gain ``k_phi`` held (:class:`~plants.SwingLegPD`, ``phi_ref = -0.3``). The observation
is the Poincare point ``(theta+, theta_dot+)`` after the strike; the reward is 1 per stride
completed (0 for the stride that falls), so a return counts the strides walked. The episode
terminates at a fall: ``|theta| > fall_angle`` (pi/2), a state that is not finite, or no heel
strike within ``max_step_time`` (10 s) of the last.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from torchfield.validation import check_action, check_number, check_options, check_positive, check_seed

from ..hip import ConstantGain, SwingLegPD
from .rendering import RENDER_MODES, check_render_mode, frame
from .walker import start_point
from .walker_task import WalkerTorqueTask


class WalkerStrideEnv(gym.Env):
    """The simplest walker on slope ``gamma``, one stride a step (see the module docstring).

    Args:
        gamma: the slope (rad), in (-0.1, 0.1); the thesis's 0.009 by default.
        dt: the integration step (s).
        max_gain: the gain Box is ``[0, max_gain]``; from the thesis's start a stride needs
            ``k_phi`` of about 100.
        phi_ref: the swing-leg PD's reference angle.
        spread: a reset without options draws the start Poincare point from
            ``v0 + U(-spread, spread)``, ``v0 = (0.02, -0.39)`` (the thesis's start).
        render_mode: None or ``"rgb_array"``; the walker is drawn at the heel strike that
            starts the stride (``phi = 2 theta``).

    ``reset(options={"v": (theta+, theta_dot+)})`` starts from that Poincare point.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 1}  # a frame a stride, about one a second

    def __init__(self, *, gamma: float = 0.009, dt: float = 0.01, max_gain: float = 300.0, phi_ref: float = -0.3,
                 spread: float = 0.01, render_mode: str | None = None) -> None:
        self.render_mode = check_render_mode(render_mode)
        self.task = WalkerTorqueTask(gamma=gamma, dt=dt, spread=spread)
        self.dt, self.spread, self.walker = self.task.dt, self.task.spread, self.task.walker
        self.max_gain = float(check_positive(max_gain, "max_gain"))
        self.phi_ref = float(check_number(phi_ref, "phi_ref"))
        self.walker.hip = SwingLegPD(ConstantGain(0.0), phi_ref=self.phi_ref)  # its gain is each step's action
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Box(0.0, self.max_gain, shape=(1,), dtype=np.float32)
        self._point: torch.Tensor | None = None  # the Poincare point (1, 2)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=check_seed(seed))
        self._point = start_point(self, check_options(options, ("v",)))
        return self._observation(), {}

    def step(self, action):
        if self._point is None:
            raise RuntimeError("call `reset()` before `step()`")
        gain = float(check_action(action, self.action_space.low, self.action_space.high)[0])
        self.walker.hip.law.k.fill_(gain)
        with torch.no_grad():
            v_next, step_time, fallen = self.walker.stride(self._point, dt=self.dt)
        fell = bool(fallen[0]) or not bool(torch.isfinite(v_next).all())
        if not fell:
            self._point = v_next
        info = {} if fell else {"step_time": float(step_time[0])}  # the stride's duration (s), if it ended
        return self._observation(), 0.0 if fell else 1.0, fell, False, info

    def render(self) -> np.ndarray | None:
        """The walker at the stride's first heel strike as a ``(400, 600, 3)`` uint8 image
        (``render_mode="rgb_array"``), else None."""
        return frame(self.render_mode, self._point is not None,
                     lambda: self.task.draw(np.array([self.state[0], 2 * self.state[0]])))

    @property
    def state(self) -> np.ndarray:
        """The Poincare point ``(theta+, theta_dot+)``, float64."""
        return self._point[0].numpy().copy()

    def _observation(self) -> np.ndarray:
        return self._point[0].numpy().astype(np.float32)
