r"""The simplest walker as a Gymnasium environment, acting per control step or per stride.

``action="torque"``: each step holds the hip torque ``T`` for ``dt`` (0.01 by default) on
:class:`~plants.SimplestWalker`, heel strikes located inside the step. The observation is the
state ``(theta, phi, theta_dot, phi_dot)`` and the reward is survival time minus effort,

.. math:: r_t = (1 - w\,T_t^2)\,\Delta t,

so a return is the time walked less ``w`` times ``\int T^2 dt`` (the thesis's effort).

``action="gain"``: each step is one stride, heel strike to heel strike, under Wisse's swing-leg
PD with the chosen gain ``k_phi`` held (:class:`~plants.SwingLegPD`, ``phi_ref = -0.3``). The
observation is the Poincare point ``(theta+, theta_dot+)`` after the strike; the reward is 1
per stride completed (0 for the stride that falls), so a return counts the strides walked.

Either way the episode terminates at a fall: ``|theta| > fall_angle`` (pi/2), a state that is
not finite, or no heel strike within ``max_step_time`` (10 s) of the last.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from ..hip import SwingLegPD
from .checks import check_action, check_choice, check_number, check_options, check_seed, check_start
from .rendering import RENDER_MODES, check_render_mode, no_render_mode
from .walker_task import V0, WalkerTorqueTask


class WalkerEnv(gym.Env):
    """The simplest walker on slope ``gamma`` (see the module docstring for both modes).

    Args:
        action: ``"torque"`` (the hip torque per control step) or ``"gain"`` (``k_phi`` per stride).
        gamma: the slope (rad), in (-0.1, 0.1); the thesis's 0.009 by default.
        dt: control period in torque mode, and the integration step in both (s).
        max_torque: the torque Box is ``[-max_torque, max_torque]`` (torque mode); Wisse's
            state feedback (``k_phi = 100``) peaks near 60 just after a heel strike.
        max_gain: the gain Box is ``[0, max_gain]`` (gain mode); from the thesis's start a
            stride needs ``k_phi`` of about 100.
        phi_ref: the swing-leg PD's reference angle (gain mode).
        effort_weight: ``w`` of the torque-mode reward (1e-3: 10 s of the state-feedback
            walker, effort about 2000, returns about 8).
        spread: a reset without options draws the start Poincare point from
            ``v0 + U(-spread, spread)``, ``v0 = (0.02, -0.39)`` (the thesis's start).
        render_mode: None or ``"rgb_array"``.

    ``render_mode="rgb_array"``: :meth:`render` draws the walker, its stance foot fixed in the
    picture (:func:`~plants.envs.rendering.draw_walker`), as a ``(400, 600, 3)`` uint8 image.

    ``reset(options={"v": (theta+, theta_dot+)})`` starts from that Poincare point (just after a
    heel strike, on the strike surface); ``options={"state": (theta, phi, theta_dot, phi_dot)}``
    (torque mode) from any state.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 100}

    def __init__(self, *, action: str = "torque", gamma: float = 0.009, dt: float = 0.01, max_torque: float = 100.0,
                 max_gain: float = 300.0, phi_ref: float = -0.3, effort_weight: float = 1e-3, spread: float = 0.01,
                 render_mode: str | None = None) -> None:
        self.mode = check_choice(action, "action", ("torque", "gain"))
        self.render_mode = check_render_mode(render_mode)
        self.task = WalkerTorqueTask(gamma=gamma, dt=dt, max_torque=max_torque, effort_weight=effort_weight,
                                     spread=spread)
        self.dt, self.spread, self.walker = self.task.dt, self.task.spread, self.task.walker
        # a frame per control step, or per stride (about one a second) in gain mode
        self.metadata = {**type(self).metadata, "render_fps": 1 if self.mode == "gain" else max(1, round(1 / self.dt))}
        self.max_gain = check_number(max_gain, "max_gain", positive=True)
        self.phi_ref = check_number(phi_ref, "phi_ref")
        if self.mode == "torque":
            self.observation_space, self.action_space = self.task.spaces()
        else:
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
            self.action_space = gym.spaces.Box(0.0, self.max_gain, shape=(1,), dtype=np.float32)
        # torque mode: the task state (1, 5), the walker's and the strike clock; gain mode: the Poincare point (1, 2)
        self._state: torch.Tensor | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=check_seed(seed))
        options = check_options(options, ("v", "state") if self.mode == "torque" else ("v",))
        if "v" in options and "state" in options:
            raise ValueError("`options` may give `v` or `state`, not both")
        if "state" in options:
            self._state = self.task.given(check_start(options["state"], "state", 4)[None])
        else:
            v = check_start(options["v"], "v", 2) if "v" in options else (
                np.asarray(V0) + self.np_random.uniform(-self.spread, self.spread, size=2))
            v = torch.as_tensor(v, dtype=torch.float64)[None]
            self._state = self.task.from_poincare(v) if self.mode == "torque" else v
        return self._observation(), {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call `reset()` before `step()`")
        a = check_action(action, self.action_space.low, self.action_space.high)
        if self.mode == "torque":
            return self._torque_step(float(a[0]))
        return self._gain_step(float(a[0]))

    def _torque_step(self, torque: float):
        self._state, reward, fallen = self.task.step(self._state, torch.tensor([torque], dtype=torch.float64))
        return self._observation(), float(reward[0]), bool(fallen[0]), False, {"heel_strike": bool(self.task.struck[0])}

    def _gain_step(self, gain: float):
        self.walker.hip = SwingLegPD(gain, phi_ref=self.phi_ref)
        with torch.no_grad():
            v_next, step_time, fallen = self.walker.stride(self._state, dt=self.dt)
        fell = bool(fallen[0]) or not bool(torch.isfinite(v_next).all())
        if not fell:
            self._state = v_next
        info = {} if fell else {"step_time": float(step_time[0])}  # the stride's duration (s), if it ended
        return self._observation(), 0.0 if fell else 1.0, fell, False, info

    def render(self) -> np.ndarray | None:
        """The walker as a ``(400, 600, 3)`` uint8 image (``render_mode="rgb_array"``), else None. In
        gain mode it is drawn at the heel strike that starts the stride (``phi = 2 theta``)."""
        if self.render_mode is None:
            no_render_mode()
            return None
        if self._state is None:
            raise RuntimeError("call `reset()` before `render()`")
        state = self.state
        if self.mode == "gain":
            state = np.array([state[0], 2 * state[0]])
        return self.task.draw(state)

    @property
    def state(self) -> np.ndarray:
        """The walker's state (torque mode) or Poincare point (gain mode), float64."""
        return self._state[0, :4].numpy().copy()

    def _observation(self) -> np.ndarray:
        return self._state[0, :4].numpy().astype(np.float32)
