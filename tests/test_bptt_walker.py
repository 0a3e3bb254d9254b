"""Gradient training in the space's coordinates: log steps, undone steps, a guard, and the SMNF tuned by
its effort gradient through the shared runner (exact resume included)."""

import json
import math

import pytest
import torch
from test_training_path import WALK_STARTS, AffinePolicy, walk_fitness

from plants import SimplestWalker, SwingLegPD
from train.problems.params import ParameterSpace
from train.problems.problem import RolloutProblem
from train.runs.methods import make_trainer
from train.runs.runner import run
from train.search.bptt import BPTT
from train.walker.walk import Walk


def _problem(fitness=walk_fitness, log=(), starts=WALK_STARTS):
    law = AffinePolicy()
    walker = SimplestWalker(gamma=0.004, hip=SwingLegPD(law))
    space = ParameterSpace(law, ["k0", "slope"], log=list(log))
    return law, space, RolloutProblem(Walk(walker, t_end=2.0, dt=0.02), starts, fitness, space=space)


def test_a_log_entry_takes_a_relative_step(float64):
    """Adam's first step is lr times the gradient's sign (up to its eps, 1e-8 against gradients of
    about 10): on a log entry that is a factor exp(-+lr)."""
    law, space, problem = _problem(log=["k0"])
    trainer = BPTT(problem, lr=0.1, clip=None)
    k0, slope = float(law.k0.detach()), float(law.slope.detach())
    trainer.step()
    trainer.space.set(trainer.x.detach())
    ratio = float(law.k0.detach()) / k0
    assert ratio == pytest.approx(math.exp(0.1), rel=1e-7) or ratio == pytest.approx(math.exp(-0.1), rel=1e-7)
    assert abs(float(law.slope.detach()) - slope) == pytest.approx(0.1, rel=1e-7)


def test_log_coordinates_give_the_chain_rule_gradient(float64):
    law, space, problem = _problem(log=["k0"])
    trainer = BPTT(problem, lr=1e-3, clip=None)
    loss = problem.loss()
    loss.backward()
    grad = trainer._gradient()
    assert float(grad[0]) == pytest.approx(float(law.k0.grad) * float(law.k0.detach()), rel=1e-12)
    assert float(grad[1]) == pytest.approx(float(law.slope.grad), rel=1e-12)


def test_a_guard_rejects_every_proposal_that_lowers_its_fitness(float64):
    law, space, problem = _problem()
    x0 = space.get()

    class Refuses:  # a guard whose fitness falls the moment the parameters move
        controller = law

        def evaluate(self, population):
            from train.problems.problem import Evaluation
            moved = (population - x0).abs().sum(-1)
            return Evaluation(-moved, torch.zeros(population.shape[0], dtype=torch.bool))

    guard = Refuses()
    guard.space = space
    trainer = BPTT(problem, lr=0.5, clip=None, guard=guard, tries=3)
    info = trainer.step()
    assert info["rejected"] == 3 and info["lr"] == 0.5 / 8
    torch.testing.assert_close(space.get(), x0, rtol=0, atol=0)
    assert all(not s for s in trainer.optimizer.state.values())  # Adam's moments went back too


def test_the_line_search_halves_until_the_rollout_stays_finite(float64):
    """Proposals further than 0.1 from the start diverge: lr 0.4 -> 0.2 -> 0.1 is taken on the third try."""
    law, space, problem = _problem()
    x0 = space.get().clone()
    fitness_of = problem._score

    def guarded_fitness(outputs, rollouts):
        far = float((space.get() - x0).abs().max()) > 0.1 + 1e-9
        value = fitness_of(outputs, rollouts)
        return torch.full_like(value, -math.inf) if far else value

    problem._score = guarded_fitness
    trainer = BPTT(problem, lr=0.4, clip=None)
    info = trainer.step()
    assert info["rejected"] == 2 and info["lr"] == pytest.approx(0.1)
    assert float((space.get() - x0).abs().max()) == pytest.approx(0.1, rel=1e-6)
    trainer.step()  # the next step starts from the accepted point, at most 0.1 away: all further ones fail
    assert float((space.get() - x0).abs().max()) <= 0.1 + 1e-9


