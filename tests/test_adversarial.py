"""An adversarial pass over torchfield, its plants, its trainers and its three commands.

The pass is a table of bad inputs and faults. Each row is a :class:`Case`: an id, a category,
a callable that performs it inside a fresh folder, and what must happen:

* ``refuse``: a clean error. In the library, ``ValueError``/``TypeError`` whose message names the
  argument (the case's ``word``), ``train.runs.checkpoint.CheckpointError``, or an ``OSError`` that
  carries its path. In a command (``python -m train``, ``train.cartpole``, ``train.walker``, run
  in-process through ``cli.main`` or, for a few, as a real process), exit status 2 and one
  ``error: ...`` line on stderr, before any costly work where the check could come first.
* ``check``: the call returns and a predicate on what it returned holds (NaN propagated rather
  than turned into a number, a diverged individual flagged, a run's files as they should be).
* ``either``: a clean refusal, or a result that passes the predicate.

Every outcome is computed, never assumed, and falls in one class:

* ``clean error`` / ``correct``: what the contract asks (the README's "What a run can be relied on for");
* ``traceback``: any other exception, an error that names no argument, a command whose failure
  is not one ``error:`` line with status 2, or an exception from a case that should succeed;
* ``silent wrong``: it returned, but wrongly (a finite number from NaN, a bad value accepted);
* ``lost``: another run's files changed or removed, a checkpoint overwritten, or a command that
  did its work before a refusal it could have made first (the work is lost);
* ``hung``: a command still running at its time limit.

``pytest tests/test_adversarial.py`` asserts that every case is a clean error or correct;
``python tests/test_adversarial.py [--json PATH]`` prints the counts per class and category and
the failing cases.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import hashlib
import importlib
import importlib.util
import io
import json
import math
import os
import pickle
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import warnings
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))  # conftest, when run as a script
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))  # and bench, which is not installed
from conftest import LinearFeedback  # noqa: E402

from plants import CartPole, GainLaw, SimplestWalker, StrikePolicy, SwingLegPD, fixed_point, wrap_angle  # noqa: E402
from torchfield import (  # noqa: E402
    ArgmaxDecoder,
    ArrayKernel,
    CentroidDecoder,
    Connection,
    Gaussian,
    Heaviside,
    LayeredController,
    MexicanHat,
    NeuralField,
    Sigmoid,
    TanhRate,
    ValueMapDecoder,
    VectorCoder,
    WizardHat,
    no_validation,
)
from train.problems.fitness import stability_f1  # noqa: E402
from train.problems.params import ParameterSpace  # noqa: E402
from train.problems.problem import FunctionProblem, RolloutProblem  # noqa: E402
from train.problems.rollout import ClosedLoop
from train.runs.checkpoint import FORMAT, MAGIC, CheckpointError, load_checkpoint, save_checkpoint  # noqa: E402
from train.runs.cli import positive, seed  # noqa: E402
from train.runs.methods import make_trainer  # noqa: E402
from train.runs.report import write_atomically, write_json  # noqa: E402
from train.runs.rundir import RunFolder  # noqa: E402
from train.runs.runner import run  # noqa: E402
from train.search.bptt import BPTT  # noqa: E402
from train.search.cmaes import CMAES  # noqa: E402
from train.search.evolution import Evolution  # noqa: E402
from train.search.haea import HAEA  # noqa: E402
from train.search.operators import GaussianMutation  # noqa: E402
from train.search.simple_ea import SimpleEA  # noqa: E402
from train.walker.__main__ import double_precision as float64  # noqa: E402
from train.walker.controllers import load_tuned  # noqa: E402
from train.walker.controllers import walker as named_walker  # noqa: E402
from train.walker.gainmap import load_map  # noqa: E402
from train.walker.smnf import SMNFSettings  # noqa: E402
from train.walker.walk import Walk

ROOT = Path(__file__).resolve().parents[1]
NAN, INF = math.nan, math.inf
PROC = "/proc/torchfield-adversarial"  # a place no one can create a folder in

CLEAN, CORRECT, TRACEBACK, SILENT, LOST, HUNG = "clean error", "correct", "traceback", "silent wrong", "lost", "hung"
CLASSES = (CLEAN, CORRECT, TRACEBACK, SILENT, LOST, HUNG)
GOOD = (CLEAN, CORRECT)
REFUSE, CHECK, EITHER = "refuse", "check", "either"
ARGUMENT = (ValueError, TypeError)
PATHS = (ValueError, TypeError, OSError)
PROGRAMS = {"train": "train.__main__", "cartpole": "train.cartpole.__main__", "walker": "train.walker.__main__",
            "bench": "bench.__main__", "pendulum": "train.pendulum.experiments"}
if importlib.util.find_spec("stable_baselines3") is not None:  # the PPO benchmark needs the bench extra
    PROGRAMS["ppo"] = "train.cartpole.ppo"
PROGRESS = re.compile(r"^\s*[\w ]+:\s+\d+%\|")  # a tqdm progress line, not a message


# ---------------------------------------------------------------------------------------------
# the machinery: cases, workspaces, commands, classification
# ---------------------------------------------------------------------------------------------

@dataclass
class Workspace:
    """The fresh folder a case runs in, and the bytes of the files it must leave alone."""

    root: Path
    saved: dict[str, dict[str, bytes]] = field(default_factory=dict)

    def __truediv__(self, name: str) -> Path:
        return self.root / name

    def keep(self, name: str) -> None:
        self.saved[name] = contents(self.root / name)

    def kept(self, *names: str) -> bool:
        return all(contents(self.root / n) == self.saved[n] for n in names or self.saved)


def contents(path: Path) -> dict[str, bytes]:
    """A file's bytes, or those of every visible file under a folder (``.lock`` and temporaries aside)."""
    if path.is_file():
        return {"": path.read_bytes()}
    if not path.is_dir():
        return {}
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*"))
            if p.is_file() and not any(part.startswith(".") for part in p.relative_to(path).parts)}


@dataclass(frozen=True)
class Case:
    id: str
    category: str
    run: Callable[[Workspace], Any]
    expect: str
    word: str | tuple[str, ...] | None = None  # what a refusal must name
    holds: Callable[[Any], bool] | None = None  # what a result must satisfy
    errors: tuple[type[BaseException], ...] = ARGUMENT
    setup: Callable[[Workspace], None] | None = None
    intact: Callable[[Workspace], bool] | None = None  # the files it must not touch
    on_work: str = SILENT  # the class when a command gets to its costly work instead of refusing


def refuse(category: str, id: str, word, run, **kw) -> Case:
    return Case(id, category, run, REFUSE, word=word, **kw)


def check(category: str, id: str, holds, run, **kw) -> Case:
    return Case(id, category, run, CHECK, holds=holds, **kw)


def either(category: str, id: str, word, holds, run, **kw) -> Case:
    return Case(id, category, run, EITHER, word=word, holds=holds, **kw)


class WorkStarted(BaseException):
    """Raised by a stand-in for a command's costly call: the command got past its checks."""


class Lost(Exception):
    """Raised by a case that finds a run's data gone: a checkpoint written that cannot be read back."""


@dataclass
class Shell:
    """What a command did: its exit status, output, and anything that escaped it."""

    code: int | None
    out: str = ""
    err: str = ""
    escaped: BaseException | None = None
    result: Any = None
    work: str | None = None
    timed_out: bool = False
    facts: dict = field(default_factory=dict)

    @property
    def lines(self) -> list[str]:
        return [line for line in self.err.replace("\r", "\n").splitlines() if line.strip() and not PROGRESS.match(line)]

    def said(self, prefix: str) -> bool:
        return len(self.lines) == 1 and self.lines[0].startswith(prefix)


@contextlib.contextmanager
def patched(owner: Any, name: str, value: Any) -> Iterator[None]:
    old = getattr(owner, name)
    setattr(owner, name, value)
    try:
        yield
    finally:
        setattr(owner, name, old)


def resolve(target: str) -> tuple[Any, str]:
    module, name = target.split(":")
    return importlib.import_module(module), name


@contextlib.contextmanager
def no_debug() -> Iterator[None]:
    """Without ``TORCHFIELD_DEBUG``, which would turn every one-line error back into a traceback."""
    saved = os.environ.pop("TORCHFIELD_DEBUG", None)
    try:
        yield
    finally:
        if saved is not None:
            os.environ["TORCHFIELD_DEBUG"] = saved


def shell(ws: Workspace, program: str, *argv: object, spy: str | None = None, patches=()) -> Shell:
    """``cli.main(argv)`` of ``program`` inside ``ws``, stdout and stderr captured; ``spy`` names a
    costly call (``module:attr``) replaced by one that raises :class:`WorkStarted`."""
    module = importlib.import_module(PROGRAMS[program])
    out, err = io.StringIO(), io.StringIO()
    sh = Shell(0)
    with contextlib.ExitStack() as stack:
        stack.enter_context(contextlib.chdir(ws.root))
        stack.enter_context(contextlib.redirect_stdout(out))
        stack.enter_context(contextlib.redirect_stderr(err))
        stack.enter_context(no_debug())
        if spy is not None:
            def stand_in(*args: object, **kwargs: object) -> None:
                raise WorkStarted(spy)

            stack.enter_context(patched(*resolve(spy), stand_in))
        for owner, name, value in patches:
            stack.enter_context(patched(owner, name, value))
        try:
            sh.result = module.cli.main([str(a) for a in argv])
        except SystemExit as stop:
            sh.code = stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
        except WorkStarted as work:
            sh.work = str(work)
        except BaseException as error:  # noqa: BLE001 - anything that escapes is a traceback at the shell
            sh.escaped, sh.code = error, 1
    sh.out, sh.err = out.getvalue(), err.getvalue()
    return sh


