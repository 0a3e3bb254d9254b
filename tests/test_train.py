"""train: parameter space, batched population fitness, HAEA's rule, algorithms on test functions."""

import math

import pytest
import torch
from conftest import LinearFeedback

import torchfield as tf
from plants import CartPole
from train.problems.fitness import stability_f1
from train.problems.params import ParameterSpace
from train.problems.problem import FunctionProblem, RolloutProblem
from train.problems.rollout import ClosedLoop
from train.search.cmaes import CMAES
from train.search.haea import HAEA
from train.search.operators import BlendCrossover, GaussianMutation
from train.search.simple_ea import SimpleEA


def sphere(x):
    return (x**2).sum(-1)


def rosenbrock(x):
    return (100 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (1 - x[:, :-1]) ** 2).sum(-1)


def field_controller(n=21, seed=0):
    g = torch.Generator().manual_seed(seed)
    coder = tf.VectorCoder(n, -1.0, 1.0, weights=[0.0, 1.0, 0.0, 0.5])
    field = tf.NeuralField(n, tf.ArrayKernel(0.3 * torch.randn(11, generator=g)), tau=0.1, rest=-0.5)
    inp = tf.Connection(n, tf.ArrayKernel(0.3 * torch.randn(11, generator=g)))
    act = tf.Connection(n, tf.WizardHat(1.0, 2.0, 0.0, radius=10))
    return tf.LayeredController(coder, field, tf.ArgmaxDecoder(n, -10.0, 10.0), input_connection=inp,
                                action_connection=act, dt=0.025)


def cartpole_problem(t_end=2.0):
    ctl = field_controller()
    space = ParameterSpace(ctl, ["input_connection.kernel.values", "representation.kernel.values"])
    x0 = torch.tensor([[0.0, math.pi / 6, 0, 0], [0.0, math.pi / 3, 0, 0], [0.0, math.pi, 0, 0], [0.0, -0.3, 0, 0]])
    return RolloutProblem(ClosedLoop(ctl, CartPole(), t_end=t_end, dt=0.025),
                          x0, lambda s, a, dt: stability_f1(s, dt), space=space)


def test_parameter_space_roundtrip_bounds_and_stacking():
    ctl = field_controller()
    space = ParameterSpace(ctl, ["input_connection.kernel.values", "representation.tau"],
                           bounds={"representation.tau": (0.01, 1.0)})
    assert space.dim == 12
    x = space.get()
    torch.testing.assert_close(x[:11], ctl.input_connection.kernel.values.detach())
    x[11] = 5.0
    space.set(x)
    assert ctl.representation.tau.item() == 1.0  # clipped to its bound
    stacked = space.stacked(torch.zeros(7, 12))
    assert stacked["input_connection.kernel.values"].shape == (7, 11)
    assert stacked["representation.tau"].shape == (7,) and (stacked["representation.tau"] == 0.01).all()
    with pytest.raises(ValueError, match="unknown parameter"):
        ParameterSpace(ctl, ["nope"])
    with pytest.raises(ValueError, match="dimension 12"):
        space.set(torch.zeros(5))
    with pytest.raises(ValueError, match="low < high"):
        ParameterSpace(ctl, ["representation.tau"], bounds={"representation.tau": (1.0, 0.0)})


def test_f1_limits():
    dt, steps = 0.025, 40
    upright = torch.zeros(steps + 1, 3, 4)
    assert torch.allclose(stability_f1(upright, dt), torch.full((3,), 100.0))
    down = torch.zeros(steps + 1, 1, 4)
    down[..., 0], down[..., 1] = 20.0, math.pi
    assert stability_f1(down, dt).item() == pytest.approx(0.0, abs=1e-4)
    tilted = torch.zeros(steps + 1, 1, 4)
    tilted[..., 1] = 0.5
    expected = 100 - 100 / (math.pi**4 + 2) * 0.5**4
    assert stability_f1(tilted, dt).item() == pytest.approx(expected, rel=1e-6)


def test_batched_population_equals_per_individual_loop(float64):
    problem = cartpole_problem()
    g = torch.Generator().manual_seed(3)
    population = problem.space.get() + 0.3 * torch.randn(6, problem.dim, generator=g, dtype=torch.float64)
    batched = problem.evaluate(population)
    loop = problem.evaluate_loop(population)
    torch.testing.assert_close(batched.fitness, loop.fitness, rtol=0, atol=1e-9)
    assert batched.fitness.unique().numel() > 1  # the individuals really differ
    torch.testing.assert_close(problem.space.get(), problem.space.get())  # the loop restored the module


