"""Ray workers: sliced evaluation equals one process, runs and resume, lost workers, bad input, the CLI."""

import json
import math
import os
import sys
import time
from pathlib import Path

import pytest
import torch

import torchfield as tf
from plants import CartPole
from train.problems.fitness import stability_f1
from train.problems.params import ParameterSpace
from train.problems.problem import FunctionProblem, RolloutProblem
from train.problems.rollout import ClosedLoop
from train.runs.checkpoint import load_checkpoint
from train.runs.methods import make_trainer
from train.runs.runner import run

ray = pytest.importorskip("ray")

from train.runs.distributed import RayEvaluation, WorkerLost, distributed, in_process  # noqa: E402

pytestmark = pytest.mark.xdist_group("ray")


@pytest.fixture(scope="module", autouse=True)
def ray_session():
    """One local Ray session for the module (4 logical CPUs: two evaluations of 2 workers fit)."""
    ray.init(num_cpus=4, include_dashboard=False, log_to_driver=False, configure_logging=False)
    # the problems below are defined in this module, which the workers cannot import: send them by value
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield
    ray.cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    ray.shutdown()


def field_problem(t_end=0.5):
    g = torch.Generator().manual_seed(0)
    n = 11
    field = tf.NeuralField(n, tf.ArrayKernel(0.3 * torch.randn(6, generator=g)), tau=0.1, rest=-0.5)
    ctl = tf.LayeredController(tf.VectorCoder(n, -1.0, 1.0, weights=[0.0, 1.0, 0.0, 0.5]), field,
                               tf.ArgmaxDecoder(n, -10.0, 10.0),
                               input_connection=tf.Connection(n, tf.ArrayKernel(0.3 * torch.randn(6, generator=g))),
                               action_connection=tf.Connection(n, tf.WizardHat(1.0, 2.0, 0.0, radius=5)), dt=0.025)
    space = ParameterSpace(ctl, ["input_connection.kernel.values", "representation.kernel.values"])
    x0 = torch.tensor([[0.0, 0.3, 0.0, 0.0], [0.0, -0.2, 0.0, 0.0], [0.0, 2.0, 0.0, 0.0]])
    return RolloutProblem(ClosedLoop(ctl, CartPole(), t_end=t_end, dt=0.025),
                          x0, lambda s, a, dt: stability_f1(s, dt), space=space)


def population(problem, p=7, seed=1):
    pop = problem.space.get().double() + 0.5 * torch.randn(p, problem.dim, dtype=torch.float64,
                                                           generator=torch.Generator().manual_seed(seed))
    pop[3, 2] = math.nan  # an individual with a NaN parameter: diverged, on whichever worker it lands
    return pop


def sphere(x):
    return (x ** 2).sum(dim=1)


class NoisySphere(FunctionProblem):
    """A sphere plus one noise draw shared by the whole population: evaluation uses torch's RNG."""

    def __init__(self):
        super().__init__(lambda x: sphere(x) + torch.rand(()), dim=3)


