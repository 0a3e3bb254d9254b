"""torchfield problems searched by EvoTorch's algorithms through
:class:`train.problems.evotorch_problem.EvoTorchProblem`."""

import math
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

evotorch = pytest.importorskip("evotorch")
from evotorch import SolutionBatch  # noqa: E402
from evotorch.algorithms import CMAES, PGPE, SNES, XNES  # noqa: E402

from train.cartpole.controllers import evolvable  # noqa: E402
from train.cartpole.problem import cartpole_problem, start_states  # noqa: E402
from train.problems.evotorch_problem import EvoTorchProblem, worst_fitness  # noqa: E402
from train.problems.problem import Evaluation, FunctionProblem, Problem  # noqa: E402


def _sphere(dim: int = 5) -> FunctionProblem:
    return FunctionProblem(lambda x: ((x - 1.0) ** 2).sum(dim=1), dim)


def _cartpole():
    torch.manual_seed(0)
    controller = evolvable(seed=0)
    return controller, cartpole_problem(controller, start_states("thesis"), t_end=2.0)


class _Counting(Problem):
    """Counts ``evaluate`` calls; returns NaN fitness, unsanitised, where ``x[0] > 0``."""

    def __init__(self, dim: int = 3) -> None:
        self.dim, self.calls, self.sizes = dim, 0, []

    def evaluate(self, population: torch.Tensor) -> Evaluation:
        self.calls += 1
        self.sizes.append(population.shape[0])
        fitness = -(population**2).sum(dim=1)
        fitness = torch.where(population[:, 0] > 0, torch.full_like(fitness, math.nan), fitness)
        return Evaluation(fitness, torch.zeros_like(fitness, dtype=torch.bool))


def test_snes_minimises_the_sphere_through_the_adapter():
    adapter = EvoTorchProblem(_sphere(), radius=2.0, seed=0)
    searcher = SNES(adapter, stdev_init=1.0, center_init=adapter.center, popsize=20)
    searcher.run(60)
    assert float(searcher.status["best_eval"]) > -1e-3  # the optimum is 0 at x = 1
    torch.testing.assert_close(searcher.status["center"], torch.ones(5, dtype=torch.float64), atol=0.05, rtol=0)


def test_snes_improves_a_cartpole_field_controller_and_writes_the_best_back():
    controller, problem = _cartpole()
    start = problem.space.get()
    start_fitness = float(problem.evaluate(start[None]).fitness[0])
    adapter = EvoTorchProblem(problem, radius=0.3, seed=0)
    torch.testing.assert_close(adapter.center, start, rtol=0, atol=0)  # the search starts at the module
    assert adapter.solution_length == problem.dim == 42 and adapter.dtype == torch.float32
    torch.manual_seed(0)
    searcher = SNES(adapter, stdev_init=0.3, center_init=adapter.center, popsize=16)
    searcher.run(12)
    best = float(searcher.status["best_eval"])
    assert best > start_fitness + 0.5, (start_fitness, best)
    written = adapter.write(searcher)
    torch.testing.assert_close(problem.space.get(), written, rtol=0, atol=0)
    assert float(problem.evaluate(problem.space.get()[None]).fitness[0]) == pytest.approx(best, abs=1e-4)
    assert controller.input_connection.kernel.values.detach().equal(written[:21])  # in the module itself
    assert controller.representation.kernel.values.detach().equal(written[21:])


def test_evotorch_evaluations_equal_problem_evaluate_on_the_same_vectors():
    _, problem = _cartpole()
    adapter = EvoTorchProblem(problem, radius=0.3, seed=1)
    torch.manual_seed(1)
    searcher = PGPE(adapter, popsize=12, center_learning_rate=0.1, stdev_learning_rate=0.1, stdev_init=0.3,
                    center_init=adapter.center)
    searcher.step()
    values, evals = searcher.population.values.clone(), searcher.population.evals[:, 0].clone()
    torch.testing.assert_close(evals, problem.evaluate(values).fitness, rtol=0, atol=0)
    assert evals.unique().numel() == 12  # twelve different controllers, not one value repeated


