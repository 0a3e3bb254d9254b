"""Writing results: JSON metrics (atomically) and matplotlib figures (Agg backend), for every chapter."""

from __future__ import annotations

import json
import math
import os
import platform
import secrets
from pathlib import Path
from types import ModuleType
from typing import Any

import torch

import torchfield


def write_json(path: str | Path, data: Any, *, indent: int | None = 1) -> Path:
    """Write ``data`` as JSON (and a final newline) to ``path``, creating its folder.

    The file is standard JSON: a non-finite float (NaN, inf, -inf), which JSON cannot hold,
    is written as ``null``, wherever it sits in nested dicts, lists and tuples (a NaN metric
    or a ``-inf`` best fitness reads back as ``None``). Anything else JSON cannot hold raises
    before anything is written.

    The text goes to a temporary file beside ``path``, is flushed to disk and renamed over
    ``path``, so a reader never sees a half-written file and an interrupted run leaves the
    previous one in place.
    """
    # fails before anything is written if data is not JSON
    text = json.dumps(_finite_or_null(data), indent=indent, allow_nan=False) + "\n"
    return write_atomically(path, text)


def _finite_or_null(data: Any, inside: frozenset[int] = frozenset()) -> Any:
    """``data`` with every non-finite float replaced by ``None`` (JSON's ``null``), recursively."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, (dict, list, tuple)):
        if id(data) in inside:
            raise ValueError("`data` refers to itself (a circular reference); JSON must be a tree")
        inside = inside | {id(data)}
        if isinstance(data, dict):
            return {key: _finite_or_null(value, inside) for key, value in data.items()}
        return [_finite_or_null(value, inside) for value in data]
    return data


def write_atomically(path: str | Path, data: str | bytes) -> Path:
    """Write ``data`` to ``path`` so that a reader never sees a half-written file.

    The data goes to a temporary file beside ``path`` whose name is unique to this process and
    call (two writers never share one), is flushed to disk and renamed over ``path``; the folder
    is then synced so that the rename itself is durable. An interrupted write leaves the
    previous file in place and no temporary file behind.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "wb" if isinstance(data, bytes) else "w") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _sync_folder(path.parent)
    return path


def _sync_folder(folder: Path) -> None:
    # the rename is durable only once the folder's entry is on disk; not every platform allows it
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def pyplot() -> ModuleType:
    """``matplotlib.pyplot`` on the Agg backend: figures are written to files, no display is needed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, *, dpi: int = 110, tight: bool = True) -> None:
    """Lay out ``fig`` (unless ``tight=False``), write it to ``path`` and close it."""
    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)


def machine() -> dict:
    """CPU model, cores, torch threads and versions."""
    cpu = platform.processor()
    if os.path.exists("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as fh:
            cpu = next((line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")), cpu)
    return {"cpu": cpu, "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
            "torch": torch.__version__, "torchfield": torchfield.__version__, "python": platform.python_version(),
            "cpu_capability": torch.backends.cpu.get_cpu_capability()}
