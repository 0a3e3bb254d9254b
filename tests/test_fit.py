"""One call tunes a controller on either plant, by gradient or by evolution."""

import math

import pytest
import torch
from conftest import LinearFeedback
from test_training_path import WALK_STARTS, AffinePolicy, walk_fitness

from plants import CartPole, SimplestWalker, SwingLegPD
from train import FitResult, fit
from train.problems.fitness import stability_f1
from train.problems.problem import RolloutProblem
from train.problems.rollout import ClosedLoop
from train.walker.walk import Walk


def starts():
    """Two cart-pole starts, built in the default dtype of the test."""
    return torch.tensor([[0.0, 0.3, 0.0, 0.0], [0.0, -0.2, 0.0, 0.5]])


def f1(states, actions, dt):
    return stability_f1(states, dt)


def weak_feedback():
    ctl = LinearFeedback()
    with torch.no_grad():
        ctl.gains.mul_(0.3)  # too weak to hold the pole well: room to improve
    return ctl


def mean_f1(ctl):
    problem = RolloutProblem(ClosedLoop(ctl, CartPole(), t_end=2.0, dt=0.025), starts(), f1)
    return -problem.loss().item()


@pytest.mark.parametrize("method", ["cmaes", "haea", "bptt"])
def test_fit_improves_a_cartpole_controller_and_leaves_it_holding_the_best(float64, method):
    ctl = weak_feedback()
    before = mean_f1(ctl)
    result = fit(ClosedLoop(ctl, CartPole(), t_end=2.0, dt=0.025), starts(), fitness=f1, method=method, generations=6,
                 population=8, sigma=0.5, lr=0.05)
    assert isinstance(result, FitResult) and result.generations == 6 and not result.interrupted
    assert len(result.log) == 6
    after = mean_f1(ctl)
    assert after > before + 0.5  # a real improvement of the mean F1
    torch.testing.assert_close(ctl.gains.detach(), result.vector.to(ctl.gains.dtype))
    if method != "bptt":  # evolution reports the fitness of the vector it returns
        assert result.fitness == pytest.approx(after, rel=1e-9)


def test_fit_tunes_a_gain_law_in_the_walkers_hip(float64):
    law = AffinePolicy(k0=60.0, slope=-100.0)
    walker = SimplestWalker(gamma=0.004, hip=SwingLegPD(law))
    start = RolloutProblem(Walk(walker, t_end=4.0, dt=0.02), WALK_STARTS, walk_fitness)
    before = start.evaluate(start.space.get()[None]).fitness.item()
    result = fit(Walk(walker, t_end=4.0, dt=0.02), WALK_STARTS, fitness=walk_fitness, method="cmaes",
                 generations=3, population=6, sigma=5.0, tuned=["k0"])
    assert result.fitness >= before and result.vector.shape == (1,)
    assert law.k0.item() == pytest.approx(result.vector.item()) and law.slope.item() == -100.0  # only k0 tuned


def test_fit_resumes_a_run_folder_to_the_same_result(float64, tmp_path):
    whole = weak_feedback()
    fit(ClosedLoop(whole, CartPole(), t_end=1.0, dt=0.025), starts(), fitness=f1, method="haea", generations=4,
        population=6, out=tmp_path / "whole")
    part = weak_feedback()
    fit(ClosedLoop(part, CartPole(), t_end=1.0, dt=0.025), starts(), fitness=f1, method="haea", generations=2,
        population=6, out=tmp_path / "part")
    resumed = weak_feedback()
    result = fit(ClosedLoop(resumed, CartPole(), t_end=1.0, dt=0.025), starts(), fitness=f1, method="haea",
                 generations=4, population=6, out=tmp_path / "part", resume=True)
    assert result.generations == 4
    assert torch.equal(resumed.gains, whole.gains)
    assert (tmp_path / "part" / "log.jsonl").read_text().count("\n") == 4


