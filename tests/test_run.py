"""BPTT gradients, the shared entry point, determinism, resume, Ctrl-C and checkpoint errors."""

import json
import math

import pytest
import torch

import torchfield as tf
from plants import CartPole
from train.problems.fitness import stability_f1
from train.problems.params import ParameterSpace
from train.problems.problem import RolloutProblem
from train.problems.rollout import ClosedLoop
from train.runs.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from train.runs.methods import make_trainer
from train.runs.runner import run


def smooth_problem(activation=None, t_end=0.5, n=11, rest=-0.5):
    g = torch.Generator().manual_seed(0)
    coder = tf.VectorCoder(n, -1.0, 1.0, weights=[0.0, 1.0, 0.0, 0.5], mode="soft")
    field = tf.NeuralField(n, tf.ArrayKernel(0.3 * torch.randn(6, generator=g)), tau=0.1, rest=rest,
                           activation=activation or tf.Sigmoid(4.0))
    inp = tf.Connection(n, tf.ArrayKernel(0.3 * torch.randn(6, generator=g)))
    act = tf.Connection(n, tf.WizardHat(1.0, 2.0, 0.0, radius=5))
    ctl = tf.LayeredController(coder, field, tf.CentroidDecoder(n, -10.0, 10.0), input_connection=inp,
                               action_connection=act, dt=0.025)
    space = ParameterSpace(ctl, ["input_connection.kernel.values", "representation.kernel.values"])
    x0 = torch.tensor([[0.0, 0.3, 0.0, 0.0], [0.0, -0.2, 0.0, 0.0]])
    return RolloutProblem(ClosedLoop(ctl, CartPole(), t_end=t_end, dt=0.025),
                          x0, lambda s, a, dt: stability_f1(s, dt), space=space)


@pytest.mark.parametrize("rollout", [{}, {"checkpoint_every": 5}, {"truncate": 100}])
def test_bptt_gradient_matches_finite_differences(rollout, float64):
    problem = smooth_problem()
    problem.rollout.truncate = rollout.get("truncate")
    problem.rollout.checkpoint_every = rollout.get("checkpoint_every")
    values = problem.controller.representation.kernel.values
    loss = problem.loss()
    (grad,) = torch.autograd.grad(loss, values)
    eps = 1e-6
    for i in (0, 2, 5):
        with torch.no_grad():
            values[i] += eps
            up = problem.loss().item()
            values[i] -= 2 * eps
            down = problem.loss().item()
            values[i] += eps
        assert grad[i].item() == pytest.approx((up - down) / (2 * eps), rel=1e-5, abs=1e-9)
    assert grad.abs().max() > 0


def test_truncated_bptt_cuts_the_gradient(float64):
    problem = smooth_problem()
    values = problem.controller.representation.kernel.values
    (full,) = torch.autograd.grad(problem.loss(), values)
    problem.rollout.truncate = 4
    (cut,) = torch.autograd.grad(problem.loss(), values)
    assert torch.isfinite(cut).all() and not torch.allclose(full, cut)


def test_heaviside_field_trains_through_the_surrogate():
    problem = smooth_problem(activation=tf.Heaviside(beta=5.0), rest=-0.2)
    values = problem.controller.input_connection.kernel.values
    with torch.no_grad():
        values.copy_(torch.tensor([1.0, 0.6, 0.2, 0.0, -0.1, -0.1]))
        ctl, c = problem.controller, problem.controller.initial_state(2)
        for _ in range(10):
            step = ctl.act(c, problem.starts)
            c = step.state
        assert 0 < step.rates.sum() < step.rates.numel()  # a bump, not a silent or saturated field
    (grad,) = torch.autograd.grad(problem.loss(), values)
    assert torch.isfinite(grad).all() and grad.abs().sum() > 0


@pytest.mark.parametrize("method", ["haea", "ea", "cmaes", "bptt"])
def test_one_entry_point_trains_and_resumes_exactly(method, tmp_path):
    config = {"method": method, "seed": 3, "population": 8}

    def trainer():
        return make_trainer(smooth_problem(), method, seed=3, population=8, lr=0.05)

    full = run(trainer(), generations=6, out=tmp_path / "full", config=config, progress=False)
    again = run(trainer(), generations=6, out=tmp_path / "again", config=config, progress=False)
    assert [h["best"] for h in full["log"]] == [h["best"] for h in again["log"]]  # same seed, same run
    assert full["best"] >= full["log"][0]["best"]
    run(trainer(), generations=3, out=tmp_path / "split", config=config, progress=False)
    resumed = run(trainer(), generations=6, out=tmp_path / "split", config=config, resume=True, progress=False)
    strip = [{k: v for k, v in h.items() if k != "seconds"} for h in full["log"]]
    assert [{k: v for k, v in h.items() if k != "seconds"} for h in resumed["log"]] == strip
    assert resumed["best"] == full["best"]
    lines = (tmp_path / "split" / "log.jsonl").read_text().splitlines()
    assert [json.loads(x)["generation"] for x in lines] == list(range(1, 7))
    assert (tmp_path / "full" / "learning_curve.png").stat().st_size > 5000


