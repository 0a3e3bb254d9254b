"""The wide-map controllers (osm-wide, smnf-wide), the lifted SMNF readout, the multi-objective
tuning, the effort-basin front and the map-node check."""

import json
import math

import pytest
import torch

from train.walker.controllers import NAMES, load_tuned, walker
from train.walker.gainmap import WIDE, GainMap, fill_unwalkable, load_map, neighbourhood_max
from train.walker.kmap import NODES, STEP, walks
from train.walker.objectives import largest_step_change
from train.walker.smnf import SMNF, SMNFSettings

NAN = float("nan")


def test_neighbourhood_max_by_hand():
    m = torch.tensor([[1.0, 5.0, NAN],
                      [2.0, NAN, NAN],
                      [NAN, NAN, NAN]])
    want = torch.tensor([[5.0, 5.0, 5.0],
                         [5.0, 5.0, 5.0],
                         [2.0, 2.0, NAN]])
    torch.testing.assert_close(neighbourhood_max(m, 1), want, equal_nan=True)
    torch.testing.assert_close(neighbourhood_max(m, 0), m, equal_nan=True)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="radius"):
            neighbourhood_max(m, bad)


def test_largest_step_change_by_hand():
    gain = torch.tensor([[1.0, 0.0], [3.5, 0.0], [3.0, 7.0], [-1.0, 6.0]])  # (T, B)
    torch.testing.assert_close(largest_step_change(gain), torch.tensor([4.0, 7.0]))
    assert largest_step_change(gain[:1]).tolist() == [0.0, 0.0]


def test_the_wide_map_extends_the_shipped_one(float64):
    wide, m = load_map(WIDE, nodes=None), load_map()
    assert wide.shape == (25, 25)
    torch.testing.assert_close(wide[:NODES, :NODES], m, equal_nan=True)  # same nodes, same bisection
    assert int(torch.isfinite(wide).sum()) > int(torch.isfinite(m).sum())
    with pytest.raises(ValueError, match="17 x 17"):
        load_map(WIDE)  # the default still insists on the shipped size


def test_osm_wide_reads_beyond_the_shipped_map(float64):
    wide = load_map(WIDE, nodes=None)
    v = torch.tensor([[0.1 + 0.3 * STEP, -(0.5 + 0.6 * STEP)]])  # cell (4, 20), outside the 17 x 17 map
    corners = wide[4:6, 20:22].flatten()
    want = corners[torch.isfinite(corners)].max()
    assert GainMap(wide)(v).item() == pytest.approx(want.item(), abs=1e-12)
    edge = load_map()[4:6, 15:17].flatten()
    assert GainMap(load_map())(v).item() == pytest.approx(edge[torch.isfinite(edge)].max().item(), abs=1e-12)
    assert want > edge[torch.isfinite(edge)].max()  # the edge reads too low there


def test_lift_blends_the_map_and_its_neighbourhood_maxima(float64):
    kmap = load_map()
    u = torch.full((1, NODES * NODES), -3.0)
    u[0, 4 * NODES + 10], u[0, 5 * NODES + 10] = 3.0, 6.0
    c = torch.zeros(1, NODES * NODES)
    W, W1 = fill_unwalkable(kmap), fill_unwalkable(neighbourhood_max(kmap, 1))
    wts = torch.nn.functional.softplus(10 * u) / 10
    plain = (wts * W.flatten()).sum() / wts.sum()
    lifted = (wts * W1.flatten()).sum() / wts.sum()
    for lift in (0.0, 0.3, 1.0):
        k = SMNF(kmap, SMNFSettings(lift=lift)).gain(u, c)
        assert k.item() == pytest.approx(float(plain + lift * (lifted - plain)), rel=1e-12)
    assert lifted > plain
    with pytest.raises(ValueError, match=r"`lift` must lie in \[0, 1\]"):
        SMNF(kmap, SMNFSettings(lift=1.5))


def test_load_tuned_checks_lift(tmp_path):
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"settings": {"lift": 2.0}}))
    with pytest.raises(ValueError, match="settings.lift"):
        load_tuned(path)
    path.write_text(json.dumps({"settings": {"lift": 0.25, "tau": 0.2}}))
    assert load_tuned(path).lift == 0.25


def test_wide_smnf_keeps_the_cell_size_and_codes_far_points(float64):
    small, big = SMNF(load_map()), SMNF(load_map(WIDE, nodes=None))
    assert big.state_size == 625 and big.nodes == 25
    # the same pitch in the square's units: a point inside the map excites the same cell in both
    v = torch.tensor([[0.1, -0.25]])
    peak_small = divmod(int(small.context(v).argmax()), NODES)
    peak_big = divmod(int(big.context(v).argmax()), 25)
    assert peak_small == peak_big
    far = torch.tensor([[0.55, -0.55]])  # beyond the 17 x 17 map: the wide field codes it where it is
    assert divmod(int(big.context(far).argmax()), 25) == (22, 22)  # centres at (i + 1/2) 0.06, 0.55 / 0.4 = 1.375
    assert divmod(int(small.context(far).argmax()), NODES) == (16, 16)


def test_every_controller_has_a_name_and_the_wide_ones_walk_from_v0(float64):
    assert {"osm-wide", "smnf-wide"} <= set(NAMES)
    v0 = torch.tensor([[0.02, -0.39]])
    for name in ("osm-wide", "smnf-wide"):
        rec = walker(name).rollout(v0, t_end=6.0, dt=0.02)
        assert not rec.fallen.any() and int(rec.strikes[0]) >= 4, name
    with pytest.raises(ValueError, match="settings"):
        walker("osm-wide", settings=SMNFSettings())


