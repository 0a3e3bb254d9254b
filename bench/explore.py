"""The explorer's frame rate, live in headless Chromium on the same machine.

Each view is served on a free port and run for ``SECONDS`` in Debian's chromium (driven by
Playwright) at one step per frame: the frames a second are the frames the server stepped and
sent to the page over that time (``Page.rates``), and the lag is how many steps the page's
readout is behind the server when the run is paused (0: the page kept up). Views: the
three-layer change-detection preset (cosivina's, from ``../shared``; the target is 30 frames
a second at batch 1), the one-field architecture, the cart-pole and the walker.
"""

from __future__ import annotations

import os
import re
import socket
import time
from pathlib import Path
from typing import Any

import torch

PRESETS = Path(__file__).resolve().parents[2] / "shared" / "reference" / "dft" / "cosivina-presets"
CHANGE = PRESETS / "python-port_presetThreeLayerField_changeDetection.json"
SECONDS = 5.0
TARGET_FPS = 30.0


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _views() -> list[tuple[str, Any]]:
    from torchfield import dft
    from torchfield.explore.live import view
    from torchfield.explore.presets import one_field

    views = [("one field (100 cells)", lambda: one_field())]
    if CHANGE.exists():
        views.insert(0, ("presetThreeLayerField_changeDetection", lambda: dft.load(CHANGE, dtype=torch.float64)))
    return views + [("cart-pole (handtuned)", lambda: view("cartpole", "handtuned")),
                    ("walker (smnf-tuned)", lambda: view("walker", "smnf-tuned"))]


def _measure(browser: Any, make: Any, seconds: float) -> dict:
    from torchfield.explore.__main__ import serve

    port = _port()
    server = serve(make(), port=port, threaded=True)
    try:
        time.sleep(1.0)
        page = browser.new_page(viewport={"width": 1280, "height": 760})
        page.goto(f"http://127.0.0.1:{port}/")
        page.locator(".tf-readout").filter(has_text="step 0").wait_for(timeout=60000)
        shown = server.pages[-1]
        page.locator(".tf-run button").click()
        page.wait_for_timeout(1000)  # the first frames, and a C loop built if it is not cached
        f0, s0, t0 = shown.frames, shown.session.time, time.perf_counter()
        page.wait_for_timeout(seconds * 1000)
        f1, s1, t1 = shown.frames, shown.session.time, time.perf_counter()
        page.locator(".tf-pause button").click()
        page.wait_for_timeout(1000)
        text = page.locator(".tf-readout").evaluate("e => (e.shadowRoot || e).textContent")
        on_page = int(re.search(r"step\s+(\d+)", text).group(1))
        page.close()
        return {"frames_per_s": (f1 - f0) / (t1 - t0), "steps_per_s": (s1 - s0) / (t1 - t0),
                "page_behind_steps": shown.session.time - on_page}
    finally:
        server.stop()


def run(quick: bool = False) -> dict:
    name = "explorer frame rate"
    try:
        import panel  # noqa: F401
        from playwright.sync_api import sync_playwright
    except ImportError as err:
        return {"name": name, "skipped": f"{err.name} is not installed (pip install -e '.[explore,dev]')"}
    executable = os.environ.get("CHROMIUM", "/usr/bin/chromium")
    if not Path(executable).exists():
        return {"name": name, "skipped": f"no chromium at {executable} (apt-get install -y chromium, or $CHROMIUM)"}
    torch.set_num_threads(1)
    seconds = 2.0 if quick else SECONDS
    rows = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=executable, args=["--no-sandbox"])
        for label, make in _views():
            rows.append({"view": label, **_measure(browser, make, seconds)})
        browser.close()
    change = [r for r in rows if r["view"].startswith("presetThreeLayer")]
    check = {"change_detection_at_30_fps": change[0]["frames_per_s"] >= TARGET_FPS} if change else {}
    return {"name": name, "rows": rows, "check": check,
            "notes": [f"{seconds:g} s of running per view at one step a frame; the page asks for a frame every "
                      "25 ms; server and browser share the machine"]}
