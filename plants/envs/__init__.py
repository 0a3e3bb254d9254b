"""Gymnasium environments over the plants: importing this package registers their ids.

* ``torchfield/CartPole-v0``: the thesis's cart-pole, a force in [-10, 10] N, 400 steps of 0.025 s;
* ``torchfield/Walker-v0``: the simplest walker, a hip torque per 0.01 s step, 2000 steps
  (:class:`WalkerEnv`);
* ``torchfield/WalkerGain-v0``: the simplest walker, a swing-leg gain per stride, 100 strides
  (:class:`WalkerStrideEnv`).

``gymnasium.make("torchfield/CartPole-v0", termination="track")`` passes options to the env.
``gymnasium.make("plants.envs:torchfield/CartPole-v0")`` imports this package first, for code
that has not. :class:`CartPoleVectorEnv` and :class:`WalkerVectorEnv` step many plants as one tensor operation
(``gymnasium.make_vec(id, num_envs, vectorization_mode="vector_entry_point")``), and
:class:`ControllerPolicy` lets a torchfield controller act in any env with a Box observation.

Every env takes ``render_mode="rgb_array"`` (``render()`` then returns a ``(400, 600, 3)`` uint8
picture drawn by :mod:`plants.envs.rendering`; a vector env returns one per sub-environment), and
``gymnasium.make(id, render_mode="human")`` shows those frames in a window (with pygame installed).
An action of the wrong shape, not finite or outside the action space raises ``ValueError``
naming ``action``.

Gymnasium is an optional dependency (``pip install "torchfield[gym]"``); ``import plants`` does
not need it.
"""

from __future__ import annotations

try:
    import gymnasium
except ImportError as error:  # pragma: no cover - depends on the installation
    raise ImportError('plants.envs needs gymnasium: pip install "torchfield[gym]" '
                      '(or pip install "gymnasium>=1.0")') from error

from .cartpole import CartPoleEnv, CartPoleTask
from .policy import ControllerPolicy
from .vector import CartPoleVectorEnv, TaskVectorEnv, WalkerVectorEnv
from .walker import WalkerEnv
from .walker_stride import WalkerStrideEnv

IDS = {
    "torchfield/CartPole-v0": ("plants.envs.cartpole:CartPoleEnv", 400, {}),
    "torchfield/Walker-v0": ("plants.envs.walker:WalkerEnv", 2000, {}),  # 20 s
    "torchfield/WalkerGain-v0": ("plants.envs.walker_stride:WalkerStrideEnv", 100, {}),
}

VECTOR = {"torchfield/CartPole-v0": "plants.envs.vector:CartPoleVectorEnv",
          "torchfield/Walker-v0": "plants.envs.vector:WalkerVectorEnv"}


def register() -> None:
    """Register the ids above (again, if they are not yet registered)."""
    for env_id, (entry_point, steps, kwargs) in IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point=entry_point, max_episode_steps=steps, kwargs=kwargs,
                               vector_entry_point=VECTOR.get(env_id))


register()

__all__ = ["CartPoleEnv", "CartPoleTask", "CartPoleVectorEnv", "ControllerPolicy", "TaskVectorEnv", "WalkerEnv",
           "WalkerStrideEnv", "WalkerVectorEnv", "IDS", "VECTOR", "register"]
