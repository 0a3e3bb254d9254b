"""Command lines as a registry of commands, shared by ``python -m train``, ``train.cartpole`` and ``train.walker``.

A :class:`CommandLine` holds commands. Each command is a handler ``(args) -> dict``
registered with its argparse options; :meth:`CommandLine.main` builds the parser, parses
``argv``, runs the chosen handler and returns what it returns. Bad input gives one line
``error: ...`` on stderr and exit status 2, without a traceback, whether argparse finds it or
the library raises ``ValueError`` (``CheckpointError`` included), ``TypeError`` or
``FileNotFoundError``.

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
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NoReturn

from torchfield.allocator import reuse_freed_memory

Handler = Callable[[argparse.Namespace], dict]
# what the library raises for input it refuses (CheckpointError is a ValueError)
REFUSED = (ValueError, TypeError, FileNotFoundError)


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


def _one_line(error: BaseException) -> str:
    text = str(error).strip() or type(error).__name__
    return " ".join(line.strip() for line in text.splitlines())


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
        if None in self.commands:
            _add_options(root, self.commands[None])
            return root
        sub = root.add_subparsers(dest="command", required=True, metavar="COMMAND")
        for command in self.commands.values():
            # argparse %-formats help strings ("20%%") but prints descriptions as they are
            description = command.help.replace("%%", "%")
            _add_options(sub.add_parser(command.name, help=command.help, description=description,
                                        formatter_class=formatter), command)
        return root

    def main(self, argv: list[str] | None = None) -> dict:
        """Parse ``argv`` (default: ``sys.argv[1:]``), run the command and return its result."""
        parser = self.parser()
        args = parser.parse_args(argv)
        reuse_freed_memory()  # keep freed tensor memory: batched steps run 1.5-3x faster (torchfield.allocator)
        try:
            with self.context():
                return args.handler(args)
        except REFUSED as error:
            prog = self.prog if args.command is None else f"{self.prog} {args.command}"
            print(f"error: {_one_line(error)} (in `{prog}`)", file=sys.stderr)
            raise SystemExit(2) from None


def _add_options(parser: argparse.ArgumentParser, command: Command) -> None:
    for opt in command.options:
        parser.add_argument(*opt.flags, **opt.settings)
    parser.set_defaults(handler=command.handler, command=command.name)


def positive(text: str) -> float:
    """argparse type: a finite number above zero."""
    value = _number(text)
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a finite number above 0, got {text!r}")
    return value


def at_least(low: int) -> Callable[[str], int]:
    """argparse type: a whole number of at least ``low``."""

    def whole(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        return value

    whole.__name__ = f"int >= {low}"
    return whole


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
