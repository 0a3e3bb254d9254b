"""Fixed points of the stride map and their Floquet multipliers."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .walker import SimplestWalker


@dataclass
class FixedPoint:
    v: torch.Tensor  # (B, 2) fixed points (theta*, theta_dot*)
    step_time: torch.Tensor  # (B,) stride period at v
    jacobian: torch.Tensor  # (B, 2, 2) d stride / d v at v
    multipliers: torch.Tensor  # (B, 2) complex eigenvalues of the Jacobian
    residual: torch.Tensor  # (B,) |stride(v) - v|
    converged: torch.Tensor  # (B,) bool


def stride_jacobian(walker: SimplestWalker, v: torch.Tensor, *, dt: float):
    """``(v_next, step_time, fallen, J)`` with ``J[b] = d v_next[b] / d v[b]`` by autograd."""
    v = v.detach().requires_grad_(True)
    with torch.enable_grad():
        v_next, step_time, fallen = walker.stride(v, dt=dt)
        rows = [torch.autograd.grad(v_next[:, i].sum(), v, retain_graph=i == 0)[0] for i in range(2)]
    return v_next.detach(), step_time.detach(), fallen, torch.stack(rows, dim=1)


def fixed_point(
    walker: SimplestWalker,
    guess: torch.Tensor,
    *,
    dt: float = 0.01,
    tol: float = 1e-11,
    max_iter: int = 20,
) -> FixedPoint:
    """Newton's method on ``F(v) = stride(v) - v`` with autograd Jacobians, per sample.

    Args:
        walker: any walker, passive or controlled.
        guess: starting points ``(B, 2)``.
        dt: RK4 step of the stride map (the fixed point is that of the discrete map).
        tol: stop when ``|F(v)|`` is below this for every sample.

    Returns:
        a :class:`FixedPoint` with the multipliers (eigenvalues of ``d stride / d v``): the
        gait is stable when both lie inside the unit circle.
    """
    v = guess.detach().clone()
    eye = torch.eye(2, dtype=v.dtype, device=v.device)
    for _ in range(max_iter):
        v_next, step_time, fallen, jac = stride_jacobian(walker, v, dt=dt)
        residual = v_next - v
        if bool((residual.norm(dim=1)[~fallen] < tol).all()):
            break
        delta = torch.linalg.solve(jac - eye, -residual.nan_to_num()[:, :, None])[:, :, 0]
        v = torch.where(fallen[:, None], v, v + delta)
    v_next, step_time, fallen, jac = stride_jacobian(walker, v, dt=dt)
    res = (v_next - v).norm(dim=1)
    return FixedPoint(v=v, step_time=step_time, jacobian=jac, multipliers=torch.linalg.eigvals(jac),
                      residual=res, converged=(res < max(tol, 1e-9)) & ~fallen)
