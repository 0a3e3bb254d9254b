"""The README's and the documentation pages' examples run as written, so they cannot rot."""

import re
from pathlib import Path

import pytest
import torch

import train.demo

ROOT = Path(__file__).parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def python_blocks(page: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", page.read_text(), re.S)


OPTIONAL = {"evotorch", "gymnasium", "ray", "stable_baselines3", "tensorboard"}  # the extras' packages


def page_case(page: Path):
    # a page that starts Ray shares the worker of the other Ray tests (one session at a time)
    marks = [pytest.mark.xdist_group("ray")] if "distributed" in python_blocks(page)[0] else []
    return pytest.param(page, marks=marks, id=str(page.relative_to(ROOT)))


@pytest.mark.parametrize("page", [page_case(p) for p in PAGES if python_blocks(p)])
def test_page_examples_run(page, tmp_path, monkeypatch):
    """Each page's blocks run top to bottom in one namespace, as a reader would paste them."""
    monkeypatch.chdir(tmp_path)  # the examples write to out/
    previous = torch.get_default_dtype()
    namespace: dict = {}
    try:
        for block in python_blocks(page):
            exec(compile(block, str(page.relative_to(ROOT)), "exec"), namespace)
    except ModuleNotFoundError as error:
        if error.name not in OPTIONAL:
            raise
        pytest.skip(f"{page.name} needs the optional package {error.name}")
    finally:
        torch.set_default_dtype(previous)


def test_readme_and_tutorial_have_examples():
    assert python_blocks(ROOT / "README.md")
    assert len(python_blocks(ROOT / "docs" / "tutorial.md")) >= 4


def test_every_page_is_in_the_site_navigation():
    """A page left out of mkdocs.yml's nav is unreachable on the built site."""
    nav = (ROOT / "mkdocs.yml").read_text()
    for page in (ROOT / "docs").rglob("*.md"):
        name = page.relative_to(ROOT / "docs").as_posix()
        assert f": {name}" in nav, f"docs/{name} is missing from the nav of mkdocs.yml"


def test_demo_writes_figures_and_matches_amari(tmp_path):
    metrics = train.demo.main(["--out", str(tmp_path)])
    assert (tmp_path / "field_1d.png").stat().st_size > 10_000
    assert (tmp_path / "field_2d.png").stat().st_size > 10_000
    one = metrics["1d"]
    assert abs(one["width"] - one["amari_width"]) <= one["spacing"]
    assert abs(one["centre"] + 3.0) < 0.2  # held where the stimulus was
    assert metrics["2d"]["stationary_change"] < 1e-3


def test_docstring_markup_reads_as_markdown_on_the_site():
    """Sphinx roles become inline code and math blocks arithmatex displays (docs/_hooks)."""
    import importlib.util

    pytest.importorskip("griffe")
    spec = importlib.util.spec_from_file_location("sphinx_markup", ROOT / "docs" / "_hooks" / "sphinx_markup.py")
    markup = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(markup)
    text = ("A :class:`~torchfield.field.NeuralField` and :func:`torchfield.schedule.run`."
            "\n\n.. math::\n    a = b\n\nafter")
    assert markup.as_markdown(text) == ("A `NeuralField` and `torchfield.schedule.run`.\n\n$$\na = b\n$$\n\nafter")
