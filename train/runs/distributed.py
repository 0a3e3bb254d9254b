"""Populations evaluated by Ray workers: a :class:`~train.problems.problem.Problem` that splits the work.

``RayEvaluation(problem, workers=N).evaluate(x)`` cuts the ``(P, D)`` population into N
contiguous slices (``torch.tensor_split``: sizes differ by at most one), each Ray actor
evaluates its slice as one batch with its own copy of ``problem``, and the fitness and
divergence flags are concatenated in population order:

.. math::
    f(x) = [\\,f_1(x_{0:a}),\\; f_2(x_{a:b}),\\; \\dots,\\; f_N(x_{c:P})\\,]

The problem is pickled and shipped once (``ray.put``) when the first population is evaluated,
and again only if the tuned module's parameters or buffers change in between (a resumed run
loads them first). Each slice also carries the caller's torch random state, its default dtype
and one torch thread; the caller's random state afterwards is the one slice 0 returns. A
problem whose rows are evaluated independently (every problem in :mod:`train`: ``vmap`` over
individuals, or one individual after another) therefore gives exactly the fitness it gives in
one process, and a run's log, checkpoints and resume are those of the single-process run.

A worker that dies mid-generation (its process exits, its node is lost) is restarted by Ray
(``max_restarts``), and its slice is evaluated once more on it once it is back (within
``start_timeout``); the restarted actor loads the current problem with that slice. A second
loss raises :class:`WorkerLost`, and the generation never completes, so the run's last
checkpoint stands. An ordinary exception inside ``evaluate`` (a bad population) is raised again
in the caller as it was.

Only ``evaluate`` is distributed: ``loss()`` (BPTT's gradient through one rollout) runs on the
wrapped problem in the calling process.

Example, one problem::

    with distributed(problem, workers=2) as evaluated:
        run(make_trainer(evaluated, "haea", population=32), generations=50, out="out/run")

or every problem an experiment hands to :func:`~train.runs.methods.make_trainer` (what ``--workers``
and ``--ray-address`` do on the command line)::

    with evaluate_on(workers=2):
        evolve(100, 32, 0, Path("out/evolve"), False, 10.0)
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import os
import pickle
import re
import socket
import time
import weakref
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import torch

from ..problems.problem import Evaluation, Problem

EXTRA = "pip install 'torchfield[distributed]'"
CONNECT_TIMEOUT = 10.0  # seconds a --ray-address gets to answer before the run is refused
MAX_WORKERS = 4096  # beyond this a worker count is a typo: a local session starts one process each
START_TIMEOUT = 120.0  # seconds the workers get to start (the cluster may need to free CPUs)


class WorkerLost(ChildProcessError):
    """A Ray worker died twice on the same slice of one generation."""


def _ray() -> Any:
    try:
        import ray
    except ImportError as error:
        raise ImportError(f"evaluating on Ray workers needs ray: {EXTRA} (or pip install 'ray>=2.9')") from error
    return ray


def check_workers(workers: object) -> int | None:
    """``workers`` as an ``int >= 1`` (or ``None``), else a ``ValueError`` saying what to pass."""
    if workers is None:
        return None
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"`workers` (--workers) must be a whole number >= 1, got {workers!r}; "
                         "leave it out to evaluate in this process")
    if workers > MAX_WORKERS:
        raise ValueError(f"`workers` (--workers) must be at most {MAX_WORKERS} (each is a process), got {workers}; "
                         "pass one per CPU the session has")
    return workers


def _check_address(address: object) -> str | None:
    if address is None:
        return None
    if not isinstance(address, str) or not address.strip():
        raise ValueError(f"--ray-address must be a cluster's address such as 10.0.0.5:6379 (or 'auto'), "
                         f"got {address!r}")
    return address.strip()


def _probe(address: str, timeout: float) -> None:
    """Refuse ``host:port`` (or ``ray://host:port``) unless a TCP connection opens within ``timeout`` s;
    ``ray.init`` alone may retry for a minute or more against an address that does not answer."""
    if address == "auto" or address.startswith("local"):
        return
    target = address.split("://", 1)[-1]
    host, _, port = target.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--ray-address must be host:port (the head's GCS port, 6379 by default), got {address!r}")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as error:
        raise ValueError(f"--ray-address {address}: nothing answers there ({error.strerror or error}); start the "
                         f"head with `ray start --head` and pass the address it prints") from None


def connect(workers: int | None = None, address: str | None = None, *,
            timeout: float = CONNECT_TIMEOUT) -> bool:
    """Join the Ray session this process has open, or start one: ``ray.init(num_cpus=workers)`` on this
    machine, or ``ray.init(address=address)`` on a cluster. Returns whether it started one.

    Args:
        workers: CPUs of a local session (ignored when joining ``address``).
        address: a running cluster's ``host:port`` (or ``"auto"``); checked to answer within ``timeout``.
        timeout: seconds the address gets to accept a connection.
    """
    ray = _ray()
    if address is not None:
        _probe(address, timeout)  # even where a session is open: a mistyped address is not ignored
    if ray.is_initialized():
        return False
    settings = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
    if address is not None:
        try:
            ray.init(address=address, **settings)
        except (ConnectionError, RuntimeError, TimeoutError) as error:
            text = " ".join(str(error).split())[:200]
            raise ValueError(f"--ray-address {address}: could not join the Ray cluster there ({text})") from None
    else:
        ray.init(num_cpus=workers, **settings)
    return True


def _state(problem: Problem) -> dict[str, torch.Tensor]:
    module = getattr(problem, "controller", None)
    return module.state_dict() if isinstance(module, torch.nn.Module) else {}


def _same_state(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


class _Worker:
    """What each Ray actor runs: its own copy of the problem, one slice per call.

    Each call names the problem it is for (the shipped object and its version, the object in
    a list so that Ray hands over the reference, not the object), and a worker loads it when
    its copy is older: an actor Ray restarted after its process died starts empty and loads
    the current problem on its first call."""

    def __init__(self) -> None:
        self.problem: Problem | None = None
        self.version = -1
        torch.set_num_threads(1)  # one CPU per actor; Ray schedules them one per core

    def pid(self) -> int:
        return os.getpid()

    def evaluate(self, shipped: list, version: int, population: torch.Tensor, rng: torch.Tensor,
                 dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float, int]:
        if version != self.version:
            self.problem, self.version = _ray().get(shipped[0]), version
        previous = torch.get_default_dtype()
        torch.set_default_dtype(dtype)
        torch.set_rng_state(rng)
        start = time.perf_counter()
        try:
            result = self.problem.evaluate(population)
        finally:
            torch.set_default_dtype(previous)
        return result.fitness, result.diverged, torch.get_rng_state(), time.perf_counter() - start, os.getpid()


def _lost() -> tuple[type[BaseException], ...]:
    """Ray's errors for a worker that is gone (its process exited, its node died)."""
    errors = _ray().exceptions
    return errors.RayActorError, errors.WorkerCrashedError, errors.NodeDiedError, errors.ActorUnavailableError


def _kill(actors: list) -> None:
    ray = _ray()
    if ray.is_initialized():
        for actor in actors:
            with contextlib.suppress(Exception):
                ray.kill(actor)
    actors.clear()


class RayEvaluation(Problem):
    """``problem`` evaluated slice by slice on Ray actors; see the module docstring.

    It is a :class:`~train.problems.problem.Problem` with the wrapped one's ``space``, ``dim`` and
    ``controller``, so :func:`train.runs.methods.make_trainer` and :func:`train.runs.runner.run` take it as
    they take ``problem``. Use it as a context manager (or call :meth:`close`) to stop the actors.

    Args:
        problem: the problem to evaluate; it must pickle (``cloudpickle``: lambdas and closures do).
        workers: actors, one CPU each. ``None`` with ``address``: one per CPU of the cluster.
        address: join the running Ray cluster there (``host:port`` or ``"auto"``) instead of
            starting a local session of ``workers`` CPUs.
        start_timeout: seconds the actors get to start before :class:`WorkerLost` is raised.
    """

    def __init__(self, problem: Problem, *, workers: int | None = None, address: str | None = None,
                 start_timeout: float = START_TIMEOUT) -> None:
        if not isinstance(problem, Problem):
            raise TypeError(f"`problem` must be a train.problems.problem.Problem, got {type(problem).__name__}")
        if isinstance(problem, RayEvaluation):
            raise TypeError("`problem` is already evaluated on Ray workers; pass the problem it wraps")
        workers, address = check_workers(workers), _check_address(address)
        if workers is None and address is None:
            raise ValueError("pass workers=N (a local Ray session of N workers) or address='host:port'")
        if isinstance(start_timeout, bool) or not (isinstance(start_timeout, (int, float)) and start_timeout > 0
                                                   and math.isfinite(start_timeout)):
            raise ValueError(f"`start_timeout` must be a positive number of seconds, got {start_timeout!r}")
        if torch.get_default_device().type != "cpu":
            raise ValueError("Ray workers evaluate on their CPUs: leave --device out (or cpu) with --workers")
        self.problem = problem
        self.space, self.dim = problem.space, problem.dim
        self.controller = getattr(problem, "controller", None)
        self._owns_session = connect(workers, address)
        ray = _ray()
        self.workers = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        self.start_timeout = float(start_timeout)
        self.replaced = 0  # actors Ray started again after their worker died
        self.compute_seconds: list[float] = []  # the last generation: each slice's time inside evaluate
        # Ray restarts a dead actor (always); the slice it lost is sent once more once it has
        # restarted within `start_timeout` (a restart that never gets a CPU is WorkerLost, not a hang)
        self._actor_class = ray.remote(num_cpus=1, max_restarts=-1)(_Worker)
        self._actors: list = []
        self._pids: list[int] = []  # each actor's process, as last seen: a new one is a restart
        self._shipped: Any = None
        self._version = 0
        self._shipped_state: dict[str, torch.Tensor] | None = None
        self._finalizer = weakref.finalize(self, _kill, self._actors)
        self._closed = False

    # -- the Problem contract ---------------------------------------------------------------

    def evaluate(self, population: torch.Tensor) -> Evaluation:
        """Fitness of ``(P, D)`` parameter vectors, each of ``min(workers, P)`` slices on its own actor."""
        if self._closed:
            # shipping again would start actors nobody stops, in a default Ray session (all CPUs)
            # that `ray.put` opens of itself once this object has shut its own session down
            raise ValueError("this RayEvaluation is closed (its workers are stopped): evaluate inside its "
                             "`with` block, or make a new one")
        if not isinstance(population, torch.Tensor) or population.ndim != 2 or population.shape[0] == 0:
            raise ValueError(f"`population` must be a (P, {self.dim}) tensor with P >= 1, got "
                             f"{tuple(population.shape) if isinstance(population, torch.Tensor) else population!r}")
        self._ship()
        slices = torch.tensor_split(population, min(self.workers, population.shape[0]))
        rng, dtype = torch.get_rng_state(), torch.get_default_dtype()
        shipped = [self._shipped]
        pending = [self._actors[i].evaluate.remote(shipped, self._version, s, rng, dtype)
                   for i, s in enumerate(slices)]
        results = []
        for i, ref in enumerate(pending):
            try:
                results.append(self._get(ref))
            except _lost():
                self._restarted(i)
                try:
                    results.append(self._get(self._actors[i].evaluate.remote(shipped, self._version, slices[i],
                                                                             rng, dtype)))
                except _lost() as error:
                    self._restarted(i)  # leave a live actor for the next generation
                    raise WorkerLost(f"a Ray worker died twice evaluating individuals of one generation "
                                     f"({type(error).__name__}); the generation is lost but a run's last "
                                     "checkpoint is kept: --resume continues from it") from None
            self._pids[i] = results[-1][4]
        torch.set_rng_state(results[0][2])
        self.compute_seconds = [r[3] for r in results]
        return Evaluation(torch.cat([r[0] for r in results]), torch.cat([r[1] for r in results]))

    def loss(self) -> torch.Tensor:
        """The wrapped problem's differentiable loss, in this process (gradients are not distributed)."""
        return self.problem.loss()

    # -- actors -------------------------------------------------------------------------------

    def _restarted(self, i: int) -> None:
        """Wait (``start_timeout``) for Ray to restart actor ``i`` after its worker died: the probe
        is retried while the actor restarts (a call to it then fails as unavailable)."""
        self._pids[i] = self._wait([self._actors[i].pid.options(max_task_retries=-1).remote()])[0]
        self.replaced += 1

    def _get(self, ref: Any) -> tuple:
        ray = _ray()
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as error:  # the problem raised: raise it here as it was
            cause = error.cause if isinstance(error.cause, BaseException) else error
            raise cause from None

    def _ship(self) -> None:
        """Put the problem in Ray's object store and start the actors, or reload them if the
        tuned module changed since it was shipped."""
        ray = _ray()
        state = _state(self.problem)
        if self._shipped is not None and _same_state(state, self._shipped_state):
            return
        try:
            self._shipped = ray.put(self.problem)
        except (pickle.PicklingError, TypeError, AttributeError, ValueError) as error:
            text = re.sub(r"\x1b\[[0-9;]*m", "", str(error))  # Ray colours its report
            lines = [re.sub(r"^[\W_]*(FAIL serialization:)?\s*", "", line) for line in text.splitlines()]
            lines = [line for line in lines if line]
            reason = next((line for line in lines if "pickle" in line), lines[0] if lines else type(error).__name__)
            raise TypeError(f"the problem cannot be sent to Ray workers ({reason}); build it from picklable "
                            "parts (cloudpickle handles lambdas, not locks, open files or compiled graphs)") from None
        self._shipped_state = {k: v.clone() for k, v in state.items()}
        self._version += 1  # each worker loads it with its next slice
        if not self._actors:
            self._actors.extend(self._actor_class.remote() for _ in range(self.workers))
            self._pids[:] = self._wait([actor.pid.remote() for actor in self._actors])

    def _wait(self, refs: list) -> list:
        ray = _ray()
        ready, _ = ray.wait(refs, num_returns=len(refs), timeout=self.start_timeout)
        if len(ready) < len(refs):
            free = ray.available_resources().get("CPU", 0)
            raise WorkerLost(f"only {len(ready)} of {len(refs)} Ray workers started within {self.start_timeout:g} s "
                             f"(the session has {free:g} CPUs free); pass fewer --workers or free the cluster")
        return ray.get(refs)

    def close(self) -> None:
        """Stop the actors, and the Ray session if this object started it."""
        self._finalizer()
        self._shipped = None
        self._closed = True
        if self._owns_session:
            _ray().shutdown()
            self._owns_session = False

    def __enter__(self) -> RayEvaluation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def distributed(problem: Problem, *, workers: int | None = None,
                address: str | None = None) -> contextlib.AbstractContextManager[Problem]:
    """A context giving ``problem`` evaluated by Ray workers (:class:`RayEvaluation`), or ``problem``
    itself when neither ``workers`` nor ``address`` is given; the actors stop when it closes.

    Args:
        problem: the problem a trainer will evaluate.
        workers: Ray actors (``--workers``); ``None``: this process, unless ``address`` is set.
        address: a running Ray cluster to join (``--ray-address``).
    """
    if check_workers(workers) is None and _check_address(address) is None:
        return contextlib.nullcontext(problem)
    return RayEvaluation(problem, workers=workers, address=address)


def in_process(problem: Problem) -> Problem:
    """The problem a :class:`RayEvaluation` wraps (evaluated here, in this process), else ``problem``."""
    return problem.problem if isinstance(problem, RayEvaluation) else problem


@dataclass
class _Workers:
    workers: int | None
    address: str | None
    made: list[RayEvaluation]


_ACTIVE: contextvars.ContextVar[_Workers | None] = contextvars.ContextVar("ray_workers", default=None)


@contextlib.contextmanager
def evaluate_on(workers: int | None = None, address: str | None = None) -> Iterator[None]:
    """Within the block, :func:`on_workers` (and so :func:`~train.runs.methods.make_trainer`, for the
    evolution methods) evaluates every problem on Ray workers; nothing changes where both
    arguments are ``None``. The Ray session is opened on entry (a bad ``address`` is refused
    before any work) and, with every evaluation made inside, closed on exit.

    Args:
        workers: Ray actors per problem (``--workers``).
        address: a running Ray cluster to join (``--ray-address``).
    """
    workers, address = check_workers(workers), _check_address(address)
    if workers is None and address is None:
        yield
        return
    owns = connect(workers, address)
    token = _ACTIVE.set(_Workers(workers, address, []))
    try:
        yield
    finally:
        for evaluation in _ACTIVE.get().made:
            evaluation.close()
        _ACTIVE.reset(token)
        if owns:
            _ray().shutdown()


def on_workers(problem: Problem) -> Problem:
    """``problem`` evaluated on the Ray workers of the enclosing :func:`evaluate_on` block, or
    ``problem`` itself outside one (or where it is already a :class:`RayEvaluation`)."""
    active = _ACTIVE.get()
    if active is None or isinstance(problem, RayEvaluation):
        return problem
    evaluation = RayEvaluation(problem, workers=active.workers, address=active.address)
    active.made.append(evaluation)
    return evaluation


@contextlib.contextmanager
def workers_for(problem: Problem) -> Iterator[Problem]:
    """:func:`on_workers` for one block: the workers stop when it ends, freeing their CPUs for the
    next problem (a command that evaluates several in turn)."""
    evaluation = on_workers(problem)
    try:
        yield evaluation
    finally:
        if evaluation is not problem:
            evaluation.close()