class DiesOnce(FunctionProblem):
    """The sphere; the first worker to evaluate while ``flag`` is missing creates it and dies."""

    def __init__(self, flag: Path, *, always: bool = False):
        super().__init__(sphere, dim=3)
        self.flag, self.always, self.home = flag, always, os.getpid()

    def evaluate(self, population):
        if os.getpid() != self.home:
            if self.always and self.flag.exists():
                os._exit(3)
            if not self.always:
                try:  # made exclusively: of two workers that find it missing at once, one dies
                    os.close(os.open(self.flag, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
                except FileExistsError:
                    pass
                else:
                    os._exit(3)
        return super().evaluate(population)


def stripped(log):
    return [{k: v for k, v in h.items() if k != "seconds"} for h in log]


def test_sliced_evaluation_equals_one_process_bit_for_bit():
    problem = field_problem()
    pop = population(problem)
    reference = problem.evaluate(pop)
    assert reference.diverged[3] and not reference.diverged[[0, 1, 2, 4, 5, 6]].any()
    with RayEvaluation(problem, workers=3) as evaluated:  # slices of 3, 2 and 2
        assert evaluated.dim == problem.dim and evaluated.space is problem.space
        out = evaluated.evaluate(pop)
        assert torch.equal(out.fitness, reference.fitness) and torch.equal(out.diverged, reference.diverged)
        # fewer individuals than workers: one slice each, still in order
        small = evaluated.evaluate(pop[:2])
        assert torch.equal(small.fitness, reference.fitness[:2])
        pids = ray.get([a.pid.remote() for a in evaluated._actors])
        assert len(set(pids)) == 3 and os.getpid() not in pids
        with pytest.raises(ValueError, match="population"):  # the problem's own error, raised here
            evaluated.evaluate(pop[:, :2])


def test_the_random_state_travels_with_each_slice():
    problem = NoisySphere()
    pop = torch.randn(5, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    torch.manual_seed(7)
    reference = [problem.evaluate(pop).fitness for _ in range(2)]
    after = torch.get_rng_state()
    with RayEvaluation(problem, workers=2) as evaluated:
        torch.manual_seed(7)
        out = [evaluated.evaluate(pop).fitness for _ in range(2)]
        assert torch.equal(torch.get_rng_state(), after)  # this process's generator moved as in one process
    assert all(torch.equal(a, b) for a, b in zip(out, reference))
    assert not torch.equal(out[0], out[1])  # the noise did change between generations


def test_runs_on_workers_equal_one_process_and_resume_exactly(tmp_path):
    methods = ("haea", "cmaes")  # a trainer of its own population, and one sampling from a distribution

    def trainer(problem, method):
        return make_trainer(problem, method, seed=2, population=7)

    def config(method):
        return {"method": method, "seed": 2, "population": 7}

    full = {m: run(trainer(field_problem(), m), generations=4, out=tmp_path / m / "one", config=config(m),
                   progress=False) for m in methods}
    with distributed(field_problem(), workers=2) as evaluated:
        for m in methods:
            spread = run(trainer(evaluated, m), generations=4, out=tmp_path / m / "two", config=config(m),
                         progress=False)
            assert stripped(spread["log"]) == stripped(full[m]["log"]), m
            assert spread["best"] == full[m]["best"] and torch.equal(spread["best_vector"], full[m]["best_vector"])
            run(trainer(evaluated, m), generations=2, out=tmp_path / m / "split", config=config(m), progress=False)
    with distributed(field_problem(), workers=2) as evaluated:  # fresh workers, as a new process would have
        for m in methods:
            resumed = run(trainer(evaluated, m), generations=4, out=tmp_path / m / "split", config=config(m),
                          resume=True, progress=False)
            assert stripped(resumed["log"]) == stripped(full[m]["log"]) and resumed["best"] == full[m]["best"], m


def test_a_worker_that_dies_once_is_replaced_and_the_result_unchanged(tmp_path):
    flag = tmp_path / "died"
    flag.touch()  # nobody dies until it is removed
    problem = DiesOnce(flag)
    pop = torch.randn(6, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    with RayEvaluation(problem, workers=2) as evaluated:
        assert torch.equal(evaluated.evaluate(pop).fitness, -sphere(pop)) and evaluated.replaced == 0
        before = ray.get([a.pid.remote() for a in evaluated._actors])
        flag.unlink()
        out = evaluated.evaluate(pop)
        after = ray.get([a.pid.remote() for a in evaluated._actors])
        assert flag.exists() and evaluated.replaced == 1
        assert len(set(before) & set(after)) == 1  # one actor is new, the other kept
        assert torch.equal(out.fitness, -sphere(pop))
        assert torch.equal(evaluated.evaluate(pop).fitness, -sphere(pop))  # and the next generation runs


def test_a_worker_that_keeps_dying_stops_the_run_and_keeps_its_checkpoint(tmp_path):
    flag, out = tmp_path / "die", tmp_path / "run"
    config = {"method": "haea", "seed": 0}

    def trainer(problem):
        return make_trainer(problem, "haea", seed=0, population=6, start=torch.ones(6, 3, dtype=torch.float64))

    class Sphere(FunctionProblem):  # the module run() saves and restores
        def __init__(self):
            super().__init__(sphere, dim=3)
            self.controller = torch.nn.Linear(1, 3)
            self.space = ParameterSpace(self.controller, ["bias"])

    reference = run(trainer(Sphere()), generations=4, config=config, progress=False)
    problem = DiesOnce(flag, always=True)
    tuned = Sphere()
    problem.controller, problem.space = tuned.controller, tuned.space
    with RayEvaluation(problem, workers=2) as evaluated:
        run(trainer(evaluated), generations=2, out=out, config=config, progress=False)
        saved = (out / "checkpoint.pt").read_bytes()
        flag.touch()
        with pytest.raises(WorkerLost, match="died twice.*checkpoint"):
            run(trainer(evaluated), generations=4, out=out, config=config, resume=True, progress=False)
        assert (out / "checkpoint.pt").read_bytes() == saved
        assert load_checkpoint(out / "checkpoint.pt", config=config)["generation"] == 2
        assert evaluated.replaced == 2  # the retry's actor, and a live one left for what follows
        flag.unlink()
        resumed = run(trainer(evaluated), generations=4, out=out, config=config, resume=True, progress=False)
    assert stripped(resumed["log"]) == stripped(reference["log"])


@pytest.mark.parametrize("workers", [0, -2, 1.5, True, "2"])
def test_a_bad_worker_count_is_refused(workers):
    with pytest.raises(ValueError, match="workers"):
        RayEvaluation(field_problem(), workers=workers)


def test_a_closed_evaluation_and_a_boolean_start_timeout_are_refused():
    """After close() (the end of its `with`), evaluate shipped the problem again: in a session the
    object had shut down, `ray.put` opened a default one of all CPUs, with actors nobody stopped."""
    with pytest.raises(ValueError, match="`start_timeout` must be a positive number"):
        RayEvaluation(FunctionProblem(sphere, dim=3), workers=1, start_timeout=True)
    with RayEvaluation(FunctionProblem(sphere, dim=3), workers=1) as evaluated:
        assert evaluated.evaluate(torch.ones(2, 3, dtype=torch.float64)).fitness.tolist() == [-3.0, -3.0]
    with pytest.raises(ValueError, match="this RayEvaluation is closed"):
        evaluated.evaluate(torch.ones(2, 3, dtype=torch.float64))
    assert not evaluated._actors  # nothing was started again

def test_an_address_that_does_not_answer_is_refused_quickly():
    start = time.perf_counter()
    with pytest.raises(ValueError, match="--ray-address 127.0.0.1:1: nothing answers"):
        RayEvaluation(FunctionProblem(sphere, dim=3), address="127.0.0.1:1")
    with pytest.raises(ValueError, match="--ray-address must be host:port"):
        RayEvaluation(FunctionProblem(sphere, dim=3), address="nowhere")
    assert time.perf_counter() - start < 5


def test_a_problem_that_cannot_be_pickled_is_refused_with_the_reason():
    import threading

    problem = FunctionProblem(sphere, dim=3)
    problem.lock = threading.Lock()
    with RayEvaluation(problem, workers=1) as evaluated:
        with pytest.raises(TypeError, match=r"cannot be sent to Ray workers \(cannot pickle '_thread.lock'"):
            evaluated.evaluate(torch.zeros(2, 3))


def test_missing_ray_names_the_extra(monkeypatch, tmp_path, capsys):
    from train.__main__ import main

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    with pytest.raises(ImportError, match=r"pip install 'torchfield\[distributed\]'"):
        RayEvaluation(FunctionProblem(sphere, dim=3), workers=2)
    with pytest.raises(SystemExit) as stop:  # at the shell: one line, before any work
        main(["--generations", "1", "--workers", "2", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert stop.value.code == 2
    assert "error: evaluating on Ray workers needs ray: pip install 'torchfield[distributed]'" in err
    assert not (tmp_path / "run" / "log.jsonl").exists()


def test_bptt_steps_in_this_process_on_the_wrapped_problem():
    problem = field_problem()
    with distributed(problem, workers=1) as evaluated:
        assert in_process(evaluated) is problem
        trainer = make_trainer(evaluated, "bptt", lr=0.01)
        assert trainer.problem is problem
    with distributed(problem) as evaluated:
        assert evaluated is problem  # nothing to distribute


def test_cartpole_evolve_on_workers_equals_one_process(tmp_path, capsys):
    from train.cartpole.__main__ import main

    common = ["evolve", "--generations", "2", "--population", "6", "--t-end", "0.5", "--compile", "off",
              "--no-progress"]
    alone = main([*common, "--out", str(tmp_path / "one")])
    spread = main([*common, "--workers", "2", "--out", str(tmp_path / "two")])
    assert spread["best_f1"] == alone["best_f1"]
    logs = [[json.loads(x) for x in (tmp_path / d / "log.jsonl").read_text().splitlines()] for d in ("one", "two")]
    assert stripped(logs[0]) == stripped(logs[1]) and len(logs[0]) == 2
    assert (tmp_path / "one" / "evolved.pt").read_bytes() != b"" and torch.equal(
        torch.load(tmp_path / "one" / "evolved.pt")["representation.kernel.values"],
        torch.load(tmp_path / "two" / "evolved.pt")["representation.kernel.values"])
    capsys.readouterr()
    for bad in (["--workers", "0"], ["--workers", "-1"]):
        with pytest.raises(SystemExit) as stop:
            main([*common, *bad, "--out", str(tmp_path / "bad")])
        assert stop.value.code == 2 and "--workers: must be at least 1" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        main([*common, "--ray-address", "127.0.0.1:1", "--out", str(tmp_path / "bad")])
    assert stop.value.code == 2 and "error: --ray-address 127.0.0.1:1: nothing answers" in capsys.readouterr().err


def test_gym_pendulum_on_workers_equals_one_process(tmp_path, capsys):
    pytest.importorskip("gymnasium")
    from train.pendulum.experiments import main

    common = ["--generations", "1", "--population", "4", "--no-progress"]
    main([*common, "--out", str(tmp_path / "one")])
    main([*common, "--workers", "2", "--out", str(tmp_path / "two")])
    capsys.readouterr()
    logs = [[json.loads(x) for x in (tmp_path / d / "log.jsonl").read_text().splitlines()] for d in ("one", "two")]
    assert stripped(logs[0]) == stripped(logs[1]) and len(logs[0]) == 1


def test_cartpole_robustness_on_workers_equals_one_process():
    from train.cartpole.experiments import robustness
    from train.runs.distributed import evaluate_on

    settings = dict(t_end=2.0, thetas=4, omegas=2, wrap_angle=True)
    alone = robustness(["direct", "handtuned"], **settings)
    with evaluate_on(workers=2):
        spread = robustness(["direct", "handtuned"], **settings)
    assert spread == alone
    assert 0 < alone["success"]["direct"]["overall"] < 1  # some starts held, some not: the rows matter


def test_walker_basin_and_gain_map_split_their_starts_over_workers(tmp_path):
    from train.walker.__main__ import main

    basin = ["basin", "--controller", "osm", "--grid", "3", "--t-end", "3"]
    kmap = ["kmap", "--nodes", "3", "--t-walk", "10", "--iterations", "2"]
    results = {}
    for command in (basin, kmap):
        alone = main([*command, "--out", str(tmp_path / "one")])
        spread = main([*command, "--workers", "2", "--out", str(tmp_path / "two")])
        key = "walked" if command is basin else "kmap"
        assert spread[key] == alone[key]
        results[key] = alone[key]
    assert 0 < sum(results["walked"]) < 9  # some starts walk and some fall
    gains = [g for row in results["kmap"] for g in row]
    assert None in gains and any(g is not None and g > 0 for g in gains)  # unwalkable nodes and positive gains