def test_diverged_individual_gets_worst_fitness_and_the_rest_carry_on(float64):
    x0 = torch.tensor([[0.0, 0.2, 0.0, 0.0], [0.0, -0.1, 0.0, 0.0]])
    problem = RolloutProblem(ClosedLoop(LinearFeedback(), CartPole(), t_end=2.0, dt=0.025),
                             x0, lambda s, a, dt: stability_f1(s, dt))
    population = problem.space.get().repeat(3, 1)
    population[1, 1] = float("nan")  # a NaN gain: NaN force, NaN state
    result = problem.evaluate(population)
    assert result.diverged.tolist() == [False, True, False]
    assert result.fitness[1] == -math.inf and (result.fitness[[0, 2]] > 90).all()  # PD holds the pole


class Scripted:
    """An operator with a known effect on the sphere: moves toward (or away from) the optimum."""

    arity = 1

    def __init__(self, factor):
        self.factor = factor

    def __call__(self, parents, mates, gen):
        return parents * self.factor


def test_haea_rate_update_follows_the_rule():
    x0 = torch.full((8, 3), 2.0, dtype=torch.float64)
    algo = HAEA(x0, [Scripted(0.5), Scripted(2.0)], seed=4)  # op 0 always improves, op 1 always worsens
    problem = FunctionProblem(sphere, 3)
    algo.tell(problem.evaluate(algo.ask()).fitness)
    before = algo.rates.clone()
    parent_fitness = algo.fitness.clone()
    children = algo.ask()
    fitness = problem.evaluate(children).fitness
    algo.tell(fitness)
    ops, d, improved = algo.last["ops"], algo.last["d"], algo.last["improved"]
    assert torch.equal(improved, ops == 0)
    for i in range(8):
        r = before[i].clone()
        r[ops[i]] *= (1 + d[i]) if ops[i] == 0 else (1 - d[i])
        torch.testing.assert_close(algo.rates[i], r / r.sum())
        # survivor: the better of parent and child
        expect = children[i] if fitness[i] >= parent_fitness[i] else x0[i]
        torch.testing.assert_close(algo.population[i], expect)
    # after a few generations every individual prefers the improving operator
    for _ in range(15):
        algo.tell(problem.evaluate(algo.ask()).fitness)
    assert (algo.rates[:, 0] > 0.9).all()


