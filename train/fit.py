"""One call to tune a controller in its closed loop, by gradient or by evolution.

:func:`fit` is the whole training path in one function: it builds the
:class:`~train.problems.problem.RolloutProblem` of a rollout from the starts, makes the trainer
for ``method`` (:func:`~train.runs.methods.make_trainer`) and runs it
(:func:`~train.runs.runner.run`, with its checkpoints, resume and logs where ``out`` is given).
The best parameters found are written into the rollout's controller. The same call tunes a
sampled controller on the cart-pole (``ClosedLoop(controller, CartPole(), ...)``) and a gain law
in the walker's hip (``Walk(SimplestWalker(hip=SwingLegPD(law)), ...)``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from torchfield.validation import SEED_MAX, check_positive

from .problems.params import ParameterSpace
from .problems.problem import RolloutProblem
from .problems.rollout import Rollout
from .runs.identity import identity
from .runs.methods import make_trainer
from .runs.runner import run


@dataclass
class FitResult:
    """What :func:`fit` found.

    ``fitness``: the best fitness (higher is better), that of ``vector``, the tuned parameters
    as one flat vector (already written into the controller; ``None`` if nothing was
    evaluated); ``generations``: generations (or gradient steps) run; ``interrupted``: cut short
    by Ctrl-C; ``log``: one record per generation (``best``, ``mean``, ``seconds``, ...).
    """

    fitness: float
    vector: torch.Tensor | None
    generations: int
    interrupted: bool
    log: list[dict] = field(default_factory=list)


def fit(rollout: Rollout, starts: torch.Tensor, *, fitness: Callable[..., torch.Tensor], method: str = "cmaes",
        generations: int = 50, tuned: Sequence[str] | None = None, population: int = 16, sigma: float = 0.3,
        lr: float = 1e-2, seed: int = 0, out: str | Path | None = None, resume: bool = False,
        progress: bool = False) -> FitResult:
    """Tune the parameters ``tuned`` of ``rollout.controller`` so that its rollouts from
    ``starts`` maximise the mean of ``fitness``.

    Args:
        rollout: the closed loop holding the controller (a :class:`~train.problems.rollout.Rollout`):
            ``ClosedLoop(controller, CartPole(), t_end=, dt=)`` for a sampled controller
            (``compiled=True`` runs populations in compiled chunks), ``Walk(walker, t_end=, dt=)``
            for the gain law in a walker's hip.
        starts: ``(K, rollout.start_width)`` initial states (the walker: ``(K, 2)`` Poincare points).
        fitness: per rollout, higher is better, from the rollout's outputs and ``dt``:
            ``fitness(states (T+1, K, S), actions (T, K), dt)`` for a closed loop,
            ``fitness(record, dt)`` for a walk. For ``"bptt"`` it must be differentiable.
        method: ``"bptt"`` (Adam on the gradient through the rollouts), ``"cmaes"``, ``"haea"``
            or ``"ea"``.
        generations: generations, or gradient steps for ``"bptt"``.
        tuned: parameter names as in ``rollout.controller.named_parameters()`` (default: all
            that require grad).
        population: evolution's population size.
        sigma: evolution's initial spread.
        lr: the gradient step's learning rate.
        seed: seeds the trainer.
        out: a run folder for the log, checkpoints and learning curve (see
            :func:`train.runs.runner.run`).
        resume: continue the run in ``out``. The run's config records the fitness, starts, plant and
            controller by name and digest (:func:`train.runs.identity.identity`; the controller by its
            structure, since the checkpoint holds its values), with the settings above and the
            rollout's grid; a resume where any of them differs is refused, naming them.
        progress: show a progress bar.

    Returns:
        A :class:`FitResult`; the controller holds the best parameters found.
    """
    _check(rollout, tuned, lr, resume, progress, seed)
    controller = rollout.controller
    space = ParameterSpace(controller, list(tuned) if tuned is not None else None)
    problem = RolloutProblem(rollout, starts, fitness, space=space)
    trainer = make_trainer(problem, method, seed=seed, population=population, sigma=sigma, lr=lr)
    config = {"method": method, "population": population, "sigma": sigma, "lr": lr, "seed": seed,
              "t_end": getattr(rollout, "t_end", rollout.steps * rollout.dt), "dt": rollout.dt,
              "tuned": list(space.names), "fitness": identity(fitness), "starts": identity(starts),
              "plant": identity(getattr(rollout, "plant", None)),
              "controller": identity(controller, values=False)}  # its values: the checkpoint's
    result = run(trainer, generations=generations, out=out, config=config, resume=resume, progress=progress)
    vector = result["best_vector"]
    if vector is not None:
        space.set(vector)
    best = result["best"]
    return FitResult(fitness=float("nan") if best is None else float(best), vector=vector,
                     generations=result["generation"], interrupted=result["interrupted"], log=result["log"])


def _check(rollout: object, tuned: object, lr: object, resume: object, progress: object, seed: object) -> None:
    """Refuse :func:`fit`'s bad arguments before anything is built, naming them."""
    if isinstance(tuned, str) or (tuned is not None and not all(isinstance(n, str) for n in tuned)):
        raise TypeError(f"`tuned` must be a list of parameter names (['gains'], not 'gains'), got {tuned!r}")
    check_positive(lr, "lr")
    for name, flag in (("resume", resume), ("progress", progress)):
        if not isinstance(flag, bool):
            raise TypeError(f"`{name}` must be True or False, got {flag!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
        raise ValueError(f"`seed` must be a whole number in [0, {SEED_MAX}], got {seed!r}")
    if not isinstance(rollout, nn.Module) or not isinstance(rollout, Rollout):
        raise TypeError("`rollout` must be a rollout module holding the controller, such as "
                        f"ClosedLoop(controller, CartPole(), t_end=2.0, dt=0.025), got {type(rollout).__name__}")
