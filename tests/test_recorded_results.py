"""The chapter-3 and chapter-4 results agree with the figures recorded from the reference
implementation at commit 5271f42 (``tests/recorded_figures.json``).

The short runs exercise every path of the full comparisons: each walker controller's heel
strikes, the gain read at each strike, the SMNF field, falls, batched starts and the Newton
search for the gait; the cart-pole's hand-tuned and evolved field controllers through both the
``compare`` and the ``evaluate`` runs. They are computed here in float64 and must agree to
``SHORT_RTOL`` (1e-9 relative), counts and flags exactly. ``python -m tests.recorded --full``
checks the full figures.
"""

import json
import math

import pytest
import recorded

# one worker runs every test here, so the figures (a module fixture) are computed once
pytestmark = pytest.mark.xdist_group("recorded")

DATA = recorded.load()


@pytest.fixture(scope="module")
def short_rows():
    rows = recorded.run("short")
    return {row.figure: row for row in rows}


def _group(rows, prefix):
    chosen = [r for name, r in rows.items() if name.startswith(prefix)]
    assert chosen, f"no recorded figure under {prefix}"
    return chosen


GROUPS = ([f"walker/{name}/" for name in DATA["short"]["config"]["walker"]["controllers"]]
          + [f"cartpole/{name}/" for name in DATA["short"]["config"]["cartpole"]["controllers"]])


@pytest.mark.parametrize("prefix", GROUPS)
def test_short_runs_match_reference(short_rows, prefix):
    rows = _group(short_rows, prefix)
    bad = [r for r in rows if not r.ok]
    assert not bad, "differ from the reference:\n" + recorded.format_table(bad)


def test_short_runs_cover_the_behaviours(short_rows):
    """The recorded short runs include heel strikes for every controller, a gain that changes
    from strike to strike, falls, and gaits found by Newton; a checker that compared nothing
    would pass the test above."""
    walker = DATA["short"]["figures"]["walker"]
    assert all(w["steps"] >= 7 for n, w in walker.items() if n != "osm-shift")
    assert walker["osm-shift"]["walked"] is False and walker["osm-shift"]["fall_time"] == pytest.approx(2.19)
    for name in ("osm", "smnf", "smnf-tuned"):
        gains = walker[name]["k_phi"]
        assert len(set(gains)) > 3, f"{name}'s gain should change at the strikes"
    assert all(True in w["batch"]["fallen"] and False in w["batch"]["fallen"] for w in walker.values())
    assert all(walker[n]["gait"]["converged"] for n in ("sf", "osm"))
    assert len(short_rows) == len(recorded.flatten(DATA["short"]["figures"])) > 150


def test_full_figures_are_the_published_ones():
    """The recorded full figures are those of the chapter's tables (README, docs/)."""
    walker = DATA["full"]["figures"]["walker"]
    effort = {name: round(walker[name]["integral_tau2"], 2) for name in ("sf", "osm", "smnf", "smnf-tuned")}
    assert effort == {"sf": 9402.61, "osm": 43.94, "smnf": 60.99, "smnf-tuned": 40.73}
    assert [walker[n]["steps"] for n in ("sf", "osm", "smnf", "smnf-tuned")] == [53, 44, 47, 48]
    assert walker["osm-shift"]["walked"] is False
    cartpole = DATA["full"]["figures"]["cartpole"]
    assert round(cartpole["handtuned"]["simulate theta0=0.523599"]["f1"], 3) == 97.975
    assert round(cartpole["evolved"]["simulate theta0=3.14159"]["f1"], 3) == 86.353
    assert DATA["full"]["config"]["walker"]["t_end"] == 100.0 and DATA["full"]["config"]["walker"]["dt"] == 0.01


