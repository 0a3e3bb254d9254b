"""TensorBoard scalars: equal to the JSONL log, appended on resume, refused clearly when missing."""

import json
import sys
import time

import pytest
import torch

from train.runs.methods import make_trainer
from train.runs.runner import run

pytest.importorskip("tensorboard")

# the accumulator TensorBoard's server reads with (it applies a restart's purge to every summary)
from tensorboard.backend.event_processing.plugin_event_accumulator import EventAccumulator  # noqa: E402
from tensorboard.util.tensor_util import make_ndarray  # noqa: E402

from train.problems.problem import FunctionProblem  # noqa: E402
from train.runs.tensorboard_log import scalars  # noqa: E402


def read_board(folder):
    """``{tag: {step: value}}`` of every scalar TensorBoard would draw from ``folder``."""
    events = EventAccumulator(str(folder), size_guidance={"tensors": 0})
    events.Reload()
    board = {}
    for tag in events.Tags()["tensors"]:
        steps = [e.step for e in events.Tensors(tag)]
        assert len(steps) == len(set(steps)), f"{tag}: a step logged twice: {steps}"
        board[tag] = {e.step: float(make_ndarray(e.tensor_proto)) for e in events.Tensors(tag)}
    return board


def log_lines(folder):
    return [json.loads(line) for line in (folder / "log.jsonl").read_text().splitlines()]


def as_board(log):
    board = {}
    for record in log:
        for key, value in scalars(record).items():
            board.setdefault(key, {})[record["generation"]] = value
    return board


def sphere_trainer():
    class Sphere(FunctionProblem):
        def __init__(self):
            super().__init__(lambda x: (x ** 2).sum(dim=1), dim=3)
            self.controller = torch.nn.Linear(1, 3)
            from train.problems.params import ParameterSpace

            self.space = ParameterSpace(self.controller, ["bias"])

    torch.manual_seed(0)
    return make_trainer(Sphere(), "haea", seed=0, population=6, start=torch.ones(6, 3, dtype=torch.float64))


def test_the_train_command_logs_the_jsonl_numbers_as_scalars(tmp_path):
    from train.__main__ import main

    out = tmp_path / "run"
    main(["--generations", "3", "--population", "4", "--t-end", "0.25", "--no-progress", "--tensorboard",
          "--out", str(out)])
    log = log_lines(out)
    board = read_board(out / "tensorboard")
    assert set(board) == {"best", "mean", "diverged", "seconds"}
    assert board == as_board(log)  # float64: the very numbers of the log, at step = generation
    assert sorted(board["best"]) == [1, 2, 3] and all(board["seconds"][g] > 0 for g in (1, 2, 3))


def test_a_resumed_run_appends_and_replaces_what_followed_its_checkpoint(tmp_path):
    out, config = tmp_path / "run", {"method": "haea", "seed": 0}
    trainer = sphere_trainer()
    step, calls = trainer.step, []

    def fails_at_the_fourth():
        calls.append(1)
        if len(calls) == 4:
            raise RuntimeError("lost")
        if len(calls) == 3:
            time.sleep(0.05)  # the stale generation 3 takes far longer than the resumed run's
        return step()

    trainer.step = fails_at_the_fourth
    with pytest.raises(RuntimeError, match="lost"):  # generations 1-3 logged, the checkpoint at 2
        run(trainer, generations=6, out=out, config=config, checkpoint_every=2, progress=False, tensorboard=True)
    assert sorted(read_board(out / "tensorboard")["best"]) == [1, 2, 3]
    stale = read_board(out / "tensorboard")["seconds"][3]
    run(sphere_trainer(), generations=6, out=out, config=config, resume=True, progress=False, tensorboard=True)
    log = log_lines(out)
    board = read_board(out / "tensorboard")
    assert [r["generation"] for r in log] == list(range(1, 7))
    assert board == as_board(log)  # steps 1-6 once each: step 3 is the resumed run's
    assert board["seconds"][3] == log[2]["seconds"] != stale
    assert len(list((out / "tensorboard").glob("events.out.tfevents.*"))) == 2


