"""The README's example runs as written, so it cannot rot."""

import re
from pathlib import Path

import torch

import torchfield.demo


def test_readme_examples_run(tmp_path, monkeypatch):
    text = (Path(__file__).parents[1] / "README.md").read_text()
    monkeypatch.chdir(tmp_path)  # the examples write to out/
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) >= 2
    previous = torch.get_default_dtype()
    try:
        for block in blocks:
            exec(compile(block, "README.md", "exec"), {})
    finally:
        torch.set_default_dtype(previous)


def test_demo_writes_figures_and_matches_amari(tmp_path):
    metrics = torchfield.demo.main(["--out", str(tmp_path)])
    assert (tmp_path / "field_1d.png").stat().st_size > 10_000
    assert (tmp_path / "field_2d.png").stat().st_size > 10_000
    one = metrics["1d"]
    assert abs(one["width"] - one["amari_width"]) <= one["spacing"]
    assert abs(one["centre"] + 3.0) < 0.2  # held where the stimulus was
    assert metrics["2d"]["stationary_change"] < 1e-3