def test_fit_names_a_bad_method_or_parameter():
    with pytest.raises(ValueError, match="`method` must be one of"):
        fit(ClosedLoop(LinearFeedback(), CartPole(), t_end=1.0, dt=0.025), starts(), fitness=f1, method="sgd")
    with pytest.raises(ValueError, match="unknown parameter name"):
        fit(ClosedLoop(LinearFeedback(), CartPole(), t_end=1.0, dt=0.025), starts(), fitness=f1, tuned=["gain"])
    with pytest.raises(ValueError, match="`generations`"):
        fit(ClosedLoop(LinearFeedback(), CartPole(), t_end=1.0, dt=0.025), starts(), fitness=f1, generations=-1)
    assert math.isfinite(mean_f1(LinearFeedback()))


BAD_FITS = [
    ({"fitness": lambda s, a, dt: stability_f1(s, dt).mean()}, ValueError, r"`fitness` must return .* \(2,\) tensor; "
     r"got a torch.float64 tensor of shape \(\)"),
    ({"fitness": lambda s, a, dt: stability_f1(s, dt)[:1]}, ValueError, r"shape \(1,\)"),  # was broadcast silently
    ({"fitness": lambda s, a, dt: torch.ones(2, dtype=torch.long)}, ValueError, "torch.int64"),
    ({"fitness": lambda s, a, dt: 1.0}, ValueError, "got float"),
    ({"fitness": 3}, TypeError, "`fitness` must be a function"),
    ({"plant": "cartpole"}, TypeError, "`plant` must be a plants.Plant"),
    ({"controller": "lin"}, TypeError, "`controller` must be a module with initial_state"),
    ({"tuned": "gains"}, TypeError, r"`tuned` must be a list of parameter names"),
    ({"tuned": [0]}, TypeError, r"`tuned` must be a list"),
    ({"lr": float("nan")}, ValueError, "`lr` must be positive"),
    ({"seed": -1}, ValueError, r"`seed` must be a whole number in \[0, 4294967295\]"),
    ({"seed": 2**32}, ValueError, "`seed`"),
    ({"seed": True}, ValueError, "`seed`"),
]


@pytest.mark.parametrize("change, error, says", BAD_FITS)
def test_fit_refuses_bad_arguments_naming_them(float64, change, error, says):
    args = {"controller": LinearFeedback(), "plant": CartPole(), "starts": starts(), "fitness": f1}
    args.update(change)
    with pytest.raises(error, match=says):
        loop = ClosedLoop(args.pop("controller"), args.pop("plant"), t_end=0.5, dt=0.025)
        fit(loop, args.pop("starts"), **args, method="cmaes", generations=1, population=4)


def test_fit_takes_a_rollout_holding_the_controller():
    with pytest.raises(TypeError, match="`rollout` must be a rollout module.*LinearFeedback"):
        fit(LinearFeedback(), starts(), fitness=f1)


def test_bptt_names_a_rollout_without_a_gradient(float64):
    def hard(states, actions, dt):  # a threshold between the parameters and the fitness
        return (states[..., 1].abs() < 0.2).to(states.dtype).mean(0)

    with pytest.raises(ValueError, match="method 'bptt' needs a fitness differentiable"):
        fit(ClosedLoop(LinearFeedback(), CartPole(), t_end=0.5, dt=0.025), starts(), fitness=hard, method="bptt",
            generations=1)


def f1_doubled(states, actions, dt):
    return 2 * stability_f1(states, dt)


@pytest.mark.parametrize("change, differs", [
    ({"fitness": f1_doubled}, "fitness"),
    ({"starts": torch.tensor([[0.0, 0.3, 0.0, 0.0], [0.0, -0.25, 0.0, 0.5]])}, "starts"),
    ({"plant": CartPole(m=0.12)}, "plant"),
])
def test_a_resume_with_another_fitness_starts_or_plant_is_refused(float64, tmp_path, change, differs):
    args = {"plant": CartPole(), "starts": starts(), "fitness": f1}
    fit(ClosedLoop(weak_feedback(), args["plant"], t_end=0.5, dt=0.025), args["starts"], fitness=f1, method="haea",
        generations=1, population=4, out=tmp_path)
    log = (tmp_path / "log.jsonl").read_text()
    args.update(change)
    with pytest.raises(ValueError, match=f"differs in: {differs}"):
        fit(ClosedLoop(weak_feedback(), args["plant"], t_end=0.5, dt=0.025), args["starts"], fitness=args["fitness"],
            method="haea", generations=2, population=4, out=tmp_path, resume=True)
    assert (tmp_path / "log.jsonl").read_text() == log  # nothing written to the run