def test_a_folder_of_its_own_and_bad_settings(tmp_path):
    board = tmp_path / "elsewhere"
    run(sphere_trainer(), generations=2, progress=False, tensorboard=board)  # no run folder needed
    assert sorted(read_board(board)["mean"]) == [1, 2]
    with pytest.raises(ValueError, match="pass `out`"):
        run(sphere_trainer(), generations=1, progress=False, tensorboard=True)
    with pytest.raises(TypeError, match="`tensorboard` must be"):
        run(sphere_trainer(), generations=1, progress=False, tensorboard=3)


def test_a_new_run_refuses_a_folder_that_holds_another_runs_scalars(tmp_path):
    """A second fresh run into the same folder purged the first run's scalars from step 1 on
    (its curves gone from TensorBoard); it is now refused before any work, while a resumed or
    overwritten run's own folder is still written."""
    board = tmp_path / "board"
    run(sphere_trainer(), generations=3, out=tmp_path / "a", progress=False, tensorboard=board)
    first = read_board(board)
    with pytest.raises(ValueError, match="`tensorboard` folder .* already holds another run's scalars"):
        run(sphere_trainer(), generations=2, out=tmp_path / "b", progress=False, tensorboard=board)
    assert not (tmp_path / "b" / "log.jsonl").exists()
    assert read_board(board) == first and sorted(first["mean"]) == [1, 2, 3]
    run(sphere_trainer(), generations=3, out=tmp_path / "c", progress=False, tensorboard=True)
    run(sphere_trainer(), generations=2, out=tmp_path / "c", progress=False, tensorboard=True, overwrite=True)
    assert read_board(tmp_path / "c" / "tensorboard") == as_board(log_lines(tmp_path / "c"))

def test_missing_tensorboard_names_the_extra_before_any_work(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # the import now fails
    with pytest.raises(ImportError, match=r"pip install 'torchfield\[tensorboard\]'"):
        run(sphere_trainer(), generations=2, out=tmp_path / "run", progress=False, tensorboard=True)
    assert not (tmp_path / "run" / "log.jsonl").exists()


def test_the_command_line_refuses_a_missing_tensorboard_in_one_line(tmp_path, monkeypatch, capsys):
    from train.__main__ import main

    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)
    with pytest.raises(SystemExit) as stop:
        main(["--generations", "1", "--tensorboard", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "pip install 'torchfield[tensorboard]'" in err and "Traceback" not in err


def test_experiment_commands_log_their_run_to_tensorboard(tmp_path):
    """A command that trains deep inside an experiment (cartpole evolve) logs its run too."""
    from train.cartpole.__main__ import main

    out = tmp_path / "evolve"
    main(["evolve", "--generations", "2", "--population", "4", "--t-end", "0.5", "--out", str(out),
          "--no-progress", "--compile", "off", "--tensorboard"])
    assert read_board(out / "tensorboard") == as_board(log_lines(out))
    elsewhere = tmp_path / "boards" / "evolve-4"
    main(["evolve", "--generations", "2", "--population", "4", "--t-end", "0.5", "--out", str(tmp_path / "again"),
          "--no-progress", "--compile", "off", "--tensorboard", str(elsewhere)])
    assert read_board(elsewhere) == as_board(log_lines(tmp_path / "again"))


def test_logging_runs_sets_the_default_of_every_run_inside(tmp_path):
    from train.runs.tensorboard_log import logging_runs, runs_default

    assert runs_default() is None
    with logging_runs(True):
        run(sphere_trainer(), generations=2, out=tmp_path / "a", progress=False)
        run(sphere_trainer(), generations=2, out=tmp_path / "b", progress=False, tensorboard=False)  # told otherwise
    assert runs_default() is None
    assert read_board(tmp_path / "a" / "tensorboard") == as_board(log_lines(tmp_path / "a"))
    assert not (tmp_path / "b" / "tensorboard").exists()
    with pytest.raises(TypeError, match="`tensorboard`"), logging_runs(3):
        pass


def test_an_empty_tensorboard_folder_is_refused_in_one_line(tmp_path, capsys):
    from train.__main__ import main

    with pytest.raises(SystemExit) as stop:
        main(["--generations", "1", "--population", "4", "--out", str(tmp_path / "run"), "--tensorboard", ""])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "error: argument --tensorboard: must name a folder" in err
    assert not (tmp_path / "run").exists()
