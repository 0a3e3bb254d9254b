"""Metrics of one cart-pole run: the keys that ``python -m train.cartpole evaluate`` reports."""

from __future__ import annotations

import torch

from plants.cartpole import wrap_angle

from ..problems.fitness import stability_f1

SETTLED = 0.05  # rad


def upright(theta: torch.Tensor, tol: float = SETTLED) -> torch.Tensor:
    """Whether ``|theta|``, wrapped to (-pi, pi], is below ``tol``, elementwise."""
    return wrap_angle(theta).abs() < tol


def settle_time(inside: torch.Tensor, dt: float) -> float | None:
    """First time from which ``inside`` holds at every later sample; ``None`` if it fails at the end.

    Args:
        inside: ``(T + 1,)`` bool, sample ``k`` at ``t = k dt`` (from t = 0), e.g. :func:`upright`
            for the settle time, or that and the cart near its goal for the arrival time.
        dt: time between samples.
    """
    if not bool(inside[-1]):
        return None
    outside = (~inside).nonzero().flatten()
    return 0.0 if outside.numel() == 0 else float(outside[-1] + 1) * dt


def run_metrics(states: torch.Tensor, forces: torch.Tensor, dt: float) -> dict:
    """``f1``, ``settle_time``, ``final_abs_theta``, ``max_abs_x``, ``integral_force2`` of one run.

    Args:
        states: ``(T + 1, 4)`` trajectory from t = 0.
        forces: ``(T,)`` applied forces (after clipping), held over each step.
    """
    theta = states[:, 1]
    return {
        "f1": float(stability_f1(states[:, None, :], dt)[0]),
        "settle_time": settle_time(upright(theta), dt),
        "final_abs_theta": float(wrap_angle(theta[-1]).abs()),
        "max_abs_x": float(states[:, 0].abs().max()),
        "integral_force2": float((forces**2).sum() * dt),
    }