def test_one_evaluate_call_per_generation():
    inner = _Counting()
    adapter = EvoTorchProblem(inner, radius=0.5, seed=0, center=torch.full((3,), -1.0, dtype=torch.float64))
    searcher = SNES(adapter, stdev_init=0.3, center_init=adapter.center, popsize=10)
    searcher.run(4)
    assert inner.calls == 4 and inner.sizes == [10, 10, 10, 10]


def test_nan_individuals_score_worst_and_never_become_the_best():
    inner = _Counting()
    adapter = EvoTorchProblem(inner, radius=1.0, seed=0)
    batch = SolutionBatch(adapter, popsize=6, empty=True)
    batch.set_values(torch.tensor([[0.5, 0.0, 0.0], [-0.5, 0.0, 0.0], [1e-3, 0.0, 0.0],
                                   [-2.0, 1.0, 1.0], [3.0, 0.0, 0.0], [-0.1, 0.1, 0.0]], dtype=torch.float64))
    adapter.evaluate(batch)
    evals = batch.evals[:, 0]
    assert not bool(torch.isnan(evals).any())  # NaN would read as "not evaluated" to EvoTorch
    worst = worst_fitness(torch.float64)
    assert (evals[[0, 2, 4]] == worst).all() and (evals[[1, 3, 5]] > -10).all()  # worst, not a plausible number
    assert adapter.last_evaluation.fitness[[0, 2, 4]].eq(-math.inf).all()
    assert adapter.last_evaluation.diverged.tolist() == [True, False, True, False, True, False]
    searcher = SNES(adapter, stdev_init=1.0, center_init=torch.zeros(3, dtype=torch.float64), popsize=20)
    searcher.run(5)
    assert float(searcher.status["best"].values[0]) <= 0 and math.isfinite(float(searcher.status["best_eval"]))


def test_a_controller_with_a_nan_parameter_is_scored_worst():
    _, problem = _cartpole()
    adapter = EvoTorchProblem(problem, radius=0.3, seed=0)
    good = adapter.center.clone()
    bad = good.clone()
    bad[3] = math.nan
    batch = SolutionBatch(adapter, popsize=2, empty=True)
    batch.set_values(torch.stack([good, bad]))
    adapter.evaluate(batch)
    assert float(batch.evals[0, 0]) > 50 and float(batch.evals[1, 0]) == worst_fitness(torch.float32)


def test_write_refuses_a_diverged_or_misshapen_solution_and_a_spaceless_problem():
    inner = _Counting()
    adapter = EvoTorchProblem(inner, radius=1.0)
    with pytest.raises(ValueError, match="no ParameterSpace"):
        adapter.write(torch.zeros(3, dtype=torch.float64))
    _, problem = _cartpole()
    adapter = EvoTorchProblem(problem, radius=0.3)
    with pytest.raises(ValueError, match=r"`best` must have shape \(42,\)"):
        adapter.write(torch.zeros(41))
    with pytest.raises(TypeError, match="`best` must be a SearchAlgorithm"):
        adapter.write([0.0] * 42)
    bad = adapter.center.clone()
    bad[0] = math.nan
    batch = SolutionBatch(adapter, popsize=1, empty=True)
    batch.set_values(bad[None])
    adapter.evaluate(batch)
    before = problem.space.get()
    with pytest.raises(ValueError, match="`best` diverged"):
        adapter.write(batch[0])
    assert problem.space.get().equal(before)  # nothing was written


