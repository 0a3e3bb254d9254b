"""Fitness functions of the thesis, as plain functions of a rollout record (higher is better)."""

from __future__ import annotations

import math

import torch

from plants.cartpole import wrap_angle

F1_WORST = math.pi**4 + 2  # the largest cost per unit time: the pole hanging down at |x| = 20


def f1_cost(states: torch.Tensor) -> torch.Tensor:
    """F1's integrand ``theta^4 + |x| / 10`` of cart-pole states ``(..., 4)``, ``theta`` wrapped
    into ``(-pi, pi]``; ``(...)``. A step's reward ``1 - f1_cost / F1_WORST`` sums to F1 / 100
    per step of an episode."""
    return wrap_angle(states[..., 1]) ** 4 + states[..., 0].abs() / 10


def stability_f1(states: torch.Tensor, dt: float) -> torch.Tensor:
    r"""Cart-pole stability fitness F1 (thesis eq. 3-7), per sample.

    .. math::
        F_1 = 100 - \frac{100}{(\pi^4 + 2) T} \int_0^T \left(\theta(t)^4 + \frac{|x(t)|}{10}\right) dt

    ``theta`` is wrapped into ``(-pi, pi]``. The thesis writes the integral as a sum over
    time steps divided by the total time; it is read here as the time integral (a sum times
    ``dt``), so F1 is 100 for a pole held upright at the origin and 0 for one hanging down
    at ``|x| = 20`` throughout, whatever the step.

    Args:
        states: ``(T + 1, N, 4)`` rollout states ``(x, theta, x_dot, theta_dot)``; the initial
            state (row 0) is not counted.
        dt: time step of the rollout.

    Returns: ``(N,)``.
    """
    total = (states.shape[0] - 1) * dt
    cost = f1_cost(states[1:]).sum(dim=0) * dt
    return 100 - 100 / (F1_WORST * total) * cost
