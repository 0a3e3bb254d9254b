"""Command lines as a registry of commands, shared by ``python -m train``, ``train.cartpole`` and ``train.walker``.

A :class:`CommandLine` holds commands. Each command is a handler ``(args) -> dict``
registered with its argparse options; :meth:`CommandLine.main` builds the parser, parses
``argv``, runs the chosen handler and returns what it returns. Bad input gives one line
``error: ...`` on stderr and exit status 2, without a traceback, whether argparse finds it or
the library raises ``ValueError`` (``CheckpointError`` included), ``TypeError`` or
``FileNotFoundError``, or an ``OSError`` on a path (an unwritable ``--out``), or an optional
extra is missing (an ``ImportError`` that says what to ``pip install``). Ctrl-C prints
one line saying where the run stopped and how to resume it, exit status 130. ``--debug`` (or
``TORCHFIELD_DEBUG=1``) shows the traceback instead.

Example::

    cli = CommandLine("python -m train.cartpole", "Chapter-3 cart-pole experiments.")

    @cli.command("evaluate", "metrics of one run", option("--t-end", type=positive, default=10.0))
    def _evaluate(args: argparse.Namespace) -> dict:
        return evaluate(..., t_end=args.t_end)

    main = cli.main
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

import torch

from torchfield.validation import SEED_MAX, at_least

from .allocator import reuse_freed_memory
from .rundir import make_folder
from .starting import INTERRUPTED, ready

Handler = Callable[[argparse.Namespace], dict]
# what the library raises for input it refuses (CheckpointError is a ValueError)
REFUSED = (ValueError, TypeError, FileNotFoundError)
DEBUG = "TORCHFIELD_DEBUG"


@dataclass(frozen=True)
class Option:
    """The arguments of one ``ArgumentParser.add_argument`` call."""

    flags: tuple[str, ...]
    settings: dict[str, Any] = field(default_factory=dict)


def option(*flags: str, **settings: Any) -> Option:
    """An option as ``add_argument`` takes it: ``option("--dt", type=positive, default=0.02, help=...)``."""
    return Option(flags, settings)


@dataclass(frozen=True)
class Command:
    """A handler with its name (``None``: the program has no subcommands), help line and options."""

    name: str | None
    help: str
    options: tuple[Option, ...]
    handler: Handler


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line that says where the usage is."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"error: {message} (see `{self.prog} --help`)\n")


def run_folder(default: Path) -> tuple[Option, ...]:
    """The options of a command that trains into a run folder: ``--out`` (default ``default``),
    ``--resume``, ``--overwrite``, ``--no-progress`` and ``--tensorboard [DIR]``."""
    return (option("--out", type=Path, default=default, help="run folder"),
            option("--resume", action="store_true", help="continue the run in --out from its checkpoint"),
            option("--overwrite", action="store_true", help="replace the run already in --out"),
            option("--no-progress", action="store_true", help="no progress bar"),
            tensorboard())


def tensorboard() -> Option:
    """``--tensorboard [DIR]``: the command's training run also logs TensorBoard scalars (the
    handler runs inside :func:`train.runs.tensorboard_log.logging_runs`)."""
    return option("--tensorboard", nargs="?", const=True, default=None, type=folder, metavar="DIR",
                  help="also log each generation's numbers as TensorBoard scalars, in DIR (default: "
                       "--out/tensorboard); needs the tensorboard extra")


def _tensorboard(args: argparse.Namespace) -> contextlib.AbstractContextManager:
    """The TensorBoard logging ``--tensorboard`` asks for, around the handler; nothing otherwise."""
    value = getattr(args, "tensorboard", None)
    if value is None:
        return contextlib.nullcontext()
    from .tensorboard_log import logging_runs, summary_writer

    summary_writer()  # a missing tensorboard is refused before any work
    return logging_runs(value)


def ray_workers() -> tuple[Option, ...]:
    """The options of a command whose populations Ray workers may evaluate: ``--workers N`` (a local
    Ray session of N workers) and ``--ray-address ADDR`` (join a running cluster). The command's
    handler runs inside :func:`train.runs.distributed.evaluate_on`, so the populations of every trainer
    it makes are evaluated there."""
    return (option("--workers", type=at_least(1), default=None, metavar="N",
                   help="evaluate each population on N local Ray workers, one slice each (the run one process "
                        "would make; needs the distributed extra)"),
            option("--ray-address", default=None, metavar="ADDR",
                   help="evaluate on the Ray cluster at ADDR (host:port of `ray start --head`), one worker per "
                        "CPU unless --workers says how many"))


def _ray_workers(args: argparse.Namespace) -> contextlib.AbstractContextManager:
    """The Ray workers :func:`ray_workers`' options ask for, around the handler; nothing otherwise."""
    workers, address = getattr(args, "workers", None), getattr(args, "ray_address", None)
    if workers is None and address is None:
        return contextlib.nullcontext()
    from .distributed import evaluate_on

    return evaluate_on(workers, address)


