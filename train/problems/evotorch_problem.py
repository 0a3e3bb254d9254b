"""Any torchfield :class:`~train.problems.problem.Problem` as an EvoTorch problem, and the best solution back.

:class:`EvoTorchProblem` hands EvoTorch's search algorithms (SNES, XNES, PGPE, CMA-ES, CEM, the
genetic algorithms) the problem's batched fitness: each generation's ``(P, D)`` population goes
through ``problem.evaluate`` once, and its fitness, which EvoTorch maximises, becomes the
solutions' evaluations. The search starts around the module's current parameters
(:attr:`EvoTorchProblem.center`), and :meth:`EvoTorchProblem.write` puts the best solution found
back into the module through the problem's :class:`~train.problems.params.ParameterSpace`.

A diverged individual (a NaN or infinite rollout, or a non-finite fitness of any kind) is
scored the lowest finite number of the evaluation dtype, ``-finfo(dtype).max``
(:func:`worst_fitness`), below any real fitness, so it ranks last and can be the best only
where the whole search has diverged, which :meth:`EvoTorchProblem.write` refuses. It is never
NaN, which EvoTorch reads as "not evaluated yet", and not ``-inf``, which EvoTorch's record of
the best solution cannot hold (a generation that diverged entirely would leave no best).

EvoTorch is an optional dependency: ``pip install 'torchfield[evotorch]'``.

Example::

    >>> from evotorch.algorithms import SNES
    >>> adapter = EvoTorchProblem(cartpole_problem(evolvable(), start_states("thesis"), t_end=2.0))
    >>> searcher = SNES(adapter, stdev_init=0.3, center_init=adapter.center, popsize=16)
    >>> searcher.run(20)
    >>> adapter.write(searcher)        # the best solution, now the controller's parameters
"""

from __future__ import annotations

import math
import numbers

import torch

from torchfield.validation import SEED_MAX, check_count

try:
    import evotorch
    from evotorch.algorithms.searchalgorithm import SearchAlgorithm
except ImportError as error:  # pragma: no cover - depends on the installation
    raise ImportError("train.problems.evotorch_problem needs EvoTorch: pip install 'torchfield[evotorch]' "
                      "(or pip install 'evotorch>=0.5')") from error

from .problem import Evaluation, Problem