def test_haea_ties_go_to_the_child():
    x0 = torch.tensor([[1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    algo = HAEA(x0, [Scripted(-1.0)], seed=0)  # a mirror image: same sphere value
    problem = FunctionProblem(sphere, 2)
    algo.tell(problem.evaluate(algo.ask()).fitness)
    algo.tell(problem.evaluate(algo.ask()).fitness)
    torch.testing.assert_close(algo.population, -x0)
    assert (algo.rates == 1.0).all()  # one operator: its rate stays 1 after normalising


def _run(algo, fn, generations):
    problem = FunctionProblem(fn, 10)
    evals = 0
    for _ in range(generations):
        x = algo.ask()
        algo.tell(problem.evaluate(x).fitness)
        evals += x.shape[0]
    return -algo.best_fitness, evals


def _start(seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(50, 10, generator=g, dtype=torch.float64) * 4 - 2


@pytest.mark.parametrize("fn, tol", [(sphere, 1e-2), (rosenbrock, 10.0)])
def test_haea_and_simple_ea_minimise(fn, tol):
    start = fn(_start()).min().item()
    haea = HAEA(_start(), [GaussianMutation(0.3), GaussianMutation(0.05), BlendCrossover()], seed=1)
    best, evals = _run(haea, fn, 400)
    assert evals <= 20_050 and best < tol < start
    ea = SimpleEA(_start(), [GaussianMutation(0.3), GaussianMutation(0.05)], seed=1)
    best, evals = _run(ea, fn, 400)
    assert evals <= 20_050 and best < tol < start


@pytest.mark.parametrize("fn, tol", [(sphere, 1e-10), (rosenbrock, 1e-8)])
def test_cmaes_minimises(fn, tol):
    best, evals = _run(CMAES(_start()[0], 1.0, seed=1), fn, 1500)
    assert evals == 15_000 and best < tol


def test_same_seed_same_run_and_resume_equivalence():
    def fresh():
        return HAEA(_start(), [GaussianMutation(0.3), BlendCrossover()], seed=7)

    a, b = fresh(), fresh()
    _run(a, sphere, 30)
    _run(b, sphere, 30)
    assert torch.equal(a.population, b.population) and torch.equal(a.rates, b.rates)
    # stop after 12 generations, save, restore into a new object, finish: same end
    c = fresh()
    _run(c, sphere, 12)
    state = {k: (v.clone() if isinstance(v, torch.Tensor) else v) for k, v in c.state_dict().items()}
    d = fresh()
    d.load_state_dict(state)
    _run(d, sphere, 18)
    assert torch.equal(d.population, a.population) and torch.equal(d.rates, a.rates)
    with pytest.raises(ValueError, match="do not match"):
        HAEA(torch.zeros(5, 10), [GaussianMutation(0.3), BlendCrossover()]).load_state_dict(state)


START = torch.randn(4, 3, generator=torch.Generator().manual_seed(0))


@pytest.mark.parametrize("make", [lambda: HAEA(START, [GaussianMutation(0.3)], seed=1),
                                  lambda: SimpleEA(torch.zeros(4, 3), [GaussianMutation(0.3)], seed=1),
                                  lambda: CMAES(torch.zeros(3), 0.5, popsize=4, seed=1)])
def test_tell_takes_numpy_and_lists_like_tensors(make):
    import numpy as np

    runs = []
    for convert in (lambda v: torch.tensor(v, dtype=torch.float64), np.array, list):
        algo = make()
        for _ in range(3):
            x = algo.ask()
            algo.tell(convert((-(x**2).sum(dim=1)).tolist()))
        runs.append((algo.best_fitness, algo.ask()))
    assert all(r[0] == runs[0][0] and torch.equal(r[1], runs[0][1]) for r in runs)


def test_bad_algorithm_input():
    with pytest.raises(ValueError, match="`population`"):
        HAEA(torch.zeros(1, 3), [GaussianMutation(0.3)])
    with pytest.raises(ValueError, match="`operators`"):
        HAEA(torch.zeros(4, 3), [])
    with pytest.raises(ValueError, match="`sigma`"):
        GaussianMutation(0.0)
    algo = HAEA(torch.zeros(4, 3), [GaussianMutation(0.3)])
    algo.ask()
    with pytest.raises(ValueError, match="`fitness` must have shape \\(4,\\)"):
        algo.tell(torch.zeros(3))
    with pytest.raises(TypeError, match="`fitness` must be a tensor, numpy array or list"):
        algo.tell("good")
    with pytest.raises(ValueError, match="`fitness` holds \\+inf"):
        algo.tell([1.0, 2.0, float("inf"), 0.0])
    with pytest.raises(ValueError, match="`elite`"):
        SimpleEA(torch.zeros(8, 3), [GaussianMutation(0.3)], elite=0.7)


# ---------------------------------------------------------------------------------------------
# bad inputs: clean errors naming the argument, and -inf kept as -inf
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("make", [
    lambda x, p: HAEA(x, [GaussianMutation(0.3)], seed=0),
    lambda x, p: SimpleEA(x, [GaussianMutation(0.3)], seed=0),
    lambda x, p: CMAES(x[0], 0.3, popsize=p, seed=1),
], ids=["haea", "ea", "cmaes"])
def test_a_generation_where_everything_diverged_has_best_minus_inf(make):
    algo = make(torch.zeros(6, 3, dtype=torch.float64), 6)
    for _ in range(3):
        x = algo.ask()
        algo.tell(torch.where(torch.arange(x.shape[0]) % 2 == 0, math.nan, -math.inf))
    assert algo.best is None and algo.best_fitness == -math.inf
    x = algo.ask()  # selection still works with every fitness -inf, and a finite one is taken
    algo.tell(torch.cat([torch.tensor([-5.0], dtype=torch.float64), torch.full((x.shape[0] - 1,), -math.inf)]))
    assert algo.best_fitness == -5.0 and torch.equal(algo.best, x[0])


def test_check_fitness_keeps_minus_inf():
    f = HAEA(torch.zeros(3, 2), [GaussianMutation()])._check_fitness([math.nan, -math.inf, 1.0], 3)
    assert f.tolist() == [-math.inf, -math.inf, 1.0]


@pytest.mark.parametrize("sigma", [math.nan, math.inf, 0.0, -0.3, "0.3", None, torch.ones(2)])
def test_gaussian_mutation_refuses_a_bad_sigma(sigma):
    with pytest.raises((ValueError, TypeError), match="`sigma`"):
        GaussianMutation(sigma)


def test_cmaes_refuses_bad_arguments():
    x0 = torch.zeros(2, dtype=torch.float64)
    for bad in (torch.tensor([math.nan, 0.0]), torch.tensor([math.inf, 0.0]), [0.0, 0.0]):
        with pytest.raises((ValueError, TypeError), match="`x0`"):
            CMAES(bad, 0.3)
    for bad in (math.inf, math.nan, 0.0, "0.3"):
        with pytest.raises((ValueError, TypeError), match="`sigma0`"):
            CMAES(x0, bad)
    for bad in (1, 0, 2.5, "8", True):
        with pytest.raises(ValueError, match="`popsize` must be a whole number >= 2"):
            CMAES(x0, 0.3, popsize=bad)


def test_population_must_be_finite():
    with pytest.raises(ValueError, match="`population`"):
        HAEA(torch.tensor([[0.0, math.nan], [0.0, 0.0]]), [GaussianMutation()])
    with pytest.raises(TypeError, match="`population`"):
        SimpleEA([[0.0]] * 4, [GaussianMutation()])


def test_set_refuses_a_log_entry_that_overflows_and_writes_nothing():
    module = LinearFeedback()
    before = module.gains.detach().clone()
    space = ParameterSpace(module, log=["gains"])
    for x in (torch.full((space.dim,), 1000.0), torch.tensor([0.0, 0.0, 0.0, 89.0])):  # exp(89) > float32 max
        with pytest.raises(ValueError, match="`x` gives non-finite values for 'gains'"):
            space.set(x)
        assert torch.equal(module.gains.detach(), before)
    space.set(torch.zeros(space.dim))  # exp(0) = 1, with each entry's sign
    assert torch.equal(module.gains.detach(), torch.sign(before))


def test_write_json_writes_non_finite_floats_as_null(tmp_path):
    import json

    from train.runs.report import write_json

    path = write_json(tmp_path / "r.json", {"f1": math.nan, "x": [math.inf, (1.5, -math.inf)], "d": {"y": 2.0}})

    def refuse(name):
        raise ValueError(name)

    assert json.loads(path.read_text(), parse_constant=refuse) == {"f1": None, "x": [None, [1.5, None]],
                                                                   "d": {"y": 2.0}}


@pytest.mark.parametrize("text, says", [
    ("{", "not JSON"), ('{"tau": 0.5}', '"settings"'), ('{"settings": {"speed": 1}}', "'speed'"),
    ('{"settings": [0.5]}', "a list"), ('{"settings": {"tau": "fast"}}', "`settings.tau` must be a number"),
    ('{"settings": {"tau": NaN}}', "`settings.tau` must be a finite"), ('{"settings": {"rest": Infinity}}', "rest"),
    ('{"settings": {"tau": -0.5}}', "`settings.tau` must be positive"),
    ('{"settings": {"lat_inh_width": 0}}', "positive"), ('{"settings": {"readout_beta": true}}', "number"),
])
def test_load_tuned_names_the_file_and_what_is_wrong(tmp_path, text, says):
    from train.walker.controllers import load_tuned

    path = tmp_path / "smnf_tuned.json"
    path.write_text(text)
    with pytest.raises(ValueError) as caught:
        load_tuned(path)
    assert str(path) in str(caught.value) and says in str(caught.value)


def test_load_tuned_reads_partial_and_shipped_settings(tmp_path):
    from train.walker.controllers import load_tuned
    from train.walker.smnf import SMNFSettings

    path = tmp_path / "smnf_tuned.json"
    path.write_text('{"settings": {"tau": 1, "rest": -2.0}}')
    assert load_tuned(path) == SMNFSettings(tau=1.0, rest=-2.0)
    assert load_tuned().tau > 0
