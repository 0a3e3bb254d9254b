r"""Backprop through time: Adam on the negative fitness of a differentiable rollout.

The step is taken in the coordinates of the problem's :class:`~train.problems.params.ParameterSpace`,
the same ones evolution searches: on a ``log`` entry ``x = log |p|``, so that
``dL/dx = p dL/dp`` and a step of ``lr`` changes the parameter by about ``lr`` of itself,
whatever its scale (a time constant of 0.5 s and a kernel width of 0.06 move alike).

Each step is a backtracking line search on one gradient: Adam proposes a point, which is
accepted only if the rollout stays finite there (checked without autograd) and a ``guard``
problem, if given, does not lose fitness; otherwise the step is halved and proposed again from
the same gradient and the same Adam moments, up to ``tries`` times. An accepted first proposal
doubles the step again, up to ``lr``. The guard is a problem whose fitness has no useful
gradient (starts lost, say).
"""

from __future__ import annotations

import copy
import math

import torch

from torchfield.validation import check_positive

from ..problems.problem import Problem, RolloutProblem


class BPTT:
    """Gradient training of the same module and parameter space the evolutionary trainers use.

    Each :meth:`step` runs the rollout with the module's own parameters, backpropagates
    ``loss = -fitness`` through the plant, the fields and (for Heaviside fields) their
    surrogate gradients, clips the gradient norm (in space coordinates) and takes an Adam
    step, backtracking as the module docstring says. Truncated BPTT and gradient checkpointing
    are options of the problem's rollout (``truncate``, ``checkpoint_every``).

    Args:
        problem: a :class:`RolloutProblem` (or a sum of them); only its ``space`` parameters are trained.
        lr: Adam learning rate, positive and finite (on ``log`` entries: a relative step); the
            largest step the line search takes.
        clip: maximum gradient norm, positive and finite (``None``: no clipping; ``0`` is refused,
            not read as "off").
        guard: a problem over the same module and space, checked at every proposal; its fitness
            is added to the reported one, so that ``best`` is the objective evolution would see
            for ``problem`` plus ``guard``.
        tries: proposals per step before it gives up and stays put (with the step halved each time).
    """

    def __init__(self, problem: RolloutProblem, *, lr: float = 1e-2, clip: float | None = 1.0,
                 guard: Problem | None = None, tries: int = 4) -> None:
        check_positive(lr, "lr")
        if clip is not None:
            check_positive(clip, "clip")
        if isinstance(tries, bool) or not isinstance(tries, int) or tries < 1:
            raise ValueError(f"`tries` must be a positive int, got {tries!r}")
        if guard is not None and (guard.controller is not problem.controller or guard.space is not problem.space):
            raise ValueError("`guard` must tune the same controller through the same ParameterSpace as `problem`")
        self.problem, self.guard, self.tries = problem, guard, tries
        self.space = problem.space
        params = dict(problem.controller.named_parameters())
        self.params = [params[n] for n in self.space.names]
        for n, p in zip(self.space.names, self.params):
            if not p.requires_grad:
                raise ValueError(f"parameter {n!r} is frozen (requires_grad=False); unfreeze it or leave it out")
        self.x = self.space.get().to(torch.float64).requires_grad_(True)
        self.optimizer = torch.optim.Adam([self.x], lr=lr)
        self.max_lr = float(lr)
        self.clip = clip
        self.generation = 0
        self.best_fitness = -math.inf
        self.best: torch.Tensor | None = None
        self.rejected = 0
        self._guard_fitness: float | None = None

    @property
    def lr(self) -> float:
        return float(self.optimizer.param_groups[0]["lr"])

    def _set_lr(self, lr: float) -> None:
        self.optimizer.param_groups[0]["lr"] = lr

    def _guard(self, x: torch.Tensor) -> float:
        if self.guard is None:
            return 0.0
        return float(self.guard.evaluate(x[None]).fitness[0])

    def _gradient(self) -> torch.Tensor:
        """``dL/dx`` from the parameters' gradients (chain rule through ``sign exp`` on log entries)."""
        flat = torch.cat([p.grad.reshape(-1) if p.grad is not None else torch.zeros(p.numel(), dtype=p.dtype)
                          for p in self.params]).to(torch.float64)
        values = self.space.to_values(self.x.detach())
        return torch.where(self.space.log_mask.to(flat.device), flat * values, flat)

    def _propose(self, grad: torch.Tensor) -> torch.Tensor:
        self.x.grad = grad
        self.optimizer.step()
        self.x.grad = None
        return self.space.clip(self.x.detach())

    def _consider(self, x: torch.Tensor) -> tuple[bool, float, float]:
        """``(accepted, fitness, guard fitness)`` of a proposal, without autograd."""
        try:
            self.space.set(x)
        except ValueError:  # beyond the parameters' range
            return False, -math.inf, -math.inf
        with torch.no_grad():
            fitness = float(self.problem.evaluate(x[None]).fitness[0])
        if not math.isfinite(fitness):
            return False, fitness, -math.inf
        guarded = self._guard(x)
        return guarded >= self._guard_fitness, fitness, guarded

    def step(self) -> dict:
        here = self.x.detach().clone()
        self.space.set(here)
        if self._guard_fitness is None:
            self._guard_fitness = self._guard(here)
        for p in self.params:
            p.grad = None
        loss = self.problem.loss()
        fitness = -float(loss.detach())
        self.generation += 1
        info = {"diverged": 0, "grad_norm": float("nan")}
        if not math.isfinite(fitness):  # only where the trainer starts from a diverging point
            info["diverged"] = 1
            return {"best": self.best_fitness, "mean": fitness, **info, "lr": self.lr, "rejected": self.rejected}
        total = fitness + self._guard_fitness
        if total > self.best_fitness:
            self.best_fitness, self.best = total, here.clone()
        if not loss.requires_grad:
            raise ValueError("method 'bptt' needs a fitness differentiable in the tuned parameters, and this "
                             "rollout's has no gradient (a hard threshold, sign or argmax between them and the "
                             "fitness?); give the firing a surrogate gradient or tune by evolution")
        loss.backward()
        grad = self._gradient()
        norm = float(grad.norm())
        info["grad_norm"] = norm
        if self.clip is not None and norm > self.clip:
            grad = grad * (self.clip / norm)
        saved = copy.deepcopy(self.optimizer.state_dict())
        for attempt in range(self.tries):
            proposal = self._propose(grad)
            accepted, new_fitness, guarded = self._consider(proposal)
            if accepted:
                with torch.no_grad():
                    self.x.copy_(proposal)
                self._guard_fitness = guarded
                if new_fitness + guarded > self.best_fitness:
                    self.best_fitness, self.best = new_fitness + guarded, proposal.clone()
                if attempt == 0:
                    self._set_lr(min(2 * self.lr, self.max_lr))
                break
            self.rejected += 1
            lr = self.lr * 0.5
            self.optimizer.load_state_dict(saved)
            self._set_lr(lr)
            saved = copy.deepcopy(self.optimizer.state_dict())
            with torch.no_grad():
                self.x.copy_(here)
        self.space.set(self.x.detach())
        return {"best": self.best_fitness, "mean": total, **info, "lr": self.lr, "rejected": self.rejected}

    def state_dict(self) -> dict:
        return {"x": self.x.detach().clone(), "optimizer": self.optimizer.state_dict(), "generation": self.generation,
                "best_fitness": self.best_fitness, "best": self.best, "rejected": self.rejected,
                "guard_fitness": self._guard_fitness}

    def load_state_dict(self, state: dict) -> None:
        with torch.no_grad():
            self.x.copy_(state["x"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generation, self.best_fitness, self.best = state["generation"], state["best_fitness"], state["best"]
        self.rejected, self._guard_fitness = state["rejected"], state["guard_fitness"]
        self.space.set(self.x.detach())