class EvoTorchProblem(evotorch.Problem):
    r"""``problem`` as a single-objective, maximising, vectorised ``evotorch.Problem``.

    A solution is a ``(D,)`` vector in the problem's parameter space (``D = problem.dim``);
    its evaluation is ``problem.evaluate(population).fitness``, with every non-finite value
    and every diverged individual scored :func:`worst_fitness`. New solutions are first drawn from ``center +- radius``
    (EvoTorch's ``initial_bounds``).

    The space's bounds are not passed on as EvoTorch bounds (its Gaussian searchers refuse
    bounded problems): a solution outside them is clipped when it is evaluated and when it
    is written, exactly as the torchfield trainers do.

    Args:
        problem: the torchfield problem (a :class:`~train.problems.problem.RolloutProblem`, a
            :class:`~train.problems.gym_problem.GymProblem`, a :class:`~train.problems.problem.FunctionProblem`, ...).
        center: where the search starts, ``(D,)``; default the module's current parameters
            (``problem.space.get()``), or zeros for a problem without a space.
        radius: half-width of the initial box around ``center``, a positive number.
        dtype: the solutions' dtype; default, and the only one accepted where the problem has
            a space, the dtype of its tuned parameters (float64 for a problem without one).
        seed: seeds the problem's own random generator (EvoTorch's ``seed``).

    Attributes:
        center: ``(D,)`` the start of the search, in ``dtype``.
        last_evaluation: the :class:`~train.problems.problem.Evaluation` of the latest batch: its
            fitness (``-inf`` where diverged) and which individuals diverged.
    """

    def __init__(self, problem: Problem, *, center: torch.Tensor | None = None, radius: float = 1.0,
                 dtype: torch.dtype | None = None, seed: int | None = None) -> None:
        if not isinstance(problem, Problem):
            raise TypeError(f"`problem` must be a torchfield train.problems.problem.Problem (with evaluate and dim), "
                            f"got {type(problem).__name__}")
        dim = check_count(problem.dim, "problem.dim", 1)
        space = problem.space
        reference = _reference_parameter(problem)
        own = reference.dtype if reference is not None else torch.float64
        if dtype is not None:
            if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
                raise TypeError(f"`dtype` must be a floating torch dtype such as {own}, got {dtype!r}")
            if reference is not None and dtype != own:
                raise ValueError(f"`dtype` must be the tuned parameters' dtype {own}, got {dtype}; pass dtype={own} "
                                 f"(or leave it out), or convert the module first (module.to({dtype}))")
        dtype = own if dtype is None else dtype
        device = reference.device if reference is not None else torch.device("cpu")
        radius = _positive(radius, "radius")
        if center is None:
            center = space.get() if space is not None else torch.zeros(dim, dtype=dtype)
        elif not isinstance(center, torch.Tensor):
            raise TypeError(f"`center` must be a ({dim},) tensor, got {type(center).__name__}")
        if center.shape != (dim,):
            raise ValueError(f"`center` must have shape ({dim},) (the problem's dim), got {tuple(center.shape)}")
        if not center.is_floating_point() or not bool(torch.isfinite(center).all()):
            raise ValueError("`center` must hold finite floating-point numbers; start from the module's "
                             "parameters (leave `center` out) or pass a finite vector")
        if isinstance(seed, bool) or not (seed is None or isinstance(seed, numbers.Integral)):
            raise TypeError(f"`seed` must be a whole number or None, got {seed!r}")
        if seed is not None and not 0 <= seed <= SEED_MAX:
            raise ValueError(f"`seed` must be in [0, {SEED_MAX}] (what every generator of a run takes), got {seed!r}")
        self.center = center.detach().to(dtype=dtype, device=device).clone()
        # checked in the solutions' dtype: 1e39 is finite in float64 but inf in float32
        lower, upper = self.center - radius, self.center + radius
        if not bool((torch.isfinite(lower) & torch.isfinite(upper)).all()):
            raise ValueError(f"`center` +- `radius` ({radius:g}) overflows {dtype} (largest |center| entry "
                             f"{float(center.abs().max()):.6g}); pass a smaller radius or center")
        self.radius = radius
        self.torchfield_problem = problem
        self.last_evaluation: Evaluation | None = None
        super().__init__("max", solution_length=dim, dtype=dtype, eval_dtype=dtype, device=device,
                         initial_bounds=(lower.tolist(), upper.tolist()), seed=seed)

    def _evaluate_batch(self, solutions: evotorch.SolutionBatch) -> None:
        """One call of ``problem.evaluate`` on the whole batch; a diverged or non-finite fitness
        becomes :func:`worst_fitness`."""
        values = solutions.values
        evaluation = self.torchfield_problem.evaluate(values)
        fitness = torch.as_tensor(evaluation.fitness)
        if fitness.shape != (values.shape[0],):
            raise ValueError(f"`problem.evaluate` returned fitness of shape {tuple(fitness.shape)} for "
                             f"{values.shape[0]} solutions; it must return one value per row, ({values.shape[0]},)")
        fitness = fitness.to(dtype=self.eval_dtype, device=values.device)
        bad = ~torch.isfinite(fitness) | torch.as_tensor(evaluation.diverged, device=values.device)
        self.last_evaluation = Evaluation(torch.where(bad, torch.full_like(fitness, -math.inf), fitness), bad)
        solutions.set_evals(torch.where(bad, torch.full_like(fitness, worst_fitness(fitness.dtype)), fitness))

    def write(self, best: SearchAlgorithm | evotorch.Solution | torch.Tensor) -> torch.Tensor:
        """Write a solution into the module through the problem's space, and return its ``(D,)`` vector.

        Args:
            best: a search algorithm (its ``status["best"]``, the best solution it has
                evaluated), an EvoTorch ``Solution`` or a ``(D,)`` tensor.

        Returns:
            The vector written (before the space's clipping to its bounds).

        Raises:
            ValueError: where the problem has no parameter space, the vector has the wrong
                length, or the solution diverged (every solution evaluated so far diverged).
        """
        space = self.torchfield_problem.space
        if space is None:
            raise ValueError(f"{type(self.torchfield_problem).__name__} has no ParameterSpace to write into; "
                             "read the solution's `.values` instead")
        evals = None
        if isinstance(best, SearchAlgorithm):
            if "best" not in best.status:
                raise ValueError("`best`: the search algorithm has no best solution yet; "
                                 "call its `step()` or `run(n)` first")
            best = best.status["best"]
        if isinstance(best, evotorch.Solution):
            evals, best = best.evals, best.values
        if not isinstance(best, torch.Tensor):
            raise TypeError(f"`best` must be a SearchAlgorithm, a Solution or a ({self.solution_length},) tensor, "
                            f"got {type(best).__name__}")
        if best.shape != (self.solution_length,):
            raise ValueError(f"`best` must have shape ({self.solution_length},) (the problem's dim), "
                             f"got {tuple(best.shape)}")
        if evals is not None and not bool((torch.isfinite(evals) & (evals > worst_fitness(evals.dtype))).all()):
            raise ValueError("`best` diverged (or was never evaluated): every solution scored so far diverged; "
                             "nothing was written")
        vector = best.detach().clone()
        space.set(vector)
        return vector


def worst_fitness(dtype: torch.dtype) -> float:
    """The evaluation a diverged individual gets: ``-finfo(dtype).max``, the lowest finite value."""
    return -torch.finfo(dtype).max


def _reference_parameter(problem: Problem) -> torch.Tensor | None:
    """The first tuned parameter (its dtype and device), or None for a problem without a space."""
    space = problem.space
    if space is None:
        return None
    return dict(space.module.named_parameters())[space.names[0]]


def _positive(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"`{name}` must be a number, got {type(value).__name__}")
    if not math.isfinite(float(value)) or value <= 0:
        raise ValueError(f"`{name}` must be a positive finite number, got {value!r}")
    return float(value)
