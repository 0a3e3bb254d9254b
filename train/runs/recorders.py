"""What a run keeps of each generation: each keeper is one :class:`Recorder`.

The run loop (:func:`train.runs.runner.run`) hands every completed generation's record to each
recorder in turn, then tells them how the training stopped. Recorders know nothing of one
another: the log file, the progress bar, TensorBoard's scalars, the checkpoints and the
learning curve are each one here (TensorBoard's in :mod:`train.runs.tensorboard_log`).
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import torch
from torch import nn

from .checkpoint import save_checkpoint
from .report import write_atomically


@runtime_checkable
class Recorder(Protocol):
    """One keeper of a run's generations.

    ``record(record)`` takes each completed generation's log record (``generation``, ``best``,
    ``mean``, ``diverged``, ``seconds``, ...); ``end(interrupted)`` runs once when training
    stops, by itself or by Ctrl-C (with a second Ctrl-C held off); ``close()`` always runs,
    an error or not, and frees what the recorder holds.
    """

    def record(self, record: dict) -> None: ...

    def end(self, interrupted: bool) -> None: ...

    def close(self) -> None: ...


class LogFile:
    """``log.jsonl``: one JSON object a generation. It starts as the ``history`` kept (a resumed
    run's first generations; lines after them are dropped), written atomically."""

    def __init__(self, path: Path, history: list[dict]) -> None:
        self.path = path
        write_atomically(path, "".join(json.dumps(h) + "\n" for h in history))

    def record(self, record: dict) -> None:
        with open(self.path, "a") as fh:
            fh.write(json.dumps(record) + "\n")

    def end(self, interrupted: bool) -> None:
        pass

    def close(self) -> None:
        pass


class Progress:
    """A tqdm bar over the generations, showing the best and mean fitness."""

    def __init__(self, generations: int, start: int, *, show: bool) -> None:
        from tqdm.auto import tqdm

        self.bar = tqdm(total=generations, initial=start, disable=not show, desc="train", unit="gen")

    def record(self, record: dict) -> None:
        self.bar.update(1)
        self.bar.set_postfix(best=f"{record['best']:.4g}", mean=f"{record['mean']:.4g}")

    def end(self, interrupted: bool) -> None:
        pass

    def close(self) -> None:
        self.bar.close()


class Checkpoints:
    """``checkpoint.pt``, atomic: the trainer's and the module's state, torch's RNG and the run's
    config, every ``every`` generations and at the last one. Ctrl-C writes the last completed
    generation's: it usually lands inside a generation, after the trainer has drawn from its
    generators, so each generation's state is copied as it completes."""

    def __init__(self, path: Path, trainer: Any, module: nn.Module | None, config: dict, *, start: int,
                 generations: int, every: int) -> None:
        self.path, self.trainer, self.module, self.config = path, trainer, module, config
        self.generations, self.every = generations, every
        self.last = self.snapshot(start)

    def snapshot(self, generation: int) -> dict:
        """A deep copy of what the checkpoint of ``generation`` holds."""
        return copy.deepcopy({"config": self.config, "generation": generation, "trainer": self.trainer.state_dict(),
                              "module": {} if self.module is None else self.module.state_dict(),
                              "rng": torch.get_rng_state()})

    def record(self, record: dict) -> None:
        generation = record["generation"]
        self.last = self.snapshot(generation)
        if generation % self.every == 0 or generation == self.generations:
            save_checkpoint(self.path, self.last)

    def end(self, interrupted: bool) -> None:
        if interrupted:
            save_checkpoint(self.path, self.last)

    def close(self) -> None:
        pass


class LearningCurve:
    """``learning_curve.png``: best and mean fitness per generation, drawn when a run ends by itself."""

    def __init__(self, path: Path, history: list[dict], title: str = "") -> None:
        self.path, self.history, self.title = path, history, title

    def record(self, record: dict) -> None:
        pass  # the run's history holds it

    def end(self, interrupted: bool) -> None:
        if self.history and not interrupted:
            learning_curve(self.history, self.path, title=self.title)

    def close(self) -> None:
        pass


def learning_curve(history: list[dict], path: Path, title: str = "") -> None:
    """Best and mean fitness per generation, written to ``path``."""
    from .report import pyplot, save_figure

    g = [h["generation"] for h in history]
    fig, ax = pyplot().subplots(figsize=(6, 3.6))
    ax.plot(g, [h["best"] for h in history], label="best", color="C3")
    ax.plot(g, [h["mean"] if math.isfinite(h["mean"]) else float("nan") for h in history], label="mean",
            color="C0", alpha=0.7)
    ax.set(xlabel="generation", ylabel="fitness", title=f"learning curve {title}".strip())
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, path, dpi=120)
