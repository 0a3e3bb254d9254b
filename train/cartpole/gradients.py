r"""Why backprop through the cart-pole loop is hard: gradient norms against horizon, per layer.

:func:`horizon_norms` backpropagates ``-F1`` from the 21-start grid through rollouts of
growing length and records the norm of the gradient reaching each tuned kernel. It also
checks that the loop passes gradient at all: ``d force / d state`` through the coder, the
fields and the readout. It is zero with a one-hot coder, whose code does not move with the
state until it jumps a cell, and zero with any coder beyond the code's range (``|theta + 0.5
theta_dot| > 0.25``), where the code saturates: every start of the grid lies there.

A controller that balances the pole makes the closed loop contracting near upright, but a
start that swings (or never comes up) follows a chaotic path, and the gradient through it
grows like the loop's largest Lyapunov exponent: that is the explosion truncation cuts.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import torch

import torchfield as tf

from .controllers import CELLS, CODE_RANGE, K_OMEGA, trainable
from .problem import cartpole_problem, start_states


def soft_coder(width: float | None = None) -> tf.VectorCoder:
    """The chapter's code ``theta + k_omega theta_dot`` as a Gaussian bump (one cell wide by default),
    which moves smoothly with the state and so passes gradient to it."""
    return tf.VectorCoder(CELLS, -CODE_RANGE, CODE_RANGE, weights=[0.0, 1.0, 0.0, K_OMEGA], mode="soft",
                          width=width)


def controller(coder: str = "hard", seed: int = 0, firing: float | None = None) -> tf.LayeredController:
    """The ``bptt`` architecture (centroid readout) with a ``"hard"`` (one-hot) or ``"soft"`` coder,
    and the Heaviside field (``firing=None``, surrogate gradient) or a sigmoid of steepness ``firing``."""
    ctl = trainable(seed=seed)
    if coder == "soft":
        ctl.coder = soft_coder()
    elif coder != "hard":
        raise ValueError(f"`coder` must be 'hard' or 'soft', got {coder!r}")
    if firing is not None:
        ctl.representation.activation = tf.Sigmoid(firing)
    return ctl


def loop_sensitivity(ctl: tf.LayeredController, states: torch.Tensor) -> torch.Tensor:
    """``|d force / d state|`` per start ``(K,)`` at the first control step: zero where the loop
    passes no gradient from the plant's state to its action."""
    s = states.clone().requires_grad_(True)
    force = ctl.act(ctl.initial_state(s.shape[0]), s).action
    (grad,) = torch.autograd.grad(force.sum(), s, allow_unused=True)
    return torch.zeros(s.shape[0]) if grad is None else grad.norm(dim=1).detach()


def along_gradient(problem, ascent: torch.Tensor, fitness: float, steps: Sequence[float]) -> list[dict]:
    """F1 one step ``s`` along the unit ascent direction, against what the gradient predicts.

    With ``g = dF1/dx`` and ``d = g / |g|``, the first-order change is ``s |g|``; the measured one
    is ``F1(x + s d) - F1(x)``. They agree for small ``s`` where F1 is smooth on that scale; where
    the rollout is chaotic the gradient is exact but describes only a tiny neighbourhood, and the
    prediction overshoots the measurement by orders of magnitude.

    Returns ``[{"step", "predicted", "measured"}]`` (the ``x`` of ``problem.space``; ``ascent`` in it).
    """
    if not steps:
        return []
    x = problem.space.get().to(torch.float64)
    norm = float(ascent.norm())
    if not (norm > 0 and math.isfinite(norm)):
        return [{"step": s, "predicted": norm * s, "measured": math.nan} for s in steps]
    direction = ascent.to(torch.float64) / norm
    grid = torch.tensor(list(steps), dtype=torch.float64)
    with torch.no_grad():
        moved = problem.evaluate(x[None] + grid[:, None] * direction[None]).fitness
    return [{"step": s, "predicted": norm * s, "measured": float(f) - fitness} for s, f in zip(steps, moved)]


def horizon_norms(t_ends: list[float], coders: tuple[str, ...] = ("hard", "soft"), truncate: int | None = None,
                  seed: int = 0, steps: Sequence[float] = (1e-4, 1e-2, 1e-1), firing: float | None = None) -> dict:
    """Gradient norm of ``-F1`` per tuned kernel for each coder and rollout length (no truncation by
    default), and the change of F1 along the gradient against its prediction (:func:`along_gradient`).

    ``firing``: ``None`` keeps the Heaviside field, whose F1 is a staircase in the kernels (a small
    step moves no cell across threshold, so the measured change is zero where the surrogate
    predicts one); a number swaps in a sigmoid of that steepness, whose gradient is exact.
    """
    rows = []
    starts = start_states("grid")
    for coder in coders:
        ctl = controller(coder, seed, firing)
        sensitivity = loop_sensitivity(ctl, starts)
        upright = torch.zeros(21, 4)
        upright[:, 1] = torch.linspace(-0.2, 0.2, 21)
        near = loop_sensitivity(ctl, upright)
        for t_end in t_ends:
            problem = cartpole_problem(ctl, starts, t_end=t_end, truncate=truncate)
            for p in ctl.parameters():
                p.grad = None
            begin = time.perf_counter()
            loss = problem.loss()
            loss.backward()
            params = dict(ctl.named_parameters())
            norms = {name: float(params[name].grad.norm()) for name in problem.space.names}
            seconds = time.perf_counter() - begin
            f1 = -float(loss.detach())
            ascent = -torch.cat([params[name].grad.reshape(-1) for name in problem.space.names])
            rows.append({"coder": coder, "t_end": t_end, "f1": f1, "norms": norms,
                         "along_gradient": along_gradient(problem, ascent, f1, steps),
                         "seconds": seconds,
                         "starts_passing_no_gradient": int((sensitivity == 0).sum()),
                         "upright_states_passing_no_gradient": int((near == 0).sum())})
    return {"starts": int(starts.shape[0]), "truncate": truncate, "firing": "heaviside" if firing is None else firing,
            "rows": rows}
