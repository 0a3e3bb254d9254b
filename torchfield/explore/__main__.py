"""Explore a DFT architecture or a controlled plant live in the browser: ``python -m torchfield.explore``.

    python -m torchfield.explore                                   # the menu, from one field
    python -m torchfield.explore presetOneLayerField_selection.json   # a cosivina preset
    python -m torchfield.explore --field 100                       # one field of 100 cells
    python -m torchfield.explore --presets DIR                     # DIR's presets on the menu
    python -m torchfield.explore --cartpole tracking               # the cart-pole and its controller
    python -m torchfield.explore --walker smnf-tuned               # the walker and its controller
    python -m torchfield.explore --walker sf --screenshot docs/explore   # a picture of the page, then exit

starts a local web app (Panel, on a Bokeh server) on 127.0.0.1 and prints its address: every
field drawn as it evolves, the plant drawn as it moves, a slider for every setting, run, pause,
step and reset, the speed in steps per second, a menu of architectures or controllers, a
recording exported as .npz or GIF, and presets loaded from a file and saved as cosivina JSON.
Needs the ``explore`` extra: ``pip install -e ".[explore]"``.
"""

from __future__ import annotations

import argparse
import logging
import os
import socket
import sys
import time
from pathlib import Path
from typing import Any

import torch

from .. import dft
from ..validation import OneLineParser, at_least
from .live import Live, view
from .presets import menu, one_field

__all__ = ["main", "one_field", "port_free", "screenshot", "serve"]

CHROMIUM = "/usr/bin/chromium"  # Debian's chromium package; $CHROMIUM names another


def parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m torchfield.explore", description=__doc__.splitlines()[0],
                      formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("preset", nargs="?", type=Path, default=None, help="a cosivina JSON architecture")
    p.add_argument("--field", type=at_least(2), default=None, metavar="N",
                   help="one field of N cells with a stimulus and a lateral kernel")
    p.add_argument("--cartpole", nargs="?", const="tracking", default=None, metavar="CONTROLLER",
                   help="the cart-pole under a shipped controller (tracking when none is named)")
    p.add_argument("--walker", nargs="?", const="smnf-tuned", default=None, metavar="CONTROLLER",
                   help="the simplest walker under a chapter-4 controller (smnf-tuned when none is named)")
    p.add_argument("--presets", type=Path, default=None, metavar="DIR",
                   help="a folder whose JSON presets join the menu (cosivina's, say)")
    p.add_argument("--port", type=at_least(1, 65535), default=5006, help="the port on 127.0.0.1")
    p.add_argument("--steps-per-frame", type=at_least(1), default=1, help="steps a running page makes per frame")
    p.add_argument("--seed", type=at_least(0, 2**63 - 1), default=0, help="seeds the noise")
    p.add_argument("--eager", action="store_true", help="step without compiling (slower, nothing to build)")
    p.add_argument("--screenshot", type=Path, default=None, metavar="DIR",
                   help="run the page for a few seconds in headless Chromium, save DIR/<view>.png and exit "
                        "(needs playwright, in the dev extra)")
    return p


