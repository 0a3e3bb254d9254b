"""The chapter-3 cart-pole controllers, built from torchfield modules (thesis sections 3.3, 3.4).

All share the thesis's layout: 21 cells coding ``theta + k_omega * omega`` (``k_omega = 0.5``)
over ``[-CODE_RANGE, CODE_RANGE]``, and an actuator wizard hat (``k=1, delta=2, H0=0``) whose
peak position is decoded to a force in ``[-force_limit, force_limit]``.

Values the thesis leaves unstated, chosen by a sweep so its hand-tuned behaviour appears
(``handtuned`` settles from pi/6 in about 1.6 s) and documented here:

* ``CODE_RANGE = 0.25`` rad: the coded value saturates at the field's ends beyond it, so the
  decoded force is a saturating proportional-derivative law of gain 40 N/rad;
* ``REST = -0.7``: the uniform resting potential of the processing field.

The thesis's controllers read the pole angle as it is, so after a turn round the pole codes
``2 pi`` off upright and saturates the field; ``periodic=True`` codes it wrapped into
``[-pi, pi]`` (:data:`PERIODS`), as an angle sensor reads it, and :class:`AngleWrapped` gives any
controller that sensor.
"""

from __future__ import annotations

import math

import torch
from torch import nn

import torchfield as tf
from plants.cartpole import DT
from torchfield.coding import wrap
from torchfield.controller import ControllerStep

from .goal import GoalSeeking, with_angle

CELLS = 21
K_OMEGA = 0.5
CODE_RANGE = 0.25
REST = -0.7
TAU = 0.1
PERIODS = (None, 2 * math.pi, None, None)  # of (x, theta, x_dot, theta_dot): the angle turns round


def _coder(cells: int = CELLS, periodic: bool = False, learn_weights: bool = False) -> tf.VectorCoder:
    # observation (x, theta, x_dot, theta_dot): the code is theta + k_omega * theta_dot
    return tf.VectorCoder(cells, -CODE_RANGE, CODE_RANGE, weights=[0.0, 1.0, 0.0, K_OMEGA],
                          learn_weights=learn_weights, periods=PERIODS if periodic else None)


class AngleWrapped(nn.Module):
    """``controller`` reading the pole angle wrapped into ``[-pi, pi]``: the others as they are.

    Shape: observation ``(B, 4)`` ``(x, theta, x_dot, theta_dot)``.
    """

    def __init__(self, controller: nn.Module) -> None:
        super().__init__()
        self.controller = controller

    def initial_state(self, batch_size: int) -> torch.Tensor | None:
        return self.controller.initial_state(batch_size)

    def act(self, state: torch.Tensor | None, observation: torch.Tensor) -> ControllerStep:
        return self.controller.act(state, with_angle(observation, wrap(observation[:, 1], 2 * math.pi)))


def _actuator(cells: int = CELLS) -> tf.Connection:
    return tf.Connection(cells, tf.WizardHat(1.0, 2.0, 0.0, radius=cells - 1))


def direct(force_limit: float = 10.0) -> tf.LayeredController:
    """The input-field architecture: the force is decoded from the (filtered) input field."""
    return tf.LayeredController.direct(_coder(), tf.ArgmaxDecoder(CELLS, -force_limit, force_limit),
                                       action_connection=_actuator())


def handtuned(force_limit: float = 10.0, rest: float = REST) -> tf.LayeredController:
    """The processing-field architecture with the thesis's hand-set kernels (section 3.3).

    Input kernel wizard hat ``k=2, delta=2, H0=0.1``; processing kernel ``k=0.3, delta=2, H0=0.1``;
    field time constant 0.1 s; Heaviside firing; uniform resting potential ``rest``.
    """
    field = tf.NeuralField(CELLS, tf.WizardHat(0.3, 2.0, 0.1, radius=CELLS - 1), tau=TAU, rest=rest)
    inp = tf.Connection(CELLS, tf.WizardHat(2.0, 2.0, 0.1, radius=CELLS - 1))
    return tf.LayeredController(_coder(), field, tf.ArgmaxDecoder(CELLS, -force_limit, force_limit),
                                input_connection=inp, action_connection=_actuator(), dt=DT)


def evolvable(force_limit: float = 10.0, seed: int = 0, periodic: bool = False) -> tf.LayeredController:
    """The ``evolved`` architecture before evolution: free ArrayKernel input and recurrence
    kernels (eq. 3-6), initialised from the hand-tuned wizard hats plus small noise.
    ``periodic``: code the pole angle wrapped (the ``robust`` controller)."""
    g = torch.Generator().manual_seed(seed)
    d = torch.arange(CELLS, dtype=torch.get_default_dtype())

    def free(k: float) -> tf.ArrayKernel:
        values = k * torch.exp(-(d**2) / 4.0) - 0.1
        return tf.ArrayKernel(values + 0.01 * torch.randn(CELLS, generator=g))

    field = tf.NeuralField(CELLS, free(0.3), tau=TAU, rest=REST)
    return tf.LayeredController(_coder(periodic=periodic), field, tf.ArgmaxDecoder(CELLS, -force_limit, force_limit),
                                input_connection=tf.Connection(CELLS, free(2.0)), action_connection=_actuator(),
                                dt=DT)


def robust(force_limit: float = 10.0, seed: int = 0) -> tf.LayeredController:
    """The ``evolvable`` architecture reading the pole angle wrapped into ``[-pi, pi]``: the
    ``robust`` controller, evolved over a wide set of starts on randomised plants."""
    return evolvable(force_limit, seed, periodic=True)


def trainable(force_limit: float = 10.0, seed: int = 0) -> tf.LayeredController:
    """The ``bptt`` architecture: ``evolvable`` with a centroid readout of the actuator layer.

    Backprop needs a readout with a gradient: the argmax position has none, the activity-weighted
    centroid does. The Heaviside field trains through its surrogate gradient.
    """
    ctl = evolvable(force_limit, seed)
    ctl.decoder = tf.CentroidDecoder(CELLS, -force_limit, force_limit)
    return ctl


TRACKING_GAINS = ("kp", "kd", "lean")


def tracking(force_limit: float = 10.0, seed: int = 0) -> GoalSeeking:
    """The ``robust`` field steered back to ``x = 0`` two ways, both learned with its kernels:

    * its code carries the cart too, ``w_theta theta + w_omega omega + w_x x + w_v x_dot``
      (the four weights start at ``0, 1, 0, k_omega``);
    * a planning layer shifts the pole angle it codes by ``clip(-kp x - kd x_dot, +-lean)``
      (the gains start at ``0.02, 0.02, 0.05``).

    The code's cart terms act at once but, unbounded, can saturate the code when the cart is
    far or fast, and then the force drives it further out; the planner's shift is at most
    ``lean``, so the pole's own error decides the force whenever it exceeds ``lean``.
    """
    field = robust(force_limit, seed)
    field.coder = _coder(periodic=True, learn_weights=True)
    return GoalSeeking(field, 0.0, kp=0.02, kd=0.02, lean=0.05, learn_gains=True)


CONTROLLERS = {"direct": direct, "handtuned": handtuned, "evolvable": evolvable}
