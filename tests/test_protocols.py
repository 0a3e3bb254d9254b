"""The contracts as protocols: every controller the library ships is a ``torchfield.Controller``,
a closed loop refuses a module that is not one, and a problem without a module runs, checkpoints
and resumes through the run loop."""

import json

import pytest
import torch
from conftest import LinearFeedback
from test_training_path import AffinePolicy
from torch import nn

import torchfield as tf
from plants import CartPole, SimplestWalker, SwingLegPD
from train.cartpole.controllers import AngleWrapped
from train.cartpole.goal import GoalSeeking
from train.cartpole.rnn import FuzzyRNN, TwoExperts
from train.problems.gym_problem import PopulationController
from train.problems.params import ParameterSpace
from train.problems.problem import Evaluation, FunctionProblem, Problem, RolloutProblem
from train.problems.rollout import ClosedLoop, Rollout
from train.runs.methods import make_trainer
from train.runs.runner import run
from train.walker.walk import Walk


@pytest.mark.parametrize("kind", [tf.LayeredController, AngleWrapped, GoalSeeking, FuzzyRNN, TwoExperts,
                                  PopulationController])
def test_every_shipped_controller_is_a_controller(kind):
    assert issubclass(kind, tf.Controller)


def test_a_closed_loop_refuses_a_module_without_the_controller_methods():
    with pytest.raises(TypeError, match=r"initial_state\(batch_size\) and act\(state, observation\).*Linear"):
        ClosedLoop(nn.Linear(4, 1), CartPole(), t_end=0.075, dt=0.025)


def test_both_rollouts_are_rollouts_and_know_their_starts():
    loop = ClosedLoop(LinearFeedback(), CartPole(), t_end=0.1, dt=0.025)
    law = AffinePolicy()
    walk = Walk(SimplestWalker(gamma=0.004, hip=SwingLegPD(law)), t_end=0.1, dt=0.02)
    assert isinstance(loop, Rollout) and isinstance(walk, Rollout)
    assert (loop.start_width, loop.steps) == (4, 4) and (walk.start_width, walk.steps) == (2, 5)
    assert walk.controller is law
    with pytest.raises(ValueError, match=r"`starts` must have shape \(K, 2\)"):
        RolloutProblem(walk, torch.zeros(1, 4), lambda record, dt: -record.effort)
    with pytest.raises(ValueError, match="has events.*Walk"):
        ClosedLoop(LinearFeedback(), SimplestWalker(gamma=0.004, hip=SwingLegPD(law)), t_end=0.1, dt=0.02)


def test_a_rollout_problem_refuses_what_is_not_a_rollout():
    with pytest.raises(TypeError, match="`rollout` must be a rollout module.*Linear"):
        RolloutProblem(nn.Linear(4, 1), torch.zeros(1, 4), lambda states, actions, dt: states.sum())


class Drift(nn.Module):
    """A rollout of its own: a point moving at the controller's speed, scored by where it ends."""

    start_width, dt, steps = 1, 0.5, 2

    def __init__(self) -> None:
        super().__init__()
        self.controller = nn.Linear(1, 1, bias=False)

    def forward(self, starts: torch.Tensor) -> tuple[torch.Tensor]:
        return (starts[:, 0] + self.steps * self.dt * self.controller.weight[0, 0],)

    def population(self, params, starts, score):
        return torch.stack([score((starts[:, 0] + self.steps * self.dt * w[0, 0],), starts.shape[0])
                            for w in params["weight"]])


def test_any_module_with_the_rollout_members_trains_through_a_rollout_problem():
    problem = RolloutProblem(Drift(), torch.tensor([[0.0], [1.0]]), lambda end, dt: -(end - 3.0) ** 2)
    result = problem.evaluate(torch.tensor([[2.0], [2.5], [float("nan")]]))
    # ends 2 and 3, then 2.5 and 3.5: mean -(1 + 0) / 2 and -(0.25 + 0.25) / 2
    assert result.fitness[:2].tolist() == [-0.5, -0.25] and result.diverged.tolist() == [False, False, True]
    torch.testing.assert_close(problem.evaluate_loop(torch.tensor([[2.0], [2.5]])).fitness, result.fitness[:2])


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


class TwoStates(nn.Module):
    """A controller whose state is a pair of tensors, as an LSTM's is."""

    def __init__(self) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.ones(2))

    def initial_state(self, batch_size: int):
        return torch.zeros(batch_size, 2), torch.ones(batch_size, 2)

    def act(self, state, observation):
        h, c = state
        h = h + self.w * observation
        return tf.ControllerStep(h.sum(1) * c[:, 0], (h, c + h), observation, observation)


def test_a_population_of_controllers_with_a_pair_of_states_acts_as_each_does():
    controller = TwoStates()
    weights = torch.tensor([[1.0, 2.0], [-1.0, 0.5], [3.0, 0.0]])
    crowd = PopulationController(controller, {"w": weights})
    obs = torch.arange(12.0).reshape(6, 2)  # individual i's two rows: 2i, 2i + 1
    state = crowd.initial_state(6)
    for _ in range(2):
        step = crowd.act(state, obs)
        state = step.state
    for i, w in enumerate(weights):
        with torch.no_grad():
            controller.w.copy_(w)
        own = controller.initial_state(2)
        for _ in range(2):
            alone = controller.act(own, obs[2 * i:2 * i + 2])
            own = alone.state
        torch.testing.assert_close(step.action[2 * i:2 * i + 2], alone.action)
        torch.testing.assert_close(step.state[1][2 * i:2 * i + 2], alone.state[1])
