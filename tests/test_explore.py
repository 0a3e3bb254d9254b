"""The explorer in a real browser (headless Chromium driven by Playwright): the page loads
cleanly, its controls change what the server computes, presets load and save, the plant views
move, recordings export, bad input is refused in one line; and the runs it shows, without a
browser: the plant views against the library's own measures, the recording's files."""

import io
import json
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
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


def _from_panel(route) -> None:
    """A request for Panel's CDN answered from the copy Panel installs: inside the whole suite,
    Panel sometimes points a page's stylesheets at its CDN, which this machine cannot reach."""
    import panel

    tail = route.request.url.split("/dist/", 1)[-1].split("?")[0]
    local = Path(panel.__file__).parent / "dist" / tail
    if local.is_file():
        route.fulfill(path=str(local))
    else:
        route.abort()


def opened(page, url, server):
    page.route("https://cdn.holoviz.org/**", _from_panel)
    errors = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("requestfailed", lambda r: errors.append(f"request failed: {r.url}"))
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
    expect(page.locator(".tf-message")).to_contain_text("NoSuchElement", timeout=20000)
    listed = tmp_path / "list.json"
    listed.write_text("[]")
    page.locator("input[type=file]").set_input_files(str(listed))
    expect(page.locator(".tf-message")).to_contain_text("JSON object", timeout=20000)
    assert "field u" in shown.session.arch.labels  # the preset shown before is kept


