"""The explorer's page (Panel, on a Bokeh server): live plots of every field, a slider for every
setting, run, pause, step and reset, a speed readout, a menu, a recording, and (for a DFT
architecture) presets loaded and saved.

Every control calls the :class:`~torchfield.explore.live.Live` run it is built on (a DFT
:class:`~torchfield.explore.session.Session`, or a plant view); a periodic callback steps a
running run and redraws it: the plant's picture where it draws one, and the fields, 1D as
curves of the activation (and the output), 2D as images of the activation.
"""

from __future__ import annotations

import io
import json
import math
import os
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("BOKEH_RESOURCES", "server")  # the page's resources from its own server (below)

import numpy as np  # noqa: E402
import panel as pn  # noqa: E402
import torch  # noqa: E402
from bokeh.models import ColumnDataSource  # noqa: E402
from bokeh.plotting import figure  # noqa: E402

from .. import dft  # noqa: E402
from .live import Live  # noqa: E402
from .recording import Recording, to_bytes  # noqa: E402
from .session import Session  # noqa: E402

READOUT_S = 0.25  # the readout's text is redrawn at most every 0.25 s
FRAME_MS = 25  # a frame asked for every 25 ms: the callbacks and the browser make it about 30 a second


class Page:
    """The page of one session: its widgets (named, so that tests and users find them) and its plots.

    Args:
        session: what the page shows and steps.
        steps_per_frame: steps a running page makes per frame.
    """

    def __init__(self, session: Live, *, steps_per_frame: int = 1) -> None:
        self.session = session
        self.running = False
        self.frames = 0
        self.recording = Recording()
        self._times: list[tuple[float, int]] = []
        self._shown = 0.0
        self._running_text = False  # the readout was last written by a running frame
        self.steps = pn.widgets.IntSlider(name="steps per frame", start=1, end=100, value=steps_per_frame)
        self.run_button = pn.widgets.Button(name="Run", button_type="success", css_classes=["tf-run"])
        self.pause_button = pn.widgets.Button(name="Pause", css_classes=["tf-pause"])
        self.step_button = pn.widgets.Button(name="Step", css_classes=["tf-step"])
        self.reset_button = pn.widgets.Button(name="Reset", button_type="warning", css_classes=["tf-reset"])
        self.record = pn.widgets.Toggle(name="Record", css_classes=["tf-record"])
        self.record.param.watch(lambda event: self.recording.clear() if event.new else None, "value")
        self.readout = pn.pane.Markdown(self._readout(), css_classes=["tf-readout"])
        self.numbers = pn.pane.Markdown("", css_classes=["tf-live"])
        self.menu = pn.widgets.Select(name="show", options=list(session.choices), value=session.choice,
                                      css_classes=["tf-menu"])
        self.menu.param.watch(self._chosen, "value")
        self.upload = pn.widgets.FileInput(accept=".json", name="load a preset")
        self.message = pn.pane.Markdown("", css_classes=["tf-message"])
        self.download = pn.widgets.FileDownload(callback=self._saved, filename="preset.json", label="Save preset",
                                                css_classes=["tf-save"])
        self.save_npz = pn.widgets.FileDownload(callback=self._npz, filename="recording.npz",
                                                label="Recording (.npz)", css_classes=["tf-save-npz"])
        self.save_gif = pn.widgets.FileDownload(callback=self._gif, filename="recording.gif",
                                                label="Recording (.gif)", css_classes=["tf-save-gif"])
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
        if not running:  # the readout as the run stopped, not as last throttled
            self.readout.object = self._readout()
            self.numbers.object = self._numbers()

    def advance(self, steps: int) -> None:
        self.session.step(steps)
        if self.record.value:
            self.recording.add(self.session)
        self.redraw()

    def restart(self) -> None:
        self.running = False
        self.session.reset()
        self.recording.clear()
        self.redraw()

    def tick(self) -> None:
        """One frame: a running page steps and redraws; another page of the same run redraws
        when the run has moved."""
        if self.running:
            self.frames += 1
            if self._times and self.session.time < self._times[-1][1]:
                self._times = []  # the run started again (a start slider): rates from here
            self._times.append((time.perf_counter(), self.session.time))
            del self._times[:-30]  # the rates over the last 30 frames
            self.advance(self.steps.value)
        elif self.session.time != self._drawn:
            self.redraw()
        elif self._running_text:  # a running frame's readout may have landed after the pause: sent again
            self._running_text = False
            self.readout.object = self._readout()
            self.numbers.object = self._numbers()
            self.readout.param.trigger("object")

    def load(self, arch: dft.Architecture, name: str = "architecture") -> None:
        """Show ``arch`` instead, from ``init()``."""
        dft_view = isinstance(self.session, Session)
        menu = self.session.menu if dft_view else None
        compiled, seed = (self.session.compiled, self.session.seed) if dft_view else (True, 0)
        self.show(Session(arch, seed=seed, compiled=compiled, menu=menu, choice=name))

    def show(self, live: Live) -> None:
        """Show ``live`` instead (a new recording begins)."""
        self.running = False
        self.session = live
        self.recording.clear()
        self._build()

    # -- the page ---------------------------------------------------------------------------

    def _build(self) -> None:
        self.sources: dict[str, ColumnDataSource] = {}
        plots = []
        picture = self.session.picture()
        self.picture = None
        if picture is not None:  # as a PNG: a few kB a frame, where the raw pixels would be hundreds
            height, width = picture.shape[:2]
            self.picture = pn.pane.PNG(png(picture), width=width, height=height, css_classes=["tf-picture"])
            plots.append(pn.Column(pn.pane.Markdown(f"**{self.session.title}**"), self.picture))
        dft_view = isinstance(self.session, Session)
        fields = self.session.fields()
        self._shapes = {label: values["activation"].shape for label, values in fields.items()}
        self._drawn = self.session.time
        self.nodes = [label for label, values in fields.items() if values["activation"].size == 1]
        for label, values in fields.items():
            u = values["activation"]
            if label in self.nodes:
                continue
            if u.shape[0] == 1:
                x = np.arange(1, u.shape[1] + 1)
                source = ColumnDataSource({"x": x, "u": u[0], "f": values.get("output", u)[0]})
                ranges = {"x_range": (1, u.shape[1]), "y_range": (-15, 15)} if dft_view else {}
                fig = figure(title=label, height=220, width=520, **ranges)
                fig.line("x", "u", source=source, color="#1f77b4", legend_label="activation")
                if "output" in values:
                    fig.line("x", "f", source=source, color="#d62728", legend_label="output")
                fig.legend.location = "top_right"
            else:
                source = ColumnDataSource({"image": [u]})
                fig = figure(title=label, height=300, width=300, x_range=(0, u.shape[1]), y_range=(0, u.shape[0]))
                fig.image("image", source=source, x=0, y=0, dw=u.shape[1], dh=u.shape[0], palette="Viridis256",
                          level="image")
            self.sources[label] = source
            plots.append(pn.pane.Bokeh(fig))
        self.node_source = None
        if self.nodes:  # one-cell fields (a model's decisions, say) as bars side by side
            self.node_source = ColumnDataSource({"x": self.nodes, "u": self._node_values(fields)})
            fig = figure(title="one-cell fields", height=220, width=520, x_range=self.nodes,
                         **({"y_range": (-15, 15)} if dft_view else {}))
            fig.vbar(x="x", top="u", width=0.7, source=self.node_source)
            fig.xaxis.major_label_orientation = 0.8
            plots.append(pn.pane.Bokeh(fig))
        self.plots[:] = plots
        cards = {}
        for s in self.session.sliders():
            slider = pn.widgets.FloatSlider(name=s.name, start=s.low, end=s.high, value=s.value,
                                            step=(s.high - s.low) / 200, css_classes=["tf-param"])
            slider.param.watch(self._changer(s.key), "value_throttled")
            cards.setdefault(s.label, []).append(slider)
        self.sliders = {f"{label}.{w.name}": w for label, ws in cards.items() for w in ws}
        self.controls[:] = [pn.Card(*ws, title=label, collapsed=len(cards) > 1, width=360)
                            for label, ws in cards.items()]
        self.readout.object = self._readout()
        self.numbers.object = self._numbers()
        self.menu.options = list(self.session.choices)
        self.menu.value = self.session.choice
        for widget in (self.upload, self.download):
            widget.visible = dft_view

    def _changer(self, key: str) -> Callable[[Any], None]:
        def change(event: Any) -> None:
            self.session.set(key, float(event.new))
            if not self.running:
                self.readout.object = self._readout()
        return change

    def redraw(self) -> None:
        """Send the fields to the page (the readout a few times a second: text costs more to redraw)."""
        fields = self.session.fields()
        if {label: values["activation"].shape for label, values in fields.items()} != self._shapes:
            self._build()  # the run's fields changed: new plots
            return
        self._drawn = self.session.time
        with pn.io.hold():
            if self.picture is not None:
                self.picture.object = png(self.session.picture())
            if self.node_source is not None:
                self.node_source.data.update(u=self._node_values(fields))
            for label, values in fields.items():
                u = values["activation"]
                if label in self.nodes:
                    continue
                if u.shape[0] == 1:
                    self.sources[label].data.update(u=u[0], f=values.get("output", u)[0])
                else:
                    self.sources[label].data.update(image=[u])
            now = time.perf_counter()
            if not self.running or now - self._shown > READOUT_S:
                self._shown = now
                self._running_text = self.running
                self.readout.object = self._readout()
                self.numbers.object = self._numbers()

    def _node_values(self, fields: dict[str, dict[str, np.ndarray]]) -> list[float]:
        return [float(fields[label]["activation"].ravel()[0]) for label in self.nodes]

    def rates(self) -> tuple[float, float]:
        """``(frames, steps)`` per second of wall time over the last frames of a running page."""
        if not self.running or len(self._times) < 2:
            return math.nan, math.nan
        (t0, s0), (t1, s1) = self._times[0], self._times[-1]
        return (len(self._times) - 1) / (t1 - t0), (s1 - s0) / (t1 - t0)

    def _readout(self) -> str:
        frames, steps = self.rates()
        shown = ("-", "-") if math.isnan(frames) else (f"{frames:.0f}", f"{steps:,.0f}")
        recorded = f" · **recorded** {len(self.recording)}" if self.record.value else ""
        return f"**step** {self.session.time} · **frames/s** {shown[0]} · **steps/s** {shown[1]}{recorded}"

    def _numbers(self) -> str:
        return " · ".join(f"**{name}** {value:.4g}" for name, value in self.session.readout().items())

    def _chosen(self, event: Any) -> None:
        if event.new == self.session.choice:
            return
        try:
            live = self.session.choose(event.new)
        except (ValueError, TypeError, OSError) as err:
            self.message.object = f"**error:** cannot show {event.new}: {err}"
            self.menu.value = self.session.choice  # the menu names what the page shows
            return
        self.show(live)
        self.message.object = f"showing {event.new}"  # once the page shows it

    def _npz(self) -> io.BytesIO | None:
        return self._export(self.recording.npz)

    def _gif(self) -> io.BytesIO | None:
        return self._export(self.recording.gif)

    def _export(self, write: Callable[[Any], None]) -> io.BytesIO | None:
        try:
            return to_bytes(write)
        except ValueError as err:
            self.message.object = f"**error:** {err}"
            return None

    def _saved(self) -> io.StringIO:
        return io.StringIO(json.dumps(dft.to_dict(self.session.arch), indent=1))

    def _uploaded(self, event: Any) -> None:
        try:
            data = json.loads(bytes(event.new).decode())
            if not isinstance(data, dict):
                raise ValueError(f"a preset is a JSON object (cosivina's), not a {type(data).__name__}")
            arch = dft.load(data, dtype=torch.float64)
            self.load(arch, str(self.upload.filename).removesuffix(".json"))
        except (ValueError, TypeError, UnicodeDecodeError) as err:
            self.message.object = f"**error:** cannot load {self.upload.filename}: {err}"
            return
        self.message.object = f"loaded {self.upload.filename}"

    def view(self) -> pn.viewable.Viewable:
        """The page's layout, with its periodic callback started."""
        self.callback = pn.state.add_periodic_callback(self.tick, period=FRAME_MS)
        buttons = pn.Row(self.run_button, self.pause_button, self.step_button, self.reset_button)
        exports = pn.Row(self.record, self.save_npz, self.save_gif)
        side = pn.Column(buttons, self.steps, self.readout, self.numbers, self.menu, self.upload, self.download,
                         exports, self.message, self.controls, width=380)
        return pn.Row(side, self.plots)


def png(picture: np.ndarray) -> bytes:
    """An ``(H, W, 3)`` uint8 picture as PNG bytes (lossless, quickly compressed)."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(picture)).save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()