def test_ctrl_c_checkpoints_and_resumes(tmp_path):
    config = {"method": "haea", "seed": 1}
    reference = run(make_trainer(smooth_problem(), "haea", seed=1, population=8), generations=5,
                    out=tmp_path / "ref", config=config, progress=False)
    trainer = make_trainer(smooth_problem(), "haea", seed=1, population=8)
    step, calls = trainer.step, []

    def interrupting():
        calls.append(1)
        if len(calls) == 3:  # mid-generation: the population has been asked for, then Ctrl-C
            trainer.algorithm.ask()
            raise KeyboardInterrupt
        return step()

    trainer.step = interrupting
    stopped = run(trainer, generations=5, out=tmp_path / "run", config=config, progress=False)
    assert stopped["interrupted"] and stopped["generation"] == 2
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt", config=config)["generation"] == 2
    resumed = run(make_trainer(smooth_problem(), "haea", seed=1, population=8), generations=5,
                  out=tmp_path / "run", config=config, resume=True, progress=False)
    assert resumed["best"] == reference["best"]


def test_a_second_ctrl_c_waits_for_the_last_checkpoint_and_results(tmp_path):
    import os
    import signal

    config = {"method": "haea", "seed": 1}
    trainer = make_trainer(smooth_problem(), "haea", seed=1, population=8)
    step, calls, written = trainer.step, [], []

    def interrupting():
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return step()

    def finish(result: dict) -> None:
        os.kill(os.getpid(), signal.SIGINT)  # the impatient second Ctrl-C, while results are written
        (tmp_path / "run" / "params.json").write_text(json.dumps({"generation": result["generation"]}))
        written.append(result["interrupted"])

    trainer.step = interrupting
    with pytest.raises(KeyboardInterrupt):  # delivered once everything is written
        run(trainer, generations=5, out=tmp_path / "run", config=config, progress=False, finish=finish)
    assert written == [True] and json.loads((tmp_path / "run" / "params.json").read_text()) == {"generation": 2}
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt", config=config)["generation"] == 2
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # Ctrl-C works as before afterwards


def test_bad_checkpoints_give_clear_errors(tmp_path):
    path = tmp_path / "checkpoint.pt"
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(path)
    save_checkpoint(path, {"config": {"seed": 1}, "generation": 3})
    assert load_checkpoint(path, config={"seed": 1})["generation"] == 3
    with pytest.raises(CheckpointError, match="differs in: seed"):
        load_checkpoint(path, config={"seed": 2})
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated, corrupt"):
        load_checkpoint(path)
    path.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="truncated, corrupt"):
        load_checkpoint(path)
    torch.save({"weights": torch.zeros(2)}, path)
    with pytest.raises(CheckpointError, match="not a torchfield"):
        load_checkpoint(path)


class Exploit:
    def __reduce__(self):
        return (exec, ("import pathlib; pathlib.Path('PWNED').write_text('x')",))


