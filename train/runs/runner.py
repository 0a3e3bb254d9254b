"""One entry point for every trainer: seeded, logged (JSONL, tqdm), checkpointed and resumable."""

from __future__ import annotations

import json
import numbers
import time
from collections.abc import Callable
from pathlib import Path

import torch

from .checkpoint import CheckpointError, check_content, load_checkpoint
from .interrupts import deferred_interrupt
from .recorders import Checkpoints, LearningCurve, LogFile, Progress, Recorder
from .report import write_atomically
from .rundir import RunFolder
from .tensorboard_log import FOLDER, TensorBoardLog, check_unused, runs_default, summary_writer, tensorboard_folder

# the one log line of a run with generations=0: nothing was trained, so nothing is "tuned"
EVALUATE_ONLY = {"generation": 0, "evaluate_only": True, "trained": False}


def run(trainer, *, generations: int, out: str | Path | None = None, config: dict | None = None,
        resume: bool = False, overwrite: bool = False, checkpoint_every: int = 1, progress: bool = True,
        finish: Callable[[dict], None] | None = None, tensorboard: bool | str | Path | None = None) -> dict:
    """Train for ``generations`` (or BPTT iterations), resuming from ``out/checkpoint.pt`` if asked.

    Writes ``out/log.jsonl`` (one JSON object per generation: ``generation``, ``best``,
    ``mean``, ``diverged``, ``seconds``), ``out/checkpoint.pt`` (atomic) and, at the end,
    ``out/learning_curve.png``. A resumed run ends exactly where an uninterrupted one would.
    Ctrl-C writes a checkpoint and returns with ``interrupted=True``. ``generations=0`` trains
    nothing ("evaluate only"): the log holds one line saying so and ``best_vector`` is ``None``.

    ``out`` is checked and locked (:class:`train.runs.rundir.RunFolder`) before anything is computed:
    a folder another live run holds, or one that already holds a run, is refused unless
    ``resume`` (continue it) or ``overwrite`` (replace it) is set.

    ``finish(result)`` writes the caller's own results (trained parameters, a summary) while
    ``out`` is still locked. It runs after training ends or is cut short by Ctrl-C, together
    with the last checkpoint and curve; a second Ctrl-C waits until all of them are written.

    ``tensorboard``: also write each generation's numbers as TensorBoard scalars
    (:class:`train.runs.tensorboard_log.TensorBoardLog`), in ``out/tensorboard`` for ``True`` or in the
    folder given; a resumed run appends to them. ``None`` takes the value of an enclosing
    :func:`train.runs.tensorboard_log.logging_runs` block (none: no TensorBoard).

    Returns: ``{"generation", "best", "best_vector", "interrupted", "evaluate_only", "log"}``.
    """
    if isinstance(generations, bool) or not isinstance(generations, numbers.Integral) or generations < 0:
        raise ValueError(f"`generations` must be a whole number >= 0 (0: evaluate only), got {generations!r}")
    if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, int) or checkpoint_every < 1:
        raise ValueError(f"`checkpoint_every` must be a positive int, got {checkpoint_every!r}")
    if resume and out is None:
        raise ValueError("`resume` needs `out`, the folder of the run to resume")
    board = tensorboard_folder(runs_default() if tensorboard is None else tensorboard, out)
    if board is not None:
        summary_writer()  # a missing tensorboard is refused before any work
        if generations > 0:
            replaces = bool(overwrite) and out is not None and board == Path(out) / FOLDER
            check_unused(board, resume=resume, replaces=replaces)
    if out is None:
        return _train(trainer, int(generations), None, dict(config or {}), False, checkpoint_every, progress, finish,
                      board)
    with RunFolder(out, resume=resume, overwrite=overwrite):
        return _train(trainer, int(generations), Path(out), dict(config or {}), resume, checkpoint_every, progress,
                      finish, board)


def _train(trainer, generations: int, out: Path | None, config: dict, resume: bool, checkpoint_every: int,
           progress: bool, finish: Callable[[dict], None] | None, board_folder: Path | None = None) -> dict:
    module = trainer.problem.controller
    start, history = _resume(trainer, module, out, config) if resume else (0, [])
    if not resume and "seed" in config:
        torch.manual_seed(int(config["seed"]))
    if generations == 0 and start == 0:
        return _evaluate_only(trainer, out, finish)
    recorders = _recorders(trainer, module, generations, start, history, out, config, checkpoint_every, progress,
                           board_folder)
    generation, interrupted = _loop(trainer, generations, start, history, recorders)
    kept = next((r for r in recorders if isinstance(r, Checkpoints)), None)
    if interrupted and kept is not None:  # the generation the checkpoint written at Ctrl-C holds
        generation = kept.last["generation"]
    with deferred_interrupt():  # a second Ctrl-C waits for the last checkpoint and the caller's results
        for recorder in recorders:
            recorder.end(interrupted)
        result = {"generation": generation, "best": trainer.best_fitness, "best_vector": trainer.best,
                  "interrupted": interrupted, "evaluate_only": False, "log": history}
        if finish is not None:
            finish(result)
    return result


