"""Fixed points of the stride map and their Floquet multipliers."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchfield.validation import check_dt, check_finite, check_positive, check_tensor

from .walker import SimplestWalker


@dataclass
class FixedPoint:
    v: torch.Tensor  # (B, 2) fixed points (theta*, theta_dot*)
    step_time: torch.Tensor  # (B,) stride period at v
    jacobian: torch.Tensor  # (B, 2, 2) d stride / d v at v
    multipliers: torch.Tensor  # (B, 2) complex eigenvalues of the Jacobian (NaN where the walker falls from v)
    residual: torch.Tensor  # (B,) |stride(v) - v| (NaN where it falls)
    converged: torch.Tensor  # (B,) bool


def stride_jacobian(walker: SimplestWalker, v: torch.Tensor, *, dt: float):
    """``(v_next, step_time, fallen, J)`` with ``J[b] = d v_next[b] / d v[b]`` by autograd; ``J[b]``
    is zero where sample ``b`` fell (its next point does not exist; ``fallen`` says so)."""
    v = v.detach().requires_grad_(True)
    with torch.enable_grad():
        v_next, step_time, fallen = walker.stride(v, dt=dt)
        if not v_next.requires_grad:  # every sample fell: nothing to differentiate
            return v_next.detach(), step_time.detach(), fallen, v.new_zeros(v.shape[0], 2, 2)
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
    if not isinstance(walker, SimplestWalker):
        raise TypeError(f"`walker` must be a SimplestWalker, got {type(walker).__name__}")
    guess = check_tensor(guess, "guess", walker.gamma)
    if guess.ndim != 2 or guess.shape[1] != 2:
        raise ValueError(f"`guess` must have shape (B, 2) for (theta+, theta_dot+), got {tuple(guess.shape)}")
    check_finite(guess, "guess", fix="start Newton from finite (theta+, theta_dot+) points")
    check_dt(dt)
    check_positive(tol, "tol")
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
        raise ValueError(f"`max_iter` must be a whole number >= 1, got {max_iter!r}")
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
    # a sample that falls from where Newton left it has no stride, so no multipliers: NaN, never
    # the zeros of its Jacobian, which would read as a stable gait
    nan = torch.full_like(res, torch.nan)
    jac = torch.where(fallen[:, None, None], nan[:, None, None], jac)
    multipliers = torch.linalg.eigvals(torch.where(fallen[:, None, None], torch.zeros_like(jac), jac))
    multipliers = torch.where(fallen[:, None], torch.full_like(multipliers, complex(torch.nan, torch.nan)), multipliers)
    return FixedPoint(v=v, step_time=torch.where(fallen, nan, step_time), jacobian=jac, multipliers=multipliers,
                      residual=torch.where(fallen, nan, res), converged=(res < max(tol, 1e-9)) & ~fallen)


@dataclass
class FullFixedPoint:
    """A fixed point of the full return map ``(v, z) -> (v', z')`` of a walker whose gain has a state."""

    v: torch.Tensor  # (2,) Poincare point
    z: torch.Tensor  # (S,) gain-schedule state at heel strike
    step_time: float
    jacobian: torch.Tensor  # (2 + S, 2 + S)
    multipliers: torch.Tensor  # (2 + S,) complex, largest modulus first (NaN where the walker falls)
    residual: float  # NaN where it falls
    converged: bool


def return_map_jacobian(walker: SimplestWalker, v: torch.Tensor, z: torch.Tensor, *, dt: float):
    """``(x_next, step_time, fallen, J)`` for one state ``x = (v, z)`` ``(2 + S,)``, ``J = d x_next / d x``.

    One backward pass: the state is copied ``D = 2 + S`` times into a batch, and since samples
    are independent, the gradient of ``sum_b x_next[b, b]`` with respect to copy ``b`` is row ``b``.
    """
    d = v.numel() + z.numel()
    x = torch.cat([v, z]).detach().expand(d, d).clone().requires_grad_(True)
    with torch.enable_grad():
        v_next, z_next, step_time, fallen = walker.return_map(x[:, :2], x[:, 2:], dt=dt)
        out = torch.cat([v_next, z_next], dim=1)
        if not out.requires_grad:  # the walker fell: nothing to differentiate
            return out[0].detach(), float(step_time[0].detach()), True, torch.zeros_like(x)
        (jac,) = torch.autograd.grad(out.diagonal().sum(), x)
    return out[0].detach(), float(step_time[0].detach()), bool(fallen.any()), jac


def full_fixed_point(walker: SimplestWalker, v: torch.Tensor, z: torch.Tensor, *, dt: float = 0.01,
                     tol: float = 1e-10, max_iter: int = 8, accept: float = 1e-7) -> FullFixedPoint:
    """Newton's method on the full return map from ``(v, z)`` (``(2,)`` and ``(S,)``), e.g. the
    state at a heel strike late in a long walk. The multipliers are the eigenvalues of its Jacobian.
    ``converged`` means a residual below ``accept`` (the event times are located to 1e-12, and
    a map of a few hundred dimensions stalls a little above ``tol``)."""
    x = torch.cat([v, z]).detach().clone()
    eye = torch.eye(x.numel(), dtype=x.dtype, device=x.device)
    for _ in range(max_iter):
        x_next, period, fallen, jac = return_map_jacobian(walker, x[:2], x[2:], dt=dt)
        if fallen:
            break
        residual = x_next - x
        if float(residual.norm()) < tol:
            break
        x = x + torch.linalg.solve(jac - eye, -residual)
    x_next, period, fallen, jac = return_map_jacobian(walker, x[:2], x[2:], dt=dt)
    res = float((x_next - x).norm())
    if fallen:  # no return from this state: no multipliers (NaN, never the zeros of its Jacobian)
        jac, res = torch.full_like(jac, torch.nan), torch.nan
        mult = torch.full((jac.shape[0],), complex(torch.nan, torch.nan), dtype=torch.linalg.eigvals(eye).dtype)
    else:
        mult = torch.linalg.eigvals(jac)
        mult = mult[torch.argsort(mult.abs(), descending=True)]
    return FullFixedPoint(v=x[:2], z=x[2:], step_time=period, jacobian=jac, multipliers=mult, residual=res,
                          converged=(res < max(tol, accept)) and not fallen)
