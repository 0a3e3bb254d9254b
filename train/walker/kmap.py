"""The optimal-gain map of thesis section 4.3 (issue 6, groundwork): the smallest swing-leg gain
``k_phi`` with which the walker, started from a Poincare point, walks for ``t_walk`` seconds.

This part finds the map by bisection, all nodes in one batched simulation per bisection step;
the HAEA search, the controllers and the figures of chapter 4 come next.
"""

from __future__ import annotations

import torch

from plants import SimplestWalker, SwingLegPD

GAMMA = 0.004
NODES, STEP = 17, 0.025  # theta0 in [0, 0.4], theta_dot0 in [-0.4, 0]


def grid(dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """The 17 x 17 Poincare points ``(theta0, theta_dot0)``, row-major over theta0, ``(289, 2)``."""
    steps = torch.arange(NODES, dtype=dtype) * STEP
    return torch.cartesian_prod(steps, -steps)


def walks(v: torch.Tensor, gains: torch.Tensor, *, t_walk: float, dt: float, gamma: float = GAMMA) -> torch.Tensor:
    """Whether each walker, started at ``v[i]`` with gain ``gains[i]``, is still walking at ``t_walk``."""
    walker = SimplestWalker(gamma=gamma, hip=SwingLegPD(gains))
    with torch.no_grad():
        record = walker.rollout(v, t_end=t_walk, dt=dt)
    return ~record.fallen


def bisect_gains(v: torch.Tensor, *, k_max: float = 400.0, iterations: int = 12, t_walk: float = 30.0,
                 dt: float = 0.02, gamma: float = GAMMA) -> tuple[torch.Tensor, torch.Tensor]:
    """Smallest walking gain per node by bisection on ``[0, k_max]``, every node in one batch.

    Assumes that walking is monotone in the gain at each node (a larger gain widens the basin).
    Returns ``(gains, walkable)``: NaN gains where even ``k_max`` falls.
    """
    n = v.shape[0]
    lo = torch.zeros(n, dtype=v.dtype)
    hi = torch.full((n,), k_max, dtype=v.dtype)
    walkable = walks(v, hi, t_walk=t_walk, dt=dt, gamma=gamma)
    passive = walks(v, lo, t_walk=t_walk, dt=dt, gamma=gamma)
    hi = torch.where(passive, lo, hi)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        ok = walks(v, mid, t_walk=t_walk, dt=dt, gamma=gamma)
        active = walkable & ~passive
        hi = torch.where(active & ok, mid, hi)
        lo = torch.where(active & ~ok, mid, lo)
    gains = torch.where(walkable | passive, hi, torch.full_like(hi, float("nan")))
    return gains, walkable | passive


def monotonicity(kmap: torch.Tensor) -> dict:
    """Where the map fails to rise with theta0 and as theta_dot0 falls (the thesis's assumption).

    ``kmap`` is ``(17, 17)`` indexed ``[theta0, theta_dot0]`` (theta_dot0 falling along axis 1).
    """
    finite = torch.isfinite(kmap)
    along_theta = (kmap[1:] < kmap[:-1]) & finite[1:] & finite[:-1]
    along_dot = (kmap[:, 1:] < kmap[:, :-1]) & finite[:, 1:] & finite[:, :-1]
    return {"violations_theta0": int(along_theta.sum()), "violations_theta_dot0": int(along_dot.sum()),
            "monotone": bool(not along_theta.any() and not along_dot.any())}
