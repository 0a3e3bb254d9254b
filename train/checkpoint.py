"""Atomic, safe checkpoints: written to a temporary file and renamed; read with ``weights_only=True``."""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path

import torch

FORMAT = "torchfield-train-1"


class CheckpointError(ValueError):
    """A checkpoint that is missing, truncated, corrupt, or from a different run configuration."""


def save_checkpoint(path: str | Path, payload: dict) -> None:
    """Write ``payload`` (tensors, numbers, strings, lists, dicts) atomically to ``path``.

    The file is written beside ``path`` under a temporary name, flushed to disk, then renamed
    over ``path``, so an interrupted write never leaves a half-written checkpoint behind.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        torch.save({"format": FORMAT, **payload}, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: str | Path, *, config: dict | None = None) -> dict:
    """Read a checkpoint safely (``weights_only=True``: no code runs) and check it fits ``config``.

    Raises:
        CheckpointError: the file is missing, truncated or corrupt, not a torchfield
            checkpoint, or was written by a run whose configuration differs from ``config``.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}; start without --resume to begin a new run")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, zipfile.BadZipFile, EOFError, RuntimeError, OSError, ValueError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            f"checkpoint {path} is truncated, corrupt or unsafe to load ({first}); "
            "delete it to start afresh, or restore a good copy"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a torchfield training checkpoint (format {FORMAT!r})")
    if config is not None and payload.get("config") != config:
        saved = payload.get("config") or {}
        diff = sorted(k for k in set(saved) | set(config) if saved.get(k) != config.get(k))
        raise CheckpointError(
            f"checkpoint {path} was written by a different configuration (differs in: {', '.join(diff)}); "
            "rerun with the original settings or start a new run in another --out folder"
        )
    return payload