def port_free(port: int, address: str = "127.0.0.1") -> bool:
    """Whether ``port`` on ``address`` can be listened on now (as the server binds it: with
    ``SO_REUSEADDR``, so the closing connections of a server just stopped do not count)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((address, port))
        except OSError:
            return False
    return True


def serve(live: Live | dft.Architecture, *, port: int, steps_per_frame: int = 1, seed: int = 0,
          compiled: bool = True, threaded: bool = False) -> Any:
    """Serve the explorer of ``live`` (an architecture is shown as a
    :class:`~torchfield.explore.session.Session` with the built-in menu) on 127.0.0.1:``port``;
    every page shows the same run. Returns the server (``threaded``: its thread, with
    ``.stop()``); its pages are in ``.pages``."""
    import panel as pn

    from .app import Page
    from .session import Session

    if not port_free(port):
        raise ValueError(f"port {port} on 127.0.0.1 is in use; pick another with --port")
    if isinstance(live, dft.Architecture):
        live = Session(live, seed=seed, compiled=compiled, menu=menu())
    pages: list[Page] = []

    def make() -> Any:
        page = Page(pages[-1].session if pages else live, steps_per_frame=steps_per_frame)
        pages.append(page)
        view = page.view()

        def closed(context: Any) -> None:  # a tab closed: its frames stop and its page goes
            page.running = False
            page.callback.stop()
            if page in pages and len(pages) > 1:
                pages.remove(page)

        pn.state.on_session_destroyed(closed)
        return view

    from bokeh.settings import settings

    # the page's scripts and styles from this server, never a CDN: bokeh's own default is its
    # CDN, which a page offline cannot reach, and Panel switches to that default while it
    # lists some resources
    settings.resources.set_value("server")
    pn.extension()
    # a closed tab's session ends within about two seconds (Bokeh's default is 15 s and more)
    server = pn.serve({"/": make}, port=port, address="127.0.0.1", show=False, threaded=threaded,
                      title="torchfield explorer", verbose=False, unused_session_lifetime_milliseconds=1000,
                      check_unused_sessions_milliseconds=1000)
    server.pages = pages
    return server


def screenshot(live: Live, folder: Path, name: str, *, seconds: float = 3.0, steps_per_frame: int = 1) -> Path:
    """Serve ``live`` on a free port, run its page for ``seconds`` in headless Chromium, pause it
    and save the page as ``folder/name.png``. Returns the path.

    Raises:
        ValueError: playwright is not installed (the ``dev`` extra), ``$CHROMIUM`` names no
            file, the browser cannot start, or ``folder/name.png`` exists already.
    """
    try:
        from playwright.sync_api import Error, sync_playwright
    except ImportError:
        raise ValueError("--screenshot drives a browser with playwright: pip install -e \".[dev]\"") from None
    named = os.environ.get("CHROMIUM")
    if named is not None and not Path(named).exists():
        raise ValueError(f"$CHROMIUM names {named!r}, which does not exist; point it at a Chromium executable")
    target = folder / f"{name}.png"
    if target.exists():
        raise ValueError(f"{target} exists already; remove it or choose another folder")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    folder.mkdir(parents=True, exist_ok=True)
    logging.getLogger("bokeh.server.views.ws").setLevel(logging.ERROR)  # the page's socket closes first
    server = serve(live, port=port, steps_per_frame=steps_per_frame, threaded=True)
    executable = named or CHROMIUM
    try:
        time.sleep(1.0)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=executable if Path(executable).exists() else None,
                                         args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1280, "height": 760})
            page.goto(f"http://127.0.0.1:{port}/")
            page.locator(".tf-readout").filter(has_text="step 0").wait_for(timeout=60000)
            page.locator(".tf-run button").click()
            page.wait_for_timeout(seconds * 1000)
            page.locator(".tf-pause button").click()
            page.wait_for_timeout(800)
            page.screenshot(path=str(target), full_page=True)
            browser.close()
    except Error as err:  # no browser, or one that would not start
        raise ValueError(f"the browser failed: {str(err).splitlines()[0]}") from None
    finally:
        server.stop()
    return target


def _shown(args: argparse.Namespace) -> tuple[Live, str]:
    """What the command line asks to show, and its name for a screenshot."""
    from .session import Session

    sources = [s for s in (args.preset, args.field, args.cartpole, args.walker) if s is not None]
    if len(sources) > 1:
        raise ValueError("give one of a preset file, --field N, --cartpole and --walker")
    if args.cartpole is not None:
        return view("cartpole", args.cartpole), f"cartpole-{args.cartpole}"
    if args.walker is not None:
        return view("walker", args.walker), f"walker-{args.walker}"
    options = menu(args.presets)
    compiled = not args.eager
    if args.preset is not None:
        arch = dft.load(args.preset, dtype=torch.float64)
        options[args.preset.stem] = lambda: dft.load(args.preset, dtype=torch.float64)
        return Session(arch, seed=args.seed, compiled=compiled, menu=options, choice=args.preset.stem), args.preset.stem
    if args.field is not None:
        options[f"{args.field} cells"] = lambda: one_field(args.field)
        name = f"{args.field} cells"
        return (Session(one_field(args.field), seed=args.seed, compiled=compiled, menu=options, choice=name),
                f"field-{args.field}")
    first = next(iter(options))
    return Session(options[first](), seed=args.seed, compiled=compiled, menu=options, choice=first), "menu"


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        import panel  # noqa: F401
    except ImportError:
        print('error: the explorer needs the `explore` extra: pip install -e ".[explore]"', file=sys.stderr)
        return 2
    try:
        live, name = _shown(args)
        if args.screenshot is not None:
            path = screenshot(live, args.screenshot, name, steps_per_frame=args.steps_per_frame)
            print(f"saved {path}")
            return 0
        if not port_free(args.port):
            raise ValueError(f"port {args.port} on 127.0.0.1 is in use; pick another with --port")
    except (ValueError, TypeError, OSError) as err:  # an unreadable preset, a port in use, an unknown controller
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"torchfield explorer at http://127.0.0.1:{args.port}/ (Ctrl-C stops it)", flush=True)
    serve(live, port=args.port, steps_per_frame=args.steps_per_frame)
    return 0


if __name__ == "__main__":
    sys.exit(main())
