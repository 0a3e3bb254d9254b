"""The training path on the hybrid simulator: RolloutProblem on either plant, the gain-map HAEA search and
the SMNF tuning through the shared runner, and ParameterSpace's log coordinates."""

import json
import math

import pytest
import torch
from torch import nn

import torchfield as tf
from plants import CartPole, GainLaw, SimplestWalker, SwingLegPD
from train.problems.fitness import stability_f1
from train.problems.params import ParameterSpace
from train.problems.problem import Evaluation, ProblemSum, RolloutProblem
from train.problems.rollout import ClosedLoop
from train.runs.checkpoint import load_checkpoint
from train.runs.methods import make_trainer
from train.walker.walk import Walk

V0 = (0.02, -0.39)


class AffinePolicy(GainLaw):
    """A gain read at each heel strike, ``k = k0 + slope theta_dot``: two parameters to tune."""

    def __init__(self, k0: float = 40.0, slope: float = -100.0) -> None:
        super().__init__()
        self.k0 = nn.Parameter(torch.tensor(k0))
        self.slope = nn.Parameter(torch.tensor(slope))

    def context(self, v):
        return (self.k0 + self.slope * v[:, 1])[:, None]


def walk_fitness(record, dt):
    return torch.where(record.fallen, torch.full_like(record.effort, -1e3), -record.effort) + record.strikes


WALK_STARTS = torch.tensor([V0, [0.15, -0.16]], dtype=torch.float64)
POPULATION_SHIFT = torch.tensor([[0.0, 0.0], [20.0, 30.0], [-30.0, -50.0]], dtype=torch.float64)


def walker_problem():
    law = AffinePolicy()
    walker = SimplestWalker(gamma=0.004, hip=SwingLegPD(law))
    return law, RolloutProblem(Walk(walker, t_end=4.0, dt=0.02), WALK_STARTS, walk_fitness)


def test_walker_evaluate_equals_the_loop_and_fresh_walks(float64):
    law, problem = walker_problem()
    assert isinstance(problem.rollout, Walk) and problem.space.names == ["k0", "slope"]
    population = problem.space.get() + POPULATION_SHIFT
    batched = problem.evaluate(population)
    loop = problem.evaluate_loop(population)
    assert torch.equal(batched.fitness, loop.fitness) and torch.equal(batched.diverged, loop.diverged)
    assert batched.fitness.unique().numel() == 3  # the individuals really differ
    # each individual is the mean over its starts of a fresh walker with those parameters
    for i, (k0, s) in enumerate(population.tolist()):
        record = SimplestWalker(gamma=0.004, hip=SwingLegPD(AffinePolicy(k0, s))).rollout(WALK_STARTS, 4.0, dt=0.02)
        assert batched.fitness[i].item() == pytest.approx(walk_fitness(record, 0.02).mean().item(), rel=1e-12, abs=0)


def test_walker_evaluate_leaves_the_controller_untouched(float64):
    law, problem = walker_problem()
    population = problem.space.get() + POPULATION_SHIFT
    problem.evaluate(population)
    assert isinstance(law.k0, nn.Parameter) and law.k0.requires_grad, type(law.k0).__name__
    assert problem.space.get().tolist() == [40.0, -100.0]


def field_controller(n=11, seed=0):
    g = torch.Generator().manual_seed(seed)
    coder = tf.VectorCoder(n, -1.0, 1.0, weights=[0.0, 1.0, 0.0, 0.5])
    field = tf.NeuralField(n, tf.ArrayKernel(0.3 * torch.randn(7, generator=g)), tau=0.1, rest=-0.5)
    inp = tf.Connection(n, tf.ArrayKernel(0.3 * torch.randn(7, generator=g)))
    return tf.LayeredController(coder, field, tf.ArgmaxDecoder(n, -10.0, 10.0), input_connection=inp, dt=0.025)


def test_cartpole_vmapped_evaluate_equals_the_loop_and_a_hand_written_rollout(float64):
    ctl = field_controller()
    plant = CartPole()
    space = ParameterSpace(ctl, ["input_connection.kernel.values", "representation.kernel.values"])
    x0 = torch.tensor([[0.0, math.pi / 6, 0, 0], [0.0, -0.3, 0, 0], [0.0, math.pi / 2, 0, 0]])
    problem = RolloutProblem(ClosedLoop(ctl, plant, t_end=1.0, dt=0.025),
                             x0, lambda s, a, dt: stability_f1(s, dt), space=space)
    assert isinstance(problem.rollout, ClosedLoop)
    g = torch.Generator().manual_seed(3)
    population = space.get() + 0.3 * torch.randn(4, space.dim, generator=g)
    before = space.get()
    batched, loop = problem.evaluate(population), problem.evaluate_loop(population)
    torch.testing.assert_close(batched.fitness, loop.fitness, rtol=0, atol=1e-9)
    assert batched.fitness.unique().numel() > 1  # the individuals really differ
    assert torch.equal(space.get(), before)  # neither path left its parameters behind
    # the simulator's closed loop is the sampled loop written out: act, hold, step
    with torch.no_grad():
        states, actions = problem.rollout(x0)
        c, x = ctl.initial_state(3), x0
        for n in range(problem.rollout.steps):
            out = ctl.act(c, x)
            c, x = out.state, plant.step(x, out.action.reshape(3), dt=0.025)
            torch.testing.assert_close(actions[n], out.action.reshape(3), rtol=0, atol=1e-12)
            torch.testing.assert_close(states[n + 1], x, rtol=0, atol=1e-12)


