"""The shared command line (train.cli) and result writers (train.report) behind all three programs."""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from train.cli import CommandLine, at_least, option, positive
from train.report import write_json

ROOT = Path(__file__).resolve().parents[1]


def toy() -> CommandLine:
    cli = CommandLine("toy", "A toy program.")

    @cli.command("half", "half of --x", option("--x", type=positive, required=True))
    def _half(args: argparse.Namespace) -> dict:
        return {"half": args.x / 2}

    @cli.command("refuse", "raise what the library raises", option("--what", required=True))
    def _refuse(args: argparse.Namespace) -> dict:
        raise {"value": ValueError("`dt` must be positive;\npass e.g. dt=0.025"),
               "type": TypeError("bad type"), "file": FileNotFoundError("no gain map at x.json"),
               "key": KeyError("a bug")}[args.what]

    return cli


def test_commands_dispatch_and_return_their_result():
    assert toy().main(["half", "--x", "3"]) == {"half": 1.5}


@pytest.mark.parametrize("argv, words", [
    (["half", "--x", "-1"], "argument --x: must be a finite number above 0, got '-1'"),
    (["half", "--x", "inf"], "must be a finite number above 0"),
    (["half"], "the following arguments are required: --x"),
    (["nope"], "invalid choice: 'nope'"),
    (["refuse", "--what", "value"], "`dt` must be positive; pass e.g. dt=0.025"),
    (["refuse", "--what", "type"], "bad type"),
    (["refuse", "--what", "file"], "no gain map at x.json"),
])
def test_bad_input_is_one_error_line_and_status_2(argv, words, capsys):
    with pytest.raises(SystemExit) as exit_info:
        toy().main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2
    assert err.startswith("error: ") and words in err and err.count("\n") == 1


def test_a_bug_is_not_hidden_as_bad_input():
    with pytest.raises(KeyError):
        toy().main(["refuse", "--what", "key"])


def test_a_program_without_subcommands_and_registry_mistakes(capsys):
    cli = CommandLine("flat", "No subcommands.")
    cli.command(None, "run", option("--n", type=at_least(2), default=3))(lambda args: {"n": args.n})
    assert cli.main([]) == {"n": 3} and cli.main(["--n", "5"]) == {"n": 5}
    with pytest.raises(SystemExit):
        cli.main(["--n", "1"])
    assert "argument --n: must be at least 2, got 1" in capsys.readouterr().err
    with pytest.raises(ValueError, match="exactly one command"):
        cli.command("more", "a second command")(lambda args: {})
    with pytest.raises(ValueError, match="registered twice"):
        toy().command("half", "again")(lambda args: {})


@pytest.mark.parametrize("argv, words", [
    (["train", "--generations", "0"], "argument --generations: must be at least 1, got 0"),
    (["train.cartpole", "evaluate", "--controller", "direct", "--t-end", "-1"], "argument --t-end"),
    (["train.walker", "evaluate", "--controller", "sf", "--kmap", "missing.json"], "no gain map at missing.json"),
    (["train.walker", "basin", "--controller", "sf", "--t-end", "0.01", "--dt", "0.02"],
     "--t-end (0.01) must be at least one step --dt (0.02)"),
])
def test_the_shell_sees_one_line_and_no_traceback(argv, words):
    done = subprocess.run([sys.executable, "-m", *argv], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.startswith("error: ") and words in done.stderr and done.stderr.count("\n") == 1


def test_write_json_is_atomic(tmp_path, monkeypatch):
    import os

    path = tmp_path / "deep" / "metrics.json"
    old = {"f1": 99.5, "settle": None}
    write_json(path, old, indent=2)
    assert path.read_text() == json.dumps(old, indent=2) + "\n"
    with pytest.raises(TypeError):
        write_json(path, {"not json": object()})

    def disk_full(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", disk_full)  # the write fails after the temporary file has text
    with pytest.raises(OSError, match="No space"):
        write_json(path, {"f1": 1.0})
    assert json.loads(path.read_text()) == old  # the old file is intact
    assert [p.name for p in path.parent.iterdir()] == ["metrics.json"]  # and no temporary file is left


@pytest.mark.parametrize("program", ["train.__main__", "train.cartpole.__main__", "train.walker.__main__"])
def test_every_command_has_help(program, capsys):
    import importlib

    cli = importlib.import_module(program).cli
    for name in cli.commands:
        with pytest.raises(SystemExit) as exit_info:
            cli.main(["--help"] if name is None else [name, "--help"])
        out = capsys.readouterr().out
        assert exit_info.value.code == 0 and out.startswith("usage: python -m ") and "--" in out
