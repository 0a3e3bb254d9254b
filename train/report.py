"""Writing results: JSON metrics (atomically) and matplotlib figures (Agg backend), for every chapter."""

from __future__ import annotations

import json
import os
from pathlib import Path
from types import ModuleType
from typing import Any


def write_json(path: str | Path, data: Any, *, indent: int | None = 1) -> Path:
    """Write ``data`` as JSON (and a final newline) to ``path``, creating its folder.

    The text goes to a temporary file beside ``path``, is flushed to disk and renamed over
    ``path``, so a reader never sees a half-written file and an interrupted run leaves the
    previous one in place.
    """
    path = Path(path)
    text = json.dumps(data, indent=indent) + "\n"  # fails before anything is written if data is not JSON
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")  # per process: two writers never share one
    try:
        with open(tmp, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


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
