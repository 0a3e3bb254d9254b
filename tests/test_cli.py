"""The shared command line (train.runs.cli) and result writers (train.runs.report) behind all three programs."""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from train.runs.cli import CommandLine, at_least, finite, option, positive
from train.runs.report import write_json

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
    (["train", "--generations", "-1"], "argument --generations: must be at least 0, got -1"),
    (["train.cartpole", "evaluate", "--controller", "direct", "--t-end", "-1"], "argument --t-end"),
    (["train.walker", "evaluate", "--controller", "sf", "--kmap", "missing.json"], "no gain map at missing.json"),
    (["train.walker", "basin", "--controller", "sf", "--t-end", "0.01", "--dt", "0.02"],
     "--t-end (0.01) must be at least one step --dt (0.02)"),
    (["train.walker", "evaluate", "--controller", "sf", "--t-end", "1", "--dt", "0.01", "--tol", "1e-8"],
     "give --dt or --tol, not both"),
    (["train.walker", "stability", "--controller", "sf", "--tol", "0"], "argument --tol"),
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


# ---- every command of the three programs, with bad values: one `error:` line, status 2, no traceback ----

PROGRAMS = ("train.__main__", "train.cartpole.__main__", "train.walker.__main__")


def _bad_values(settings: dict) -> list[str]:
    kind = settings.get("type")
    if kind is positive:
        return ["-1", "0", "nan", "inf", "abc"]
    if getattr(kind, "__name__", "").startswith("int >= "):
        low = int(kind.__name__.split()[-1])
        return [str(low - 1), "2.5", "nan", "abc"]
    if kind is int:
        return ["1.5", "abc"]
    if kind is finite:
        return ["nan", "inf", "-inf", "1e400", "abc", ""]
    if kind is float:
        return ["abc", ""]
    if "choices" in settings:
        return ["bogus"]
    return []


def _bad_inputs() -> list[tuple[str, list[str]]]:
    import importlib

    cases = []
    for program in PROGRAMS:
        cli = importlib.import_module(program).cli
        for name, command in cli.commands.items():
            base = [] if name is None else [name]
            for opt in command.options:  # required options get a good value
                if opt.settings.get("required"):
                    base += [opt.flags[0], str(opt.settings["choices"][0])]
            flags = {opt.flags[0]: opt for opt in command.options}
            for opt in command.options:
                for value in _bad_values(opt.settings):
                    rest = [a for i, a in enumerate(base) if opt.flags[0] not in base[i - 1:i + 1]]
                    cases.append((program, [*rest, opt.flags[0], value]))
            cases.append((program, [*base, "--no-such-option"]))
            if "--kmap" in flags:
                for bad in ("missing.json", "{corrupt", '{"kmap": [[1, 2], [3]]}', '{"kmap": 3}', "[]"):
                    cases.append((program, [*base, "--kmap", bad]))
            if "--out" in flags and "--resume" in flags:
                cases += [(program, [*base, "--out", "/proc/torchfield-x"]),
                          (program, [*base, "--out", "FILE"]),
                          (program, [*base, "--resume", "--out", "EMPTY"]),
                          (program, [*base, "--resume", "--overwrite", "--out", "EMPTY"])]
    return cases


BAD_INPUTS = _bad_inputs()


@pytest.mark.parametrize("program, argv", BAD_INPUTS, ids=[f"{p.split('.')[-2]}:{' '.join(a)}" for p, a in BAD_INPUTS])
def test_every_command_refuses_bad_input_in_one_line(program, argv, tmp_path, capsys, monkeypatch):
    import importlib

    monkeypatch.chdir(tmp_path)
    (tmp_path / "FILE").write_text("not a folder")
    (tmp_path / "EMPTY").mkdir()
    argv = list(argv)
    if "--kmap" in argv:  # write the bad map the case names (missing.json stays missing)
        i = argv.index("--kmap") + 1
        if argv[i] != "missing.json":
            (tmp_path / "bad.json").write_text(argv[i])
            argv[i] = str(tmp_path / "bad.json")
    with pytest.raises(SystemExit) as exit_info:
        importlib.import_module(program).cli.main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2, err
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    if "--kmap" in argv:
        assert "bad.json" in err or "missing.json" in err  # the message names the file


def test_the_bad_input_table_covers_every_command():
    import importlib

    covered = {(p, a[0] if p != "train.__main__" else None) for p, a in BAD_INPUTS}
    every = {(p, n) for p in PROGRAMS for n in importlib.import_module(p).cli.commands}
    assert covered == every and len(BAD_INPUTS) > 150


def test_debug_shows_the_traceback(monkeypatch):
    with pytest.raises(ValueError, match="`dt` must be positive"):
        toy().main(["--debug", "refuse", "--what", "value"])
    with pytest.raises(ValueError):
        toy().main(["refuse", "--what", "value", "--debug"])
    monkeypatch.setenv("TORCHFIELD_DEBUG", "1")
    with pytest.raises(FileNotFoundError):
        toy().main(["refuse", "--what", "file"])