def test_check_flags_differences():
    recorded_figures = {"a": {"x": 1.0, "n": 3, "up": True, "t": None}, "b": [2.0, 0.0]}
    same = recorded.check(recorded_figures, json.loads(json.dumps(recorded_figures)), rtol=1e-9)
    assert all(r.ok for r in same) and len(same) == 6
    now = {"a": {"x": 1.0 + 2e-9, "n": 4, "up": True, "t": 2.5}, "b": [2.0 * (1 + 5e-10), 1e-300]}
    rows = {r.figure: r for r in recorded.check(recorded_figures, now, rtol=1e-9)}
    assert not rows["a/x"].ok and rows["a/x"].relative_difference == pytest.approx(2e-9)
    assert not rows["a/n"].ok and rows["a/up"].ok and not rows["a/t"].ok
    assert rows["b[0]"].ok and not rows["b[1]"].ok and math.isinf(rows["b[1]"].relative_difference)
    missing = recorded.check(recorded_figures, {"a": {"x": 1.0}}, rtol=1e-9)
    assert sum(not r.ok for r in missing) == 5


def test_cli_table_and_json(tmp_path, monkeypatch, capsys):
    rows = [recorded.Row("walker/sf/integral_tau2", 9402.611747495657, 9402.611747495657, 0.0, True),
            recorded.Row("walker/sf/steps", 53, 54, None, False),
            recorded.Row("cartpole/x", 0.0, 1.0, math.inf, False)]
    monkeypatch.setattr(recorded, "run", lambda kind, path: rows)
    path = tmp_path / "out" / "table.json"
    assert recorded.main(["--full", "--json", str(path)])["ok"] is False
    text = capsys.readouterr().out
    assert "9402.611747495657" in text and "DIFFERS" in text and "1 of 3 figures agree" in text
    report = json.loads(path.read_text())
    assert report["set"] == "full" and report["rtol"] == 1e-6 and report["ok"] is False
    assert [r["ok"] for r in report["rows"]] == [True, False, False]
    assert report["rows"][2]["relative_difference"] is None
    assert list(path.parent.iterdir()) == [path]  # no temporary file left beside it
    assert path.stat().st_mode & 0o777 == 0o644
    with pytest.raises(SystemExit) as help_exit:
        recorded.main(["--help"])
    assert help_exit.value.code == 0


def test_a_cpu_of_another_vector_width_is_checked_against_its_own_rerun_of_the_reference():
    full = DATA["full"]
    avx2 = recorded.expected(full, "AVX2")
    other = recorded.expected(full, "AVX512")
    assert other == full["figures"]  # no rerun kept for it: the recorded figures as they are
    moved = {k for k, v in recorded.flatten(full["figures"]).items() if recorded.flatten(avx2)[k] != v}
    assert moved == {"cartpole/handtuned/simulate theta0=0.523599/f1",
                     "cartpole/handtuned/simulate theta0=0.523599/settle_time"}
    assert avx2["cartpole"]["handtuned"]["simulate theta0=0.523599"]["f1"] == pytest.approx(98.2183, abs=1e-4)
    assert recorded.merged({"a": {"b": 1, "c": 2}}, {"a": {"c": 3}}) == {"a": {"b": 1, "c": 3}}



def test_the_train_command_runs_this_check_and_says_when_it_is_missing(tmp_path, monkeypatch, capsys):
    """``python -m train.recorded`` runs ``tests/recorded.py``: its own figures, its exit code; a
    package installed without the tests ends in one ``error:`` line with exit code 2."""
    import subprocess
    import sys

    from train import recorded as command

    figures = tmp_path / "figures.json"
    data = json.loads(recorded.RECORDED.read_text())
    data["short"]["config"]["walker"].update(controllers=[], gait=None)  # nothing to run
    data["short"]["config"]["cartpole"]["controllers"] = []
    data["short"]["figures"] = {"walker": {}, "cartpole": {"x": 1.0}}
    figures.write_text(json.dumps(data))
    out = tmp_path / "table.json"
    done = subprocess.run([sys.executable, "-m", "train.recorded", "--figures", str(figures), "--json", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stderr  # the recorded figure x is missing from the run
    assert json.loads(out.read_text())["rows"][0]["figure"] == "cartpole/x"
    monkeypatch.setattr(command, "CHECK", tmp_path / "absent.py")
    with pytest.raises(SystemExit) as stop:
        command.main()
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "absent.py" in err