def test_guard_must_share_the_module_and_space(float64):
    _, _, problem = _problem()
    _, _, other = _problem()
    with pytest.raises(ValueError, match="guard"):
        BPTT(problem, guard=other)
    with pytest.raises(ValueError, match="guard"):
        make_trainer(problem, "cmaes", guard=problem)


def test_a_guarded_run_resumes_exactly(tmp_path, float64):
    def trained(out, generations, resume=False):
        law, space, problem = _problem(log=["k0"])
        _, _, guard = _problem(log=["k0"])
        guard = RolloutProblem(Walk(problem.rollout.plant, t_end=1.0, dt=0.02),
                               WALK_STARTS[:1], lambda r, dt: -1e3 * r.fallen.double(), space=space)
        trainer = BPTT(problem, lr=0.2, clip=None, guard=guard)
        return run(trainer, generations=generations, out=out, config={"k": 1}, resume=resume, progress=False)

    whole = trained(tmp_path / "whole", 4)
    trained(tmp_path / "part", 2)
    resumed = trained(tmp_path / "part", 4, resume=True)
    torch.testing.assert_close(resumed["best_vector"], whole["best_vector"], rtol=0, atol=0)
    assert resumed["log"][2:] and [{k: v for k, v in e.items() if k != "seconds"} for e in resumed["log"]] == \
        [{k: v for k, v in e.items() if k != "seconds"} for e in whole["log"]]


def test_smnf_bptt_tuning_lowers_the_effort_and_keeps_the_check_points(tmp_path, float64):
    from train.walker.gainmap import load_map
    from train.walker.tuning import tune

    report = tune(load_map(), method="bptt", generations=2, lr=0.1, t_end=2.0, t_check=1.0, dt=0.05, every=8,
                  out=tmp_path, progress=False)
    assert report["tuned"]["effort"] < report["hand_set"]["effort"]
    assert report["tuned"]["lost"] == 0
    log = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [e["generation"] for e in log] == [1, 2] and all(math.isfinite(e["grad_norm"]) for e in log)
    saved = json.loads((tmp_path / "smnf_tuned.json").read_text())
    assert saved["config"]["method"] == "bptt" and saved["config"]["lr"] == 0.1


def test_a_tuning_run_can_start_from_another_runs_result(tmp_path, float64):
    from train.walker.__main__ import main as walker_main
    from train.walker.controllers import load_tuned
    from train.walker.gainmap import load_map
    from train.walker.tuning import V0, tune, walks_from

    small = dict(t_end=2.0, t_check=1.0, dt=0.05, every=8, progress=False)
    first = tune(load_map(), method="bptt", generations=1, lr=0.1, out=tmp_path / "grad", **small)
    start = load_tuned(tmp_path / "grad" / "smnf_tuned.json")
    assert first["tuned"]["effort"] < first["hand_set"]["effort"]  # the start is not the hand-set setting
    second = tune(load_map(), method="bptt", generations=1, lr=0.1, out=tmp_path / "more", start=start, **small)
    log = [json.loads(line) for line in (tmp_path / "more" / "log.jsonl").read_text().splitlines()]
    _, effort = walks_from(start, load_map(), torch.tensor([V0]), t_end=2.0, dt=0.05)
    assert -log[0]["mean"] == pytest.approx(float(effort[0]), rel=1e-9)  # the second run began at the first's result
    assert second["hand_set"] == first["hand_set"]  # judged against the hand-set setting all the same
    assert second["config"]["start"]["tau"] == start.tau
    assert second["tuned"]["effort"] <= first["tuned"]["effort"]
    with pytest.raises(TypeError, match="`start` must be SMNFSettings"):
        tune(load_map(), generations=0, out=tmp_path / "bad", start={"tau": 1.0}, **small)
    with pytest.raises(SystemExit) as stop:
        walker_main(["tune", "--start", str(tmp_path / "missing.json"), "--out", str(tmp_path / "cli")])
    assert stop.value.code == 2
