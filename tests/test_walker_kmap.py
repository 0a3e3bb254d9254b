"""The optimal-gain map: bisection, HAEA's agreement with it, monotonicity, and the kmap command."""

import math

import torch

from train.walker.kmap import bisect_gains, grid, monotonicity, walks


def test_grid_is_the_thesis_17_by_17():
    v = grid()
    assert v.shape == (289, 2)
    assert v[:, 0].min() == 0 and abs(v[:, 0].max() - 0.4) < 1e-12
    assert v[:, 1].max() == 0 and abs(v[:, 1].min() + 0.4) < 1e-12


def test_bisection_finds_the_smallest_walking_gain(float64):
    v = torch.tensor([[0.1, -0.3], [0.3, -0.4], [0.3, -0.05]])  # walkable, walkable, falls backward
    gains, ok = bisect_gains(v, t_walk=8.0, dt=0.02, iterations=8, k_max=100.0)
    assert ok.tolist() == [True, True, False] and math.isnan(gains[2])
    live = ok.nonzero().flatten()
    assert walks(v[live], gains[live], t_walk=8.0, dt=0.02).all()
    below = gains[live] - 100.0 / 2**8 * 1.01  # just under the bracket: falls
    assert not walks(v[live], below.clamp(min=0.0), t_walk=8.0, dt=0.02).any()


def test_monotonicity_report():
    rising = torch.arange(9.0).reshape(3, 3)
    assert monotonicity(rising)["monotone"]
    bumpy = rising.clone()
    bumpy[2, 0] = -1.0
    report = monotonicity(bumpy)
    assert report["violations_theta0"] == 1 and not report["monotone"]
    bumpy[0, 0] = float("nan")  # nodes without a walking gain are ignored
    assert monotonicity(bumpy)["violations_theta0"] == 1


def test_kmap_command_writes_the_map_and_figure(tmp_path):
    import json

    from train.walker.__main__ import main

    report = main(["kmap", "--t-walk", "2", "--iterations", "2", "--out", str(tmp_path)])
    data = json.loads((tmp_path / "kmap.json").read_text())
    assert len(data["kmap"]) == 17 and all(len(row) == 17 for row in data["kmap"])
    assert data["walkable_nodes"] == report["walkable_nodes"] > 0
    assert (tmp_path / "fig4-1_kmap.png").stat().st_size > 5000
    assert torch.get_default_dtype() == torch.float32  # the command restores the global default


def test_haea_agrees_with_bisection(float64):
    from train.walker.kmap import disagreement, haea_gains

    # both searches for the smallest gain with which each node walks 5 s
    v = torch.tensor([[0.1, -0.3], [0.3, -0.4], [0.3, -0.05], [0.0, -0.4]])
    haea, ok = haea_gains(v, population=8, generations=20, t_walk=5.0)
    bisect, ok_b = bisect_gains(v, t_walk=5.0, iterations=12)
    assert ok.tolist() == ok_b.tolist() == [True, True, False, True]
    assert not disagreement(haea, bisect, rel=0.05).any()  # within 5% everywhere
    assert (haea[ok] >= bisect[ok] * 0.95).all()  # and HAEA found no walking gain below bisection's