def test_a_malicious_checkpoint_never_runs_code(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "checkpoint.pt"
    import hashlib
    import io

    buffer = io.BytesIO()
    torch.save({"format": "torchfield-train-1", "payload": Exploit()}, buffer)
    body = buffer.getvalue()  # with a correct digest: only weights_only stands in the way
    path.write_bytes(b"torchfield-checkpoint-2 sha256=" + hashlib.sha256(body).hexdigest().encode() + b"\n" + body)
    with pytest.raises(CheckpointError, match="unsafe to load"):
        load_checkpoint(path)
    assert not (tmp_path / "PWNED").exists()
    path.write_bytes(body)  # a bare pickle is refused before it is read at all
    with pytest.raises(CheckpointError, match="not a torchfield"):
        load_checkpoint(path)
    assert not (tmp_path / "PWNED").exists()


def test_bad_config():
    problem = smooth_problem()
    with pytest.raises(ValueError, match="`method`"):
        make_trainer(problem, "sgd")
    with pytest.raises(ValueError, match="`resume` needs `out`"):
        run(make_trainer(problem, "haea", population=4), generations=1, resume=True, progress=False)
    with pytest.raises(ValueError, match="`starts`"):
        RolloutProblem(ClosedLoop(problem.controller, CartPole(), t_end=1.0, dt=0.025),
                       torch.zeros(2, 3), lambda s, a, dt: stability_f1(s, dt))
    with pytest.raises(ValueError, match="`lr`"):
        make_trainer(problem, "bptt", lr=-1.0)
    assert math.isfinite(problem.loss().item())


@pytest.mark.parametrize("method", ["haea", "ea", "cmaes"])
def test_make_trainer_refuses_a_bad_population_or_sigma(method):
    problem = smooth_problem()
    least = 4 if method == "ea" else 2
    for population in (0, -1, 2.5, "8", True, least - 1):
        with pytest.raises(ValueError, match=f"`population` must be a whole number >= {least}"):
            make_trainer(problem, method, population=population)
    for sigma in (math.nan, math.inf, 0.0, -1.0, "0.3"):
        with pytest.raises((ValueError, TypeError), match="`sigma`"):
            make_trainer(problem, method, population=4, sigma=sigma)
    make_trainer(problem, method, population=least)


def test_make_trainer_refuses_a_bad_start_lr_or_clip():
    problem = smooth_problem()
    for start in (torch.full((4, 4), math.nan, dtype=torch.float64), torch.full((4, 4), math.inf)):
        with pytest.raises(ValueError, match="`start`"):
            make_trainer(problem, "haea", start=start)
    with pytest.raises(TypeError, match="`start`"):
        make_trainer(problem, "haea", start=[[0.0] * 4] * 4)
    for lr in (math.nan, math.inf, 0.0, -1.0, "0.01"):
        with pytest.raises((ValueError, TypeError), match="`lr`"):
            make_trainer(problem, "bptt", lr=lr)
    for clip in (math.nan, math.inf, -1.0, 0.0, "1"):  # 0 is refused, not read as "no clipping"
        with pytest.raises((ValueError, TypeError), match="`clip`"):
            make_trainer(problem, "bptt", clip=clip)
    assert make_trainer(problem, "bptt", clip=None).clip is None


class Hopeless:
    """Every candidate's fitness is NaN."""

    def __init__(self):
        from train.problems.problem import FunctionProblem

        self.controller = torch.nn.Linear(3, 1, bias=False)
        self.space = ParameterSpace(self.controller)
        self.inner = FunctionProblem(lambda x: torch.full(x.shape[:1], math.nan, dtype=x.dtype), 3)

    def evaluate(self, x):
        return self.inner.evaluate(x)


@pytest.mark.parametrize("method", ["haea", "ea", "cmaes"])
def test_a_run_where_nothing_worked_logs_minus_inf_and_no_best_vector(method, tmp_path):
    result = run(make_trainer(Hopeless(), method, population=4), generations=2, out=tmp_path / "r", progress=False)
    assert result["best_vector"] is None and result["best"] == -math.inf
    assert all(h["best"] == -math.inf and h["mean"] == -math.inf and h["diverged"] > 0 for h in result["log"])
    logged = [json.loads(line) for line in (tmp_path / "r" / "log.jsonl").read_text().splitlines()]
    assert [h["best"] for h in logged] == [-math.inf, -math.inf]


def test_cli_runs_resumes_and_refuses_a_changed_config(tmp_path, capsys):
    from train.__main__ import main

    out = tmp_path / "cli"
    common = ["--population", "6", "--t-end", "0.5", "--out", str(out), "--no-progress"]
    first = main(["--generations", "2", *common])
    assert first["generations"] == 2 and (out / "checkpoint.pt").exists()
    resumed = main(["--generations", "4", "--resume", *common])
    assert resumed["generations"] == 4 and resumed["best_fitness"] >= first["best_fitness"]
    assert len((out / "log.jsonl").read_text().splitlines()) == 4
    capsys.readouterr()
    with pytest.raises(SystemExit) as refused:  # the CheckpointError becomes one line at the shell
        main(["--generations", "5", "--resume", "--sigma", "0.5", *common])
    err = capsys.readouterr().err
    assert refused.value.code == 2 and err.startswith("error: ") and "differs in: sigma" in err
    assert err.count("\n") == 1
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "--resume" in capsys.readouterr().out


def test_truncation_points_hold_with_checkpointing(float64):
    problem = smooth_problem()
    problem.rollout.truncate, problem.rollout.checkpoint_every = 10, 4
    x0 = problem.starts.clone().requires_grad_(True)
    states, _ = problem.rollout(x0)
    (grad,) = torch.autograd.grad(states[15].sum(), x0)
    assert torch.equal(grad, torch.zeros_like(grad))  # step 15 lies after the cut at step 10
    (grad,) = torch.autograd.grad(problem.rollout(x0)[0][8].sum(), x0)
    assert grad.abs().sum() > 0


def test_cmaes_is_independent_of_numpy_global_rng():
    import numpy as np

    from train.search.cmaes import CMAES

    def go(noise):
        algo = CMAES(torch.zeros(4, dtype=torch.float64), 0.5, seed=3)
        for _ in range(5):
            x = algo.ask()
            if noise:
                np.random.rand(7)
            algo.tell(-(x**2).sum(1))
        return algo

    a, b = go(False), go(True)
    assert torch.equal(a.mean, b.mean) and torch.equal(a.best, b.best)
    c = CMAES(torch.zeros(4, dtype=torch.float64), 0.5, seed=3)
    c.load_state_dict(a.state_dict())
    assert torch.equal(c.mean, a.mean)
    with pytest.raises(ValueError, match="diverged"):
        CMAES(torch.zeros(4, dtype=torch.float64), 0.5, seed=4).load_state_dict(a.state_dict())


@pytest.mark.parametrize("generations", [2.5, -3, True, 2.0, "4", None])
def test_generations_must_be_a_whole_number(generations, tmp_path):
    with pytest.raises(ValueError, match="`generations` must be a whole number >= 0"):
        run(make_trainer(smooth_problem(), "haea", population=4), generations=generations, out=tmp_path / "r",
            progress=False)
    assert not (tmp_path / "r").exists()  # refused before the folder is touched


def test_zero_generations_evaluates_only_and_labels_nothing_tuned(tmp_path):
    result = run(make_trainer(smooth_problem(), "haea", population=4), generations=0, out=tmp_path / "r",
                 progress=False)
    assert result["evaluate_only"] and result["best_vector"] is None and result["log"] == []
    assert [json.loads(x) for x in (tmp_path / "r" / "log.jsonl").read_text().splitlines()] == [
        {"generation": 0, "evaluate_only": True, "trained": False}]
    assert not (tmp_path / "r" / "checkpoint.pt").exists()
    trained = run(make_trainer(smooth_problem(), "haea", population=4), generations=1, out=tmp_path / "r",
                  overwrite=True, progress=False)
    assert not trained["evaluate_only"] and trained["log"][0]["generation"] == 1


def test_a_folder_holding_a_run_is_not_reused_silently(tmp_path):
    def trainer():
        return make_trainer(smooth_problem(), "haea", seed=1, population=4)

    first = run(trainer(), generations=2, out=tmp_path, config={"seed": 1}, progress=False)
    with pytest.raises(ValueError, match="already holds a run"):
        run(trainer(), generations=2, out=tmp_path, config={"seed": 1}, progress=False)
    again = run(trainer(), generations=2, out=tmp_path, config={"seed": 1}, overwrite=True, progress=False)
    assert again["best"] == first["best"] and len((tmp_path / "log.jsonl").read_text().splitlines()) == 2


class Counting:
    """A trainer whose state is its generation count, for the run loop alone."""

    problem = type("NoModule", (), {"controller": None})()
    best_fitness, best = 0.0, None

    def __init__(self) -> None:
        self.count = 0

    def step(self) -> dict:
        self.count += 1
        return {"best": float(self.count), "mean": 0.0, "diverged": 0}

    def state_dict(self) -> dict:
        return {"count": self.count}

    def load_state_dict(self, state: dict) -> None:
        self.count = state["count"]


def test_a_ctrl_c_inside_a_recorder_reports_the_generation_its_checkpoint_holds(tmp_path, monkeypatch):
    from train.runs import recorders

    shown = recorders.Progress.record

    def interrupted_at_three(self, record):
        if record["generation"] == 3:
            raise KeyboardInterrupt
        shown(self, record)

    monkeypatch.setattr(recorders.Progress, "record", interrupted_at_three)
    result = run(Counting(), generations=5, out=tmp_path / "run", progress=False)
    saved = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert result["interrupted"] and result["generation"] == saved["generation"] == 2
    assert saved["trainer"] == {"count": 2}
