"""Any torchfield controller (or torch module) acting in a Gymnasium environment with a Box observation.

``action = clip(controller(features(observation)), low, high)``: the observation becomes a
``(B, n)`` tensor in the controller's dtype, ``features`` (if given) maps it to what the
controller reads, the controller acts, and the action is clipped to the action space and
returned as float32 numpy of the space's shape.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch
from torch import nn


class ControllerPolicy:
    """A Gymnasium policy from a controller with ``initial_state(B)`` and ``act(state, obs)``
    (such as :class:`~torchfield.LayeredController`), or from a stateless ``nn.Module`` ``obs -> action``.

    A stateful controller keeps its state between calls; :meth:`reset` starts it again (call it
    with each ``env.reset``).

    Args:
        controller: the controller or module.
        observation_space: the env's (single or batched) ``Box`` observation space.
        action_space: the env's (single or batched) ``Box`` action space.
        features: optional ``(B, n) -> (B, m)`` map from the observation to the controller's
            input (for example an angle from its cosine and sine).

    Shapes: ``policy(obs)`` takes one observation of the single space's shape, or a batch
    ``(B, *shape)`` after ``reset(B)``; it returns an action of the matching shape.

    Example::

        >>> policy = ControllerPolicy(controller, env.observation_space, env.action_space)
        >>> obs, _ = env.reset(seed=0); policy.reset()
        >>> obs, reward, terminated, truncated, _ = env.step(policy(obs))
    """

    def __init__(self, controller: nn.Module, observation_space: gym.spaces.Box, action_space: gym.spaces.Box, *,
                 features: Callable[[torch.Tensor], torch.Tensor] | None = None) -> None:
        if not isinstance(controller, nn.Module):
            raise TypeError(f"`controller` must be a torch module, got {type(controller).__name__}")
        for name, space in (("observation_space", observation_space), ("action_space", action_space)):
            if not isinstance(space, gym.spaces.Box):
                raise TypeError(f"`{name}` must be a gymnasium Box, got {type(space).__name__}; "
                                "wrap a Discrete env's actions in a Box first")
        if features is not None and not callable(features):
            raise TypeError(f"`features` must be a callable of the observation tensor, got {features!r}")
        self.controller, self.features = controller, features
        self.observation_space, self.action_space = observation_space, action_space
        self.stateful = hasattr(controller, "act") and hasattr(controller, "initial_state")
        ref = next(iter(controller.parameters()), None)
        self.dtype = ref.dtype if ref is not None else torch.get_default_dtype()
        self.device = ref.device if ref is not None else torch.device("cpu")
        self._low = torch.as_tensor(action_space.low, dtype=self.dtype, device=self.device)
        self._high = torch.as_tensor(action_space.high, dtype=self.dtype, device=self.device)
        self._state = None
        self._batch: int | None = None

    def reset(self, batch_size: int = 1) -> None:
        """Start the controller's state for ``batch_size`` observations at a time."""
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"`batch_size` must be a whole number >= 1, got {batch_size!r}")
        self._batch = batch_size
        self._state = self.controller.initial_state(batch_size) if self.stateful else None

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        if self._batch is None:
            self.reset(1)
        obs = torch.as_tensor(np.asarray(observation), dtype=self.dtype, device=self.device)
        single = obs.shape == self.observation_space.shape and self._batch == 1
        x = obs.reshape(1, -1) if single else obs.reshape(obs.shape[0], -1)
        if x.shape[0] != self._batch:
            raise ValueError(f"`observation` holds {x.shape[0]} observation(s) but the policy was reset for "
                             f"{self._batch}; call `policy.reset({x.shape[0]})`")
        with torch.no_grad():
            x = x if self.features is None else self.features(x)
            if self.stateful:
                step = self.controller.act(self._state, x)
                self._state, action = step.state, step.action
            else:
                action = self.controller(x)
        low, high = self._low, self._high
        action = action.reshape(x.shape[0], -1) if low.ndim == 1 else action.reshape(low.shape)
        if low.ndim == 1 and action.shape[1] != low.numel():
            raise ValueError(f"the controller gave {action.shape[1]} action value(s) per observation; "
                             f"the action space needs {low.numel()}")
        action = torch.minimum(torch.maximum(action, low), high)
        out = action.cpu().numpy().astype(np.float32)
        return out.reshape(self.action_space.shape) if single else out