def _one_line(error: BaseException) -> str:
    if isinstance(error, OSError) and error.strerror and error.filename is not None:
        text = f"{error.filename}: {error.strerror}"  # not "[Errno 13] Permission denied: '/proc/x'"
    else:
        text = str(error).strip() or type(error).__name__
    return " ".join(line.strip() for line in text.splitlines())


def _stopped_at(args: argparse.Namespace) -> tuple[int, Path] | None:
    """``(generation, folder)`` of the checkpoint a run command left in ``--out``, if any."""
    from .checkpoint import CheckpointError, load_checkpoint

    out = getattr(args, "out", None)
    if out is None or not hasattr(args, "resume"):
        return None
    try:
        return int(load_checkpoint(Path(out) / "checkpoint.pt")["generation"]), Path(out)
    except (CheckpointError, KeyError, TypeError):
        return None


def _interruption(args: argparse.Namespace, prog: str) -> str:
    """One line: where an interrupted command stopped and how to carry on."""
    if not hasattr(args, "resume"):
        return f"interrupted: `{prog}` stopped (Ctrl-C) before it finished; nothing was saved"
    total = next((getattr(args, k) for k in ("generations", "iterations") if hasattr(args, k)), None)
    stopped = _stopped_at(args)
    if stopped is None:
        return (f"interrupted: `{prog}` stopped (Ctrl-C) before its first checkpoint in {args.out}; "
                "rerun it with --overwrite to start again")
    generation, out = stopped
    of = f" of {total}" if total is not None else ""
    return (f"interrupted: `{prog}` stopped after generation {generation}{of}, checkpointed in {out}; "
            "rerun the same command with --resume to continue")


def _run_cut_short(args: argparse.Namespace, result: object) -> bool:
    """Whether a run command returned before its last generation (the runner turns Ctrl-C into a return)."""
    if isinstance(result, dict) and result.get("interrupted"):
        return True
    total = next((getattr(args, k) for k in ("generations", "iterations") if hasattr(args, k)), None)
    stopped = _stopped_at(args) if total else None
    return stopped is not None and stopped[0] < total


class CommandLine:
    """A program's commands, each registered by :meth:`command`, dispatched by :meth:`main`.

    Args:
        prog: the program as typed, e.g. ``"python -m train.walker"``.
        description: one line for ``--help``.
        context: a context manager every handler runs inside (the walker's float64), or none.
    """

    def __init__(self, prog: str, description: str, *,
                 context: Callable[[], contextlib.AbstractContextManager] | None = None) -> None:
        self.prog, self.description = prog, description
        self.context = context or contextlib.nullcontext
        self.commands: dict[str | None, Command] = {}

    def command(self, name: str | None, help: str, *options: Option) -> Callable[[Handler], Handler]:
        """Register the decorated handler as ``prog NAME [options]`` (``name=None``: ``prog [options]``)."""

        def register(handler: Handler) -> Handler:
            if name in self.commands:
                raise ValueError(f"{self.prog}: the command {name!r} is registered twice")
            if (name is None and self.commands) or None in self.commands:
                raise ValueError(f"{self.prog}: a program without subcommands has exactly one command")
            self.commands[name] = Command(name, help, options, handler)
            return handler

        return register

    def parser(self) -> argparse.ArgumentParser:
        """The argparse parser of every registered command."""
        formatter = argparse.ArgumentDefaultsHelpFormatter
        root = _Parser(prog=self.prog, description=self.description, formatter_class=formatter)
        root.add_argument("--debug", action="store_true", help=f"show the traceback of an error (or set {DEBUG}=1)")
        root.add_argument("--device", type=device, default="cpu",
                          help="where tensors are made and the work runs: cpu, cuda, cuda:1, mps")
        if None in self.commands:
            _add_options(root, self.commands[None])
            return root
        sub = root.add_subparsers(dest="command", required=True, metavar="COMMAND")
        for command in self.commands.values():
            # argparse %-formats help strings ("20%%") but prints descriptions as they are
            description = command.help.replace("%%", "%")
            parser = sub.add_parser(command.name, help=command.help, description=description, formatter_class=formatter)
            # SUPPRESS: a subcommand's default must not undo `prog --debug COMMAND`
            parser.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                                help=f"show the traceback of an error (or set {DEBUG}=1)")
            parser.add_argument("--device", type=device, default=argparse.SUPPRESS,
                                help="where tensors are made and the work runs: cpu, cuda, cuda:1, mps")
            _add_options(parser, command)
        return root

    def main(self, argv: list[str] | None = None) -> dict:
        """Parse ``argv`` (default: ``sys.argv[1:]``), run the command and return its result."""
        ready()  # from here a Ctrl-C is this command's to report
        parser = self.parser()
        args = parser.parse_args(argv)
        reuse_freed_memory()  # keep freed tensor memory: batched steps run 1.5-3x faster (train.runs.allocator)
        debug = args.debug or os.environ.get(DEBUG, "") not in ("", "0")
        prog = self.prog if args.command is None else f"{self.prog} {args.command}"
        try:
            with self.context(), on_device(args.device), _ray_workers(args), _tensorboard(args):
                result = args.handler(args)
        except KeyboardInterrupt:
            if debug:
                raise
            print(_interruption(args, prog), file=sys.stderr)
            raise SystemExit(INTERRUPTED) from None
        except (*REFUSED, OSError) as error:
            if debug:
                raise
            print(f"error: {_one_line(error)} (in `{prog}`)", file=sys.stderr)
            raise SystemExit(2) from None
        except ImportError as error:  # an optional extra an option needs (ray, tensorboard) says what to install
            if debug or "pip install" not in str(error):
                raise
            print(f"error: {_one_line(error)} (in `{prog}`)", file=sys.stderr)
            raise SystemExit(2) from None
        if _run_cut_short(args, result):
            print(_interruption(args, prog), file=sys.stderr)
            raise SystemExit(INTERRUPTED)
        return result