def test_bad_input_at_the_shell_is_one_error_line(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    for args in ([str(bad)], [str(tmp_path / "missing.json")]):
        assert main(args) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1, err
    mismatch = tmp_path / "mismatch.json"  # loads, but a stimulus of 20 cells feeds a field of 10
    mismatch.write_text(json.dumps(dft.to_dict(dft.Architecture(
        [dft.GaussStimulus1D("s", size=[1, 20], dtype=torch.float64), dft.NeuralField("u", size=[1, 10])],
        {"u": [("s", "")]}))))
    for args in (["--field", "10", "--cartpole"], ["--cartpole", "no-such-controller"],
                 ["--walker", "no-such-controller"], ["--presets", str(tmp_path / "missing")], [str(mismatch)]):
        assert main(args) == 2, args
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1, err
    for args in (["--field", "10", "--port", "70000"], ["--seed", str(2**64)]):  # refused by the parser
        with pytest.raises(SystemExit) as stop:
            main(args)
        err = capsys.readouterr().err
        assert stop.value.code == 2 and err.startswith("error: ") and err.count("\n") == 1, err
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


# -- the plant views and the menu, without a browser ---------------------------------------------

from torchfield.explore.live import Live, view  # noqa: E402
from torchfield.explore.presets import menu, two_layers  # noqa: E402
from torchfield.explore.recording import Recording  # noqa: E402
from torchfield.explore.session import Session  # noqa: E402


def test_the_views_are_found_by_name_and_are_live_runs():
    from train.cartpole.live import CartPoleLive
    from train.walker.live import WalkerLive

    cart = view("cartpole", "handtuned")
    assert isinstance(cart, CartPoleLive) and cart.choice == "handtuned" and "evolved" in cart.choices
    assert isinstance(view("walker", "sf"), WalkerLive)
    assert isinstance(Session(one_field(20)), Live)
    with pytest.raises(ValueError, match="no explorer view 'nope'"):
        view("nope")
    with pytest.raises(ValueError, match="unknown cart-pole controller"):
        view("cartpole", "nope")


def test_the_cartpole_view_runs_the_closed_loop_and_its_f1():
    from plants.cartpole import DT
    from train.problems.fitness import stability_f1

    live = view("cartpole", "handtuned")
    states = [torch.tensor([live.start[n] for n in ("x", "theta", "x_dot", "theta_dot")], dtype=torch.float64)]
    frames = [live.picture()]
    for _ in range(120):
        live.step(1)
        states.append(live.state[0].clone())
    frames.append(live.picture())
    f1 = float(stability_f1(torch.stack(states)[:, None], DT)[0])
    assert live.f1 == pytest.approx(f1, rel=1e-12)
    assert abs(live.readout()["theta (rad)"]) < 0.05  # the hand-tuned field settles from pi/6 within 3 s
    assert live.fields()["controller field"]["activation"].shape == (1, 21)
    assert frames[0].shape == (240, 360, 3) and (frames[0] != frames[1]).any()
    live.set("start.theta", 0.3)
    assert live.time == 0 and float(live.state[0, 1]) == 0.3
    with pytest.raises(ValueError, match="start.theta"):
        live.set("field.h", 1.0)
    with pytest.raises(ValueError, match="finite"):
        live.set("start.x", float("nan"))
    assert live.choose("rnn").fields()["controller field"]["activation"].shape == (1, 4)


def test_the_walker_view_steps_through_its_walk():
    live = view("walker", "osm")
    first = live.picture()
    live.step(10**6)  # to the end of the walk, and no further
    assert live.time == live.last == round(10.0 / 0.01)
    end = live.readout()
    assert end["heel strikes"] == int(live.record.strikes[0]) and end["fallen"] == 0.0
    # the grid's trapezoid effort against the simulation's own integral: heel strikes inside steps
    assert end["effort so far"] == pytest.approx(end["effort of the walk"], rel=0.02)
    assert (first != live.picture()).any()
    assert live.fields() == {}
    live.set("start.theta_dot", -0.35)
    assert live.time == 0 and live.record.poincare[0, 0, 1] != pytest.approx(-0.39, abs=1e-3)


def test_the_smnf_walker_shows_its_field():
    live = view("walker", "smnf")
    live.step(150)
    z = live.fields()["SMNF field"]["activation"]
    assert z.shape == (17, 17)
    assert np.array_equal(z.ravel(), live.record.hip_states[150, 0].double().numpy())


def test_the_menu_holds_the_built_architectures_and_a_folders_presets():
    found = menu(PRESETS)
    assert list(found)[:3] == ["one field", "two layers", "2D field"]
    assert "python-port_presetThreeLayerField_changeDetection" in found
    selection = PRESETS / "presetOneLayerField_selection.json"
    assert found["presetOneLayerField_selection"]().labels == dft.load(selection).labels
    with pytest.raises(ValueError, match="folder"):
        menu(PRESETS / "missing")
    session = Session(one_field(30), menu=found, choice="one field")
    assert session.choose("two layers").arch.fields() == ["field u", "field v"]


def test_two_layers_select_the_stronger_stimulus():
    with torch.no_grad():
        u = two_layers().run(600, generator=torch.Generator().manual_seed(0), compiled=True)["field u"][-1, 0]
    peaks = (u > 0).nonzero().flatten()
    assert len(peaks) > 5 and abs(float(peaks.float().mean()) - 30) < 3  # stimulus A (at 30), not B (at 70)


def test_a_recording_exports_its_fields_and_frames(tmp_path):
    live = view("cartpole", "handtuned")
    recording = Recording(limit=5)
    seen = []
    for _ in range(7):
        live.step(2)
        recording.add(live)
        seen.append(live.fields()["controller field"]["activation"])
    recording.npz(tmp_path / "run.npz")
    data = np.load(tmp_path / "run.npz")
    assert list(data["time"]) == [6, 8, 10, 12, 14]  # the last five
    assert np.array_equal(data["controller field.activation"], np.stack(seen[2:]))
    assert data["picture"].shape == (5, 240, 360, 3) and data["readout.F1"].shape == (5,)
    recording.gif(tmp_path / "run.gif")
    from PIL import Image

    with Image.open(tmp_path / "run.gif") as gif:
        assert gif.n_frames == 5
    assert len(recording.pngs(tmp_path / "frames")) == 5
    with pytest.raises(ValueError, match="already holds frames"):
        recording.pngs(tmp_path / "frames")
    with pytest.raises(ValueError, match="nothing is recorded"):
        Recording().npz(tmp_path / "empty.npz")


# -- the plant views and the recording, in the browser -------------------------------------------


@pytest.fixture
def cartpole():
    port = free_port()
    server = serve(view("cartpole", "handtuned"), port=port, threaded=True)
    time.sleep(1.0)
    yield server, f"http://127.0.0.1:{port}/"
    server.stop()


def paused(page, shown) -> None:
    """Click Pause and wait until the server has stopped (a loaded machine may take a moment)."""
    page.locator(".tf-pause button").click()
    for _ in range(100):
        if not shown.running:
            break
        page.wait_for_timeout(100)
    assert not shown.running
    expect(page.locator(".tf-readout")).to_contain_text(f"step {shown.session.time} ", timeout=10000)


def _theta(page) -> float:
    expect(page.locator(".tf-live")).to_contain_text("theta (rad)")
    shown = page.locator(".tf-live").evaluate("e => (e.shadowRoot || e).textContent")  # Panel draws in a shadow root
    text = " ".join(shown.split())
    return float(re.search(r"theta \(rad\) (-?[0-9.e+-]+)", text).group(1))


def test_the_cartpole_view_shows_the_pole_moving(cartpole, page):
    from PIL import Image

    server, url = cartpole
    shown, errors = opened(page, url, server)
    start = _theta(page)
    assert start == pytest.approx(0.5236, abs=1e-4)  # pi / 6, read back from the page
    page.locator(".tf-run button").click()
    page.wait_for_timeout(1200)
    paused(page, shown)
    expect(page.locator(".tf-live")).to_contain_text(f"{float(shown.session.state[0, 1]):.4g}", timeout=10000)
    shown_theta = _theta(page)
    assert shown_theta == pytest.approx(float(shown.session.state[0, 1]), abs=1e-3)
    assert abs(shown_theta - start) > 0.05  # the pole moved
    sent = np.asarray(Image.open(io.BytesIO(shown.picture.object)).convert("RGB"))
    assert np.array_equal(sent, shown.session.picture())  # the frame on the page is the renderer's
    drawn = page.locator(".tf-picture img").first.evaluate("e => e.naturalWidth")
    assert drawn == sent.shape[1]
    assert errors == []


def test_the_menu_switches_what_the_page_shows(explorer, page):
    server, url = explorer
    shown, _ = opened(page, url, server)
    page.locator(".tf-menu select").select_option("two layers")
    expect(page.locator(".tf-message")).to_contain_text("showing two layers", timeout=20000)
    assert shown.session.arch.fields() == ["field u", "field v"]
    assert set(shown.sources) == {"field u", "field v"}


def test_a_recording_downloads_as_npz(cartpole, page, tmp_path):
    server, url = cartpole
    shown, _ = opened(page, url, server)
    page.locator(".tf-record button").click()
    page.locator(".tf-run button").click()
    page.wait_for_timeout(1000)
    paused(page, shown)
    with page.expect_download() as download:
        page.locator(".tf-save-npz").click()
    download.value.save_as(tmp_path / "recording.npz")
    data = np.load(tmp_path / "recording.npz")
    assert len(data["time"]) == len(shown.recording) > 5
    assert data["time"][-1] == shown.session.time
    assert data["controller field.activation"].shape == (len(data["time"]), 1, 21)


def test_the_screenshot_command_saves_the_running_page(tmp_path):
    done = subprocess.run([sys.executable, "-m", "torchfield.explore", "--cartpole", "handtuned", "--screenshot",
                           str(tmp_path)], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "CHROMIUM": CHROMIUM})
    assert done.returncode == 0, done.stderr[-2000:]
    from PIL import Image

    with Image.open(tmp_path / "cartpole-handtuned.png") as shot:
        assert shot.size[0] >= 1000 and shot.size[1] >= 500