def process(ws: Workspace, *args: str, timeout: float = 120, script: str | None = None) -> Shell:
    """A real ``python -m ...`` (or ``python -c script``) in ``ws``."""
    command = [sys.executable, "-c", script, *args] if script else [sys.executable, "-m", *args]
    env = {k: v for k, v in os.environ.items() if k != "TORCHFIELD_DEBUG"} | {"PYTHONPATH": str(ROOT)}
    try:
        done = subprocess.run(command, cwd=ws.root, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as late:
        return Shell(None, str(late.stdout or ""), str(late.stderr or ""), timed_out=True)
    return Shell(done.returncode, done.stdout, done.stderr)


def _one_line(error: BaseException) -> str:
    return f"{type(error).__name__}: {' '.join(str(error).split())}"[:300]


def _brief(value: Any) -> str:
    return " ".join(repr(value).split())[:200]


def _names(word, text: str) -> bool:
    """``text`` names ``word`` (or one of several); a backticked name may also come in quotes."""
    if word is None:
        return True
    for w in (word,) if isinstance(word, str) else word:
        quoted = (f"'{w[1:-1]}'", f'"{w[1:-1]}"') if len(w) > 2 and w[0] == w[-1] == "`" else ()
        if any(form in text for form in (w, *quoted)):
            return True
    return False


def _judge_error(case: Case, error: BaseException) -> tuple[str, str]:
    text = _one_line(error)
    if case.expect == CHECK:
        return TRACEBACK, f"raised {text}"
    if not isinstance(error, case.errors):
        return TRACEBACK, text
    if isinstance(error, OSError):
        if error.filename is None and not (case.word and _names(case.word, str(error))):
            return TRACEBACK, f"{text} (no path)"
        return CLEAN, text
    if not _names(case.word, str(error)):
        return TRACEBACK, f"{text} (names no {case.word})"
    return CLEAN, text


def _judge_shell(case: Case, sh: Shell) -> tuple[str, str]:
    if sh.timed_out:
        return HUNG, "still running at the time limit"
    if sh.escaped is not None:
        return TRACEBACK, f"{_one_line(sh.escaped)} escaped cli.main"
    if "Traceback" in sh.err:
        return TRACEBACK, f"exit {sh.code}, traceback: {sh.lines[-1:] if sh.lines else ''}"
    if sh.work is not None:
        return case.on_work, f"went on to {sh.work} instead of refusing first"
    if case.expect != CHECK and sh.code == 2:
        if not sh.said("error: "):
            return TRACEBACK, f"exit 2 but stderr is {sh.lines!r}"[:300]
        if not _names(case.word, sh.lines[0]):
            return TRACEBACK, f"the error names no {case.word}: {sh.lines[0]}"[:300]
        return CLEAN, sh.lines[0][:300]
    if case.expect == REFUSE:
        if sh.code == 0:
            return SILENT, f"exit 0: {' '.join(sh.out.split())[:200]}"
        return TRACEBACK, f"exit {sh.code}: {sh.lines[-3:]}"[:300]
    if case.holds(sh):
        return CORRECT, f"exit {sh.code}"
    if sh.code == 0:
        return SILENT, f"exit 0 but wrong: {' '.join(sh.out.split())[:150]} {sh.facts}"[:300]
    return TRACEBACK, f"exit {sh.code}: {sh.lines[-3:]} {sh.facts}"[:300]


def _attempt(case: Case, ws: Workspace) -> tuple[str, str]:
    try:
        result = case.run(ws)
    except Lost as gone:
        return LOST, str(gone)
    except (Exception, SystemExit) as error:  # noqa: BLE001 - classified, not hidden
        return _judge_error(case, error)
    if isinstance(result, Shell):
        return _judge_shell(case, result)
    if case.expect == REFUSE:
        return SILENT, f"accepted, returned {_brief(result)}"
    try:
        ok = case.holds(result)
    except Exception as error:  # noqa: BLE001 - a result the predicate cannot read is a wrong result
        return SILENT, f"returned {_brief(result)} ({_one_line(error)})"
    return (CORRECT, "holds") if ok else (SILENT, f"returned {_brief(result)}")


def outcome(case: Case, root: Path) -> tuple[str, str]:
    """Run ``case`` in the folder ``root`` and classify what happened: ``(class, detail)``."""
    ws = Workspace(root)
    dtype = torch.get_default_dtype()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # warnings are not the messages under test
            try:
                if case.setup is not None:
                    case.setup(ws)
            except Exception as error:  # noqa: BLE001
                return TRACEBACK, f"setup failed: {_one_line(error)}"
            kind, detail = _attempt(case, ws)
            if case.intact is not None and not case.intact(ws):
                return LOST, f"{detail}; files that had to stay as they were changed"[:400]
            return kind, detail
    finally:
        torch.set_default_dtype(dtype)


# ---------------------------------------------------------------------------------------------
# predicates and small builders
# ---------------------------------------------------------------------------------------------

def finite(x: torch.Tensor) -> bool:
    return bool(torch.isfinite(x).all())


def all_nan(x: torch.Tensor) -> bool:
    return bool(torch.isnan(x).all())


def nan_rows(bad: list[int], good: list[int] = ()) -> Callable[[torch.Tensor], bool]:
    """The rows from NaN inputs are all NaN, the others finite."""
    return lambda out: all_nan(out[list(bad)]) and (not good or finite(out[list(good)]))


def not_finite_rows(bad: list[int]) -> Callable[[torch.Tensor], bool]:
    """No row from a non-finite input looks like a number: each holds NaN or inf."""
    return lambda out: all(not finite(out[i]) for i in bad)


def flagged(expected: list[bool]) -> Callable[[Any], bool]:
    """An evaluation whose diverged flags are ``expected``, with ``-inf`` exactly there and no NaN."""

    def holds(ev: Any) -> bool:
        fitness = ev.fitness.tolist()
        return (ev.diverged.tolist() == expected and not any(math.isnan(f) for f in fitness)
                and all((f == -INF) == d for f, d in zip(fitness, expected)))

    return holds


def in64(fn: Callable[[Workspace], Any]) -> Callable[[Workspace], Any]:
    def run64(ws: Workspace) -> Any:
        with float64():
            return fn(ws)

    return run64


def unchecked(fn: Callable[[], Any]) -> Callable[[Workspace], Any]:
    def quiet(ws: Workspace) -> Any:
        with no_validation():
            return fn()

    return quiet


def hat(radius: int = 2, **kw: Any) -> WizardHat:
    return WizardHat(1.0, 1.0, 0.1, radius=radius, **kw)


def make_field(**kw: Any) -> NeuralField:
    shape = kw.pop("shape", 8)
    kernel = kw.pop("kernel") if "kernel" in kw else hat()
    return NeuralField(shape, kernel, **kw)


def controller(**kw: Any) -> LayeredController:
    coder = kw.pop("coder", None) or VectorCoder(8, -1.0, 1.0, weights=[0.0, 1.0, 0.0, 0.5])
    return LayeredController(coder, make_field(rest=-0.5), ArgmaxDecoder(8, -10.0, 10.0),
                             input_connection=kw.pop("input_connection", Connection(8, hat())), **kw)


def cart_problem(x0: torch.Tensor | None = None, **kw: Any) -> RolloutProblem:
    x0 = torch.tensor([[0.0, 0.2, 0.0, 0.0], [0.0, -0.1, 0.0, 0.0]]) if x0 is None else x0
    fitness = kw.pop("fitness", lambda s, a, dt: stability_f1(s, dt))
    return RolloutProblem(ClosedLoop(LinearFeedback(), CartPole(), t_end=kw.pop("t_end", 0.1), dt=kw.pop("dt", 0.025)),
                          x0, fitness, **kw)


class TunedGain(GainLaw):
    """A swing-leg gain held as a parameter, so that a walker problem can tune it."""

    def __init__(self, k: float = 10.0) -> None:
        super().__init__()
        self.k = nn.Parameter(torch.tensor(k))

    def context(self, v: torch.Tensor) -> torch.Tensor:
        return self.k.expand(v.shape[0])[:, None]


WALK_STARTS = [[0.2, -0.2], [0.15, -0.16]]


def walker_problem(starts: list | None = None, **kw: Any) -> RolloutProblem:
    law = TunedGain()
    walker = SimplestWalker(gamma=0.004, hip=SwingLegPD(law))
    v = torch.tensor(WALK_STARTS if starts is None else starts)
    return RolloutProblem(Walk(walker, t_end=kw.pop("t_end", 0.5), dt=kw.pop("dt", 0.02)),
                          v, lambda record, dt: -record.effort, **kw)


class Hopeless(FunctionProblem):
    """Every candidate's fitness is NaN: what a run logs must say that nothing worked."""

    def __init__(self) -> None:
        self.controller = nn.Linear(3, 1, bias=False)
        self.space = ParameterSpace(self.controller)
        super().__init__(lambda x: torch.full(x.shape[:1], NAN, dtype=x.dtype), self.space.dim)


def nothing_worked(result: dict) -> bool:
    log = result["log"]
    return (result["best_vector"] is None and len(log) == 2
            and all(h["best"] == -INF and h["mean"] == -INF and h["diverged"] > 0 for h in log))


# ---------------------------------------------------------------------------------------------
# library-input: constructor arguments
# ---------------------------------------------------------------------------------------------

def library_cases() -> list[Case]:
    cases: list[Case] = []
    add = cases.append
    cat = "library-input"
    from torchfield.schedule import Schedule, Stimulus

    for label, stimuli in [("number", (3.0,)), ("str", ("boost",)), ("none", (None,)),
                           ("second-not-a-stimulus", (Stimulus(1.0, [(0.0, 1.0)]), [(0.0, 1.0)]))]:
        add(refuse(cat, f"Schedule:{label}", "stimulus", lambda _, s=stimuli: Schedule(*s)))

    field_bad = {
        "shape": [0, -3, 2.5, "8", (3, 3, 3), None, True, (4, 0)],
        "kernel": [None, 1.0, torch.ones(3), "gaussian"],
        "tau": [NAN, INF, -INF, 0.0, -1.0, "1.0", None, True, [1.0], torch.tensor([1.0, 2.0]), torch.tensor(NAN)],
        "rest": [NAN, INF, -INF, "low", torch.full((8,), NAN), torch.ones(3), [[1.0]]],
        "spacing": [NAN, INF, 0.0, -1.0, "1", None, True],
        "boundary": ["mirror", 3, None],
        "conv": ["gpu", None, 1],
        "activation": ["heaviside", 1.0],
    }
    for name, values in field_bad.items():
        for i, value in enumerate(values):
            add(refuse(cat, f"NeuralField:{name}={_brief(value)}#{i}", f"`{name}`",
                       lambda _, n=name, v=value: make_field(**{n: v})))
    add(refuse(cat, "NeuralField:kernel-wider-than-field", "`radius`", lambda _: make_field(kernel=hat(radius=20))))
    add(refuse(cat, "NeuralField:dtype=int64", "dtype", lambda _: make_field(dtype=torch.int64)))
    add(refuse(cat, "NeuralField:dtype='float32'", "dtype", lambda _: make_field(dtype="float32")))
    add(refuse(cat, "NeuralField:device='gpu:7'", "device", lambda _: make_field(device="gpu:7")))

    kernels = [
        (Gaussian, {"amplitude": 1.0, "sigma": 1.0, "radius": 2}, {
            "amplitude": [NAN, INF, -INF, "1", None, True, torch.tensor([1.0, 2.0]), torch.tensor(NAN)],
            "sigma": [NAN, INF, 0.0, -1.0, "1", None, torch.tensor(0.0)],
            "radius": [-1, 2.5, "3", True]}),
        (WizardHat, {"k": 1.0, "delta": 1.0, "h0": 0.1, "radius": 2}, {
            "k": [NAN, INF, "2", None], "delta": [NAN, INF, 0.0, -2.0, None], "h0": [NAN, -INF, "0"],
            "radius": [-2, 1.5]}),
        (MexicanHat, {"a_exc": 4.0, "s_exc": 1.5, "a_inh": 3.0, "s_inh": 4.0, "radius": 5}, {
            "a_exc": [NAN, INF], "s_exc": [NAN, 0.0, -1.0], "a_inh": [NAN, -INF, "3"], "s_inh": [NAN, INF, 0.0, None]}),
    ]
    for kind, base, bad in kernels:
        for name, values in bad.items():
            for i, value in enumerate(values):
                add(refuse(cat, f"{kind.__name__}:{name}={_brief(value)}#{i}", f"`{name}`",
                           lambda _, k=kind, b=base, n=name, v=value: k(**{**b, n: v})))
    array_bad = [[NAN], [1.0, INF], [-INF], [], [[1.0, 2.0]], "abc", None, ["a", "b"], torch.tensor([1.0, NAN]),
                 torch.tensor([True, False]), torch.tensor([1 + 1j]), [1.0, [2.0, 3.0]]]
    for i, values in enumerate(array_bad):
        add(refuse(cat, f"ArrayKernel:values={_brief(values)}#{i}", "`values`", lambda _, v=values: ArrayKernel(v)))
    g = lambda: Gaussian(1.0, 1.0, radius=2)  # noqa: E731
    for i, scale in enumerate([NAN, INF, torch.tensor(NAN), torch.tensor([1.0, 2.0])]):
        add(refuse(cat, f"kernel*{_brief(scale)}#{i}", "`scale`", lambda _, s=scale: (g() * s).weight()))
    add(refuse(cat, "kernel*'2'", None, lambda _: g() * "2"))
    add(refuse(cat, "kernel+1.0", None, lambda _: g() + 1.0))
    add(refuse(cat, "kernel.weight:ndim=3", "`ndim`", lambda _: g().weight(ndim=3)))
    add(refuse(cat, "kernel.weight:radius=-1", "`radius`", lambda _: g().weight(radius=-1)))
    add(refuse(cat, "kernel.weight:spacing=nan", "`spacing`", lambda _: g().weight(spacing=NAN)))
    add(refuse(cat, "kernel.weight:spacing=0", "`spacing`", lambda _: g().weight(spacing=0.0)))
    add(refuse(cat, "kernel.weight:radius=None", "`radius`", lambda _: Gaussian(1.0, 1.0).weight()))

    activations = [
        (Heaviside, "threshold", [NAN, INF, "x"]), (Heaviside, "beta", [NAN, 0.0, -1.0, "10"]),
        (Sigmoid, "beta", [NAN, 0.0, -1.0]), (Sigmoid, "threshold", [NAN, INF]),
        (TanhRate, "mu", [NAN, 0.0, -1.0, INF]),
    ]
    for kind, name, values in activations:
        for i, value in enumerate(values):
            add(refuse(cat, f"{kind.__name__}:{name}={_brief(value)}#{i}", f"`{name}`",
                       lambda _, k=kind, n=name, v=value: k(**{n: v})))

    connection_bad = [("shape", 0, "`shape`"), ("kernel", None, "`kernel`"), ("spacing", NAN, "`spacing`"),
                      ("boundary", "wrap", "`boundary`"), ("kernel", hat(radius=20), "`radius`"),
                      ("activation", "relu", "`activation`")]
    for name, value, word in connection_bad:
        def connect(_: Workspace, n: str = name, v: Any = value) -> Connection:
            kw = {"shape": 8, "kernel": hat(), n: v}
            return Connection(kw.pop("shape"), kw.pop("kernel"), **kw)

        add(refuse(cat, f"Connection:{name}={_brief(value)}", word, connect))

    for i, dt in enumerate([NAN, 0.0, -0.1, "0.025", None]):
        add(refuse(cat, f"LayeredController:dt={_brief(dt)}#{i}", "`dt`", lambda _, d=dt: controller(dt=d)))
    add(refuse(cat, "LayeredController:no-input-connection", "`input_connection`",
               lambda _: LayeredController(VectorCoder(8, -1.0, 1.0), make_field(), ArgmaxDecoder(8, -1.0, 1.0))))
    add(refuse(cat, "LayeredController:coder-grid-mismatch", "grid",
               lambda _: controller(coder=VectorCoder(6, -1.0, 1.0))))
    add(refuse(cat, "LayeredController:step-before-reset", "reset", lambda _: controller()(torch.zeros(1, 4))))

    def after_reset(_: Workspace) -> Any:
        ctl = controller()
        ctl.reset(2)
        return ctl(torch.zeros(3, 4))

    add(refuse(cat, "LayeredController:observation-batch", "`observation`", after_reset))

    coder_bad = [
        ("shape", {"shape": 0}, "`shape`"), ("low=nan", {"low": NAN}, "`low`"), ("high=inf", {"high": INF}, "`high`"),
        ("low=high", {"low": 1.0, "high": 1.0}, "`low`"), ("low>high", {"low": 1.0, "high": -1.0}, "`low`"),
        ("low='a'", {"low": "a"}, "`low`"), ("2d-scalar-range", {"shape": (3, 3)}, "`low`"),
        ("width=0", {"width": 0.0}, "`width`"), ("width=-1", {"width": -1.0}, "`width`"),
        ("width=nan", {"width": NAN}, "`width`"), ("width=inf", {"width": INF}, "`width`"),
        ("width='a'", {"width": "a"}, "`width`"), ("amplitude=nan", {"amplitude": NAN}, "`amplitude`"),
        ("amplitude=inf", {"amplitude": INF}, "`amplitude`"), ("amplitude='a'", {"amplitude": "a"}, "`amplitude`"),
        ("mode", {"mode": "medium"}, "`mode`"), ("centres", {"centres": "edges"}, "`centres`"),
        ("weights-2-rows", {"weights": [[1.0, 2.0], [3.0, 4.0]]}, "`weights`"),
        ("weights='abc'", {"weights": "abc"}, "`weights`"), ("weights-nan", {"weights": [NAN, 1.0]}, "`weights`"),
        ("weights-inf", {"weights": [INF, 0.5]}, "`weights`"),
    ]
    for label, kw, word in coder_bad:
        def code(_: Workspace, kw: dict = kw) -> VectorCoder:
            args = {"shape": 8, "low": -1.0, "high": 1.0, **kw}
            return VectorCoder(args.pop("shape"), args.pop("low"), args.pop("high"), **args)

        add(refuse(cat, f"VectorCoder:{label}", word, code))

    decoder_bad = [
        ("shape", {"shape": 0}, "`shape`"), ("low=nan", {"low": NAN}, "`low`"),
        ("low>high", {"low": 1.0, "high": -1.0}, "`low`"),
        ("fallback='x'", {"fallback": "x"}, "`fallback`"), ("fallback-3", {"fallback": [1.0, 2.0, 3.0]}, "`fallback`"),
        ("eps=nan", {"eps": NAN}, "`eps`"), ("eps='x'", {"eps": "x"}, "`eps`"), ("eps=-1", {"eps": -1.0}, "`eps`"),
    ]
    for kind in (CentroidDecoder, ArgmaxDecoder):
        for label, kw, word in decoder_bad:
            def decode(_: Workspace, k: type = kind, kw: dict = kw) -> Any:
                args = {"shape": 5, "low": -1.0, "high": 1.0, **kw}
                return k(args.pop("shape"), args.pop("low"), args.pop("high"), **args)

            add(refuse(cat, f"{kind.__name__}:{label}", word, decode))
    valuemap_bad = [("values-nan", ([NAN, 1.0],), {}, "`values`"), ("values-3d", ([[[1.0]]],), {}, "`values`"),
                    ("values='abc'", ("abc",), {}, "`values`"), ("values-empty", ([],), {}, "`values`"),
                    ("values-inf", ([1.0, -INF],), {}, "`values`"),
                    ("fallback=nan", ([1.0, 2.0],), {"fallback": NAN}, "`fallback`"),
                    ("fallback='x'", ([1.0, 2.0],), {"fallback": "x"}, "`fallback`"),
                    ("eps=nan", ([1.0, 2.0],), {"eps": NAN}, "`eps`")]
    for label, args, kw, word in valuemap_bad:
        add(refuse(cat, f"ValueMapDecoder:{label}", word, lambda _, a=args, k=kw: ValueMapDecoder(*a, **k)))

    for name in ("M", "m", "l", "g", "force_limit"):
        for i, value in enumerate([NAN, INF, 0.0, -1.0, "1", None]):
            add(refuse(cat, f"CartPole:{name}={_brief(value)}#{i}", f"`{name}`",
                       lambda _, n=name, v=value: CartPole(**{n: v})))
    for label, kw, word in [("tau=nan", {"tau": NAN}, "`tau`"), ("tau=inf", {"tau": INF}, "`tau`"),
                            ("tau='x'", {"tau": "x"}, "`tau`"), ("pole", {"pole": "rigid"}, "`pole`"),
                            ("wrap=0", {"wrap": 0.0}, "`wrap`"), ("wrap=-1", {"wrap": -1.0}, "`wrap`"),
                            ("wrap=nan", {"wrap": NAN}, "`wrap`"), ("method", {"method": "rk5"}, "`method`")]:
        add(refuse(cat, f"CartPole:{label}", word, lambda _, k=kw: CartPole(**k)))

    walker_bad = [
        ("gamma", [NAN, INF, 0.2, -0.15, None, "0.01", torch.tensor(0.01, requires_grad=True)]),
        ("fall_angle", [NAN, 0.0, -1.0, "x"]), ("max_step_time", [NAN, 0.0, INF]), ("method", ["rk5"]),
        ("hip", [3, "pd"]),
    ]
    for name, values in walker_bad:
        for i, value in enumerate(values):
            add(refuse(cat, f"SimplestWalker:{name}={_brief(value)}#{i}", f"`{name}`",
                       lambda _, n=name, v=value: SimplestWalker(**{n: v})))
    for i, k in enumerate([NAN, -1.0, INF, None, "10", torch.tensor([1.0, NAN]), torch.ones(2, 2)]):
        add(refuse(cat, f"SwingLegPD:k_phi={_brief(k)}#{i}", "`k_phi`", lambda _, k=k: SwingLegPD(k)))
    for i, ref in enumerate([NAN, INF, "x", None]):
        add(refuse(cat, f"SwingLegPD:phi_ref={_brief(ref)}#{i}", "`phi_ref`",
                   lambda _, r=ref: SwingLegPD(10.0, phi_ref=r)))
    return cases


# ---------------------------------------------------------------------------------------------
# nan: NaN and inf data, refused with validation on and propagated (never a number) without it
# ---------------------------------------------------------------------------------------------

def nan_cases() -> list[Case]:
    cases: list[Case] = []
    add = cases.append
    cat = "nan"

    def with_nan(shape: tuple[int, ...], where: tuple = (1, 3), value: float = NAN) -> torch.Tensor:
        x = torch.zeros(shape)
        x[where] = value
        return x

    f = make_field
    u_nan, u_inf = with_nan((2, 8)), with_nan((2, 8), value=INF)
    s_nan, s_inf = with_nan((2, 8)), with_nan((2, 8), value=-INF)
    for label, call, word in [
        ("field.step:u-nan", lambda: f().step(u_nan, dt=0.05), "`u`"),
        ("field.step:u-inf", lambda: f().step(u_inf, dt=0.05), "`u`"),
        ("field.step:stimulus-nan", lambda: f().step(torch.zeros(2, 8), s_nan, dt=0.05), "`stimulus`"),
        ("field.step:stimulus-inf", lambda: f().step(torch.zeros(2, 8), s_inf, dt=0.05), "`stimulus`"),
        ("field.step:stimulus-shape", lambda: f().step(torch.zeros(2, 8), torch.zeros(2, 7), dt=0.05), "`stimulus`"),
        ("field.step:u-float64", lambda: f().step(torch.zeros(2, 8, dtype=torch.float64), dt=0.05), "`u`"),
        ("field.step:u-unbatched", lambda: f().step(torch.zeros(8), dt=0.05), "`u`"),
        ("field.step:u-list", lambda: f().step([[0.0] * 8], dt=0.05), "`u`"),
        ("field.step:method", lambda: f().step(torch.zeros(2, 8), dt=0.05, method="rk5"), "`method`"),
        ("field.derivative:u-nan", lambda: f().derivative(u_nan), "`u`"),
        ("field.forward:stimuli-nan", lambda: f()(with_nan((3, 2, 8), (1, 1, 3)), dt=0.05), "`stimuli`"),
        ("field.forward:stimuli-inf", lambda: f()(with_nan((3, 2, 8), (2, 0, 0), INF), dt=0.05), "`stimuli`"),
        ("field.forward:u0-nan", lambda: f()(torch.zeros(3, 2, 8), u_nan, dt=0.05), "`u0`"),
        ("field.forward:u0-batch", lambda: f()(torch.zeros(3, 2, 8), torch.zeros(3, 8), dt=0.05), "`u0`"),
        ("field2d.step:stimulus-nan", lambda: f(shape=(4, 4)).step(torch.zeros(1, 4, 4), with_nan((1, 4, 4), (0, 1, 1)),
                                                                    dt=0.05), "`stimulus`"),
        ("field.initial_state:0", lambda: f().initial_state(0), "`batch_size`"),
        ("field.initial_state:2.5", lambda: f().initial_state(2.5), "`batch_size`"),
        ("field.initial_state:'2'", lambda: f().initial_state("2"), "`batch_size`"),
    ]:
        add(refuse(cat, label, word, lambda _, r=call: r()))
    add(check(cat, "field.step:no_validation-stimulus-nan", nan_rows([1], [0]),
              unchecked(lambda: f(rest=-0.5).step(torch.full((2, 8), -0.5), s_nan, dt=0.05)[:, 3:4])))
    add(check(cat, "field.step:no_validation-u-nan", nan_rows([1], [0]),
              unchecked(lambda: f(rest=-0.5).step(u_nan, dt=0.05)[:, 3:4])))
    add(check(cat, "field.forward:no_validation-stimuli-nan", lambda out: not finite(out[-1, 1]) and finite(out[-1, 0]),
              unchecked(lambda: f(rest=-0.5)(with_nan((3, 2, 8), (0, 1, 3)), dt=0.05))))
    add(check(cat, "field.step:no_validation-stimulus-inf", not_finite_rows([1]),
              unchecked(lambda: f(rest=-0.5).step(torch.zeros(2, 8), s_inf, dt=0.05))))
    add(check(cat, "field.derivative:no_validation-u-nan", not_finite_rows([1]),
              unchecked(lambda: f().derivative(u_nan))))

    def poisoned(name: str, value: float) -> Callable[[Workspace], Any]:
        def run(_: Workspace) -> torch.Tensor:
            field_ = f(rest=-0.5)
            with torch.no_grad():
                getattr(field_, name).fill_(value)
            return field_.step(torch.zeros(2, 8), dt=0.05)

        return run

    add(either(cat, "field.step:tau-set-to-nan", "`tau`", lambda out: not finite(out), poisoned("tau", NAN)))
    add(either(cat, "field.step:rest-set-to-inf", "`rest`", lambda out: not finite(out), poisoned("rest", INF)))

    x_nan = torch.tensor([0.3, NAN])
    coders = {
        "hard": lambda: VectorCoder(5, -1.0, 1.0), "soft": lambda: VectorCoder(5, -1.0, 1.0, mode="soft"),
        "cells-noclip": lambda: VectorCoder(5, -1.0, 1.0, centres="cells", clip=False),
        "hard-noclip": lambda: VectorCoder(5, -1.0, 1.0, clip=False),
    }
    for label, make in coders.items():
        add(refuse(cat, f"VectorCoder[{label}]:x-nan", "`x`", lambda _, m=make: m()(x_nan)))
        add(refuse(cat, f"VectorCoder[{label}]:x-inf", "`x`", lambda _, m=make: m()(torch.tensor([0.3, INF]))))
        add(check(cat, f"VectorCoder[{label}]:no_validation-nan", nan_rows([1], [0]),
                  unchecked(lambda m=make: m()(x_nan))))
        add(check(cat, f"VectorCoder[{label}]:no_validation-inf", not_finite_rows([1]),
                  unchecked(lambda m=make: m()(torch.tensor([0.3, INF])))))
    two = lambda: VectorCoder((3, 4), (-1.0, -1.0), (1.0, 1.0))  # noqa: E731
    add(refuse(cat, "VectorCoder[2d]:x-nan", "`x`", lambda _: two()(torch.tensor([[0.3, NAN]]))))
    add(check(cat, "VectorCoder[2d]:no_validation-nan", all_nan, unchecked(lambda: two()(torch.tensor([[0.3, NAN]])))))
    weighted = lambda: VectorCoder(5, -1.0, 1.0, weights=[1.0, 0.5])  # noqa: E731
    add(refuse(cat, "VectorCoder[weights]:x-nan", "`x`", lambda _: weighted()(torch.tensor([[0.1, NAN]]))))
    add(check(cat, "VectorCoder[weights]:no_validation-nan", all_nan,
              unchecked(lambda: weighted()(torch.tensor([[0.1, NAN]])))))
    for label, x, word in [("x-float64", torch.zeros(2, dtype=torch.float64), "`x`"),
                           ("x-int", torch.zeros(2, dtype=torch.int64), "`x`"), ("x-list", [0.1, 0.2], "`x`"),
                           ("x-shape", torch.zeros(2, 3), "`x`")]:
        add(refuse(cat, f"VectorCoder:{label}", word, lambda _, x=x: VectorCoder(5, -1.0, 1.0)(x)))

    def activity(shape: tuple[int, ...], value: float = NAN) -> torch.Tensor:
        a = torch.zeros((3, *shape))
        a[0].view(-1)[1] = 1.0
        a[1].view(-1)[1] = value  # one bad cell among zeros
        a[2] = value
        return a

    decoders = {
        "centroid": (lambda: CentroidDecoder(5, -1.0, 1.0), (5,)),
        "argmax": (lambda: ArgmaxDecoder(5, -1.0, 1.0), (5,)),
        "valuemap": (lambda: ValueMapDecoder([1.0, 2.0, 3.0, 4.0, 5.0]), (5,)),
        "centroid2d": (lambda: CentroidDecoder((3, 3), (-1.0, -1.0), (1.0, 1.0)), (3, 3)),
        "argmax2d": (lambda: ArgmaxDecoder((3, 3), (-1.0, -1.0), (1.0, 1.0)), (3, 3)),
        "valuemap2d": (lambda: ValueMapDecoder(torch.arange(9.0).reshape(3, 3)), (3, 3)),
    }
    for label, (make, shape) in decoders.items():
        add(refuse(cat, f"{label}:activity-nan", "`activity`", lambda _, m=make, s=shape: m()(activity(s))))
        add(refuse(cat, f"{label}:activity-inf", "`activity`", lambda _, m=make, s=shape: m()(activity(s, INF))))
        add(check(cat, f"{label}:no_validation-nan", nan_rows([1, 2], [0]),
                  unchecked(lambda m=make, s=shape: m()(activity(s)))))
        add(check(cat, f"{label}:no_validation-inf", not_finite_rows([1, 2]),
                  unchecked(lambda m=make, s=shape: m()(activity(s, INF)))))
        add(check(cat, f"{label}:no_validation-minus-inf", not_finite_rows([1, 2]),
                  unchecked(lambda m=make, s=shape: m()(activity(s, -INF)))))
        add(refuse(cat, f"{label}:activity-float64", "`activity`",
                   lambda _, m=make, s=shape: m()(torch.zeros((2, *s), dtype=torch.float64))))
        add(refuse(cat, f"{label}:activity-shape", "`activity`", lambda _, m=make: m()(torch.zeros(2, 7))))
        add(refuse(cat, f"{label}:activity-list", "`activity`", lambda _, m=make: m()([[0.0] * 5])))

    conn = lambda: Connection(8, hat())  # noqa: E731
    add(refuse(cat, "Connection:source-nan", "`source`", lambda _: conn()(u_nan)))
    add(refuse(cat, "Connection:source-inf", "`source`", lambda _: conn()(u_inf)))
    add(refuse(cat, "Connection:source-float64", "`source`", lambda _: conn()(torch.zeros(2, 8, dtype=torch.float64))))
    add(refuse(cat, "Connection:source-shape", "`source`", lambda _: conn()(torch.zeros(2, 7))))
    add(check(cat, "Connection:no_validation-source-nan", not_finite_rows([1]), unchecked(lambda: conn()(u_nan))))
    add(refuse(cat, "LayeredController.act:observation-nan", "`x`",
               lambda _: controller().act(controller().initial_state(1), torch.tensor([[0.0, NAN, 0.0, 0.0]]))))
    add(check(cat, "LayeredController.act:no_validation-observation-nan", lambda step: all_nan(step.action),
              unchecked(lambda: controller().act(controller().initial_state(1), torch.tensor([[0.0, NAN, 0.0, 0.0]])))))

    pole = CartPole
    state_nan = torch.tensor([[0.0, 0.1, 0.0, 0.0], [0.0, NAN, 0.0, 0.0]])
    for label, call, word in [
        ("CartPole.step:state-nan", lambda: pole().step(state_nan, dt=0.02), "`state`"),
        ("CartPole.step:state-inf", lambda: pole().step(torch.tensor([[INF, 0.1, 0.0, 0.0]]), dt=0.02), "`state`"),
        ("CartPole.step:action-nan", lambda: pole().step(torch.zeros(2, 4), torch.tensor([1.0, NAN]), dt=0.02),
         "`action`"),
        ("CartPole.step:action-inf", lambda: pole().step(torch.zeros(2, 4), torch.tensor([INF, 0.0]), dt=0.02),
         "`action`"),
        ("CartPole.step:state-shape", lambda: pole().step(torch.zeros(2, 3), dt=0.02), "`state`"),
        ("CartPole.step:state-float64", lambda: pole().step(torch.zeros(2, 4, dtype=torch.float64), dt=0.02),
         "`state`"),
        ("CartPole.step:action-batch", lambda: pole().step(torch.zeros(2, 4), torch.zeros(3), dt=0.02), "`action`"),
        ("CartPole.step:state-list", lambda: pole().step([[0.0] * 4], dt=0.02), "`state`"),
    ]:
        add(refuse(cat, label, word, lambda _, r=call: r()))
    add(check(cat, "CartPole.step:no_validation-state-nan", nan_rows([1], [0]),
              unchecked(lambda: pole().step(state_nan, dt=0.02)[:, 1:2])))
    add(check(cat, "CartPole.step:no_validation-action-nan", not_finite_rows([1]),
              unchecked(lambda: pole().step(torch.tensor([[0.0, 0.1, 0.0, 0.0]] * 2), torch.tensor([1.0, NAN]),
                                            dt=0.02))))
    add(check(cat, "CartPole.derivative:state-nan", not_finite_rows([1]), lambda _: pole().derivative(state_nan)))
    add(check(cat, "CartPole.energy:state-nan", lambda e: math.isnan(e[1]) and math.isfinite(e[0]),
              lambda _: pole().energy(state_nan)))
    add(check(cat, "wrap_angle:nan-inf", all_nan, lambda _: wrap_angle(torch.tensor([NAN, INF, -INF]))))

    passive = lambda: SimplestWalker(gamma=0.004)  # noqa: E731
    pd = lambda: SimplestWalker(gamma=0.004, hip=SwingLegPD(10.0))  # noqa: E731
    v_nan = [[0.2, -0.2], [NAN, -0.2]]
    for label, call, word in [
        ("walker.stride:v-nan", lambda: passive().stride(torch.tensor(v_nan), dt=0.02), "`v`"),
        ("walker.stride:v-inf", lambda: passive().stride(torch.tensor([[0.2, INF]]), dt=0.02), "`v`"),
        ("walker.stride:v-shape", lambda: passive().stride(torch.zeros(2, 3), dt=0.02), "`v`"),
        ("walker.stride:v-float32", lambda: passive().stride(torch.zeros(2, 2, dtype=torch.float32), dt=0.02), "`v`"),
        ("walker.stride:v-list", lambda: passive().stride([[0.2, -0.2]], dt=0.02), "`v`"),
        ("walker.rollout:v0-nan", lambda: pd().rollout(torch.tensor(v_nan), t_end=0.5, dt=0.02), "`v`"),
        ("walker.return_map:v-nan", lambda: pd().return_map(torch.tensor(v_nan), dt=0.02), "`v`"),
        ("walker.step:state-nan", lambda: passive().step(torch.tensor([[0.2, 0.4, NAN, 0.0]]), dt=0.02), "`state`"),
        ("walker.rollout:t_end=nan", lambda: pd().rollout(torch.tensor([[0.2, -0.2]]), t_end=NAN, dt=0.02), "`t_end`"),
        ("walker.rollout:t_end=0", lambda: pd().rollout(torch.tensor([[0.2, -0.2]]), t_end=0.0, dt=0.02), "`t_end`"),
        ("walker.rollout:dt=0", lambda: pd().rollout(torch.tensor([[0.2, -0.2]]), t_end=1.0, dt=0.0), "`dt`"),
        ("walker.rollout:dt=nan", lambda: pd().rollout(torch.tensor([[0.2, -0.2]]), t_end=1.0, dt=NAN), "`dt`"),
        ("walker.rollout:dt>t_end", lambda: pd().rollout(torch.tensor([[0.2, -0.2]]), t_end=0.01, dt=0.02), "`t_end`"),
        ("walker.stride:dt='0.01'", lambda: passive().stride(torch.tensor([[0.2, -0.2]]), dt="0.01"), "`dt`"),
        ("smnf:settings-tau-nan", lambda: named_walker("smnf", settings=SMNFSettings(tau=NAN)), "`tau`"),
        ("smnf:settings-rest-inf", lambda: named_walker("smnf", settings=SMNFSettings(rest=INF)), "`rest`"),
        ("smnf:settings-tau-0", lambda: named_walker("smnf", settings=SMNFSettings(tau=0.0)), "`tau`"),
    ]:
        add(refuse(cat, label, word, in64(lambda _, r=call: r())))
    add(either(cat, "fixed_point:guess-nan", ("`v`", "`guess`"),
               lambda fp: not bool(fp.converged.any()) and all_nan(fp.v[1:]),
               in64(lambda _: fixed_point(passive(), torch.tensor(v_nan), dt=0.02))))
    add(check(cat, "walker.rollout:no_validation-v0-nan", lambda record: record.fallen.tolist() == [False, True],
              in64(unchecked(lambda: pd().rollout(torch.tensor(v_nan), t_end=0.5, dt=0.02)))))
    add(check(cat, "walker.stride:no_validation-v-nan",
              lambda out: out[2].tolist() == [False, True] and all_nan(out[0][1]),
              in64(unchecked(lambda: passive().stride(torch.tensor(v_nan), dt=0.02)))))
    add(either(cat, "walker.rollout:policy-gain-nan", "`k_phi`", lambda record: bool(record.fallen.all()),
               in64(lambda _: SimplestWalker(gamma=0.004, hip=SwingLegPD(StrikePolicy(
                   lambda v: torch.full(v.shape[:1], NAN)))).rollout(torch.tensor([[0.2, -0.2]]), t_end=2.0, dt=0.02))))

    for label, x0 in [("nan", [[0.0, NAN, 0.0, 0.0]]), ("inf", [[0.0, 0.1, INF, 0.0]]),
                      ("one-nan-of-five", [[0.0, 0.1 * i, 0.0, 0.0] for i in range(4)] + [[NAN, 0.0, 0.0, 0.0]])]:
        add(refuse(cat, f"RolloutProblem[cartpole]:start-{label}", "`starts`",
                   lambda _, x=x0: cart_problem(torch.tensor(x))))
    add(refuse(cat, "RolloutProblem[walker]:start-nan", "`starts`",
               in64(lambda _: walker_problem([[0.2, -0.2], [NAN, -0.2]]))))

    def evaluate(make_population: Callable[[torch.Tensor], torch.Tensor], method: str = "evaluate"):
        def run(_: Workspace) -> Any:
            problem = cart_problem()
            return getattr(problem, method)(make_population(problem.space.get().repeat(3, 1)))

        return run

    def poke(value: float, row: int = 1) -> Callable[[torch.Tensor], torch.Tensor]:
        def change(p: torch.Tensor) -> torch.Tensor:
            p[row, 0] = value
            return p

        return change

    for method in ("evaluate", "evaluate_loop"):
        add(check(cat, f"RolloutProblem.{method}:all-nan-population", flagged([True] * 3),
                  evaluate(lambda p: torch.full_like(p, NAN), method)))
        add(check(cat, f"RolloutProblem.{method}:one-nan-individual", flagged([False, True, False]),
                  evaluate(poke(NAN), method)))
        add(check(cat, f"RolloutProblem.{method}:one-inf-individual", flagged([False, True, False]),
                  evaluate(poke(INF), method)))
    add(check(cat, "RolloutProblem.evaluate:fitness-returns-nan", flagged([True, True]),
              lambda _: cart_problem(fitness=lambda s, a, dt: torch.full(s.shape[1:2], NAN)).evaluate(
                  cart_problem().space.get().repeat(2, 1))))
    def field_population(_: Workspace) -> Any:
        from train.__main__ import build_problem

        problem = build_problem(t_end=0.25, dt=0.025, smooth=False)  # the thesis's field controller
        x = problem.space.get()
        return problem.evaluate(torch.stack([x, x * 1e38, torch.full_like(x, 3e38)]))  # kernels that overflow

    add(check(cat, "RolloutProblem[field].evaluate:nan-field-state-is-diverged", flagged([False, True, True]),
              field_population))
    add(check(cat, "RolloutProblem.evaluate:huge-gains-consistent",
              lambda ev: not bool(torch.isnan(ev.fitness).any()) and torch.equal(ev.diverged, ev.fitness == -INF),
              evaluate(lambda p: p * 1e37)))

    def walker_population(change: Callable[[torch.Tensor], torch.Tensor]) -> Callable[[Workspace], Any]:
        def run(_: Workspace) -> Any:
            problem = walker_problem()
            return problem.evaluate(change(problem.space.get().repeat(3, 1)))

        return run

    add(check(cat, "RolloutProblem[walker].evaluate:one-nan-individual", flagged([False, True, False]),
              in64(walker_population(poke(NAN)))))
    add(check(cat, "RolloutProblem[walker].evaluate:all-inf", flagged([True] * 3),
              in64(walker_population(lambda p: torch.full_like(p, INF)))))

    def set_into(x: Callable[[ParameterSpace], torch.Tensor], log: bool = False) -> Callable[[Workspace], Any]:
        def run(_: Workspace) -> Any:
            module = LinearFeedback()
            space = ParameterSpace(module, log=["gains"] if log else ())
            space.set(x(space))
            return module.gains.detach().clone()

        return run

    add(refuse(cat, "ParameterSpace.set:nan", "`x`", set_into(lambda s: torch.full((s.dim,), NAN))))
    add(refuse(cat, "ParameterSpace.set:inf", "`x`", set_into(lambda s: torch.full((s.dim,), -INF))))
    add(refuse(cat, "ParameterSpace.set:one-nan", "`x`", set_into(lambda s: torch.tensor([0.0, NAN, 0.0, 0.0]))))
    add(either(cat, "ParameterSpace.set:log-overflow", "`x`", finite,
               set_into(lambda s: torch.full((s.dim,), 1000.0), log=True)))
    return cases


# ---------------------------------------------------------------------------------------------
# range/dtype: values checked after conversion to the module's dtype, and time steps
# ---------------------------------------------------------------------------------------------

def range_cases() -> list[Case]:
    cases: list[Case] = []
    add = cases.append
    cat = "range/dtype"
    f32, f64 = torch.float32, torch.float64
    for tau in (1e-300, 1e39, 1e-39, 1e-46):
        add(refuse(cat, f"NeuralField:tau={tau:g}-float32", "`tau`", lambda _, t=tau: make_field(tau=t, dtype=f32)))
    for tau in (1e-300, 1e39):
        add(check(cat, f"NeuralField:tau={tau:g}-float64", lambda fl, t=tau: fl.tau.item() == t,
                  lambda _, t=tau: make_field(tau=t, dtype=f64, kernel=hat(dtype=f64))))
    for label, call, word in [
        ("NeuralField:spacing=1e-30-2d-float32", lambda: make_field(shape=(4, 4), spacing=1e-30, dtype=f32),
         "`spacing"),
        ("NeuralField:spacing=1e39-float32", lambda: make_field(spacing=1e39, dtype=f32), "`spacing"),
        ("NeuralField:spacing=1e20-2d-float32", lambda: make_field(shape=(4, 4), spacing=1e20, dtype=f32), "`spacing"),
        ("NeuralField:rest=1e39-float32", lambda: make_field(rest=1e39, dtype=f32), "`rest`"),
        ("NeuralField:rest-float64-tensor-1e300",
         lambda: make_field(rest=torch.full((8,), 1e300, dtype=f64), dtype=f32),
         "`rest`"),
        ("Connection:spacing=1e-300", lambda: Connection(8, Gaussian(1.0, 1.0, radius=2), spacing=1e-300), "`spacing`"),
        ("WizardHat:k=1e39-float32", lambda: WizardHat(1e39, 1.0, 0.1, dtype=f32), "`k`"),
        ("WizardHat:delta=1e-300-float32", lambda: WizardHat(1.0, 1e-300, 0.1, dtype=f32), "`delta`"),
        ("Gaussian:sigma=1e-50-float32", lambda: Gaussian(1.0, 1e-50, dtype=f32), "`sigma`"),
        ("Gaussian:sigma=1e39-float32", lambda: Gaussian(1.0, 1e39, dtype=f32), "`sigma`"),
        ("Gaussian:amplitude=1e39-float32", lambda: Gaussian(1e39, 1.0, dtype=f32), "`amplitude`"),
        ("MexicanHat:s_inh=1e-300-float32", lambda: MexicanHat(1.0, 1.0, 1.0, 1e-300, dtype=f32), "`s_inh`"),
        ("ArrayKernel:1e39-float32", lambda: ArrayKernel([1.0, 1e39], dtype=f32), "`values`"),
        ("ArrayKernel:float64-tensor-1e300-to-float32",
         lambda: ArrayKernel(torch.tensor([1e300], dtype=f64), dtype=f32),
         "`values`"),
        ("kernel*1e40-float32", lambda: Gaussian(1.0, 1.0, radius=2) * 1e40, "`scale`"),
        ("VectorCoder:width=1e-300-float32", lambda: VectorCoder(5, -1.0, 1.0, width=1e-300, dtype=f32), "`width`"),
        ("VectorCoder:range-1e39-float32", lambda: VectorCoder(5, -1e39, 1e39, dtype=f32), "`low`"),
        ("VectorCoder:range-1e-45-float32", lambda: VectorCoder(5, 0.0, 1e-45, dtype=f32), "`low`"),
        ("CentroidDecoder:range-1e39-float32", lambda: CentroidDecoder(5, -1e39, 1e39, dtype=f32), "`low`"),
        ("CartPole:M=1e39", lambda: CartPole(M=1e39), "`M`"), ("CartPole:m=1e-300", lambda: CartPole(m=1e-300), "`m`"),
        ("CartPole:l=1e-300", lambda: CartPole(l=1e-300), "`l`"),
        ("CartPole:g=1e-50", lambda: CartPole(g=1e-50), "`g`"),
        ("CartPole:force_limit=1e39", lambda: CartPole(force_limit=1e39), "`force_limit`"),
        ("CartPole:tau=1e39", lambda: CartPole(tau=1e39), "`tau`"),
        ("Sigmoid:beta=1e39-float32", lambda: Sigmoid(beta=1e39, dtype=f32), "`beta`"),
    ]:
        add(refuse(cat, label, word, lambda _, r=call: r()))
    add(check(cat, "ArrayKernel:1e39-float64", lambda k: k.values[1].item() == 1e39,
              lambda _: ArrayKernel([1.0, 1e39], dtype=f64)))

    u = lambda: torch.zeros(2, 8)  # noqa: E731
    for i, dt in enumerate([0.0, -0.1, NAN, INF, -INF, "0.1", None, True, [0.1], torch.tensor([0.1, 0.2]),
                            torch.tensor(0.0), torch.tensor(NAN), torch.tensor(-1.0), 1e-300, 1e-46]):
        add(refuse(cat, f"field.step:dt={_brief(dt)}#{i}", "`dt`", lambda _, d=dt: make_field().step(u(), dt=d)))
    for i, dt in enumerate([0.0, NAN, "0.05", 1e-300]):
        add(refuse(cat, f"field.forward:dt={_brief(dt)}#{i}", "`dt`",
                   lambda _, d=dt: make_field()(torch.zeros(3, 2, 8), dt=d)))
    for i, dt in enumerate([0.0, NAN, torch.tensor(0.0), 1e-300, "0.02"]):
        add(refuse(cat, f"CartPole.step:dt={_brief(dt)}#{i}", "`dt`",
                   lambda _, d=dt: CartPole().step(torch.zeros(2, 4), dt=d)))
    add(check(cat, "field.step:dt-tensor", lambda pair: finite(pair[0]) and torch.equal(pair[0], pair[1]),
              lambda _: (make_field(rest=-0.5).step(torch.full((2, 8), 0.3), dt=torch.tensor(0.05)),
                         make_field(rest=-0.5).step(torch.full((2, 8), 0.3), dt=0.05))))
    add(check(cat, "field.step:dt=1e-300-float64", finite,
              lambda _: make_field(dtype=f64, kernel=hat(dtype=f64)).step(torch.zeros(1, 8, dtype=f64), dt=1e-300)))
    add(check(cat, "CartPole.step:dt-tensor", finite,
              lambda _: CartPole().step(torch.tensor([[0.0, 0.1, 0.0, 0.0]]), dt=torch.tensor(0.02))))
    return cases


# ---------------------------------------------------------------------------------------------
# train: problems, spaces, trainers and the runner
# ---------------------------------------------------------------------------------------------

def train_cases() -> list[Case]:
    cases: list[Case] = []
    add = cases.append
    cat = "train"
    for i, dt in enumerate([0.0, -0.1, NAN, INF, "0.025", None, torch.tensor(0.0)]):
        add(refuse(cat, f"RolloutProblem:dt={_brief(dt)}#{i}", "`dt`", lambda _, d=dt: cart_problem(dt=d)))
    for i, t_end in enumerate([0.0, -1.0, NAN, INF, "1", None]):
        add(refuse(cat, f"RolloutProblem:t_end={_brief(t_end)}#{i}", "`t_end`",
                   lambda _, t=t_end: cart_problem(t_end=t)))
    add(refuse(cat, "RolloutProblem:t_end<dt", "`t_end`", lambda _: cart_problem(t_end=0.01)))
    add(refuse(cat, "RolloutProblem:t_end-off-the-grid", "`t_end`", lambda _: cart_problem(t_end=0.11)))
    add(refuse(cat, "RolloutProblem[walker]:t_end-off-the-grid", "`t_end`",
               in64(lambda _: walker_problem(t_end=0.53))))
    add(refuse(cat, "RolloutProblem:too-many-steps", "`t_end`", lambda _: cart_problem(t_end=1e9)))
    add(refuse(cat, "RolloutProblem[walker]:dt=0", "`dt`", in64(lambda _: walker_problem(dt=0.0))))
    add(refuse(cat, "RolloutProblem[walker]:too-many-steps", "`t_end`", in64(lambda _: walker_problem(t_end=1e9))))
    for label, x0 in [("empty", torch.zeros(0, 4)), ("width-3", torch.zeros(2, 3)), ("1d", torch.zeros(4)),
                      ("list", [[0.0, 0.1, 0.0, 0.0]])]:
        add(refuse(cat, f"RolloutProblem:starts-{label}", "`starts`", lambda _, x=x0: cart_problem(x)))
    add(refuse(cat, "RolloutProblem:reduce", "`reduce`", lambda _: cart_problem(reduce="median")))

    def evaluate(population: Callable[[int], Any]) -> Callable[[Workspace], Any]:
        def run(_: Workspace) -> Any:
            problem = cart_problem()
            return problem.evaluate(population(problem.dim))

        return run

    for label, population in [("population-0", lambda d: torch.zeros(0, d)),
                              ("population-dim", lambda d: torch.zeros(3, d + 1)),
                              ("population-1d", lambda d: torch.zeros(d)), ("population-list", lambda d: [[0.0] * d])]:
        add(refuse(cat, f"RolloutProblem.evaluate:{label}", "`population`", evaluate(population)))

    module = LinearFeedback
    for label, kw, word in [("names-unknown", {"names": ["nope"]}, "nope"), ("names-empty", {"names": []}, "`names`"),
                            ("bounds-reversed", {"bounds": {"gains": (1.0, 0.0)}}, "`bounds"),
                            ("bounds-single", {"bounds": {"gains": (0.0,)}}, "`bounds"),
                            ("bounds-untuned", {"bounds": {"other": (0.0, 1.0)}}, "`bounds"),
                            ("bounds-strings", {"bounds": {"gains": ("a", 1.0)}}, "`bounds"),
                            ("bounds-nan", {"bounds": {"gains": (NAN, 1.0)}}, "`bounds"),
                            ("log-untuned", {"log": ["nope"]}, "`log`")]:
        add(refuse(cat, f"ParameterSpace:{label}", word, lambda _, k=kw: ParameterSpace(module(), **k)))

    def zero_gain_log(_: Workspace) -> ParameterSpace:
        m = module()
        with torch.no_grad():
            m.gains[0] = 0.0
        return ParameterSpace(m, log=["gains"])

    add(refuse(cat, "ParameterSpace:log-zero-entry", "`log`", zero_gain_log))
    add(refuse(cat, "ParameterSpace.set:shape", "`x`", lambda _: ParameterSpace(module()).set(torch.zeros(5))))
    add(refuse(cat, "ParameterSpace.set:list", "`x`", lambda _: ParameterSpace(module()).set([0.0] * 4)))

    def trainer(method: str, **kw: Any) -> Callable[[Workspace], Any]:
        return lambda _: make_trainer(cart_problem(), method, **kw)

    add(refuse(cat, "make_trainer:method", "`method`", trainer("sgd")))
    for method in ("haea", "ea", "cmaes"):
        for i, population in enumerate([0, -1, 2.5, "8", True, 1]):
            add(refuse(cat, f"make_trainer[{method}]:population={_brief(population)}#{i}", "`population`",
                       trainer(method, population=population)))
        for i, sigma in enumerate([NAN, INF, 0.0, -1.0, "0.3"]):
            add(refuse(cat, f"make_trainer[{method}]:sigma={_brief(sigma)}#{i}", "`sigma",
                       trainer(method, sigma=sigma)))
    add(refuse(cat, "make_trainer[ea]:population=3", "`population`", trainer("ea", population=3)))
    for i, lr in enumerate([NAN, 0.0, -1.0, INF, "0.01"]):
        add(refuse(cat, f"make_trainer[bptt]:lr={_brief(lr)}#{i}", "`lr`", trainer("bptt", lr=lr)))
    for i, clip in enumerate([NAN, -1.0, 0.0, "1"]):
        add(refuse(cat, f"make_trainer[bptt]:clip={_brief(clip)}#{i}", "`clip`", trainer("bptt", clip=clip)))
    add(refuse(cat, "make_trainer:start-shape", "`start`",
               lambda _: make_trainer(cart_problem(), "haea", start=torch.zeros(4, 3))))
    add(refuse(cat, "make_trainer:start-nan", "`start`",
               lambda _: make_trainer(cart_problem(), "haea", start=torch.full((4, 4), NAN, dtype=torch.float64))))
    add(refuse(cat, "make_trainer[cmaes]:start", "`start`",
               lambda _: make_trainer(cart_problem(), "cmaes", start=torch.zeros(4, 4))))
    add(refuse(cat, "HAEA:population-1", "`population`", lambda _: HAEA(torch.zeros(1, 3), [GaussianMutation()])))
    add(refuse(cat, "HAEA:no-operators", "`operators`", lambda _: HAEA(torch.zeros(4, 3), [])))
    add(refuse(cat, "SimpleEA:elite=0.7", "`elite`",
               lambda _: SimpleEA(torch.zeros(8, 3), [GaussianMutation()], elite=0.7)))
    for i, sigma in enumerate([NAN, INF, 0.0, -0.3]):
        add(refuse(cat, f"GaussianMutation:sigma={sigma}#{i}", "`sigma`", lambda _, s=sigma: GaussianMutation(s)))
    add(refuse(cat, "CMAES:x0-nan", "`x0`", lambda _: CMAES(torch.tensor([NAN, 0.0], dtype=torch.float64), 0.3)))
    add(refuse(cat, "CMAES:x0-2d", "`x0`", lambda _: CMAES(torch.zeros(2, 2, dtype=torch.float64), 0.3)))
    add(refuse(cat, "CMAES:sigma0=nan", "`sigma0`", lambda _: CMAES(torch.zeros(2, dtype=torch.float64), NAN)))
    add(refuse(cat, "CMAES:sigma0=inf", "`sigma0`", lambda _: CMAES(torch.zeros(2, dtype=torch.float64), INF)))

    def running(**settings: Any) -> Callable[[Workspace], Any]:
        def go(ws: Workspace) -> Any:
            kw = dict(settings)
            out = kw.pop("out", None)
            return run(make_trainer(cart_problem(), "haea", population=4), progress=False,
                       out=None if out is None else ws / out, **kw)

        return go

    for i, generations in enumerate([-3, 2.5, "3", True, NAN, None]):
        add(refuse(cat, f"run:generations={_brief(generations)}#{i}", "`generations`",
                   running(generations=generations)))
    for i, every in enumerate([0, -1, 1.5]):
        add(refuse(cat, f"run:checkpoint_every={every}#{i}", "`checkpoint_every`",
                   running(generations=1, checkpoint_every=every)))
    add(refuse(cat, "run:resume-without-out", "`resume`", running(generations=1, resume=True)))
    add(refuse(cat, "run:resume-and-overwrite", "not both",
               running(generations=1, resume=True, overwrite=True, out="r")))
    add(refuse(cat, "run:out-is-a-file", "is a file", running(generations=1, out="FILE"),
               setup=lambda ws: (ws / "FILE").write_text("x"), intact=lambda ws: (ws / "FILE").read_text() == "x"))
    add(refuse(cat, "run:out-below-a-file", "cannot create", running(generations=1, out="FILE/below"),
               setup=lambda ws: (ws / "FILE").write_text("x")))
    add(refuse(cat, "run:out-in-proc", "pick another",
               lambda ws: run(make_trainer(cart_problem(), "haea", population=4),
                                                                       generations=1, out=PROC, progress=False)))

    def evaluate_only(result: dict) -> bool:
        return result["evaluate_only"] and result["best_vector"] is None and result["log"] == []

    add(check(cat, "run:generations=0-evaluates-only", evaluate_only, running(generations=0, out="r")))
    add(check(cat, "run:generations=0-log-says-so",
              lambda line: line.get("evaluate_only") is True and line.get("trained") is False,
              lambda ws: (running(generations=0, out="r")(ws), json.loads((ws / "r" / "log.jsonl").read_text()))[1]))
    for method in ("haea", "ea", "cmaes"):
        add(check(cat, f"run[{method}]:all-nan-fitness-logged-as-diverged", nothing_worked,
                  lambda _, m=method: run(make_trainer(Hopeless(), m, population=4), generations=2, progress=False)))
    add(check(cat, "FunctionProblem:nan-and-inf-are-diverged", flagged([False, True, True]),
              lambda _: FunctionProblem(lambda x: x[:, 0], 1).evaluate(torch.tensor([[1.0], [NAN], [-INF]]))))
    add(check(cat, "BPTT:nan-loss-is-diverged", lambda info: info["diverged"] == 1 and info["best"] == -INF,
              lambda _: BPTT(cart_problem(fitness=lambda s, a, dt: torch.full(s.shape[1:2], NAN) + 0 * a.sum()))
              .step()))
    return cases


# ---------------------------------------------------------------------------------------------
# checkpoint: files that must be refused (CheckpointError) and never run code
# ---------------------------------------------------------------------------------------------

def payload() -> dict:
    return {"config": {"seed": 1}, "generation": 3, "trainer": {"x": torch.arange(50.0, dtype=torch.float64)},
            "rng": torch.get_rng_state()}


def framed(body: bytes) -> bytes:
    """``body`` under a well-formed header whose digest matches it."""
    return MAGIC + hashlib.sha256(body).hexdigest().encode() + b"\n" + body


def torch_bytes(obj: Any) -> bytes:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.getvalue()


class Exploit:
    """Pickled, it calls ``open(target, "w")`` when loaded: a file appears if the payload ever runs."""

    def __init__(self, target: str) -> None:
        self.target = target

    def __reduce__(self) -> tuple:
        return open, (self.target, "w")


HEADER = len(MAGIC) + 65


def checkpoint_cases() -> list[Case]:
    cases: list[Case] = []
    add = cases.append
    cat = "checkpoint"

    def damaged(change: Callable[[bytes], bytes], config: dict | None = None) -> Callable[[Workspace], Any]:
        def go(ws: Workspace) -> Any:
            path = ws / "checkpoint.pt"
            save_checkpoint(path, payload())
            path.write_bytes(change(path.read_bytes()))
            return load_checkpoint(path, config={"seed": 1} if config is None else config)

        return go

    def flip(at: Callable[[int], int]) -> Callable[[bytes], bytes]:
        def change(data: bytes) -> bytes:
            i = at(len(data))
            return data[:i] + bytes([data[i] ^ 0x5A]) + data[i + 1:]

        return change

    flips = {"first-byte": lambda n: 0, "magic": lambda n: 10, "digest-start": lambda n: len(MAGIC),
             "digest-middle": lambda n: len(MAGIC) + 30, "header-newline": lambda n: HEADER - 1,
             "body-start": lambda n: HEADER, "body-100": lambda n: HEADER + 100, "middle": lambda n: n // 2,
             "three-quarters": lambda n: 3 * n // 4, "last-byte": lambda n: n - 1}
    for label, at in flips.items():
        add(refuse(cat, f"load:flipped-{label}", "checkpoint", damaged(flip(at)), errors=(CheckpointError,)))
    cuts = {"empty": lambda d: b"", "10-bytes": lambda d: d[:10], "header-less-newline": lambda d: d[:HEADER - 1],
            "header-only": lambda d: d[:HEADER], "header+10": lambda d: d[:HEADER + 10],
            "half": lambda d: d[:len(d) // 2],
            "last-byte-cut": lambda d: d[:-1], "byte-appended": lambda d: d + b"\0",
            "digest-uppercase": lambda d: d[:len(MAGIC)] + d[len(MAGIC):HEADER - 1].upper() + d[HEADER - 1:],
            "old-magic": lambda d: d.replace(b"torchfield-checkpoint-2", b"torchfield-checkpoint-1", 1),
            "no-header": lambda d: d[HEADER:], "random-bytes": lambda d: os.urandom(len(d)),
            "text": lambda d: b"generation: 3\n", "header-twice": lambda d: d[:HEADER] + d}
    for label, change in cuts.items():
        add(refuse(cat, f"load:{label}", "checkpoint", damaged(change), errors=(CheckpointError,)))
    wrapped = {
        "plain-torch-save": lambda ws: torch_bytes(payload()),
        "plain-pickle": lambda ws: pickle.dumps({"format": FORMAT, "generation": 3}),
        "framed-list": lambda ws: framed(torch_bytes([1, 2, 3])),
        "framed-no-format": lambda ws: framed(torch_bytes({"generation": 3})),
        "framed-wrong-format": lambda ws: framed(torch_bytes({"format": "torchfield-train-0", "generation": 3})),
        "framed-plain-pickle": lambda ws: framed(pickle.dumps({"format": FORMAT, "generation": 3})),
        "framed-garbage": lambda ws: framed(b"\x80\x04garbage"),
        "framed-empty-body": lambda ws: framed(b""),
    }
    for label, make in wrapped.items():
        def go(ws: Workspace, make: Callable = make) -> Any:
            path = ws / "checkpoint.pt"
            path.write_bytes(make(ws))
            return load_checkpoint(path)

        add(refuse(cat, f"load:{label}", "checkpoint", go, errors=(CheckpointError,)))
    exploits = {
        "pickle-exploit": lambda target: pickle.dumps({"format": FORMAT, "x": Exploit(target)}),
        "framed-pickle-exploit": lambda target: framed(pickle.dumps({"format": FORMAT, "x": Exploit(target)})),
        "framed-torch-exploit": lambda target: framed(torch_bytes({"format": FORMAT, "x": Exploit(target)})),
        "torch-exploit": lambda target: torch_bytes({"format": FORMAT, "x": Exploit(target)}),
    }
    for label, make in exploits.items():
        def go(ws: Workspace, make: Callable = make) -> Any:
            sentinel, path = ws / "pwned", ws / "checkpoint.pt"
            path.write_bytes(make(str(sentinel)))
            try:
                result = load_checkpoint(path)
            except BaseException:
                if sentinel.exists():
                    return "the checkpoint ran code"
                raise
            return result

        add(refuse(cat, f"load:{label}-never-runs", "checkpoint", go, errors=(CheckpointError,)))
    add(refuse(cat, "load:missing", "checkpoint", lambda ws: load_checkpoint(ws / "none.pt"),
               errors=(CheckpointError,)))
    add(refuse(cat, "load:a-folder", "checkpoint", lambda ws: load_checkpoint(ws.root), errors=(CheckpointError,)))
    add(refuse(cat, "load:other-config", "different configuration", damaged(lambda d: d, {"seed": 2}),
               errors=(CheckpointError,)))
    add(check(cat, "load:round-trip",
              lambda p: torch.equal(p["trainer"]["x"], payload()["trainer"]["x"]) and p["generation"] == 3,
              damaged(lambda d: d)))
    add(refuse(cat, "save:to-proc", PROC, lambda ws: save_checkpoint(f"{PROC}/checkpoint.pt", payload()), errors=PATHS))
    add(refuse(cat, "save:onto-a-folder", "checkpoint", lambda ws: (ws / "checkpoint.pt").mkdir() or
               save_checkpoint(ws / "checkpoint.pt", payload()), errors=PATHS))

    def saved_then_loaded(extra: Callable[[], Any]) -> Callable[[Workspace], Any]:
        def go(ws: Workspace) -> Any:
            save_checkpoint(ws / "c.pt", {**payload(), "extra": extra()})
            try:
                return load_checkpoint(ws / "c.pt")
            except CheckpointError as error:
                raise Lost(f"saved, but it can never be loaded: {_one_line(error)}") from None

        return go

    # a checkpoint that saves but can never be loaded back loses the run: refuse it when saving
    add(either(cat, "save:a-lambda", "`payload`", lambda p: "extra" in p, saved_then_loaded(lambda: (lambda: 1))))
    add(either(cat, "save:a-module", "`payload`", lambda p: "extra" in p, saved_then_loaded(lambda: nn.Linear(2, 2))))
    add(either(cat, "save:an-object", "`payload`", lambda p: "extra" in p, saved_then_loaded(lambda: Exploit("x"))))
    return cases


# ---------------------------------------------------------------------------------------------
# files: gain maps, tuned settings and JSON results
# ---------------------------------------------------------------------------------------------

def _grid(value: Any) -> str:
    return json.dumps({"kmap": [[value] * 17 for _ in range(17)]})


BAD_MAPS: dict[str, str | bytes | None] = {
    "missing": None, "folder": "<folder>", "empty": "", "not-json": "{corrupt", "list": "[]", "null": "null",
    "number": '{"kmap": 3}', "other-key": '{"map": [[1]]}',
    "16-rows": json.dumps({"kmap": [[1.0] * 17] * 16}), "16-columns": json.dumps({"kmap": [[1.0] * 16] * 17}),
    "ragged": json.dumps({"kmap": [[1.0] * 17] * 16 + [[1.0] * 3]}), "strings": _grid("10"), "booleans": _grid(True),
    "nested": _grid([10.0]), "binary": b"\xff\xfe\x00\x9c garbage",
    "infinite": _grid(INF), "negative": _grid(-5.0), "overflow": _grid(1.0).replace("1.0", "1e400"),
}
VALUE_MAPS = ("infinite", "negative", "overflow")  # well formed, but gains no walker can use


def place_map(ws: Workspace, name: str) -> str:
    """Write the bad map ``name`` into ``ws``; its file name, which any refusal must name."""
    path = ws / f"kmap-{name}.json"
    content = BAD_MAPS.get(name, _grid(None) if name == "no-walkable-node" else None)
    if content == "<folder>":
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    return path.name


def strict_json(path: Path) -> Any:
    def no_constant(name: str) -> None:
        raise ValueError(f"{path} holds {name}, which is not JSON")

    return json.loads(path.read_text(), parse_constant=no_constant)


def file_cases() -> list[Case]:
    cases: list[Case] = []
    add = cases.append
    cat = "files"
    for name in BAD_MAPS:
        add(refuse(cat, f"load_map:{name}", f"kmap-{name}.json", lambda ws, n=name: load_map(ws / place_map(ws, n)),
                   errors=PATHS))
    tuned = {"missing": None, "not-json": "{", "no-settings": '{"tau": 0.5}',
             "unknown-field": '{"settings": {"speed": 1}}',
             "tau-string": '{"settings": {"tau": "fast"}}', "tau-nan": '{"settings": {"tau": NaN}}',
             "settings-list": '{"settings": [0.5]}'}
    for label, text in tuned.items():
        def go(ws: Workspace, text: str | None = text) -> Any:
            path = ws / "smnf_tuned.json"
            if text is not None:
                path.write_text(text)
            return load_tuned(path)

        add(refuse(cat, f"load_tuned:{label}", "smnf_tuned.json", go, errors=PATHS))
    add(refuse(cat, "write_json:to-proc", PROC, lambda ws: write_json(f"{PROC}/r.json", {"a": 1}), errors=PATHS))
    add(refuse(cat, "write_json:onto-a-folder", "r.json",
               lambda ws: (ws / "r.json").mkdir() or write_json(ws / "r.json", {}),
               errors=PATHS))
    add(refuse(cat, "write_json:below-a-file", "FILE", lambda ws: write_json(ws / "FILE" / "r.json", {}), errors=PATHS,
               setup=lambda ws: (ws / "FILE").write_text("x")))
    add(refuse(cat, "write_atomically:to-proc", PROC, lambda ws: write_atomically(f"{PROC}/x.bin", b"x"), errors=PATHS))
    add(refuse(cat, "write_json:not-serialisable-keeps-old", None,
               lambda ws: write_json(ws / "r.json", {"x": object()}),
               setup=lambda ws: write_json(ws / "r.json", {"old": 1}),
               intact=lambda ws: strict_json(ws / "r.json") == {"old": 1}))
    add(either(cat, "write_json:nan-is-not-json", "`data`", lambda path: strict_json(path) is not None,
               lambda ws: write_json(ws / "r.json", {"f1": NAN, "x": [INF]})))
    return cases


# ---------------------------------------------------------------------------------------------
# cli: every command of the three programs with bad values, in-process
# ---------------------------------------------------------------------------------------------

BASES: dict[tuple[str, str | None], list[str]] = {
    ("train", None): ["--generations", "1", "--population", "4", "--t-end", "0.1", "--out", "run", "--no-progress"],
    ("cartpole", "evaluate"): ["evaluate", "--controller", "direct", "--t-end", "0.1"],
    ("cartpole", "compare"): ["compare", "--t-end", "0.1", "--out", "cmp"],
    ("cartpole", "robustness"): ["robustness", "--t-end", "0.1"],
    ("cartpole", "goal"): ["goal", "--controller", "direct", "--t-end", "0.1"],
    ("cartpole", "evolve"): ["evolve", "--generations", "1", "--population", "4", "--t-end", "0.1", "--out", "run",
                             "--no-progress"],
    ("cartpole", "bptt"): ["bptt", "--iterations", "1", "--t-end", "0.1", "--out", "run", "--no-progress"],
    ("cartpole", "gradients"): ["gradients", "--t-end", "0.1"],
    ("cartpole", "race"): ["race", "--seconds", "0.1", "--t-end", "0.1", "--population", "2", "--horizons", "0.1",
                           "--compile", "off", "--out", "rc"],
    ("walker", "gradients"): ["gradients", "--t-end", "0.05", "--firing", "10", "--out", "gr"],
    ("walker", "curves"): ["curves", "no-run-here", "--out", "cv"],
    ("walker", "kmap"): ["kmap", "--t-walk", "0.1", "--iterations", "1", "--out", "km"],
    ("walker", "evaluate"): ["evaluate", "--controller", "sf", "--t-end", "0.1"],
    ("walker", "compare"): ["compare", "--t-end", "0.1", "--out", "wc"],
    ("walker", "basin"): ["basin", "--controller", "sf", "--grid", "2", "--t-end", "0.1", "--out", "wb"],
    ("walker", "stability"): ["stability", "--controller", "sf"],
    ("walker", "tune"): ["tune", "--generations", "1", "--population", "2", "--t-end", "0.1", "--t-check", "0.1",
                         "--out", "tn"],
    ("walker", "nodes"): ["nodes", "--controller", "osm", "--every", "8", "--t-walk", "0.1"],
    ("walker", "tune-front"): ["tune-front", "--generations", "1", "--population", "2", "--t-end", "0.1",
                               "--t-proxy", "0.1", "--proxy-grid", "2", "--out", "tf"],
    ("walker", "pareto"): ["pareto", "--controller", "sf", "--grid", "2", "--t-end", "0.1", "--out", "pp"],
    ("bench", None): ["--quick", "--only", "roofline", "--json", "b.json"],
    ("pendulum", None): ["--generations", "0", "--population", "4", "--grid", "3", "--episodes", "1",
                         "--eval-episodes", "1", "--max-steps", "1", "--out", "pd", "--no-progress"],
    **({("ppo", None): ["--steps", "400", "--out", "ppo"]} if "ppo" in PROGRAMS else {}),
}
# the costly call of each command whose options argparse checks in full: reaching it means a bad value got through
COSTLY: dict[tuple[str, str | None], str] = {
    ("train", None): "train.__main__:build_problem",
    ("cartpole", "compare"): "train.cartpole.__main__:compare",
    ("cartpole", "robustness"): "train.cartpole.__main__:robustness",
    ("cartpole", "evolve"): "train.cartpole.__main__:evolve",
    ("cartpole", "bptt"): "train.cartpole.__main__:train_bptt",
    ("cartpole", "gradients"): "train.cartpole.gradients:horizon_norms",
    ("cartpole", "race"): "train.cartpole.race:race",
    ("walker", "gradients"): "train.walker.gradients:check",
    ("cartpole", "evaluate"): "train.cartpole.__main__:evaluate",
    ("cartpole", "goal"): "train.cartpole.__main__:goal",
    ("walker", "kmap"): "train.walker.experiments:gain_map",
    ("walker", "evaluate"): "train.walker.experiments:evaluate",
    ("walker", "compare"): "train.walker.experiments:compare",
    ("walker", "basin"): "train.walker.experiments:basin",
    ("walker", "stability"): "train.walker.experiments:stability",
    ("walker", "tune"): "train.walker.tuning:tune",
    ("walker", "nodes"): "train.walker.nodes:node_check",
    ("walker", "tune-front"): "train.walker.objectives:tune_front_point",
    ("walker", "pareto"): "train.walker.pareto:front",
    ("bench", None): "bench.__main__:run_one",
    ("pendulum", None): "train.pendulum.experiments:pendulum_problem",
    ("ppo", None): "train.cartpole.ppo:compare",
}


def bad_values(settings: dict) -> list[str]:
    kind = settings.get("type")
    if "choices" in settings:
        return ["bogus", ""]
    if kind is positive:
        return ["-1", "0", "nan", "inf", "-inf", "1e400", "abc"]
    name = getattr(kind, "__name__", "")
    if name.startswith("int >= "):
        low = int(name.split()[-1])
        return [str(low - 1), "-7", "2.5", "nan", "abc"]
    if name.startswith("float in (0, "):
        high = float(name[len("float in (0, "):-1])
        return ["-1", "0", f"{high * 5:g}", "nan", "inf", "abc"]
    if name.startswith("int in ["):
        low, high = (int(x) for x in name[len("int in ["):-1].split(", "))
        return [str(low - 1), str(high + 1), "1000", "2.5", "abc"]
    if kind is seed:
        return ["-1", "4294967296", "99999999999999999999", "2.5", "abc"]
    if kind is int:
        return ["1.5", "abc", "nan"]
    if kind is float:  # argparse takes nan and inf: the command itself must refuse them
        return ["nan", "inf", "-inf", "1e400", "abc"]
    return []


def with_option(argv: list[str], flag: str, value: str) -> list[str]:
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a == flag:
            skip = True
            continue
        out.append(a)
    return [*out, f"{flag}={value}"]


def cli_cases() -> list[Case]:
    cases: list[Case] = []
    add = cases.append
    cat = "cli"
    for (program, command), base in BASES.items():
        cli = importlib.import_module(PROGRAMS[program]).cli
        where = f"{program}:{command or '-'}"
        for opt in cli.commands[command].options:
            flag = opt.flags[0]
            for value in bad_values(opt.settings):
                argv = with_option(base, flag, value)
                handled = opt.settings.get("type") is float and value != "abc"  # reaches the command
                spy = None if handled else COSTLY.get((program, command))
                add(refuse(cat, f"{where}:{flag}={value}", None if handled else flag,
                           lambda ws, p=program, a=argv, s=spy: shell(ws, p, *a, spy=s)))
        costly = COSTLY.get((program, command))
        add(refuse(cat, f"{where}:unknown-option", "--no-such-option",
                   lambda ws, p=program, a=base, s=costly: shell(ws, p, *a, "--no-such-option", spy=s)))
        add(refuse(cat, f"{where}:option-without-value", "--t-end" if "--t-end" in base else base[-2],
                   lambda ws, p=program, a=base: shell(ws, p, *a, "--t-end" if "--t-end" in a else a[-2])))
        required = [opt.flags[0] for opt in cli.commands[command].options if opt.settings.get("required")]
        for flag in required:
            argv = [a for i, a in enumerate(base) if flag not in base[max(i - 1, 0):i + 1]]
            add(refuse(cat, f"{where}:missing-{flag}", flag, lambda ws, p=program, a=argv: shell(ws, p, *a)))
    for program in ("cartpole", "walker"):
        add(refuse(cat, f"{program}:no-command", None, lambda ws, p=program: shell(ws, p)))
        add(refuse(cat, f"{program}:unknown-command", "fly", lambda ws, p=program: shell(ws, p, "fly")))
    for command in ("evaluate", "compare", "basin", "tune"):
        argv = with_option(with_option(BASES[("walker", command)], "--t-end", "0.01"), "--dt", "0.02")
        add(refuse(cat, f"walker:{command}:t-end-below-dt", "--t-end", lambda ws, a=argv: shell(ws, "walker", *a)))
    for label, (program, command), flag, value, word in [
        ("train:-:t-end-below-dt", ("train", None), "--t-end", "0.01", "t_end"),
        ("train:-:too-many-steps", ("train", None), "--t-end", "1e9", "t_end"),
        ("cartpole:evolve:too-many-steps", ("cartpole", "evolve"), "--t-end", "1e9", "t_end"),
        ("cartpole:bptt:too-many-steps", ("cartpole", "bptt"), "--t-end", "1e9", "t_end"),
        ("cartpole:evolve:t-end-below-a-step", ("cartpole", "evolve"), "--t-end", "0.001", "t_end"),
        ("cartpole:bptt:t-end-below-a-step", ("cartpole", "bptt"), "--t-end", "0.001", "t_end"),
    ]:
        argv = with_option(BASES[(program, command)], flag, value)
        add(refuse(cat, label, word, lambda ws, p=program, a=argv: shell(ws, p, *a)))
    for (program, command), base in BASES.items():  # 0.1005 s is no whole number of any command's step
        if "--t-end" in base:
            argv = with_option(base, "--t-end", "0.1005")
            add(refuse(cat, f"{program}:{command or '-'}:t-end-off-the-grid", "t_end",
                       lambda ws, p=program, a=argv: shell(ws, p, *a)))
    tiny_dt = with_option(with_option(BASES[("train", None)], "--t-end", "1"), "--dt", "1e-9")
    add(refuse(cat, "train:-:tiny-dt-too-many-steps", "dt", lambda ws: shell(ws, "train", *tiny_dt)))
    return cases


# ---------------------------------------------------------------------------------------------
# files (commands): --kmap, --json and --out checked before the work
# ---------------------------------------------------------------------------------------------

def command_file_cases() -> list[Case]:
    cases: list[Case] = []
    add = cases.append
    cat = "files"
    every = list(BAD_MAPS)
    targets = [("evaluate", "osm", every + ["no-walkable-node"], None),
               ("evaluate", "smnf", ["missing", "not-json", *VALUE_MAPS], None),
               ("evaluate", "sf", every, None), ("compare", None, every, "train.walker.experiments:compare"),
               ("basin", "osm", every, "train.walker.experiments:basin"),
               ("stability", "osm", every, "train.walker.experiments:stability"),
               ("tune", None, every, "train.walker.tuning:tune")]
    for command, name, maps, spy in targets:
        base = BASES[("walker", command)]
        if name is not None:
            base = with_option(base, "--controller", name)
        for bad in maps:
            word = None if bad == "no-walkable-node" else f"kmap-{bad}.json"

            def go(ws: Workspace, b: list = base, bad: str = bad, s: str | None = spy) -> Shell:
                return shell(ws, "walker", *b, "--kmap", place_map(ws, bad), spy=s)

            add(refuse(cat, f"walker:{command}[{name or '-'}]:--kmap={bad}", word, go))

    # output paths: refused before any computation, or the work is lost
    folder_outputs = [("walker", "kmap", "--out"), ("walker", "basin", "--out"), ("walker", "compare", "--out"),
                      ("cartpole", "compare", "--out"), ("walker", "stability", "--json"),
                      ("walker", "evaluate", "--json"),
                      ("cartpole", "evaluate", "--json"), ("cartpole", "robustness", "--json"),
                      ("cartpole", "goal", "--json"),
                      ("train", None, "--out"), ("cartpole", "evolve", "--out"), ("cartpole", "bptt", "--out"),
                      ("walker", "tune", "--out")]
    for program, command, flag in folder_outputs:
        base = BASES[(program, command)]
        spy = COSTLY[(program, command)]
        file_out = flag == "--json"
        places = {"in-proc": f"{PROC}/{'r.json' if file_out else 'out'}", "below-a-file": "FILE/below"}
        places["an-existing-folder" if file_out else "an-existing-file"] = "FOLDER" if file_out else "FILE"
        for label, place in places.items():
            def go(ws: Workspace, p: str = program, b: list = base, f: str = flag, place: str = place,
                   s: str = spy) -> Shell:
                (ws / "FILE").write_text("keep me")
                (ws / "FOLDER").mkdir()
                return shell(ws, p, *with_option(b, f, place), spy=s)

            add(refuse(cat, f"{program}:{command or '-'}:{flag}-{label}", None, go, on_work=LOST,
                       intact=lambda ws: (ws / "FILE").read_text() == "keep me"))
    return cases


# ---------------------------------------------------------------------------------------------
# run-folder: one run per folder, nothing overwritten, resume exact
# ---------------------------------------------------------------------------------------------

FINISHED: dict[str, tuple[str, list[str]]] = {
    "train": ("train", ["--generations", "2", "--population", "4", "--t-end", "0.1", "--seed", "3", "--no-progress"]),
    "evolve": ("cartpole", ["evolve", "--generations", "2", "--population", "4", "--t-end", "0.1", "--seed", "3",
                            "--no-progress"]),
    "bptt": ("cartpole", ["bptt", "--iterations", "2", "--t-end", "0.1", "--seed", "3", "--no-progress"]),
    "tune": ("walker", ["tune", "--generations", "2", "--population", "2", "--t-end", "0.1", "--t-check", "0.1",
                        "--seed", "3"]),
}
COUNT = {"train": "--generations", "evolve": "--generations", "bptt": "--iterations", "tune": "--generations"}
PARAMS = {"evolve": "evolved.pt", "bptt": "bptt.pt"}
_TEMPLATES: dict[str, Path] = {}


def finished(kind: str) -> Path:
    """A finished run of ``kind``, made once per session in a temporary folder, copied by each case."""
    if kind not in _TEMPLATES:
        root = Path(tempfile.mkdtemp(prefix=f"adversarial-{kind}-"))
        program, argv = FINISHED[kind]
        sh = shell(Workspace(root), program, *argv, "--out", "run")
        if sh.code != 0 or sh.escaped is not None:
            raise RuntimeError(f"a plain {kind} run failed: {sh.lines[-2:]} {sh.escaped!r}")
        atexit.register(shutil.rmtree, root, True)
        _TEMPLATES[kind] = root / "run"
    return _TEMPLATES[kind]


def with_run(kind: str, change: Callable[[Path], None] | None = None) -> Callable[[Workspace], None]:
    def setup(ws: Workspace) -> None:
        shutil.copytree(finished(kind), ws / "run")
        if change is not None:
            change(ws / "run")
        ws.keep("run")

    return setup


def log_of(folder: Path) -> list[dict]:
    path = folder / "log.jsonl"
    if not path.is_file():
        return []
    return [{k: v for k, v in json.loads(line).items() if k != "seconds"} for line in path.read_text().splitlines()]


def same_run(folder: Path, kind: str) -> bool:
    """``folder`` ends where the uninterrupted run ``kind`` ended: same log, result and parameters."""
    template = finished(kind)
    if log_of(folder) != log_of(template) or not log_of(folder):
        return False
    if (template / "result.json").is_file() and (
            strict_json(folder / "result.json") != strict_json(template / "result.json")):
        return False
    name = PARAMS.get(kind)
    if name is not None:
        mine, theirs = (torch.load(d / name, weights_only=True) for d in (folder, template))
        return mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine)
    return True


def interrupt(owner: Any, name: str, at: int) -> tuple[Any, str, Callable]:
    """A patch of ``owner.name`` that sends this process a real SIGINT (Ctrl-C) as its call number ``at`` starts."""
    real = getattr(owner, name)
    calls = [0]

    def stand_in(*args: Any, **kwargs: Any) -> Any:
        calls[0] += 1
        if calls[0] == at:
            os.kill(os.getpid(), signal.SIGINT)
        return real(*args, **kwargs)

    return owner, name, stand_in


def trainer_step(kind: str) -> tuple[Any, str]:
    return (BPTT, "step") if kind == "bptt" else (Evolution, "step")


def flip_middle(folder: Path) -> None:
    data = (folder / "checkpoint.pt").read_bytes()
    i = len(data) // 2
    (folder / "checkpoint.pt").write_bytes(data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1:])


def dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def run_folder_cases() -> list[Case]:
    cases: list[Case] = []
    add = cases.append
    cat = "run-folder"
    for kind, (program, argv) in FINISHED.items():
        count = COUNT[kind]
        total = int(argv[argv.index(count) + 1])

        def again(*extra: str, a: list = argv, p: str = program, change: dict | None = None, **kw: Any):
            def go(ws: Workspace) -> Shell:
                args = list(a)
                for flag, value in (change or {}).items():
                    args = with_option(args, flag, value)
                return shell(ws, p, *args, "--out", "run", *extra, **kw)

            return go

        kept = lambda ws: ws.kept("run")  # noqa: E731
        add(refuse(cat, f"{kind}:rerun-over-a-finished-run", "already holds", again(), setup=with_run(kind),
                   intact=kept))
        add(refuse(cat, f"{kind}:new-settings-over-a-finished-run", "already holds", again(change={"--seed": "9"}),
                   setup=with_run(kind), intact=kept))
        add(refuse(cat, f"{kind}:resume-an-empty-folder", "no checkpoint", again("--resume"),
                   setup=lambda ws: (ws / "run").mkdir()))
        add(refuse(cat, f"{kind}:resume-a-missing-folder", "no checkpoint", again("--resume")))
        add(refuse(cat, f"{kind}:resume-and-overwrite", "not both", again("--resume", "--overwrite"),
                   setup=with_run(kind), intact=kept))
        add(refuse(cat, f"{kind}:out-is-a-file", "is a file",
                   lambda ws, p=program, a=argv: shell(ws, p, *a, "--out", "FILE"),
                   setup=lambda ws: (ws / "FILE").write_text("keep me"),
                   intact=lambda ws: (ws / "FILE").read_text() == "keep me"))
        add(refuse(cat, f"{kind}:out-below-a-file", "FILE",
                   lambda ws, p=program, a=argv: shell(ws, p, *a, "--out", "FILE/x"),
                   setup=lambda ws: (ws / "FILE").write_text("keep me"),
                   intact=lambda ws: (ws / "FILE").read_text() == "keep me"))
        for extra in ((), ("--resume",), ("--overwrite",)):
            def locked(ws: Workspace, extra: tuple = extra, go: Callable = again) -> Shell:
                held = RunFolder(ws / "run", resume=True).acquire()  # another live run holds the folder
                try:
                    return go(*extra)(ws)
                finally:
                    held.release()

            label = "-".join(e.strip("-") for e in extra) or "plain"
            add(refuse(cat, f"{kind}:{label}-on-a-locked-folder", "in use", locked, setup=with_run(kind), intact=kept))
        add(refuse(cat, f"{kind}:resume-a-flipped-checkpoint", "checkpoint", again("--resume"),
                   setup=with_run(kind, flip_middle), intact=kept))
        add(refuse(cat, f"{kind}:resume-a-truncated-checkpoint", "checkpoint", again("--resume"),
                   setup=with_run(kind, lambda d: (d / "checkpoint.pt").write_bytes(
                       (d / "checkpoint.pt").read_bytes()[:300])),
                   intact=kept))
        add(refuse(cat, f"{kind}:resume-a-plain-torch-file", "checkpoint", again("--resume"),
                   setup=with_run(kind, lambda d: torch.save({"generation": 1}, d / "checkpoint.pt")), intact=kept))
        add(refuse(cat, f"{kind}:resume-with-other-settings", "different configuration",
                   again("--resume", change={"--seed": "9"}), setup=with_run(kind), intact=kept))
        add(refuse(cat, f"{kind}:rerun-over-a-corrupt-run", "already holds", again(),
                   setup=with_run(kind, flip_middle), intact=kept))
        if kind == "tune":
            continue  # every tune run costs seconds: its running cases are the signal ones

        def stale(folder: Path) -> None:
            pid = dead_pid()
            (folder / ".lock").write_text(json.dumps({"pid": pid, "host": socket.gethostname()}))
            (folder / f".checkpoint.pt.{pid}.deadbeef.tmp").write_bytes(b"half a checkpoint")

        def carried_on(sh: Shell, total: int = total) -> bool:
            generations = [h["generation"] for h in sh.facts["log"]]
            return sh.code == 0 and generations == list(range(1, total + 2)) and not sh.facts["left"]

        def with_facts(go: Callable[[Workspace], Shell]) -> Callable[[Workspace], Shell]:
            def facts(ws: Workspace) -> Shell:
                sh = go(ws)
                sh.facts = {"log": log_of(ws / "run"), "left": sorted(p.name for p in (ws / "run").glob(".*"))}
                return sh

            return facts

        more = {count: str(total + 1)}
        add(check(cat, f"{kind}:resume-for-more-over-a-stale-lock", carried_on,
                  with_facts(again("--resume", change=more)), setup=with_run(kind, stale)))
        add(check(cat, f"{kind}:overwrite-a-finished-run", lambda sh, t=total: sh.code == 0 and [
            h["generation"] for h in sh.facts["log"]] == list(range(1, t + 1)),
            with_facts(again("--overwrite", change={"--seed": "4"})),
            setup=with_run(kind)))
        step = trainer_step(kind)

        def ctrl_c(ws: Workspace, go: Callable = again, step: tuple = step) -> Shell:
            return go(patches=[interrupt(*step, at=2)])(ws)

        add(check(cat, f"{kind}:ctrl-c-says-how-to-resume",
                  lambda sh: sh.code == 130 and sh.said("interrupted:") and "--resume" in sh.lines[0], ctrl_c))

        def resumed(ws: Workspace, first: Callable = ctrl_c, go: Callable = again, kind: str = kind) -> Shell:
            stopped = first(ws)
            sh = go("--resume")(ws)
            sh.facts = {"first": (stopped.code, stopped.lines[-1:]), "same": same_run(ws / "run", kind)}
            return sh

        add(check(cat, f"{kind}:ctrl-c-then-resume-is-the-uninterrupted-run",
                  lambda sh: sh.facts["first"][0] == 130 and sh.code == 0 and sh.facts["same"], resumed))

        def double(ws: Workspace, go: Callable = again, step: tuple = step, kind: str = kind) -> Shell:
            import train.runs.recorders as recorders

            sh = go(patches=[interrupt(*step, at=2), interrupt(recorders, "save_checkpoint", at=2)])(ws)
            sh.facts = {"generation": load_checkpoint(ws / "run" / "checkpoint.pt")["generation"],
                        "params": (ws / "run" / PARAMS[kind]).is_file() if kind in PARAMS else True}
            return sh

        add(check(cat, f"{kind}:double-ctrl-c-keeps-a-resumable-run",
                  lambda sh: sh.code == 130 and sh.said("interrupted:") and sh.facts["generation"] == 1, double))
        if kind in PARAMS:
            add(check(cat, f"{kind}:double-ctrl-c-still-writes-{PARAMS[kind]}",
                      lambda sh: sh.code == 130 and sh.facts["params"], double))

    def evaluate_only(sh: Shell) -> bool:
        summary = sh.facts["result"]
        return sh.code == 0 and summary.get("evaluate_only") is True and "best_fitness" not in summary

    def zero(ws: Workspace) -> Shell:
        sh = shell(ws, "train", *with_option(FINISHED["train"][1], "--generations", "0"), "--out", "run")
        sh.facts = {"result": strict_json(ws / "run" / "result.json") if (ws / "run" / "result.json").is_file() else {}}
        return sh

    add(check(cat, "train:generations-0-is-evaluate-only", evaluate_only, zero))

    def tune_zero(ws: Workspace) -> Shell:
        sh = shell(ws, "walker", *with_option(FINISHED["tune"][1], "--generations", "0"), "--out", "run")
        path = ws / "run" / "smnf_tuned.json"
        sh.facts = {"result": strict_json(path) if path.is_file() else {}}
        return sh

    add(check(cat, "tune:generations-0-is-not-labelled-tuned",
              lambda sh: sh.code == 0 and sh.facts["result"].get("evaluate_only") is True
              and sh.facts["result"].get("tuned", 0) is None,
              tune_zero))
    return cases


# ---------------------------------------------------------------------------------------------
# signals: real processes (Ctrl-C, SIGKILL, a second process, NaN at the shell, hangs)
# ---------------------------------------------------------------------------------------------

SELF_SIGINT = """
import importlib, os, signal, sys
from train.search.evolution import Evolution
step, calls = Evolution.step, []
def interrupted(self):
    calls.append(1)
    if len(calls) == int(sys.argv[1]):
        os.kill(os.getpid(), signal.SIGINT)  # a real Ctrl-C, delivered inside the generation
    return step(self)
Evolution.step = interrupted
importlib.import_module(sys.argv[2]).cli.main(sys.argv[3:])
"""

KILL_IN_RENAME = """
import os, signal, sys
from train.__main__ import main
real, renames = os.replace, []
def replace(src, dst):
    if str(dst).endswith("checkpoint.pt"):
        renames.append(dst)
        if len(renames) == int(sys.argv[1]):
            os.kill(os.getpid(), signal.SIGKILL)  # killed with the new checkpoint written, not yet renamed
    return real(src, dst)
os.replace = replace
main(sys.argv[2:])
"""

HOLDER = """
import sys
from train.runs.rundir import RunFolder
RunFolder(sys.argv[1], resume=True).acquire()
print("held", flush=True)
sys.stdin.read()
"""


def signal_cases() -> list[Case]:
    cases: list[Case] = []
    add = cases.append
    cat = "signals"
    tune = FINISHED["tune"][1]
    add(check(cat, "walker-tune:sigint-is-one-line-status-130",
              lambda sh: sh.code == 130 and sh.said("interrupted:") and "--resume" in sh.lines[0],
              lambda ws: process(ws, "2", "train.walker.__main__", *tune, "--out", "run", script=SELF_SIGINT)))
    train_argv = FINISHED["train"][1]
    add(check(cat, "train:sigint-is-one-line-status-130",
              lambda sh: sh.code == 130 and sh.said("interrupted:") and "--resume" in sh.lines[0],
              lambda ws: process(ws, "2", "train.__main__", *train_argv, "--out", "run", script=SELF_SIGINT)))

    def killed_then_resumed(ws: Workspace) -> Shell:
        killed = process(ws, "2", *train_argv, "--out", "run", script=KILL_IN_RENAME)
        sh = shell(ws, "train", *train_argv, "--out", "run", "--resume")
        sh.facts = {"killed": killed.code, "same": same_run(ws / "run", "train"),
                    "left": sorted(p.name for p in (ws / "run").glob(".*"))}
        return sh

    add(check(cat, "train:sigkill-in-a-checkpoint-rename-then-resume",
              lambda sh: sh.facts["killed"] == -9 and sh.code == 0 and sh.facts["same"] and not sh.facts["left"],
              killed_then_resumed))

    def held_by_another_process(ws: Workspace) -> Shell:
        holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(ws / "run")], cwd=ws.root, text=True,
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  env={**os.environ, "PYTHONPATH": str(ROOT)})
        try:
            if holder.stdout.readline().strip() != "held":
                raise RuntimeError("the holder process did not take the lock")
            return shell(ws, "train", *train_argv, "--out", "run", "--resume")
        finally:
            holder.stdin.close()
            holder.wait(timeout=60)
            holder.stdout.close()

    add(refuse(cat, "train:a-second-process-on-a-locked-folder", "in use", held_by_another_process,
               setup=with_run("train"), intact=lambda ws: ws.kept("run")))
    for program, argv in [("train.cartpole",
                           ["evaluate", "--controller", "direct", "--theta0", "nan", "--t-end", "0.1"]),
                          ("train.walker", ["evaluate", "--controller", "sf", "--theta0", "nan", "--t-end", "0.1"]),
                          ("train", ["--generations", "1", "--population", "4", "--out", f"{PROC}/run"])]:
        add(refuse(cat, f"shell:{program}:{' '.join(argv)}", None, lambda ws, p=program, a=argv: process(ws, p, *a)))
    for program, argv in [("train.cartpole", ["evaluate", "--controller", "direct", "--t-end", "1e9"]),
                          ("train.walker", ["evaluate", "--controller", "sf", "--t-end", "1e9"])]:
        add(refuse(cat, f"shell:{program}:{' '.join(argv)}-must-not-hang", None,
                   lambda ws, p=program, a=argv: process(ws, p, *a, timeout=60)))  # refused in seconds
    return cases


