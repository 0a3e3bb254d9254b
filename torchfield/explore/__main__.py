"""Explore a DFT architecture live in the browser: ``python -m torchfield.explore PRESET.json``.

    python -m torchfield.explore presetOneLayerField_selection.json          # http://127.0.0.1:5006/
    python -m torchfield.explore --field 100                                 # one field of 100 cells

starts a local web app (Panel, on a Bokeh server) on 127.0.0.1 and prints its address: every
field drawn as it evolves, a slider for every element parameter, run, pause, step and reset,
the speed in steps per second, and presets loaded from a file and saved as cosivina JSON.
Needs the ``explore`` extra: ``pip install -e ".[explore]"``.
"""

from __future__ import annotations

import argparse
import socket
import sys
from pathlib import Path
from typing import Any

import torch

from .. import dft
from ..validation import OneLineParser, at_least


def parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m torchfield.explore", description=__doc__.splitlines()[0],
                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("preset", nargs="?", type=Path, default=None, help="a cosivina JSON architecture")
    p.add_argument("--field", type=at_least(2), default=None, metavar="N",
                   help="instead of a preset, one field of N cells with a stimulus and a lateral kernel")
    p.add_argument("--port", type=at_least(1), default=5006, help="the port on 127.0.0.1")
    p.add_argument("--steps-per-frame", type=at_least(1), default=1, help="steps a running page makes per frame")
    p.add_argument("--seed", type=at_least(0), default=0, help="seeds the noise")
    p.add_argument("--eager", action="store_true", help="step without compiling (slower, nothing to build)")
    return p


def one_field(n: int) -> dft.Architecture:
    """A one-layer field of ``n`` cells: a stimulus, the field, its lateral interactions, noise."""
    return dft.Architecture([
        dft.GaussStimulus1D("stimulus", size=[1, n], sigma=5.0, amplitude=7.0, position=n / 2, dtype=torch.float64),
        dft.NeuralField("field u", size=[1, n], tau=20.0, h=-5.0, beta=4.0, dtype=torch.float64),
        dft.LateralInteractions1D("u -> u", size=[1, n], sigmaExc=5.0, amplitudeExc=15.0, sigmaInh=12.5,
                                  amplitudeInh=10.0, amplitudeGlobal=-0.1, dtype=torch.float64),
        dft.NormalNoise("noise", size=[1, n], amplitude=1.0, dtype=torch.float64),
    ], {"field u": [("stimulus", ""), ("u -> u", "output"), ("noise", "")], "u -> u": [("field u", "output")]})


def port_free(port: int, address: str = "127.0.0.1") -> bool:
    """Whether ``port`` on ``address`` can be listened on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((address, port))
        except OSError:
            return False
    return True


def serve(arch: dft.Architecture, *, port: int, steps_per_frame: int = 1, seed: int = 0, compiled: bool = True,
          threaded: bool = False) -> Any:
    """Serve the explorer of ``arch`` on 127.0.0.1:``port``; every page shows the same session.
    Returns the server (``threaded``: its thread, with ``.stop()``); its pages are in ``.pages``."""
    import panel as pn

    from .app import Page
    from .session import Session

    if not port_free(port):
        raise ValueError(f"port {port} on 127.0.0.1 is in use; pick another with --port")
    session = Session(arch, seed=seed, compiled=compiled)
    pages: list[Page] = []

    def make() -> Any:
        page = Page(pages[-1].session if pages else session, steps_per_frame=steps_per_frame)
        pages.append(page)
        return page.view()

    pn.extension()
    server = pn.serve({"/": make}, port=port, address="127.0.0.1", show=False, threaded=threaded,
                      title="torchfield explorer", verbose=False)
    server.pages = pages
    return server


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if (args.preset is None) == (args.field is None):
        parser().error("give a preset file or --field N (one of them)")
    try:
        import panel  # noqa: F401
    except ImportError:
        print('error: the explorer needs the `explore` extra: pip install -e ".[explore]"', file=sys.stderr)
        return 2
    try:
        arch = one_field(args.field) if args.field else dft.load(args.preset, dtype=torch.float64)
        if not port_free(args.port):
            raise ValueError(f"port {args.port} on 127.0.0.1 is in use; pick another with --port")
    except (ValueError, OSError) as err:  # an unreadable preset, a port in use
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"torchfield explorer at http://127.0.0.1:{args.port}/ (Ctrl-C stops it)", flush=True)
    serve(arch, port=args.port, steps_per_frame=args.steps_per_frame, seed=args.seed, compiled=not args.eager)
    return 0


if __name__ == "__main__":
    sys.exit(main())