def _loop(trainer, generations: int, start: int, history: list[dict], recorders: list[Recorder]) -> tuple[int, bool]:
    """Step ``trainer`` from generation ``start`` to ``generations``, handing each record to the
    recorders; ``(generations completed, interrupted)``, a generation completed once every
    recorder has it. Ctrl-C stops it after the last completed generation; the recorders are
    closed however it stops."""
    generation = start
    try:
        while generation < generations:
            t0 = time.perf_counter()
            info = trainer.step()
            record = {"generation": generation + 1, **info, "seconds": round(time.perf_counter() - t0, 4)}
            history.append(record)
            for recorder in recorders:
                recorder.record(record)
            generation += 1
    except KeyboardInterrupt:
        return generation, True
    finally:
        for recorder in recorders:
            recorder.close()
    return generation, False


def _recorders(trainer, module, generations: int, start: int, history: list[dict], out: Path | None, config: dict,
               checkpoint_every: int, progress: bool, board_folder: Path | None) -> list[Recorder]:
    """The run's keepers, in the order each generation reaches them. The checkpoints' first state
    is copied before the event file and the bar open; one that fails to open closes the others."""
    kept: list[Recorder] = []
    if out:
        kept = [Checkpoints(out / "checkpoint.pt", trainer, module, config, start=start, generations=generations,
                            every=checkpoint_every),
                LearningCurve(out / "learning_curve.png", history, title=config.get("method", ""))]
    recorders: list[Recorder] = [LogFile(out / "log.jsonl", history)] if out else []
    try:
        if board_folder is not None:
            recorders.append(TensorBoardLog(board_folder, start=start))
        recorders.append(Progress(generations, start, show=progress))
    except BaseException:
        for recorder in recorders:
            recorder.close()
        raise
    return recorders + kept


def _resume(trainer, module, out: Path, config: dict) -> tuple[int, list[dict]]:
    """Load the run in ``out`` into ``trainer``, ``module`` and torch's RNG: ``(generation, log records)``."""
    ckpt = out / "checkpoint.pt"
    payload = load_checkpoint(ckpt, config=config)
    check_content(payload, ckpt)
    start = payload["generation"]
    history = read_log(out / "log.jsonl", start)
    try:
        trainer.load_state_dict(payload["trainer"])
        if module is not None:
            module.load_state_dict(payload["module"])
        torch.set_rng_state(payload["rng"])
    except (KeyError, IndexError, RuntimeError, TypeError, ValueError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""
        raise CheckpointError(f"checkpoint {ckpt} does not fit this run ({type(err).__name__}: {first}); "
                              "resume it with the trainer and module that wrote it, or start a new run") from None
    return start, history


def _evaluate_only(trainer, out: Path | None, finish: Callable[[dict], None] | None) -> dict:
    """A run of no generations: nothing trained, one log line saying so."""
    result = {"generation": 0, "best": trainer.best_fitness, "best_vector": None, "interrupted": False,
              "evaluate_only": True, "log": []}
    with deferred_interrupt():
        if out:
            write_atomically(out / "log.jsonl", json.dumps(EVALUATE_ONLY) + "\n")
        if finish is not None:
            finish(result)
    return result


def read_log(path: Path, generations: int) -> list[dict]:
    """The first ``generations`` records of the run log ``path``, one a generation, checked
    against the checkpoint that says that many ran: a log that is missing, shorter, cut inside
    one of those lines, or out of order is refused, naming the file. Lines after them (the
    generation whose checkpoint a kill cut short) are dropped, as the run rewrites the log.

    Raises:
        CheckpointError: the log does not match its checkpoint.
    """
    if generations == 0:
        return []
    fix = "restore the log, or start a new run in another --out folder"
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise CheckpointError(f"log {path} is missing, though its checkpoint holds {generations} generation(s); "
                              f"{fix}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise CheckpointError(f"log {path} cannot be read ({getattr(err, 'strerror', None) or err}); {fix}") from None
    if len(lines) < generations:
        raise CheckpointError(f"log {path} holds {len(lines)} generation(s), its checkpoint {generations}; {fix}")
    records = []
    for number, line in enumerate(lines[:generations], 1):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            raise CheckpointError(f"log {path} line {number} is not a JSON record (cut short?); {fix}") from None
        if not isinstance(record, dict) or record.get("generation") != number:
            raise CheckpointError(f"log {path} line {number} is not generation {number}'s record; {fix}")
        records.append(record)
    return records


def run_in_folder(trainer, args, *, config: dict, finish: Callable[[dict], None] | None = None) -> dict:
    """:func:`run` for a command whose options include ``--generations`` and those of
    :func:`train.runs.cli.run_folder` (``--out``, ``--resume``, ``--overwrite``, ``--no-progress``,
    ``--tensorboard``)."""
    return run(trainer, generations=args.generations, out=args.out, config=config, resume=args.resume,
               overwrite=args.overwrite, progress=not args.no_progress, finish=finish,
               tensorboard=getattr(args, "tensorboard", None))
