"""Backprop through time: Adam on the negative fitness of a differentiable rollout."""

from __future__ import annotations

import math

import torch

from torchfield.validation import check_positive

from .problem import RolloutProblem


class BPTT:
    """Gradient training of the same module and parameter space the evolutionary trainers use.

    Each :meth:`step` runs the rollout with the module's own parameters, backpropagates
    ``loss = -mean fitness`` through the plant, the fields and (for Heaviside fields) their
    surrogate gradients, clips the gradient norm and takes an Adam step. Truncated BPTT and
    gradient checkpointing are options of the problem's rollout (``truncate``,
    ``checkpoint_every``).

    Args:
        problem: a :class:`RolloutProblem`; only its ``space`` parameters are trained.
        lr: Adam learning rate, positive and finite.
        clip: maximum gradient norm, positive and finite (``None``: no clipping; ``0`` is refused,
            not read as "off").
    """

    def __init__(self, problem: RolloutProblem, *, lr: float = 1e-2, clip: float | None = 1.0) -> None:
        check_positive(lr, "lr")
        if clip is not None:
            check_positive(clip, "clip")
        self.problem = problem
        params = dict(problem.controller.named_parameters())
        self.params = [params[n] for n in problem.space.names]
        for n, p in zip(problem.space.names, self.params):
            if not p.requires_grad:
                raise ValueError(f"parameter {n!r} is frozen (requires_grad=False); unfreeze it or leave it out")
        self.optimizer = torch.optim.Adam(self.params, lr=lr)
        self.clip = clip
        self.generation = 0
        self.best_fitness = -math.inf
        self.best: torch.Tensor | None = None

    def step(self) -> dict:
        self.optimizer.zero_grad(set_to_none=True)
        loss = self.problem.loss()
        fitness = -float(loss.detach())
        if not math.isfinite(fitness):
            self.generation += 1
            return {"best": self.best_fitness, "mean": fitness, "diverged": 1, "grad_norm": float("nan")}
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(self.params, self.clip if self.clip is not None else float("inf"))
        if fitness > self.best_fitness:
            self.best_fitness, self.best = fitness, self.problem.space.get()
        self.optimizer.step()
        self.generation += 1
        return {"best": self.best_fitness, "mean": fitness, "diverged": 0, "grad_norm": float(norm)}

    def state_dict(self) -> dict:
        return {"optimizer": self.optimizer.state_dict(), "generation": self.generation,
                "best_fitness": self.best_fitness, "best": self.best}

    def load_state_dict(self, state: dict) -> None:
        self.optimizer.load_state_dict(state["optimizer"])
        self.generation, self.best_fitness, self.best = state["generation"], state["best_fitness"], state["best"]
