"""A live run recorded frame by frame, and exported: the fields as ``.npz``, the run as an
animated GIF or a sequence of PNG images.

A :class:`Recording` takes a snapshot of a :class:`~torchfield.explore.live.Live` when asked
(the page asks once per frame while **Record** is on): the step, every field's components, the
plant's picture and the readout. It keeps the last ``limit`` snapshots.
"""

from __future__ import annotations

import io
from collections import deque
from pathlib import Path
from typing import IO, Any

import numpy as np

from .live import Live

FRAMES = 1000  # snapshots kept: at 30 frames a second, the last half minute
GIF_FRAMES = 200  # a GIF draws at most this many snapshots, evenly spaced (each takes about 70 ms)


class Recording:
    """The last ``limit`` snapshots of a live run.

    Raises:
        ValueError: ``limit`` is not a whole number >= 1.
    """

    def __init__(self, limit: int = FRAMES) -> None:
        if isinstance(limit, bool) or not isinstance(limit, int) or limit < 1:
            raise ValueError(f"`limit` must be a whole number of snapshots >= 1, got {limit!r}")
        self.snapshots: deque[dict[str, Any]] = deque(maxlen=limit)

    def __len__(self) -> int:
        return len(self.snapshots)

    def clear(self) -> None:
        self.snapshots.clear()

    def add(self, live: Live) -> None:
        """A snapshot of ``live`` now (arrays copied). A run that started again (its step not
        after the last snapshot's) begins a new recording: a recording holds one run."""
        if self.snapshots and live.time <= self.snapshots[-1]["time"]:
            self.snapshots.clear()
        fields = {label: {c: np.array(v, copy=True) for c, v in parts.items()}
                  for label, parts in live.fields().items()}
        picture = live.picture()
        self.snapshots.append({"time": live.time, "fields": fields, "readout": dict(live.readout()),
                               "picture": None if picture is None else np.array(picture, copy=True),
                               "title": live.title})

    def arrays(self) -> dict[str, np.ndarray]:
        """``time (T,)``, ``"label.component" (T, rows, cols)`` per field component, ``picture
        (T, H, W, 3)`` where the run draws one, and ``"readout.name" (T,)`` per readout entry.

        Raises:
            ValueError: nothing is recorded, or the snapshots do not share their fields
                (the page starts a new recording when it shows another run).
        """
        if not self.snapshots:
            raise ValueError("nothing is recorded: turn Record on and run")
        first = self.snapshots[0]
        def layout(s: dict[str, Any]) -> list[tuple[str, str, tuple[int, ...]]]:
            return [(label, c, v.shape) for label, parts in s["fields"].items() for c, v in parts.items()]

        keys = [(label, c) for label, c, _ in layout(first)]
        if any(layout(s) != layout(first) for s in self.snapshots):
            raise ValueError("the snapshots hold different fields; record one run at a time")
        out = {"time": np.array([s["time"] for s in self.snapshots])}
        for label, c in keys:
            out[f"{label}.{c}"] = np.stack([s["fields"][label][c] for s in self.snapshots])
        if first["picture"] is not None:
            out["picture"] = np.stack([s["picture"] for s in self.snapshots])
        for name in first["readout"]:
            out[f"readout.{name}"] = np.array([s["readout"].get(name, np.nan) for s in self.snapshots], dtype=float)
        return out

    def npz(self, file: str | Path | IO[bytes]) -> None:
        """The recorded arrays (:meth:`arrays`) as a compressed ``.npz``."""
        np.savez_compressed(file, **self.arrays())

    def images(self, limit: int | None = None) -> list[np.ndarray]:
        """Each snapshot (at most ``limit``, evenly spaced) drawn as an ``(H, W, 3)`` uint8
        image: the picture, then each field (1D: activation and output curves; 2D: the
        activation as an image), titled with the step."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        data = self.arrays()
        if limit is not None and len(data["time"]) > limit:
            keep = np.unique(np.linspace(0, len(data["time"]) - 1, limit).round().astype(int))
            data = {k: v[keep] for k, v in data.items()}
        labels = list(self.snapshots[0]["fields"])
        panels = (["picture"] if "picture" in data else []) + labels
        fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 2.8), squeeze=False)
        artists = []
        for ax, panel in zip(axes[0], panels):
            if panel == "picture":
                artists.append(("picture", ax.imshow(data["picture"][0])))
                ax.set_axis_off()
                continue
            u = data[f"{panel}.activation"]
            if u.shape[1] == 1:
                cells = np.arange(1, u.shape[2] + 1)
                lines = [ax.plot(cells, u[0, 0], color="#1f77b4", lw=1.2)[0]]
                if f"{panel}.output" in data:
                    lines.append(ax.plot(cells, data[f"{panel}.output"][0, 0], color="#d62728", lw=1.2)[0])
                low, high = float(np.nanmin(u)), float(np.nanmax(u))
                ax.set_ylim(min(low, 0.0) - 0.5, max(high, 1.0) + 0.5)
                artists.append((panel, lines))
            else:
                artists.append((panel, ax.imshow(u[0], origin="lower", cmap="viridis",
                                                 vmin=float(np.nanmin(u)), vmax=float(np.nanmax(u)))))
            ax.set_title(panel, fontsize=9)
        heading = fig.suptitle("", fontsize=9)
        fig.tight_layout()
        images = []
        for k in range(len(data["time"])):
            for panel, artist in artists:
                if panel == "picture":
                    artist.set_data(data["picture"][k])
                elif isinstance(artist, list):
                    artist[0].set_ydata(data[f"{panel}.activation"][k, 0])
                    if len(artist) > 1:
                        artist[1].set_ydata(data[f"{panel}.output"][k, 0])
                else:
                    artist.set_data(data[f"{panel}.activation"][k])
            heading.set_text(f"{self.snapshots[0]['title']} · step {int(data['time'][k])}")
            fig.canvas.draw()
            images.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
        plt.close(fig)
        return images

    def gif(self, file: str | Path | IO[bytes], fps: float = 20.0, limit: int = GIF_FRAMES) -> None:
        """The run as an animated GIF of :meth:`images` (at most ``limit`` of them, evenly
        spaced), ``fps`` images a second, looping."""
        from PIL import Image

        if not fps > 0:
            raise ValueError(f"`fps` must be > 0, got {fps!r}")
        frames = [Image.fromarray(a) for a in self.images(limit)]
        frames[0].save(file, format="GIF", save_all=True, append_images=frames[1:], duration=round(1000 / fps), loop=0)

    def pngs(self, folder: str | Path) -> list[Path]:
        """The run as ``frame_00000.png``, ... in ``folder`` (made if missing; a folder that
        already holds frames is refused, so that two runs never mix)."""
        from PIL import Image

        folder = Path(folder)
        if folder.exists() and any(folder.glob("frame_*.png")):
            raise ValueError(f"{folder} already holds frames of a recording; choose an empty folder")
        folder.mkdir(parents=True, exist_ok=True)
        paths = []
        for k, image in enumerate(self.images()):
            paths.append(folder / f"frame_{k:05d}.png")
            Image.fromarray(image).save(paths[-1])
        return paths


def to_bytes(write: Any) -> io.BytesIO:
    """What ``write(file)`` writes, in memory (for a page's download)."""
    buffer = io.BytesIO()
    write(buffer)
    buffer.seek(0)
    return buffer
