"""The contracts as protocols: every controller the library ships is a ``torchfield.Controller``,
a closed loop refuses a module that is not one, and a problem without a module runs, checkpoints
and resumes through the run loop."""

import json

import pytest
import torch
from torch import nn

import torchfield as tf
from plants import CartPole
from train.cartpole.controllers import AngleWrapped
from train.cartpole.goal import GoalSeeking
from train.cartpole.rnn import FuzzyRNN, TwoExperts
from train.problems.gym_problem import PopulationController
from train.problems.params import ParameterSpace
from train.problems.problem import Evaluation, FunctionProblem, Problem, RolloutProblem
from train.problems.rollout import ClosedLoop
from train.runs.runner import make_trainer, run


@pytest.mark.parametrize("kind", [tf.LayeredController, AngleWrapped, GoalSeeking, FuzzyRNN, TwoExperts,
                                  PopulationController])
def test_every_shipped_controller_is_a_controller(kind):
    assert issubclass(kind, tf.Controller)


def test_a_closed_loop_refuses_a_module_without_the_controller_methods():
    with pytest.raises(TypeError, match=r"initial_state\(batch_size\) and act\(state, observation\).*Linear"):
        ClosedLoop(nn.Linear(4, 1), CartPole(), dt=0.025, steps=3)
    with pytest.raises(TypeError, match=r"act\(state, observation\).*Linear"):
        RolloutProblem(nn.Linear(4, 1), CartPole(), torch.zeros(1, 4), t_end=0.1, dt=0.025,
                       fitness=lambda states, actions, dt: states.sum())


def test_the_problems_declare_what_the_run_loop_reads():
    plain = FunctionProblem(lambda x: (x ** 2).sum(dim=1), 3)
    assert plain.controller is None and plain.space is None and plain.dim == 3
    assert isinstance(plain, Problem)


class Quadratic(Problem):
    """A problem over a module's parameters that keeps no module for the run loop to save."""

    def __init__(self) -> None:
        self.weights = nn.Linear(2, 1, bias=False)
        self.space = ParameterSpace(self.weights)
        self.dim = self.space.dim

    def evaluate(self, population: torch.Tensor) -> Evaluation:
        fitness = -((population - 1.0) ** 2).sum(dim=1)
        return Evaluation(fitness, torch.zeros_like(fitness, dtype=torch.bool))


def test_a_problem_without_a_module_to_save_trains_checkpoints_and_resumes(tmp_path):
    assert Quadratic().controller is None
    first = run(make_trainer(Quadratic(), "haea", seed=0, population=8), generations=3, out=tmp_path / "run",
                progress=False)
    second = run(make_trainer(Quadratic(), "haea", seed=0, population=8), generations=6, out=tmp_path / "run",
                 resume=True, progress=False)
    lines = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [line["generation"] for line in lines] == list(range(1, 7))
    assert second["generation"] == 6 and second["best"] >= first["best"]


def test_a_trainer_refuses_a_problem_without_a_parameter_space():
    with pytest.raises(ValueError, match=r"FunctionProblem\) has no parameter space.*ParameterSpace\(module\)"):
        make_trainer(FunctionProblem(lambda x: x.sum(dim=1), 2), "haea")