def _add_options(parser: argparse.ArgumentParser, command: Command) -> None:
    for opt in command.options:
        parser.add_argument(*opt.flags, **opt.settings)
    parser.set_defaults(handler=command.handler, command=command.name)


def folder(text: str) -> Path:
    """argparse type: a folder's path, not empty text (which would name the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must name a folder, got an empty path")
    return Path(text)


def positive(text: str) -> float:
    """argparse type: a finite number above zero."""
    value = _number(text)
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a finite number above 0, got {text!r}")
    return value


def positive_at_most(high: float) -> Callable[[str], float]:
    """argparse type: a finite number above zero and at most ``high``."""

    def number(text: str) -> float:
        value = positive(text)
        if value > high:
            raise argparse.ArgumentTypeError(f"must be at most {high:g}, got {text!r}")
        return value

    number.__name__ = f"float in (0, {high:g}]"
    return number


def non_negative(text: str) -> float:
    """argparse type: a finite number of at least zero (a weight)."""
    value = _number(text)
    if not (value >= 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return value


def firing_rate(text: str) -> float | None:
    """argparse type: ``heaviside`` (``None``: the Heaviside field with its surrogate gradient) or a
    sigmoid firing's steepness, a positive number."""
    if text == "heaviside":
        return None
    try:
        return positive(text)
    except argparse.ArgumentTypeError:
        message = f"expected 'heaviside' or a positive sigmoid steepness, got {text!r}"
        raise argparse.ArgumentTypeError(message) from None


def between(low: int, high: int) -> Callable[[str], int]:
    """argparse type: a whole number in ``[low, high]``."""

    def whole(text: str) -> int:
        value = at_least(low)(text)
        if value > high:
            raise argparse.ArgumentTypeError(f"must be at most {high}, got {value}")
        return value

    whole.__name__ = f"int in [{low}, {high}]"
    return whole


def seed(text: str) -> int:
    """argparse type: a seed, a whole number in ``[0, 2**32 - 1]``."""
    return between(0, SEED_MAX)(text)


def finite(text: str) -> float:
    """argparse type: any finite number (a start state, a goal)."""
    value = _number(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def writable_folder(path: Path, what: str = "--out") -> Path:
    """Check, before any work, that results can be written into folder ``path`` (made if missing)."""
    make_folder(path, what, "pick another folder")
    try:
        probe = path / f".torchfield-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise ValueError(f"cannot write into {what} {path} ({err.strerror or err}); pick another folder") from None
    return path


def writable_file(path: Path, what: str = "--json") -> Path:
    """Check, before any work, that file ``path`` can be written (its folder is made if missing)."""
    if path.is_dir():
        raise ValueError(f"{what} {path} is a folder; name a file, e.g. {path / 'result.json'}")
    writable_folder(path.parent if str(path.parent) else Path("."), f"the folder of {what}")
    return path


def on_device(name: str) -> contextlib.AbstractContextManager:
    """Make ``name`` the default device of every tensor made inside; nothing for the CPU, which it
    already is (the device context is a torch function mode, with a cost on every operation)."""
    return contextlib.nullcontext() if torch.device(name) == torch.device("cpu") else torch.device(name)


def device(text: str) -> str:
    """argparse type: a torch device that exists on this machine."""
    try:
        dev = torch.device(text)
    except RuntimeError:
        raise argparse.ArgumentTypeError(f"must be a torch device such as cpu or cuda:0, got {text!r}") from None
    available = {"cpu": lambda: True, "cuda": torch.cuda.is_available, "mps": torch.backends.mps.is_available}
    if dev.type not in available or not available[dev.type]():
        raise argparse.ArgumentTypeError(f"{text!r} is not available on this machine (torch {torch.__version__})")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise argparse.ArgumentTypeError(f"{text!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return str(dev)


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