def read_log(path):
    return [json.loads(line) for line in (path / "log.jsonl").read_text().splitlines()]


def test_gain_map_haea_resumes_exactly_through_the_runner(tmp_path, float64):
    from train.walker.kmap import grid, haea_gains

    v = grid()[[0, 60, 150, 230]]
    kw = dict(population=4, t_walk=3.0, dt=0.05)
    whole, walkable = haea_gains(v, generations=3, out=tmp_path / "a", **kw)
    part, _ = haea_gains(v, generations=1, out=tmp_path / "b", **kw)
    resumed, resumed_walkable = haea_gains(v, generations=3, out=tmp_path / "b", resume=True, **kw)
    assert walkable.all() and torch.isfinite(whole).all()
    assert torch.equal(resumed, whole) and torch.equal(resumed_walkable, walkable)
    assert not torch.equal(part, whole)  # the resumed generations changed something
    log_a, log_b = read_log(tmp_path / "a"), read_log(tmp_path / "b")
    assert [e["generation"] for e in log_a] == [e["generation"] for e in log_b] == [1, 2, 3, 4]
    for a, b in zip(log_a, log_b):
        assert (a["best"], a["mean"], a["diverged"]) == (b["best"], b["mean"], b["diverged"])
    assert load_checkpoint(tmp_path / "b" / "checkpoint.pt")["generation"] == 4


def test_smnf_tuning_writes_the_runners_log_and_checkpoint(tmp_path, float64):
    from train.walker.gainmap import load_map
    from train.walker.tuning import PARAMETERS, tune

    report = tune(load_map(), generations=1, population=2, t_end=0.5, t_check=0.5, dt=0.05, every=16,
                  out=tmp_path, progress=False)
    names = {p.name for p in tmp_path.iterdir()}
    assert {"log.jsonl", "checkpoint.pt", "learning_curve.png", "smnf_tuned.json"} <= names
    log = read_log(tmp_path)
    assert [e["generation"] for e in log] == [1]
    assert {"best", "mean", "diverged", "seconds"} <= set(log[0]) and math.isfinite(log[0]["best"])
    ckpt = load_checkpoint(tmp_path / "checkpoint.pt")
    assert ckpt["config"]["method"] == "cmaes" and ckpt["generation"] == 1
    assert ckpt["config"] == {k: v for k, v in report["config"].items() if k != "generations"}
    assert set(PARAMETERS.values()) <= set(ckpt["module"])
    assert report["tuned"]["cost"] <= report["hand_set"]["cost"]
    assert json.loads((tmp_path / "smnf_tuned.json").read_text())["config"]["method"] == "cmaes"


def test_parameter_space_log_coordinates_round_trip_and_refuse_zero(float64):
    g = torch.Generator().manual_seed(0)
    module = nn.Module()
    values = torch.exp(3 * torch.randn(200, generator=g)) * torch.sign(torch.randn(200, generator=g))
    module.scale = nn.Parameter(values.clone())
    module.plain = nn.Parameter(torch.tensor([2.0, -3.0, 0.0]))
    space = ParameterSpace(module, ["scale", "plain"], log=["scale"])
    x = space.get()
    assert torch.equal(x[:200], torch.log(values.abs())) and torch.equal(x[200:], torch.tensor([2.0, -3.0, 0.0]))
    space.set(x)
    assert torch.equal(module.scale.detach(), values)  # signs kept, values exact
    assert torch.equal(space.get(), x)
    population = x + 0.5 * torch.randn(3, space.dim, generator=g)
    stacked = space.stacked(population)
    space.set(population[1])
    assert torch.equal(stacked["scale"][1], module.scale.detach())  # what evaluate and evaluate_loop both see
    assert torch.equal(torch.sign(module.scale.detach()), torch.sign(values))
    zero = nn.Module()
    zero.plain = nn.Parameter(torch.tensor([2.0, -3.0, 0.0]))
    with pytest.raises(ValueError, match="zero entry"):
        ParameterSpace(zero, ["plain"], log=["plain"])