def test_osm_wide_walks_from_a_fast_start_where_osm_falls(float64):
    from train.walker.__main__ import main

    v = torch.tensor([[0.2, -0.55]])  # beyond the map's region: osm reads the edge there
    fell = walker("osm").rollout(v, t_end=15.0, dt=0.02).fallen
    kept = walker("osm-wide").rollout(v, t_end=15.0, dt=0.02).fallen
    assert bool(fell[0]) and not bool(kept[0])
    argv = ["evaluate", "--theta0", "0.2", "--theta-dot0", "-0.55", "--t-end", "15", "--dt", "0.02", "--controller"]
    assert main(argv + ["osm-wide"])["walked"] and not main(argv + ["osm"])["walked"]  # the CLI reads the wide map


def test_tau_floor_bounds_the_search(tmp_path, float64):
    from train.walker.objectives import SEARCHED, problem, start_settings, tune_front_point

    base = start_settings(0.3)
    assert base.tau == 0.3 and base.lift >= 0.5
    prob = problem(load_map(WIDE, nodes=None), torch.tensor([[0.1, -0.2]]), base=base, w_basin=1.0, w_smooth=1.0,
                   free_change=2.5, tau_min=0.3, t_end=1.0, dt_v0=0.05, t_proxy=1.0, dt=0.05)
    x = torch.zeros(1, len(SEARCHED))
    x[0, 0] = math.log(0.01)  # ask for tau = 0.01, lift = 1, and beyond
    x[0, -1] = 1.0
    clipped = prob.space.clip(x)
    assert math.exp(float(clipped[0, 0])) == pytest.approx(0.3) and float(clipped[0, -1]) == 0.0
    kw = dict(w_basin=10.0, tau_min=0.3, population=2, proxy_grid=2, t_end=0.4, t_proxy=0.2, dt=0.05, dt_v0=0.05,
              progress=False, sigma=1.0)
    whole = tune_front_point(generations=2, out=tmp_path / "a", **kw)
    tune_front_point(generations=1, out=tmp_path / "b", **kw)
    resumed = tune_front_point(generations=2, out=tmp_path / "b", resume=True, **kw)
    assert resumed["settings"] == whole["settings"]
    assert whole["settings"]["tau"] >= 0.3 - 1e-12 and whole["settings"]["lift"] <= 1.0
    assert whole["cost"] <= whole["start_cost"]
    saved = load_tuned(tmp_path / "a" / "smnf_wide.json")  # the file loads as the controller's settings
    assert saved.tau == pytest.approx(whole["settings"]["tau"])
    for name, bad in (("w_basin", -1.0), ("tau_min", 0.0), ("proxy_grid", 1)):
        with pytest.raises(ValueError, match=name):
            tune_front_point(**{**kw, name: bad}, out=tmp_path / "c")


def test_dominance_by_hand():
    from train.walker.pareto import dominated

    points = [(10.0, 0.5), (20.0, 0.5), (5.0, 0.2), (30.0, 0.6), (10.0, 0.5)]
    assert dominated(points) == [False, True, False, False, False]


def test_pareto_command_writes_its_files(tmp_path, capsys):
    from train.walker.__main__ import main

    out = tmp_path / "front"
    report = main(["pareto", "--controller", "sf", "osm", "--grid", "2", "--t-end", "2", "--out", str(out)])
    data = json.loads((out / "pareto.json").read_text())
    assert (out / "pareto.png").stat().st_size > 1000
    assert [p["label"] for p in data["points"]] == ["sf", "osm"] == [p["label"] for p in report["points"]]
    sf, osm = data["points"]
    assert sf["effort"] > 10 * osm["effort"] and sf["largest_jump_per_dt"] == 0.0
    basin = json.loads((out / "basin_osm.json").read_text())
    assert basin["grid"] == 2 and osm["basin"] == basin["fraction"]
    again = main(["pareto", "--controller", "osm", "--grid", "2", "--t-end", "2", "--out", str(out)])
    assert again["points"][0]["basin"] == osm["basin"]  # read back, not walked again
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:
        main(["pareto", "--runs", str(tmp_path / "nothing"), "--controller", "--out", str(out)])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "smnf_wide.json" in err[0], err


def test_node_check_on_a_coarse_grid(tmp_path, float64):
    from train.walker.nodes import map_nodes, node_check

    result = node_check(["osm", "osm-wide"], every=8, t_walk=4.0, dt=0.05)
    points, index = map_nodes(8)
    assert result["nodes"] == 9 and index.tolist()[4] == [8, 8]
    kmap = load_map()
    values = kmap[index[:, 0], index[:, 1]]
    # the same test walked independently: any of the three constant gains
    saved = torch.zeros(9, dtype=torch.bool)
    for gains in (values.nan_to_num(nan=400.0), torch.full((9,), 100.0), torch.full((9,), 400.0)):
        saved |= walks(points, gains, t_walk=4.0, dt=0.05)
    assert result["constant_walks"] == int(saved.sum()) > 0
    for name in ("osm", "osm-wide"):
        c = result["controllers"][name]
        assert c["walks"] + len(c["falls_at"]) == c["of"] == int(saved.sum())
        assert c["meets"] == (not c["falls_at"])
    with pytest.raises(ValueError, match="controllers"):
        node_check(["pid"])
    with pytest.raises(ValueError, match="every"):
        node_check(["osm"], every=0)


def test_grid_of_any_size_at_the_map_spacing():
    from train.walker.kmap import grid

    g = grid(nodes=25)
    assert g.shape == (625, 2) and g[-1].tolist() == pytest.approx([0.6, -0.6])
    assert torch.equal(grid()[:17], g[:17])  # theta0 = 0: the same first nodes
    with pytest.raises(ValueError, match="nodes"):
        grid(nodes=1)
