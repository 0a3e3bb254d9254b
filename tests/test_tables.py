"""The chapter pages' result tables are the commands' JSON, and that JSON is what the commands compute."""

import json
import shutil
from pathlib import Path

import pytest
import recorded

from train import tables
from train.cartpole import experiments as cartpole_experiments

DOCS = tables.DOCS


def test_every_page_shows_what_its_json_gives():
    assert tables.stale() == [], "run `python -m train.tables` after rerunning a command"


def test_every_table_is_marked_once_on_its_page():
    for table in tables.TABLES:
        text = (DOCS / table.page).read_text()
        assert text.count(f"<!-- table: {table.name} -->") == 1, table.name


@pytest.fixture
def docs_copy(tmp_path: Path) -> Path:
    for page in {t.page for t in tables.TABLES}:
        shutil.copy(DOCS / page, tmp_path / page)
    shutil.copytree(DOCS / "cartpole", tmp_path / "cartpole")
    shutil.copytree(DOCS / "walker", tmp_path / "walker")
    return tmp_path


def test_a_moved_figure_makes_its_page_stale_and_the_command_rewrites_it(docs_copy: Path):
    path = docs_copy / "cartpole" / "compare.json"
    runs = json.loads(path.read_text())
    runs["handtuned"][0]["f1"] = 12.3456
    runs["handtuned"][0]["settle_time"] = None
    path.write_text(json.dumps(runs))
    assert tables.stale(docs_copy) == ["cartpole.md"]
    assert tables.main(["--check", "--docs", str(docs_copy)])["ok"] is False
    assert tables.main(["--docs", str(docs_copy)])["rewritten"] == ["cartpole.md"]
    assert "| handtuned | pi/6 | 12.35 | never |" in (docs_copy / "cartpole.md").read_text()
    assert tables.stale(docs_copy) == []


def test_walker_rows_follow_their_basin_and_stability_files(docs_copy: Path):
    (docs_copy / "walker" / "stability" / "osm.json").unlink()
    basin = json.loads((docs_copy / "walker" / "basin_sf.json").read_text())
    basin["fraction"] = 0.6175
    (docs_copy / "walker" / "basin_sf.json").write_text(json.dumps(basin))
    text = tables.walker_compare(docs_copy)
    sf = next(line for line in text.splitlines() if line.startswith("| `sf` "))
    osm = next(line for line in text.splitlines() if line.startswith("| `osm` "))
    assert sf.endswith("| 61.75% (53.8%) |") and "| not measured |" in osm


def test_a_mark_without_a_table_and_a_page_without_its_mark_are_refused():
    with pytest.raises(ValueError, match="'no-such-table'"):
        tables.fill("<!-- table: no-such-table -->\n| a |\n<!-- end table -->\n", DOCS, "cartpole.md")
    with pytest.raises(ValueError, match="no mark for its table"):
        tables.fill("no tables here\n", DOCS, "walker.md")


def test_the_cartpole_table_is_what_compare_computes():
    """``compare``'s float32 runs of the evolved field give the page's JSON (1e-6) on this CPU."""
    shown = json.loads((DOCS / "cartpole" / "compare.json").read_text())["evolved"]
    for run in shown:
        now = cartpole_experiments.simulate("evolved", run["theta0"], 10.0)["metrics"]
        for key in ("f1", "settle_time", "final_abs_theta", "max_abs_x", "integral_force2"):
            expected = run[key] if run[key] is None else pytest.approx(run[key], rel=1e-6)
            assert now[key] == expected, (run["theta0"], key)


def test_the_cartpole_json_agrees_with_the_recorded_figures_of_its_cpu():
    """The page's JSON was written on an AVX2 CPU; the hand-tuned run from pi/6 is the one whose
    argmax readout flips with the vector width (``tests/recorded.py``'s ``by_cpu``)."""
    shown = json.loads((DOCS / "cartpole" / "compare.json").read_text())
    full = recorded.expected(recorded.load()["full"], "AVX2")["cartpole"]
    for name, runs in full.items():
        for label, figures in runs.items():
            run = next(r for r in shown[name] if label == f"simulate theta0={r['theta0']:.6g}")
            for key, value in figures.items():
                assert run[key] == (value if value is None else pytest.approx(value, rel=1e-6)), (name, label, key)


def test_the_walker_table_agrees_with_the_recorded_full_figures():
    """``python -m tests.recorded --full`` checks the commands against these figures; the page's JSON must agree."""
    shown = json.loads((DOCS / "walker" / "compare.json").read_text())
    full = recorded.load()["full"]
    assert full["config"]["walker"]["t_end"] == shown["t_end"] and full["config"]["walker"]["dt"] == shown["dt"]
    for name, figures in full["figures"]["walker"].items():
        for key in ("walked", "steps", "fall_time", "integral_tau2"):
            expected = figures[key] if figures[key] is None else pytest.approx(figures[key], rel=1e-6)
            assert shown[name][key] == expected, (name, key)