def test_loss_reduces_like_evaluate_and_a_problem_sum_adds_its_parts(float64):
    law = AffinePolicy()
    walker = SimplestWalker(gamma=0.004, hip=SwingLegPD(law))
    space = ParameterSpace(law)
    mean = RolloutProblem(Walk(walker, t_end=2.0, dt=0.02), WALK_STARTS, walk_fitness, space=space)
    total = RolloutProblem(Walk(walker, t_end=2.0, dt=0.02), WALK_STARTS, walk_fitness, space=space, reduce="sum")
    x = space.get()[None]
    for problem in (mean, total):
        assert -problem.loss().item() == pytest.approx(problem.evaluate(x).fitness[0].item(), rel=1e-12)
    both = ProblemSum(mean, total)
    assert -both.loss().item() == pytest.approx(both.evaluate(x).fitness[0].item(), rel=1e-12)
    other = RolloutProblem(Walk(walker, t_end=2.0, dt=0.02),
                           WALK_STARTS, walk_fitness, space=ParameterSpace(law, log=["k0"]))
    with pytest.raises(ValueError, match="one ParameterSpace"):
        ProblemSum(mean, other)  # the same names read in other coordinates


def test_a_problem_sum_leaves_individuals_at_minus_infinity_out_of_its_later_parts(float64):
    class Part:
        dim = 2

        def __init__(self, fn):
            self.fn, self.seen = fn, []

        def evaluate(self, population):
            self.seen.append(population.clone())
            fitness = self.fn(population)
            return Evaluation(fitness, ~torch.isfinite(fitness))

    Part.controller, Part.space = object(), object()
    # the first part: -inf where the first coordinate is negative (a fall); the second: finite or -inf
    first = Part(lambda x: torch.where(x[:, 0] < 0, torch.tensor(-math.inf), -x[:, 0] ** 2))
    second = Part(lambda x: torch.where(x[:, 1] > 5, torch.tensor(-math.inf), -x[:, 1]))
    population = torch.tensor([[1.0, 2.0], [-1.0, 3.0], [2.0, 9.0], [-3.0, 1.0], [0.5, -1.0]])
    out = ProblemSum(first, second).evaluate(population)
    assert torch.equal(second.seen[0], population[[0, 2, 4]])  # the two that fell are not evaluated again
    want = first.fn(population) + second.fn(population)
    assert torch.equal(out.fitness, want)
    assert out.diverged.tolist() == [False, True, True, True, False]
    everyone_fell = Part(lambda x: torch.full((x.shape[0],), -math.inf))
    last = Part(lambda x: -x[:, 1])
    assert torch.isneginf(ProblemSum(everyone_fell, last).evaluate(population).fitness).all()
    assert last.seen == []  # nothing left to evaluate


def test_a_problem_sum_gives_each_parts_fitness_of_a_vector_it_evaluated_without_evaluating_again(float64):
    class Part:
        dim = 2

        def __init__(self, fn):
            self.fn, self.calls = fn, 0

        def evaluate(self, population):
            self.calls += 1
            fitness = self.fn(population)
            return Evaluation(fitness, ~torch.isfinite(fitness))

    Part.controller, Part.space = object(), object()
    first = Part(lambda x: torch.where(x[:, 0] < 0, torch.tensor(-math.inf), -x[:, 0] ** 2))
    second = Part(lambda x: -x[:, 1])
    both = ProblemSum(first, second)
    population = torch.tensor([[1.0, 2.0], [-1.0, 3.0]])
    both.evaluate(population)
    assert (first.calls, second.calls) == (1, 1)
    assert both.part_fitness(population[0].clone()) == [-1.0, -2.0]  # remembered: nothing evaluated
    assert (first.calls, second.calls) == (1, 1)
    assert both.part_fitness(population[1]) == [-math.inf, -3.0]  # left out of the second part: evaluated now
    assert (first.calls, second.calls) == (1, 2)
    assert both.part_fitness(torch.tensor([0.5, 1.0])) == [-0.25, -1.0]  # never seen: every part
    assert (first.calls, second.calls) == (2, 3)


def test_make_trainer_refuses_options_its_method_ignores(float64):
    _, problem = walker_problem()
    with pytest.raises(ValueError, match="'start'"):
        make_trainer(problem, "cmaes", start=problem.space.get()[None].repeat(4, 1))
    with pytest.raises(ValueError, match="'operators'"):
        make_trainer(problem, "bptt", operators=[])


def test_a_walker_step_takes_a_number_as_its_torque_and_a_numpy_gain(float64):
    import numpy as np

    walker = SimplestWalker(gamma=0.009, hip=SwingLegPD(np.float32(0.5)))
    y = walker.from_poincare(torch.tensor([[0.2, -0.2]]))
    by_number, by_tensor = y, y
    for _ in range(420):  # past the first heel strike
        by_number = walker.step(by_number, 0.0, dt=0.01)
        by_tensor = walker.step(by_tensor, torch.zeros(1), dt=0.01)
    assert torch.equal(by_number, by_tensor) and by_number[0, 0] > 0


def test_a_non_finite_vector_is_never_written_into_the_module(float64):
    law, problem = walker_problem()
    before = problem.space.get()
    for bad in (float("nan"), float("inf")):
        with pytest.raises(ValueError, match="`x` must be finite"):
            problem.space.set(torch.tensor([bad, 0.0]))
        assert torch.equal(problem.space.get(), before)
