r"""Backprop through time: Adam on the negative fitness of a differentiable rollout.

The step is taken in the coordinates of the problem's :class:`~train.params.ParameterSpace`,
the same ones evolution searches: on a ``log`` entry ``x = log |p|``, so that
``dL/dx = p dL/dp`` and a step of ``lr`` changes the parameter by about ``lr`` of itself,
whatever its scale (a time constant of 0.5 s and a kernel width of 0.06 move alike).

A step that makes the rollout diverge, or that a ``guard`` problem rejects, is undone: the
coordinates and Adam's moments go back to where they were before it, and the learning rate
is halved. The guard is a problem whose fitness has no useful gradient (starts lost, say),
evaluated without autograd after every step; it rejects a step that lowers its fitness.
"""

from __future__ import annotations

import copy
import math

import torch

from torchfield.validation import check_positive

from .problem import Problem, RolloutProblem


class BPTT:
    """Gradient training of the same module and parameter space the evolutionary trainers use.

    Each :meth:`step` runs the rollout with the module's own parameters, backpropagates
    ``loss = -fitness`` through the plant, the fields and (for Heaviside fields) their
    surrogate gradients, clips the gradient norm (in space coordinates) and takes an Adam
    step. Truncated BPTT and gradient checkpointing are options of the problem's rollout
    (``truncate``, ``checkpoint_every``).

    Args:
        problem: a :class:`RolloutProblem` (or a sum of them); only its ``space`` parameters are trained.
        lr: Adam learning rate, positive and finite (on ``log`` entries: a relative step).
        clip: maximum gradient norm, positive and finite (``None``: no clipping; ``0`` is refused,
            not read as "off").
        guard: a problem over the same module and space, checked after each step (see the module
            docstring); its fitness is added to the reported one, so that ``best`` is the same
            objective evolution would see for ``problem`` plus ``guard``.
    """

    def __init__(self, problem: RolloutProblem, *, lr: float = 1e-2, clip: float | None = 1.0,
                 guard: Problem | None = None) -> None:
        check_positive(lr, "lr")
        if clip is not None:
            check_positive(clip, "clip")
        if guard is not None and (guard.controller is not problem.controller or guard.space is not problem.space):
            raise ValueError("`guard` must tune the same controller through the same ParameterSpace as `problem`")
        self.problem, self.guard = problem, guard
        self.space = problem.space
        params = dict(problem.controller.named_parameters())
        self.params = [params[n] for n in self.space.names]
        for n, p in zip(self.space.names, self.params):
            if not p.requires_grad:
                raise ValueError(f"parameter {n!r} is frozen (requires_grad=False); unfreeze it or leave it out")
        self.x = self.space.get().to(torch.float64).requires_grad_(True)
        self.optimizer = torch.optim.Adam([self.x], lr=lr)
        self.clip = clip
        self.generation = 0
        self.best_fitness = -math.inf
        self.best: torch.Tensor | None = None
        self.rejected = 0
        self._guard_fitness: float | None = None
        self._before: dict | None = None  # coordinates and Adam state before the last step

    @property
    def lr(self) -> float:
        return float(self.optimizer.param_groups[0]["lr"])

    def _guard(self) -> float:
        if self.guard is None:
            return 0.0
        return float(self.guard.evaluate(self.x.detach()[None]).fitness[0])

    def _undo(self) -> None:
        """Back to the coordinates and Adam state before the last step, at half the learning rate."""
        x, state = self._before["x"], self._before["optimizer"]
        self.optimizer.load_state_dict(state)
        self.optimizer.param_groups[0]["lr"] = self.lr * 0.5
        with torch.no_grad():
            self.x.copy_(x)
        self.space.set(self.x.detach())
        self._guard_fitness = self._before["guard"]
        self._before = None
        self.rejected += 1

    def _gradient(self) -> torch.Tensor:
        """``dL/dx`` from the parameters' gradients (chain rule through ``sign exp`` on log entries)."""
        flat = torch.cat([p.grad.reshape(-1) if p.grad is not None else torch.zeros(p.numel(), dtype=p.dtype)
                          for p in self.params]).to(torch.float64)
        values = self.space.to_values(self.x.detach())
        mask = torch.zeros_like(flat, dtype=torch.bool)
        for name in self.space.log:
            mask[self.space.slice(name)] = True
        return torch.where(mask, flat * values, flat)

    def step(self) -> dict:
        self.space.set(self.x.detach())
        if self._guard_fitness is None:
            self._guard_fitness = self._guard()
        for p in self.params:
            p.grad = None
        loss = self.problem.loss()
        fitness = -float(loss.detach())
        self.generation += 1
        if not math.isfinite(fitness):
            if self._before is not None:  # the last step led here: take it back
                self._undo()
            return {"best": self.best_fitness, "mean": fitness, "diverged": 1, "grad_norm": float("nan"),
                    "lr": self.lr, "rejected": self.rejected}
        total = fitness + self._guard_fitness
        if total > self.best_fitness:
            self.best_fitness, self.best = total, self.x.detach().clone()
        loss.backward()
        grad = self._gradient()
        norm = float(grad.norm())
        if self.clip is not None and norm > self.clip:
            grad = grad * (self.clip / norm)
        self._before = {"x": self.x.detach().clone(), "optimizer": copy.deepcopy(self.optimizer.state_dict()),
                        "guard": self._guard_fitness}
        self.x.grad = grad
        self.optimizer.step()
        self.x.grad = None
        self.x.data = self.space.clip(self.x.data)
        try:
            self.space.set(self.x.detach())
        except ValueError:  # the step left the parameters' range
            self._undo()
            return {"best": self.best_fitness, "mean": total, "diverged": 0, "grad_norm": norm, "lr": self.lr,
                    "rejected": self.rejected}
        if self.guard is not None:
            guarded = self._guard()
            if guarded < self._guard_fitness:
                self._undo()
            else:
                self._guard_fitness = guarded
        return {"best": self.best_fitness, "mean": total, "diverged": 0, "grad_norm": norm, "lr": self.lr,
                "rejected": self.rejected}

    def state_dict(self) -> dict:
        return {"x": self.x.detach().clone(), "optimizer": self.optimizer.state_dict(), "generation": self.generation,
                "best_fitness": self.best_fitness, "best": self.best, "rejected": self.rejected,
                "guard_fitness": self._guard_fitness, "before": self._before}

    def load_state_dict(self, state: dict) -> None:
        with torch.no_grad():
            self.x.copy_(state["x"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generation, self.best_fitness, self.best = state["generation"], state["best_fitness"], state["best"]
        self.rejected, self._guard_fitness, self._before = state["rejected"], state["guard_fitness"], state["before"]
        self.space.set(self.x.detach())
