"""The walker's rollout: a gain law in its hip, acting continuously and re-read at heel strikes."""

from __future__ import annotations

import torch
from torch import nn

from plants import SimplestWalker, WalkRecord
from plants import compiled as compiled_chunks
from plants.population import NotMappable, population_walker
from plants.walker import CHUNKED_MAX_BATCH

from ..problems.rollout import Score, one_by_one, rollout_steps


class Walk(nn.Module):
    """The walker with its hip's gain law for ``t_end`` on a grid of ``dt``: a
    :class:`~train.problems.rollout.Rollout` whose starts are Poincare points ``(K, 2)`` and
    whose one output is the :class:`plants.WalkRecord` of the walks (the fitness reads
    ``fitness(record, dt)``). The law's kernels are built once per walk.

    A population's walks (:meth:`population`) run one individual after another, each
    individual's K walks as one batch, on compiled chunks. Where chunks run eagerly, up to
    ``CHUNKED_MAX_BATCH`` walks in all run as one batch of walkers whose hip law holds the P
    parameter sets (:func:`plants.population_walker`): P = 8 individuals from K = 1 start,
    1.25x faster than one by one; from K = 81, 2x slower, where the reference simulator's
    active-cell sums and live-row stepping win. Where chunks are compiled, one by one is faster
    still (about 20x at K = 1), and a population cannot be compiled (see :mod:`plants.population`).

    Args:
        walker: a :class:`plants.SimplestWalker` with a hip law (``SwingLegPD(law)``).
        t_end: length of each walk, a whole number of steps.
        dt: the grid step.
        controller: the tuned module: the hip's law (default), or the policy module a
            :class:`plants.StrikePolicy` law wraps.
    """

    start_width = 2  # a start is a Poincare point (theta, theta_dot) just after heel strike

    def __init__(self, walker: SimplestWalker, *, t_end: float, dt: float, controller: nn.Module | None = None) -> None:
        super().__init__()
        if not isinstance(walker, SimplestWalker):
            raise TypeError(f"`walker` must be a plants.SimplestWalker, got {type(walker).__name__}")
        law = None if walker.hip is None else walker.hip.law
        if law is None:
            raise ValueError("the walker has no hip law to tune; pass SimplestWalker(hip=SwingLegPD(law))")
        controller = law if controller is None else controller
        if controller is not law and getattr(law, "policy", None) is not controller:
            raise ValueError("on the walker the controller is its hip's gain law: pass "
                             "SimplestWalker(hip=SwingLegPD(controller)) and the same controller")
        self.steps = rollout_steps(t_end, dt)
        self.walker, self.t_end, self.dt = walker, float(t_end), float(dt)
        self._tuned = [controller]  # a list: the law is registered once, under walker.hip.law
        self._mappable = True  # False once the law has refused vmap: populations one by one

    @property
    def controller(self) -> nn.Module:
        """The tuned module (inside ``walker.hip.law``)."""
        return self._tuned[0]

    @property
    def plant(self) -> SimplestWalker:
        return self.walker

    def forward(self, v0: torch.Tensor) -> tuple[WalkRecord]:
        return (self.walker.rollout(v0, self.steps * self.dt, dt=self.dt),)

    def population(self, params: dict[str, torch.Tensor], starts: torch.Tensor, score: Score) -> torch.Tensor:
        """``(P, K)`` scores of the P parameter sets' walks from the K starts (see the class docstring)."""
        count = next(iter(params.values())).shape[0]
        if self._mappable and not compiled_chunks.enabled() and count * starts.shape[0] <= CHUNKED_MAX_BATCH:
            together = self._together(params, starts, score)
            if together is not None:
                return together
        return one_by_one(self, params, starts, score)

    def _together(self, params: dict[str, torch.Tensor], starts: torch.Tensor, score: Score) -> torch.Tensor | None:
        """All P x K walks as one batch of walkers whose law holds the P parameter sets; ``None``
        where the law cannot be mapped (:class:`plants.population.NotMappable`)."""
        law = self.walker.hip.law
        prefix = "" if self.controller is law else "policy."
        try:
            walker = population_walker(self.walker, {prefix + k: v for k, v in params.items()})
        except NotMappable:
            self._mappable = False
            return None
        count, k = next(iter(params.values())).shape[0], starts.shape[0]
        record = walker.rollout(starts.repeat(count, 1), self.steps * self.dt, dt=self.dt)
        return torch.stack([score((record.rows(i * k, (i + 1) * k),), k) for i in range(count)])