def test_a_start_box_beyond_the_parameters_dtype_and_a_bad_seed_are_refused():
    """float64 1e39 passed the finiteness check and became an inf center in float32 (an inf
    initial box likewise from radius=1e39); seed='x' or 1.5 raised torch's RuntimeError."""
    _, problem = _cartpole()  # float32 parameters
    with pytest.raises(ValueError, match=r"`center` \+- `radius`.*overflows torch.float32"):
        EvoTorchProblem(problem, center=torch.full((42,), 1e39, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"`center` \+- `radius`.*overflows torch.float32"):
        EvoTorchProblem(problem, radius=1e39)
    for seed in ("x", 1.5, True):
        with pytest.raises(TypeError, match="`seed` must be a whole number"):
            EvoTorchProblem(problem, seed=seed)
    assert bool(torch.isfinite(EvoTorchProblem(problem, radius=1e30, seed=3).initial_lower_bounds).all())

def test_dtype_and_dimension_mismatches_name_the_argument():
    _, problem = _cartpole()  # float32 parameters
    with pytest.raises(ValueError, match=r"`dtype` must be the tuned parameters' dtype torch.float32.*pass dtype="):
        EvoTorchProblem(problem, dtype=torch.float64)
    with pytest.raises(TypeError, match="`dtype` must be a floating torch dtype"):
        EvoTorchProblem(problem, dtype=torch.int64)
    with pytest.raises(ValueError, match=r"`center` must have shape \(42,\)"):
        EvoTorchProblem(problem, center=torch.zeros(40))
    with pytest.raises(ValueError, match="`center` must hold finite"):
        EvoTorchProblem(problem, center=torch.full((42,), math.inf))
    with pytest.raises(ValueError, match="`radius` must be a positive"):
        EvoTorchProblem(problem, radius=0.0)
    with pytest.raises(TypeError, match="`problem` must be a torchfield"):
        EvoTorchProblem(lambda x: x)

    class Short(Problem):
        dim = 3

        def evaluate(self, population):
            return Evaluation(torch.zeros(1, dtype=torch.float64), torch.zeros(1, dtype=torch.bool))

    adapter = EvoTorchProblem(Short())
    with pytest.raises(ValueError, match=r"`problem.evaluate` returned fitness of shape \(1,\) for 4 solutions"):
        adapter.evaluate(adapter.generate_batch(4))


def test_a_missing_evotorch_names_the_extra_and_train_does_not_import_it():
    block = "import sys; sys.modules['evotorch'] = None; "
    out = subprocess.run([sys.executable, "-c", block + "import train.problems.evotorch_problem"],
                         capture_output=True, text=True)
    assert out.returncode != 0 and "pip install 'torchfield[evotorch]'" in out.stderr
    probe = "import sys, train, train.problems.problem; print('evotorch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", probe],
                         capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_documented_example_runs_and_improves_the_controller(capsys):
    page = (Path(__file__).parents[1] / "docs" / "evotorch.md").read_text()
    (block,) = re.findall(r"```python\n(.*?)```", page, re.S)
    exec(compile(block, "docs/evotorch.md", "exec"), {})
    printed = capsys.readouterr().out.strip().splitlines()[-1]
    assert printed in page  # the page quotes what the example prints


def test_a_gymnasium_problem_goes_through_the_adapter_in_float64():
    pytest.importorskip("gymnasium")
    from train.pendulum.experiments import pendulum_problem

    problem = pendulum_problem(grid=5, episodes=2, max_steps=20, seed=0)
    adapter = EvoTorchProblem(problem, radius=0.5, seed=0)
    assert adapter.dtype == torch.float64 and adapter.solution_length == 25
    batch = adapter.generate_batch(6)
    adapter.evaluate(batch)
    torch.testing.assert_close(batch.evals[:, 0], problem.evaluate(batch.values).fitness, rtol=0, atol=0)
    assert (batch.values - adapter.center).abs().max() <= 0.5  # drawn within center +- radius


@pytest.mark.parametrize("algorithm", [XNES, CMAES], ids=["xnes", "cmaes"])
def test_other_gaussian_searchers_start_at_the_center_and_solve_the_sphere(algorithm):
    adapter = EvoTorchProblem(_sphere(4), radius=2.0, seed=0, center=torch.full((4,), -1.0, dtype=torch.float64))
    searcher = algorithm(adapter, stdev_init=1.0, center_init=adapter.center)
    searcher.step()
    assert float((searcher.population.values.mean(dim=0) + 1.0).abs().max()) < 1.5  # drawn around x = -1
    searcher.run(40)
    assert float(searcher.status["best_eval"]) > -1e-2  # the optimum is 0 at x = 1, 2 per axis away