def test_an_os_error_on_a_path_is_one_line(capsys):
    cli = CommandLine("toy", "A toy program.")

    @cli.command("write", "write a file", option("--out", required=True))
    def _write(args: argparse.Namespace) -> dict:
        Path(args.out).write_text("x")
        return {}

    with pytest.raises(SystemExit) as exit_info:
        cli.main(["write", "--out", "/proc/torchfield-x/y"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and err.count("\n") == 1
    assert err.startswith("error: /proc/torchfield-x/y: No such file or directory")


def test_ctrl_c_says_where_the_run_stopped_and_how_to_resume(tmp_path, capsys, monkeypatch):
    from train.__main__ import main
    from train.search.evolution import Evolution

    step, calls = Evolution.step, []

    def interrupted(self):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return step(self)

    monkeypatch.setattr(Evolution, "step", interrupted)
    common = ["--population", "4", "--t-end", "0.1", "--out", str(tmp_path), "--no-progress"]
    with pytest.raises(SystemExit) as exit_info:
        main(["--generations", "5", *common])
    err = capsys.readouterr().err
    assert exit_info.value.code == 130 and err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("interrupted: `python -m train` stopped after generation 2 of 5, checkpointed in ")
    assert "--resume" in err
    assert main(["--generations", "5", "--resume", *common])["generations"] == 5

    cli = toy()
    cli.commands["half"] = cli.commands["half"].__class__("half", "h", cli.commands["half"].options,
                                                           lambda args: (_ for _ in ()).throw(KeyboardInterrupt))
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["half", "--x", "1"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 130 and err.startswith("interrupted: `toy half` stopped") and err.count("\n") == 1


def test_zero_generations_evaluates_the_start_and_walker_sf_needs_no_map(tmp_path, capsys, monkeypatch):
    from train.__main__ import main

    summary = main(["--generations", "0", "--population", "4", "--t-end", "0.1", "--out", str(tmp_path),
                    "--no-progress"])
    assert summary["evaluate_only"] and "best_fitness" not in summary and summary["fitness"] > 0
    from train.walker import __main__ as walker_cli
    from train.walker import gainmap

    def no_map(*a, **k):
        raise AssertionError("the SF controller must not load a map")

    monkeypatch.setattr(gainmap, "load_map", no_map)
    assert walker_cli._gain_map(argparse.Namespace(controller="sf", kmap=None)) is None


@pytest.mark.parametrize("program", PROGRAMS)
def test_device_option_refuses_a_device_this_machine_lacks(program, capsys):
    import importlib

    cli = importlib.import_module(program).cli
    name = next(iter(cli.commands))
    base = [] if name is None else [name]
    for bad, words in [("gpu", "must be a torch device"), ("cuda:99", "cuda:99")]:
        with pytest.raises(SystemExit) as exit_info:
            cli.main([*base, "--device", bad])
        err = capsys.readouterr().err
        assert exit_info.value.code == 2 and err.startswith("error: argument --device: ") and words in err
        assert err.count("\n") == 1


def test_device_option_sets_the_default_device():
    cli = CommandLine("toy", "A toy program.")
    cli.command("where", "the default device")(lambda args: {"device": str(torch.empty(0).device)})
    assert cli.main(["where", "--device", "cpu"]) == {"device": "cpu"}
    assert cli.main(["--device", "cpu", "where"]) == {"device": "cpu"}


def test_walker_evaluate_takes_a_tolerance_in_place_of_a_step(capsys, float64):
    from plants.accuracy import choose_step
    from train.walker.__main__ import main
    from train.walker.controllers import walker

    summary = main(["evaluate", "--controller", "sf", "--t-end", "4", "--tol", "1e-7"])
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    with torch.no_grad():
        chosen = choose_step(walker("sf"), torch.tensor([[0.02, -0.39]], dtype=torch.float64), 1e-7)
    assert printed["tol"] == 1e-7 and printed["dt"] == summary["dt"] == chosen
    assert summary["walked"] and summary["steps"] > 0


def test_a_ctrl_c_while_a_command_starts_is_one_line_with_status_130():
    """`python -m train...` holds Ctrl-C from its first import until the command's own handling."""
    import subprocess
    import sys

    script = ("import os, signal, sys, time\n"
              "sys.argv = ['-m']  # as while `python -m` locates the command\n"
              "import train\n"
              "os.kill(os.getpid(), signal.SIGINT)\n"
              "time.sleep(5)\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 130
    assert done.stderr.strip() == "interrupted: stopped (Ctrl-C) while starting; nothing was run"
    ready = ("import os, signal, sys\n"
             "sys.argv = ['-m']\n"
             "import train\n"
             "from train.runs.starting import ready\n"
             "ready()\n"
             "try:\n"
             "    os.kill(os.getpid(), signal.SIGINT)\n"
             "    import time; time.sleep(5)\n"
             "except KeyboardInterrupt:\n"
             "    print('caught')\n")
    done = subprocess.run([sys.executable, "-c", ready], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "caught"
