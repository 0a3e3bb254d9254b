"""Closed-loop rollouts of a controller on a plant, as a module (so functional_call can swap parameters)."""

from __future__ import annotations

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint

from plants.plant import Plant
from torchfield.lattice import holding


class ClosedLoop(nn.Module):
    """``controller`` (a :class:`torchfield.LayeredController` or anything with
    ``initial_state(n)`` and ``act(state, observation)``) driving ``plant`` for ``steps`` steps.

    Each step: the controller sees the plant state and returns a force; the plant integrates
    one step of ``dt`` holding it. Parameters live in ``controller`` and ``plant``, so
    ``torch.func.functional_call(loop, params, (x0,))`` evaluates any parameter set.

    Args:
        truncate: for BPTT, detach the controller and plant states every ``truncate`` steps
            (truncated backprop through time); ``None`` keeps the whole graph.
        checkpoint_every: recompute the graph of each chunk of this many steps in the
            backward pass instead of storing it (gradient checkpointing); ``None`` stores it.

    Returns from ``forward(x0)``: ``(states (steps + 1, N, S), actions (steps, N))``.
    """

    def __init__(self, controller: nn.Module, plant: Plant, *, dt: float, steps: int,
                 truncate: int | None = None, checkpoint_every: int | None = None) -> None:
        super().__init__()
        for name, value in (("steps", steps), ("truncate", truncate), ("checkpoint_every", checkpoint_every)):
            if value is not None and (not isinstance(value, int) or value < 1):
                raise ValueError(f"`{name}` must be a positive int, got {value!r}")
        self.controller, self.plant = controller, plant
        self.dt, self.steps = float(dt), steps
        self.truncate, self.checkpoint_every = truncate, checkpoint_every

    def _chunk(self, x: torch.Tensor, c, n: int):
        xs, actions = [], []
        for _ in range(n):
            out = self.controller.act(c, x)
            x = self.plant.step(x, out.action, dt=self.dt)
            c = out.state
            xs.append(x)
            actions.append(out.action.reshape(x.shape[0]))
        return x, c, torch.stack(xs), torch.stack(actions)

    def forward(self, x0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.checkpoint_every and torch.is_grad_enabled():
            # recomputed chunks must rebuild exactly what the forward built: no held kernels
            return self._run(x0)
        with holding(self.controller):  # build each kernel once per rollout, not once per step
            return self._run(x0)

    def _run(self, x0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x, c = x0, self.controller.initial_state(x0.shape[0])
        chunk = self.checkpoint_every or self.truncate or self.steps
        xs, actions = [x0[None]], []
        done = 0
        while done < self.steps:
            n = min(chunk, self.steps - done)
            if self.truncate:  # chunks never straddle a truncation point
                n = min(n, self.truncate - done % self.truncate)
            if self.checkpoint_every and torch.is_grad_enabled():
                x, c, xc, ac = checkpoint(self._chunk, x, c, n, use_reentrant=False)
            else:
                x, c, xc, ac = self._chunk(x, c, n)
            xs.append(xc)
            actions.append(ac)
            done += n
            if self.truncate and done % self.truncate == 0:
                x = x.detach()
                c = None if c is None else c.detach()
        return torch.cat(xs), torch.cat(actions)
