"""The explorer in a real browser (headless Chromium driven by Playwright): the page loads
cleanly, its controls change what the server computes, presets load and save, bad input is
refused in one line."""

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

pytest.importorskip("panel", reason="the explorer needs the `explore` extra")
from playwright.sync_api import expect  # noqa: E402

from torchfield import dft  # noqa: E402
from torchfield.explore.__main__ import main, one_field, serve  # noqa: E402

PRESETS = Path(__file__).resolve().parents[2] / "shared" / "reference" / "dft" / "cosivina-presets"
CHANGE = PRESETS / "python-port_presetThreeLayerField_changeDetection.json"
CHROMIUM = os.environ.get("CHROMIUM", "/usr/bin/chromium")
pytestmark = pytest.mark.xdist_group("browser")


@pytest.fixture(scope="session")
def browser_type_launch_args(browser_type_launch_args):
    """Debian's chromium package (``apt-get install -y chromium``), without a sandbox (CI runs as root)."""
    return {**browser_type_launch_args, "executable_path": CHROMIUM, "args": ["--no-sandbox"]}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def explorer():
    """Serve the change-detection preset on a free port; yields ``(server, url)``."""
    port = free_port()
    server = serve(dft.load(CHANGE, dtype=torch.float64), port=port, threaded=True)
    time.sleep(1.0)
    yield server, f"http://127.0.0.1:{port}/"
    server.stop()


def opened(page, url, server):
    errors = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    expect(page.locator(".tf-readout")).to_contain_text("step 0", timeout=20000)
    return server.pages[-1], errors


def test_the_page_loads_without_errors_and_draws_every_field(explorer, page):
    server, url = explorer
    shown, errors = opened(page, url, server)
    page.wait_for_timeout(1000)
    assert errors == []
    for label in ("field u", "field v", "field w"):
        assert label in shown.sources
    assert page.locator(".bk-Canvas, canvas").count() >= 3


def test_run_pause_step_and_reset_do_what_they_say(explorer, page):
    server, url = explorer
    shown, _ = opened(page, url, server)
    page.locator(".tf-step button").click()
    expect(page.locator(".tf-readout")).to_contain_text("step 1 ")
    assert shown.session.time == 1
    page.locator(".tf-run button").click()
    page.wait_for_timeout(1500)
    page.locator(".tf-pause button").click()
    page.wait_for_timeout(300)
    paused = shown.session.time
    assert paused > 10
    page.wait_for_timeout(500)
    assert shown.session.time == paused
    frames = shown.frames
    assert frames >= 10
    page.locator(".tf-reset button").click()
    expect(page.locator(".tf-readout")).to_contain_text("step 0")
    assert shown.session.time == 0


def test_a_slider_changes_what_the_server_computes(explorer, page):
    """The resting level of field u at its slider's top end: the field the server steps rises."""
    server, url = explorer
    shown, _ = opened(page, url, server)
    before = shown.session.value("field u.h")
    page.get_by_text("field u", exact=True).first.click()  # open the element's card
    handle = page.locator(".tf-param").filter(has_text="h").locator(".noUi-handle").first
    handle.focus()
    handle.press("End")
    page.wait_for_timeout(500)
    after = shown.session.value("field u.h")
    assert after > before
    page.locator(".tf-step button").click()
    page.wait_for_timeout(500)
    u = shown.session.fields()["field u"]["activation"]
    assert float(u.max()) > before + (after - before) / 25 * 0.9  # one Euler step of tau 20 toward the new h


def test_a_preset_loads_from_a_file_and_saves_back(explorer, page, tmp_path):
    server, url = explorer
    shown, _ = opened(page, url, server)
    selection = PRESETS / "presetOneLayerField_selection.json"
    page.locator("input[type=file]").set_input_files(str(selection))
    expect(page.locator(".tf-message")).to_contain_text("loaded", timeout=20000)
    assert shown.session.arch.labels == dft.load(selection).labels
    with page.expect_download() as download:
        page.locator(".tf-save").click()
    saved = tmp_path / "saved.json"
    download.value.save_as(saved)
    back = dft.load(saved, dtype=torch.float64)
    assert dft.to_dict(back) == dft.to_dict(shown.session.arch)


def test_an_unreadable_upload_is_named_on_the_page(explorer, page, tmp_path):
    server, url = explorer
    shown, _ = opened(page, url, server)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"simulator": {"elements": [{"label": "x", "class": "NoSuchElement"}]}}))
    page.locator("input[type=file]").set_input_files(str(bad))
    expect(page.locator(".tf-message")).to_contain_text("error", timeout=20000)
    assert "field u" in shown.session.arch.labels  # the preset shown before is kept


def test_bad_input_at_the_shell_is_one_error_line(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    for args in ([str(bad)], [str(tmp_path / "missing.json")]):
        assert main(args) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1, err
    with pytest.raises(SystemExit) as stop:
        main([])  # neither a preset nor --field
    assert stop.value.code == 2 and capsys.readouterr().err.startswith("error: ")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        assert main(["--field", "50", "--port", str(busy)]) == 2
    err = capsys.readouterr().err
    assert "in use" in err and err.count("\n") == 1


def test_a_missing_extra_is_named_in_one_line():
    code = ("import sys; sys.modules['panel'] = None; from torchfield.explore.__main__ import main; "
            "sys.exit(main(['--field', '10']))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "`explore` extra" in done.stderr


def test_one_field_steps_as_a_one_layer_field():
    arch = one_field(60)
    out = arch.run(300, generator=torch.Generator().manual_seed(0))["field u"]
    assert out.shape == (300, 1, 60) and float(out[-1].max()) > 0  # the stimulus forms a peak
