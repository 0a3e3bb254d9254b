"""A resume reads a checkpoint whose digest is good only if its content is a run's, and only
with the log that matches it; each refusal names the file and changes nothing in the run."""

import math

import pytest
import torch
from conftest import LinearFeedback

from plants import CartPole
from train import fit
from train.problems.fitness import stability_f1
from train.problems.rollout import ClosedLoop
from train.runs.checkpoint import CheckpointError, decode, encode

STARTS = [[0.0, 0.3, 0.0, 0.0], [0.0, -0.2, 0.0, 0.5]]


def f1(states, actions, dt):
    return stability_f1(states, dt)


def _fit(out, generations, resume=False):
    return fit(ClosedLoop(LinearFeedback(), CartPole(), t_end=0.5, dt=0.025), torch.tensor(STARTS), fitness=f1,
               method="haea", generations=generations, population=4, out=out, resume=resume)


@pytest.fixture
def run(tmp_path, float64):
    _fit(tmp_path, 2)
    return tmp_path


def _rewrite(path, change):
    payload = decode(path.read_bytes(), path)
    payload.pop("format")
    change(payload)
    path.write_bytes(encode(payload))  # a valid digest over the changed content


def _nan_population(p):
    p["trainer"]["population"][0, 0] = math.nan


CONTENT = [
    (lambda p: p.pop("trainer"), "no 'trainer'"),
    (lambda p: p.update(generation=-2), "generation -2"),
    (lambda p: p.update(generation=True), "'generation' is a bool"),
    (lambda p: p.update(rng=torch.zeros(4)), "'rng' is a float"),
    (_nan_population, r"NaN in trainer\['population'\]"),
    (lambda p: p["trainer"].pop("rates"), r"does not fit this run \(KeyError"),
    (lambda p: p["module"].update(gains=torch.zeros(7)), r"does not fit this run \(RuntimeError"),
]


@pytest.mark.parametrize("change, says", CONTENT)
def test_a_checkpoint_with_a_valid_digest_but_bad_content_is_refused(run, change, says):
    _rewrite(run / "checkpoint.pt", change)
    log = (run / "log.jsonl").read_text()
    with pytest.raises(CheckpointError, match=says) as refused:
        _fit(run, 4, resume=True)
    assert str(run / "checkpoint.pt") in str(refused.value)
    assert (run / "log.jsonl").read_text() == log


def _cut(path):
    text = path.read_text()
    path.write_text(text[:len(text) - 20])


LOGS = [
    (lambda log: log.unlink(), "is missing, though its checkpoint holds 2"),
    (lambda log: log.write_text(log.read_text().splitlines(keepends=True)[0]), "holds 1 generation"),
    (_cut, "line 2 is not a JSON record"),
    (lambda log: log.write_text("".join(reversed(log.read_text().splitlines(keepends=True)))),
     "line 1 is not generation 1's record"),
]


@pytest.mark.parametrize("change, says", LOGS)
def test_a_log_that_does_not_match_its_checkpoint_is_refused(run, change, says):
    change(run / "log.jsonl")
    with pytest.raises(CheckpointError, match=says) as refused:
        _fit(run, 4, resume=True)
    assert str(run / "log.jsonl") in str(refused.value)


def test_a_log_one_generation_ahead_of_its_checkpoint_resumes(run):
    """A kill between a generation's log line and its checkpoint leaves one line more: dropped."""
    log = run / "log.jsonl"
    lines = log.read_text().splitlines(keepends=True)
    log.write_text("".join(lines) + lines[-1].replace('"generation": 2', '"generation": 3')[:-10])  # cut short
    result = _fit(run, 3, resume=True)
    assert result.generations == 3 and [r["generation"] for r in result.log] == [1, 2, 3]
