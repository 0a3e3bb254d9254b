"""Trainers take fitness as tensors, numpy arrays or lists, and every trainer pickles mid-run."""

import math
import pickle

import numpy as np
import pytest
import torch
from conftest import LinearFeedback

from plants import CartPole
from train.problems.fitness import stability_f1
from train.problems.problem import RolloutProblem
from train.problems.rollout import ClosedLoop
from train.runs.methods import make_trainer
from train.search.cmaes import CMAES
from train.search.haea import HAEA
from train.search.operators import BlendCrossover, GaussianMutation
from train.search.simple_ea import SimpleEA

START = torch.randn(6, 3, generator=torch.Generator().manual_seed(0))
ALGORITHMS = {
    "haea": lambda: HAEA(START, [GaussianMutation(0.3), BlendCrossover()], seed=1),
    "ea": lambda: SimpleEA(START, [GaussianMutation(0.3)], seed=1),
    "cmaes": lambda: CMAES(torch.zeros(3), 0.5, popsize=6, seed=1),
}


def sphere_fitness(x: torch.Tensor) -> np.ndarray:
    return -(x**2).sum(dim=1).numpy()


def f1(states, actions, dt):
    return stability_f1(states, dt)


def cartpole_problem() -> RolloutProblem:
    x0 = torch.tensor([[0.0, math.pi / 6, 0, 0], [0.0, -0.3, 0, 0]])
    return RolloutProblem(ClosedLoop(LinearFeedback(), CartPole(), t_end=0.5, dt=0.025), x0, f1)


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_a_pickled_algorithm_goes_on_exactly_as_the_original(name):
    algo = ALGORITHMS[name]()
    for _ in range(3):
        algo.tell(sphere_fitness(algo.ask()))
    copy = pickle.loads(pickle.dumps(algo))
    for _ in range(3):
        x, y = algo.ask(), copy.ask()
        assert torch.equal(x, y)
        algo.tell(sphere_fitness(x))
        copy.tell(list(sphere_fitness(y)))
    assert copy.best_fitness == algo.best_fitness and torch.equal(copy.best, algo.best)
    assert algo.best_fitness > float(sphere_fitness(START).max()) or name == "cmaes"


@pytest.mark.parametrize("method", ["haea", "ea", "cmaes", "bptt"])
def test_every_trainer_from_make_trainer_pickles_and_steps_the_same(method):
    trainer = make_trainer(cartpole_problem(), method, population=4, seed=2)
    trainer.step()
    copy = pickle.loads(pickle.dumps(trainer))
    a, b = trainer.step(), copy.step()
    assert a["best"] == b["best"]
    assert torch.equal(torch.as_tensor(trainer.best), torch.as_tensor(copy.best))


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_tell_converts_numpy_float32_and_int_lists(name):
    runs = []
    for convert in (lambda v: torch.tensor(v), lambda v: np.asarray(v, dtype=np.float32).astype(np.float64),
                    lambda v: [float(f) for f in v]):
        algo = ALGORITHMS[name]()
        for _ in range(2):
            algo.tell(convert(sphere_fitness(algo.ask())))
        runs.append(algo.ask())
    assert all(torch.equal(r, runs[0]) for r in runs)
    algo = ALGORITHMS[name]()
    n = algo.ask().shape[0]
    algo.tell(list(range(n)))  # whole numbers are fitness too
    assert algo.best_fitness == n - 1


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_tell_rejects_bad_fitness_naming_it(name):
    algo = ALGORITHMS[name]()
    n = algo.ask().shape[0]
    with pytest.raises(ValueError, match=rf"`fitness` must have shape \({n},\)"):
        algo.tell(np.zeros((n, 1)))
    with pytest.raises(ValueError, match=rf"`fitness` must have shape \({n},\)"):
        algo.tell([0.0] * (n + 1))
    with pytest.raises(TypeError, match="`fitness` must be a tensor, numpy array or list of numbers"):
        algo.tell(["good"] * n)
    with pytest.raises(ValueError, match=r"`fitness` holds \+inf"):
        algo.tell(np.full(n, np.inf))
    # NaN marks a diverged candidate: the worst fitness, never the best
    algo.tell(np.r_[np.nan, np.arange(n - 1.0)])
    assert algo.best_fitness == n - 2