# ---------------------------------------------------------------------------------------------
# the table, the test, the tally
# ---------------------------------------------------------------------------------------------

def surface_cases() -> list[Case]:
    """The newer public calls, each parameter tried with what its annotation rules out (built
    from the signatures: ``adversarial_surfaces``)."""
    from adversarial_surfaces import surface_calls

    cases = []
    for id, parameter, _label, call, allowed, paths in surface_calls():
        run = in64(lambda ws, c=call: c())
        if allowed is None:
            cases.append(refuse("surfaces", id, parameter, run, **({"errors": PATHS} if paths else {})))
        else:
            cases.append(either("surfaces", id, parameter, allowed, run))
    return cases


CASES: list[Case] = [*library_cases(), *nan_cases(), *range_cases(), *train_cases(), *checkpoint_cases(), *file_cases(),
                     *cli_cases(), *command_file_cases(), *run_folder_cases(), *signal_cases(), *surface_cases()]
CATEGORIES = ("library-input", "nan", "range/dtype", "train", "checkpoint", "files", "cli", "run-folder", "signals",
              "surfaces")


def test_the_table_covers_every_class_of_fault():
    assert len(CASES) >= 445 and len({c.id for c in CASES}) == len(CASES)
    assert {c.category for c in CASES} == set(CATEGORIES)
    assert {c.expect for c in CASES} == {REFUSE, CHECK, EITHER}
    for program, name in PROGRAMS.items():  # every command of the three programs is tried with bad values
        for command in importlib.import_module(name).cli.commands:
            cli_ids = (c.id for c in CASES if c.category == "cli")
            assert any(i.startswith(f"{program}:{command or '-'}:") for i in cli_ids), (program, command)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_adversarial(case: Case, tmp_path: Path):
    kind, detail = outcome(case, tmp_path)
    if kind not in GOOD:
        pytest.fail(f"{case.id} [{case.category}] -> {kind}: {detail}", pytrace=False)


