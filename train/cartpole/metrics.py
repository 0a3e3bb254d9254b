"""Metrics of one cart-pole run (issue 5's `evaluate` keys)."""

from __future__ import annotations

import math

import torch

from plants.cartpole import wrap_angle

from ..fitness import stability_f1

SETTLED = 0.05  # rad


def settle_time(theta: torch.Tensor, dt: float, tol: float = SETTLED) -> float | None:
    """First time from which ``|theta|`` (wrapped to (-pi, pi]) stays below ``tol`` to the end;
    ``None`` if it is not below ``tol`` at the end. ``theta``: ``(T + 1,)`` including t = 0."""
    inside = wrap_angle(theta).abs() < tol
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
        "settle_time": settle_time(theta, dt),
        "final_abs_theta": float(wrap_angle(theta[-1]).abs()),
        "max_abs_x": float(states[:, 0].abs().max()),
        "integral_force2": float((forces**2).sum() * dt),
    }


def is_finite_metrics(metrics: dict) -> bool:
    return all(v is None or (isinstance(v, float) and math.isfinite(v)) for v in metrics.values())
