"""A run's log as TensorBoard scalars: each generation's numeric entries at ``step = generation``.

The runner writes one JSON object per generation to ``log.jsonl``; :class:`TensorBoardLog`
writes the same numbers (``best``, ``mean``, ``diverged``, ``seconds`` and whatever else a
trainer reports, booleans and text left out) as scalars named by their keys. It knows nothing
of trainers or problems: :func:`train.runs.runner.run` hands it each record.

A resumed run appends a new event file to the same folder. Its first event tells TensorBoard to
drop any older scalar at or after the generation the run resumes from (``purge_step``), so
generations logged after the last checkpoint by the interrupted run are replaced, not doubled.

    tensorboard --logdir out/train/tensorboard

TensorBoard is an optional dependency: ``pip install 'torchfield[tensorboard]'``.
"""

from __future__ import annotations

import contextlib
import contextvars
import numbers
from collections.abc import Iterator
from pathlib import Path
from typing import Any

EXTRA = "pip install 'torchfield[tensorboard]'"
FOLDER = "tensorboard"  # inside the run folder, where tensorboard=True writes


def summary_writer() -> Any:
    """torch's ``SummaryWriter`` class, or an ``ImportError`` naming the extra to install."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as error:  # torch's wrapper raises ImportError when tensorboard is missing
        raise ImportError(f"TensorBoard logging needs tensorboard: {EXTRA} (or pip install 'tensorboard>=2.14')") \
            from error
    return SummaryWriter


def scalars(record: dict) -> dict[str, float]:
    """The entries of one log record that TensorBoard can draw: numbers, not booleans, not ``generation``."""
    return {key: float(value) for key, value in record.items()
            if key != "generation" and isinstance(value, numbers.Real) and not isinstance(value, bool)}


_FOR_RUNS: contextvars.ContextVar[bool | str | Path | None] = contextvars.ContextVar("tensorboard", default=None)


@contextlib.contextmanager
def logging_runs(tensorboard: bool | str | Path | None) -> Iterator[None]:
    """Within the block, every :func:`train.runs.runner.run` that is not told otherwise logs to TensorBoard
    as ``run(..., tensorboard=tensorboard)`` would (what ``--tensorboard`` does for a command that
    trains deep inside an experiment)."""
    tensorboard_folder(tensorboard, Path("."))  # a bad value is refused on entry
    token = _FOR_RUNS.set(tensorboard)
    try:
        yield
    finally:
        _FOR_RUNS.reset(token)


def runs_default() -> bool | str | Path | None:
    """The ``tensorboard`` value a run takes when it is given none (see :func:`logging_runs`)."""
    return _FOR_RUNS.get()


def tensorboard_folder(tensorboard: object, out: Path | None) -> Path | None:
    """Where :func:`train.runs.runner.run`'s ``tensorboard`` option writes: ``None``/``False``: nowhere;
    ``True``: ``out/tensorboard``; a path: there. Anything else raises ``TypeError``."""
    if tensorboard is None or tensorboard is False:
        return None
    if tensorboard is True:
        if out is None:
            raise ValueError("tensorboard=True writes into the run folder: pass `out` too, or a folder as tensorboard")
        return Path(out) / FOLDER
    if isinstance(tensorboard, (str, Path)) and str(tensorboard):
        return Path(tensorboard)
    raise TypeError(f"`tensorboard` must be True, False, None or a folder, got {tensorboard!r}")


def check_unused(folder: Path, *, resume: bool, replaces: bool) -> None:
    """Refuse a new run's ``folder`` where it already holds event files, unless the run resumes the
    one that wrote them or ``replaces`` it (``overwrite`` with the folder inside the run folder):
    a fresh run's first event purges every older scalar from step 1 on, so another run's curves
    would vanish from TensorBoard, or, read file by file, mix with the new run's."""
    if resume or replaces or not folder.is_dir():
        return
    events = sorted(folder.glob("events.out.tfevents.*"))
    if events:
        raise ValueError(f"`tensorboard` folder {folder} already holds another run's scalars ({len(events)} event "
                         "file(s)); pick a folder of its own (e.g. --tensorboard runs/<name>), remove those files, "
                         "or resume that run")

class TensorBoardLog:
    """Scalars of each generation's log record, in ``folder``, from generation ``start + 1`` on
    (a :class:`train.runs.recorders.Recorder`).

    Args:
        folder: the TensorBoard log directory (made if missing).
        start: the generation the run starts after (a resumed run's checkpoint); older scalars at
            later steps are dropped by TensorBoard.
    """

    def __init__(self, folder: str | Path, *, start: int = 0) -> None:
        if isinstance(start, bool) or not isinstance(start, int) or start < 0:
            raise ValueError(f"`start` must be the generation the run resumes from, a whole number >= 0, "
                             f"got {start!r}")
        writer = summary_writer()
        self.folder = Path(folder)
        self.writer = writer(log_dir=str(self.folder), purge_step=start + 1)

    def record(self, record: dict) -> None:
        """Add ``record``'s numbers at ``step = record["generation"]``, as float64 tensors (the JSONL's
        values exactly; an infinite ``mean``, where no individual was finite, goes as it is)."""
        step = int(record["generation"])
        for key, value in scalars(record).items():
            self.writer.add_scalar(key, value, step, new_style=True, double_precision=True)

    def end(self, interrupted: bool) -> None:
        pass

    def close(self) -> None:
        """Flush and close the event file."""
        self.writer.close()

    def __enter__(self) -> TensorBoardLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