def tally(cases: list[Case] | None = None) -> dict:
    """Run every case and count the outcomes, per class and per category; list the failures."""
    cases = CASES if cases is None else cases
    by_category = {c: Counter() for c in CATEGORIES}
    failures = []
    with tempfile.TemporaryDirectory(prefix="adversarial-") as top:
        for i, case in enumerate(cases):
            root = Path(top) / str(i)
            root.mkdir()
            kind, detail = outcome(case, root)
            by_category[case.category].update(["tried", kind])
            if kind not in GOOD:
                failures.append({"id": case.id, "category": case.category, "class": kind, "detail": detail})
            shutil.rmtree(root, ignore_errors=True)
    total = sum(by_category.values(), Counter())
    return {"tried": total["tried"], "classes": {k: total[k] for k in CLASSES},
            "categories": {c: {k: n[k] for k in ("tried", *CLASSES)} for c, n in by_category.items()},
            "failures": failures}


def _print(report: dict) -> None:
    columns = ("tried", *CLASSES)
    print(f"{'category':<15}" + "".join(f"{c:>14}" for c in columns))
    for category, counts in report["categories"].items():
        print(f"{category:<15}" + "".join(f"{counts[c]:>14}" for c in columns))
    totals = [report["tried"] if c == "tried" else report["classes"][c] for c in columns]
    print(f"{'total':<15}" + "".join(f"{n:>14}" for n in totals))
    if report["failures"]:
        print(f"\n{len(report['failures'])} failing cases:")
        for f in report["failures"]:
            print(f"  [{f['class']}] {f['id']}: {f['detail']}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="Run the adversarial pass and count the outcomes.")
    parser.add_argument("--json", type=Path, default=None, help="also write the counts and failures here")
    parser.add_argument("--only", default=None, help="run only the cases whose id contains this text")
    options = parser.parse_args()
    chosen = [c for c in CASES if options.only is None or options.only in c.id]
    result = tally(chosen)
    _print(result)
    if options.json is not None:
        options.json.write_text(json.dumps(result, indent=1) + "\n")
