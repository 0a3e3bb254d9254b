"""The explorer's page (Panel, on a Bokeh server): live plots of every field, a slider for every
parameter, run, pause, step and reset, a speed readout, and presets loaded and saved.

Every control calls the :class:`~torchfield.explore.session.Session` it is built on; a
periodic callback steps a running session and redraws the fields, 1D as curves of the
activation and the output, 2D as images of the activation.
"""

from __future__ import annotations

import io
import json
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import panel as pn
import torch
from bokeh.models import ColumnDataSource
from bokeh.plotting import figure

from .. import dft
from .session import Session

READOUT_S = 0.25  # the readout's text is redrawn at most every 0.25 s
FRAME_MS = 25  # a frame asked for every 25 ms: the callbacks and the browser make it about 30 a second


class Page:
    """The page of one session: its widgets (named, so that tests and users find them) and its plots.

    Args:
        session: what the page shows and steps.
        steps_per_frame: steps a running page makes per frame.
    """

    def __init__(self, session: Session, *, steps_per_frame: int = 1) -> None:
        self.session = session
        self.running = False
        self.frames = 0
        self._times: list[tuple[float, int]] = []
        self._shown = 0.0
        self.steps = pn.widgets.IntSlider(name="steps per frame", start=1, end=100, value=steps_per_frame)
        self.run_button = pn.widgets.Button(name="Run", button_type="success", css_classes=["tf-run"])
        self.pause_button = pn.widgets.Button(name="Pause", css_classes=["tf-pause"])
        self.step_button = pn.widgets.Button(name="Step", css_classes=["tf-step"])
        self.reset_button = pn.widgets.Button(name="Reset", button_type="warning", css_classes=["tf-reset"])
        self.readout = pn.pane.Markdown(self._readout(), css_classes=["tf-readout"])
        self.upload = pn.widgets.FileInput(accept=".json", name="load a preset")
        self.message = pn.pane.Markdown("", css_classes=["tf-message"])
        self.download = pn.widgets.FileDownload(callback=self._saved, filename="preset.json", label="Save preset",
                                                css_classes=["tf-save"])
        self.run_button.on_click(lambda _: self.play(True))
        self.pause_button.on_click(lambda _: self.play(False))
        self.step_button.on_click(lambda _: self.advance(1))
        self.reset_button.on_click(lambda _: self.restart())
        self.upload.param.watch(self._uploaded, "value")
        self.plots = pn.Column()
        self.controls = pn.Column()
        self._build()

    # -- what the controls do ---------------------------------------------------------------

    def play(self, running: bool) -> None:
        self.running = running
        self._times = []

    def advance(self, steps: int) -> None:
        self.session.step(steps)
        self.redraw()

    def restart(self) -> None:
        self.running = False
        self.session.reset()
        self.redraw()

    def tick(self) -> None:
        """One frame: a running page steps and redraws."""
        if self.running:
            self.frames += 1
            self._times.append((time.perf_counter(), self.session.time))
            del self._times[:-30]  # the rates over the last 30 frames
            self.advance(self.steps.value)

    def load(self, arch: dft.Architecture) -> None:
        """Show ``arch`` instead, from ``init()``."""
        self.running = False
        self.session = Session(arch, compiled=self.session.compiled)
        self._build()

    # -- the page ---------------------------------------------------------------------------

    def _build(self) -> None:
        self.sources: dict[str, ColumnDataSource] = {}
        plots = []
        for label, values in self.session.fields().items():
            u = values["activation"]
            if u.shape[0] == 1:
                x = np.arange(1, u.shape[1] + 1)
                source = ColumnDataSource({"x": x, "u": u[0], "f": values["output"][0]})
                fig = figure(title=label, height=220, width=520, x_range=(1, u.shape[1]), y_range=(-15, 15))
                fig.line("x", "u", source=source, color="#1f77b4", legend_label="activation")
                fig.line("x", "f", source=source, color="#d62728", legend_label="output")
                fig.legend.location = "top_right"
            else:
                source = ColumnDataSource({"image": [u]})
                fig = figure(title=label, height=300, width=300, x_range=(0, u.shape[1]), y_range=(0, u.shape[0]))
                fig.image("image", source=source, x=0, y=0, dw=u.shape[1], dh=u.shape[0], palette="Viridis256",
                          level="image")
            self.sources[label] = source
            plots.append(pn.pane.Bokeh(fig))
        self.plots[:] = plots
        cards = {}
        for s in self.session.sliders():
            slider = pn.widgets.FloatSlider(name=s.name, start=s.low, end=s.high, value=s.value,
                                            step=(s.high - s.low) / 200, css_classes=["tf-param"])
            slider.param.watch(self._changer(s.key), "value_throttled")
            cards.setdefault(s.label, []).append(slider)
        self.sliders = {f"{label}.{w.name}": w for label, ws in cards.items() for w in ws}
        self.controls[:] = [pn.Card(*ws, title=label, collapsed=True) for label, ws in cards.items()]
        self.readout.object = self._readout()

    def _changer(self, key: str) -> Callable[[Any], None]:
        def change(event: Any) -> None:
            self.session.set(key, float(event.new))
            if not self.running:
                self.readout.object = self._readout()
        return change

    def redraw(self) -> None:
        """Send the fields to the page (the readout a few times a second: text costs more to redraw)."""
        with pn.io.hold():
            for label, values in self.session.fields().items():
                u = values["activation"]
                if u.shape[0] == 1:
                    self.sources[label].data.update(u=u[0], f=values["output"][0])
                else:
                    self.sources[label].data.update(image=[u])
            now = time.perf_counter()
            if not self.running or now - self._shown > READOUT_S:
                self._shown = now
                self.readout.object = self._readout()

    def rates(self) -> tuple[float, float]:
        """``(frames, steps)`` per second of wall time over the last frames of a running page."""
        if not self.running or len(self._times) < 2:
            return math.nan, math.nan
        (t0, s0), (t1, s1) = self._times[0], self._times[-1]
        return (len(self._times) - 1) / (t1 - t0), (s1 - s0) / (t1 - t0)

    def _readout(self) -> str:
        frames, steps = self.rates()
        shown = ("-", "-") if math.isnan(frames) else (f"{frames:.0f}", f"{steps:,.0f}")
        return f"**step** {self.session.time} · **frames/s** {shown[0]} · **steps/s** {shown[1]}"

    def _saved(self) -> io.StringIO:
        return io.StringIO(json.dumps(dft.to_dict(self.session.arch), indent=1))

    def _uploaded(self, event: Any) -> None:
        try:
            arch = dft.load(json.loads(bytes(event.new).decode()), dtype=torch.float64)
        except (ValueError, UnicodeDecodeError) as err:
            self.message.object = f"**error:** cannot load {self.upload.filename}: {err}"
            return
        self.message.object = f"loaded {self.upload.filename}"
        self.load(arch)

    def view(self) -> pn.viewable.Viewable:
        """The page's layout, with its periodic callback started."""
        pn.state.add_periodic_callback(self.tick, period=FRAME_MS)
        buttons = pn.Row(self.run_button, self.pause_button, self.step_button, self.reset_button)
        side = pn.Column(buttons, self.steps, self.readout, self.upload, self.download, self.message,
                         self.controls, width=380)
        return pn.Row(side, self.plots)