def test_a_session_refuses_what_would_break_its_run():
    session = Session(one_field(20))
    with pytest.raises(ValueError, match="time constant"):
        session.set("field u.tau", 0.0)
    assert min(sl.low for sl in session.sliders() if sl.name == "tau") > 0
    for key in ("field u.size", "nobody.h", "field u"):
        with pytest.raises(ValueError, match="no parameter"):
            session.value(key)
    broken = dft.Architecture([dft.GaussStimulus1D("s", size=[1, 20], dtype=torch.float64),
                               dft.NeuralField("u", size=[1, 10], dtype=torch.float64)], {"u": [("s", "")]})
    with pytest.raises(ValueError, match="cannot step"):
        Session(broken)


def test_reset_repeats_the_noise_and_a_restart_begins_a_new_recording():
    session = Session(one_field(20), seed=3)
    recording = Recording()
    session.step(5)
    first = session.fields()["field u"]["activation"]
    for _ in range(3):
        recording.add(session)
        session.step(1)
    session.reset()
    session.step(5)
    assert np.array_equal(session.fields()["field u"]["activation"], first)
    recording.add(session)
    assert list(recording.arrays()["time"]) == [5]


def test_one_cell_fields_are_drawn_as_bars():
    """A page of DCCS (its decision nodes are one cell each), built in a process of its own: a
    page made outside a server would set Panel to load its resources from a CDN for the rest
    of this process."""
    code = f"""
import json, torch
from torchfield import dft
from torchfield.explore.app import Page
from torchfield.explore.session import Session
arch = dft.load({str(PRESETS / "presetDCCS_young.json")!r}, dtype=torch.float64)
page = Page(Session(arch, compiled=False))
page.advance(3)
fields = page.session.fields()
print(json.dumps({{"nodes": page.nodes, "plotted": sorted(page.sources), "bars": list(page.node_source.data["u"]),
                  "values": [float(fields[n]["activation"][0, 0]) for n in page.nodes],
                  "one_cell": [k for k in arch.fields() if tuple(arch[k].size) == (1, 1)]}}))
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    found = json.loads(done.stdout.strip().splitlines()[-1])
    assert found["nodes"] and found["nodes"] == found["one_cell"]
    assert not set(found["nodes"]) & set(found["plotted"]) and found["bars"] == found["values"]


def test_a_gif_draws_at_most_its_limit_of_frames(tmp_path):
    from PIL import Image

    session = Session(one_field(20))
    recording = Recording()
    for _ in range(12):
        session.step(1)
        recording.add(session)
    recording.gif(tmp_path / "run.gif", limit=4)
    with Image.open(tmp_path / "run.gif") as gif:
        assert gif.n_frames == 4
