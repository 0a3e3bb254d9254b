"""The chapter-4 controllers (SF, OSM, SMNF), gain schedules in the walker, and ``python -m train.walker``."""

import json
import math

import pytest
import torch

from plants import GainSchedule, SimplestWalker, SwingLegPD, full_fixed_point
from plants.stability import return_map_jacobian
from train.walker.controllers import hip, walker
from train.walker.experiments import V0, evaluate, exact_firing, step_gains
from train.walker.gainmap import GainMap, fill_unwalkable, load_map
from train.walker.kmap import GAMMA, NODES, STEP, bisect_gains, walks
from train.walker.smnf import SMNF, SMNFSettings


def test_sf_walks_20_s_from_v0(float64):
    summary, record = evaluate("sf", V0, t_end=20.0, dt=0.02)
    assert summary["walked"] and summary["steps"] >= 8
    assert summary["k_phi"] == [100.0] * (summary["steps"] + 1)
    assert (record.gain == 100.0).all()
    assert summary["integral_tau2"] > 0


def test_shipped_map_and_the_safe_reading_at_and_between_nodes(float64):
    m = load_map()
    assert m.shape == (NODES, NODES) and 140 < int(torch.isfinite(m).sum()) < 170
    osm = GainMap(m)
    for i, j in [(0, 15), (3, 10), (8, 12), (6, 6), (0, 0)]:
        corners = m[i:i + 2, j:j + 2].flatten()
        want = corners[torch.isfinite(corners)].max()
        at_node = torch.tensor([[i * STEP, -j * STEP]])
        inside = torch.tensor([[(i + 0.3) * STEP, -(j + 0.7) * STEP]])
        assert osm(at_node).item() == pytest.approx(want.item(), abs=1e-12)  # a node opens its cell
        assert osm(inside).item() == pytest.approx(want.item(), abs=1e-12)  # constant over the cell
    # the last node belongs to the last cell, and points beyond the map read its edge
    edge = torch.tensor([[0.4, -0.4], [0.9, -0.9]])
    last = m[-2:, -2:].flatten()
    assert torch.allclose(osm(edge), last[torch.isfinite(last)].max().expand(2))
    # never below plain interpolation in cells whose four nodes walk
    v = torch.rand(2000, 2, generator=torch.Generator().manual_seed(0)) * torch.tensor([0.4, -0.4])
    i, j = (v[:, 0] / STEP).floor().long(), (-v[:, 1] / STEP).floor().long()
    whole = torch.isfinite(m[i, j] + m[i + 1, j] + m[i, j + 1] + m[i + 1, j + 1])
    assert whole.sum() > 500
    assert (osm(v[whole]) >= GainMap(m, reading="bilinear")(v[whole]) - 1e-12).all()


def test_bilinear_and_thesis_shift_readings(float64):
    m = load_map()
    filled = fill_unwalkable(m)
    assert torch.isfinite(filled).all() and torch.equal(filled[torch.isfinite(m)], m[torch.isfinite(m)])
    nodes = torch.tensor([[2 * STEP, -9 * STEP], [5 * STEP, -16 * STEP]])
    assert torch.allclose(GainMap(m, reading="bilinear")(nodes), torch.stack([filled[2, 9], filled[5, 16]]))
    # half a cell up in theta0 and down in theta_dot0: the mean of the cell's four nodes
    shift = GainMap(m, reading="shift")(nodes[:1])
    assert shift.item() == pytest.approx(filled[2:4, 9:11].mean().item(), abs=1e-12)
    with pytest.raises(ValueError, match="reading"):
        GainMap(m, reading="nearest")


def test_smnf_output_is_the_weighted_average_of_the_map(float64):
    smnf = SMNF()
    u = torch.full((1, NODES, NODES), -3.0)
    u[0, 4, 10], u[0, 5, 10], u[0, 4, 11] = 3.0, 6.0, 4.5  # a hand-made activation, well off threshold
    k = smnf.gain(u.flatten(1), smnf.context(torch.tensor([[0.1, -0.25]])))
    W = fill_unwalkable(load_map())
    want = (3.0 * W[4, 10] + 6.0 * W[5, 10] + 4.5 * W[4, 11]) / 13.5
    assert k.item() == pytest.approx(want.item(), rel=1e-12)


def test_smnf_lifted_gain_is_the_blend_of_the_two_readouts(float64):
    smnf = SMNF(settings=SMNFSettings(lift=0.375))
    u = torch.randn(5, NODES * NODES, generator=torch.Generator().manual_seed(3)) - 0.5
    w = smnf.weights(u).reshape(-1, NODES, NODES)
    want = smnf.readout(w) + 0.375 * (smnf.lifted(w) - smnf.readout(w))
    got = smnf.gain(u, smnf.context(torch.zeros(5, 2)))
    assert not torch.equal(smnf.readout(w), smnf.lifted(w))  # the two maps differ here
    assert torch.allclose(got, want, rtol=1e-14, atol=0.0)


def test_smnf_input_codes_the_rescaled_point(float64):
    smnf = SMNF()
    v = torch.tensor([[0.0, 0.0], [0.4, -0.4], [9.3 / NODES * 0.4, -4.6 / NODES * 0.4]])
    x = smnf.rescale(v)
    assert torch.allclose(x[:2], torch.tensor([[0.0, 0.0], [1.0, 1.0]]))
    drive = smnf.context(v[2:]).reshape(NODES, NODES)
    peak = divmod(int(drive.argmax()), NODES)
    assert peak == (9, 4)  # the cell centred nearest (9.3 / 17, 4.6 / 17): centres at (i + 1/2) / 17
    assert smnf.settings == SMNFSettings()


def test_field_state_in_the_walker_follows_the_field_alone(float64):
    """Between heel strikes the SMNF's state obeys its own Amari ODE under the held input."""
    smnf = SMNF()
    w = SimplestWalker(gamma=GAMMA, hip=SwingLegPD(smnf))
    v0 = torch.tensor([list(V0)])
    rec = w.rollout(v0, t_end=0.4, dt=0.01, record_hip=True)
    assert rec.strikes.item() == 0
    c = smnf.context(v0)
    u = rec.hip_states[0].reshape(1, NODES, NODES)
    for _ in range(40):
        u = smnf.field.step(u, c.reshape(1, NODES, NODES), dt=0.01)
    torch.testing.assert_close(rec.hip_states[-1], u.flatten(1), rtol=0, atol=1e-12)
    # and the gain on the grid is the readout of that state
    torch.testing.assert_close(rec.gain[-1], smnf.gain(u.flatten(1), c), rtol=0, atol=1e-12)


def test_smnf_gain_is_continuous_and_the_walker_walks(float64):
    summary, record = evaluate("smnf", V0, t_end=20.0, dt=0.02)
    assert summary["walked"]
    # no jump within a step larger than the map's largest neighbouring-node difference
    m = load_map()
    neighbour = torch.cat([(m[1:] - m[:-1]).flatten(), (m[:, 1:] - m[:, :-1]).flatten()]).abs()
    assert summary["largest_jump_per_dt"] < float(neighbour[torch.isfinite(neighbour)].max())


class _Lag(GainSchedule):
    """k relaxes towards 10 + 50 theta+ with rate 2: a one-state schedule for the gradient checks."""

    state_size = 1

    def context(self, v):
        return (10.0 + 50.0 * v[:, 0])[:, None]

    def initial_state(self, v, c):
        return c.clone()

    def rate(self, z, c):
        return 2.0 * (c - z)

    def gain(self, z, c):
        return z[:, 0]


def test_return_map_jacobian_matches_finite_differences(float64):
    w = SimplestWalker(gamma=GAMMA, hip=SwingLegPD(_Lag()))
    v, z = torch.tensor([0.15, -0.2]), torch.tensor([12.0])
    x_next, period, fallen, jac = return_map_jacobian(w, v, z, dt=0.01)
    assert not fallen and jac.shape == (3, 3) and period > 0
    x = torch.cat([v, z])
    eps = 1e-6
    for j in range(3):
        e = torch.zeros(3)
        e[j] = eps
        up = w.return_map((x + e)[None, :2], (x + e)[None, 2:], dt=0.01)
        down = w.return_map((x - e)[None, :2], (x - e)[None, 2:], dt=0.01)
        fd = (torch.cat([up[0], up[1]], 1) - torch.cat([down[0], down[1]], 1))[0] / (2 * eps)
        torch.testing.assert_close(jac[:, j], fd, rtol=1e-5, atol=1e-7)
    fp = full_fixed_point(w, x_next[:2], x_next[2:], dt=0.01)
    assert fp.converged and fp.residual < 1e-9
    assert fp.multipliers.abs().max() < 1  # the lagged gain still walks stably


def test_exact_firing_restores_the_surrogate():
    h = hip("smnf")
    unit = h.law.field.activation
    with exact_firing(h):
        assert unit.beta == 1e12
    assert unit.beta == 10.0


def test_three_by_three_kmap_gives_gains_that_walk(float64):
    v = torch.cartesian_prod(torch.tensor([0.0, 0.2, 0.4]), torch.tensor([0.0, -0.2, -0.4]))
    gains, ok = bisect_gains(v, t_walk=10.0, dt=0.02, iterations=8, k_max=100.0)
    assert ok[2] and not ok[6]  # (0, -0.4) walks with some gain; (0.4, 0) falls backward whatever the gain
    assert walks(v[ok], gains[ok], t_walk=10.0, dt=0.02).all()
    assert torch.isnan(gains[~ok]).all()


def test_evaluate_writes_valid_json(tmp_path):
    from train.walker.__main__ import main

    out = tmp_path / "run.json"
    main(["evaluate", "--controller", "osm", "--t-end", "6", "--dt", "0.02", "--json", str(out)])
    data = json.loads(out.read_text())
    assert {"walked", "steps", "integral_tau2", "final_poincare", "k_phi"} <= set(data)
    assert data["walked"] is True and len(data["k_phi"]) == data["steps"] + 1
    assert len(data["final_poincare"]) == 2 and all(math.isfinite(x) for x in data["final_poincare"])
    assert torch.get_default_dtype() == torch.float32


def test_step_gains_of_osm_are_the_map_at_each_post_impact_point(float64):
    summary, record = evaluate("osm", V0, t_end=12.0, dt=0.02)
    n = summary["steps"]
    reader = GainMap(load_map())
    want = reader(torch.cat([torch.tensor([list(V0)]), record.poincare[0, :n]]))
    assert step_gains(record) == pytest.approx(want.tolist(), abs=1e-12)


def test_unknown_controller_is_refused():
    with pytest.raises(ValueError, match="choose one of"):
        walker("pid")


def test_tuning_resumes_exactly_and_never_returns_worse_than_hand_set(tmp_path, float64):
    from train.walker.tuning import decode, encode, tune

    base = SMNFSettings()
    for name, value in decode(encode(base)).to_dict().items():
        expected = getattr(base, name)
        assert value == (expected if expected is None else pytest.approx(expected, rel=1e-12)), name
    kw = dict(population=2, t_end=1.5, t_check=0.5, dt=0.05, every=8, progress=False)
    m = load_map()
    whole = tune(m, generations=2, out=tmp_path / "a", **kw)
    tune(m, generations=1, out=tmp_path / "b", **kw)
    resumed = tune(m, generations=2, out=tmp_path / "b", resume=True, **kw)
    assert resumed["settings"] == whole["settings"] and resumed["tuned"] == whole["tuned"]
    assert whole["tuned"]["cost"] <= whole["hand_set"]["cost"]
    log = [json.loads(line) for line in (tmp_path / "b" / "log.jsonl").read_text().splitlines()]
    assert [e["generation"] for e in log] == [1, 2]
    saved = json.loads((tmp_path / "a" / "smnf_tuned.json").read_text())
    assert set(saved["settings"]) == set(base.to_dict())


def test_the_tuning_cost_checks_only_the_required_points_and_equals_checking_all(float64):
    """A fall from a point the hand-set SMNF does not walk from costs nothing, so the problem
    walks from the required points only; the cost is the one of walking from all of them."""
    from train.problems.problem import ProblemSum, RolloutProblem
    from train.walker.tuning import LOST_PENALTY, V0, check_points, encode, problem, walks_from
    from train.walker.walk import Walk

    m, base = load_map(), SMNFSettings()
    points = check_points(8)
    required, _ = walks_from(base, m, points, t_end=4.0, dt=0.1)
    assert 0 < int(required.sum()) < points.shape[0]
    prob = problem(m, required, points, t_end=3.0, t_check=4.0, dt=0.1)
    assert prob.parts[1].starts.shape[0] == int(required.sum())
    space, w = prob.space, prob.parts[0].rollout.plant

    def effort(record, dt):
        return torch.where(record.fallen, torch.full_like(record.effort, -math.inf), -record.effort)

    def lost(record, dt):
        return -LOST_PENALTY * (required & record.fallen).to(record.effort.dtype)

    every_point = ProblemSum(RolloutProblem(Walk(w, t_end=3.0, dt=0.1), torch.tensor([V0]), effort, space=space),
                             RolloutProblem(Walk(w, t_end=4.0, dt=0.1), points, lost, space=space, reduce="sum"))
    x = encode(base)
    population = torch.stack([x, x + 0.3, x + torch.linspace(-0.5, 0.5, x.numel())])
    ours, theirs = prob.evaluate(population).fitness, every_point.evaluate(population).fitness
    assert torch.isneginf(theirs).any() and torch.isfinite(theirs).any()  # some fall from v0, some walk
    assert torch.equal(torch.isneginf(ours), torch.isneginf(theirs))
    assert torch.allclose(ours, theirs, rtol=1e-12, atol=0.0)


def test_convergence_is_measured_against_the_fixed_point(float64):
    from train.walker.experiments import summarise

    summary, record = evaluate("osm", V0, t_end=30.0, dt=0.02)
    assert summary["steps_to_converge"] is None  # no fixed point given: no claim
    n = summary["steps"]
    path = torch.cat([torch.tensor([list(V0)]), record.poincare[0, :n]])
    v_star = path[-1] + torch.tensor([5e-4, 0.0])
    near = (path - v_star).norm(dim=1) < 1e-3
    first = max(i for i in range(n + 1) if not near[i]) + 1  # from here on every point is near
    s = summarise(record, torch.tensor([list(V0)]), v_star=v_star)
    assert s["steps_to_converge"] == first
    assert s["time_to_converge"] == pytest.approx(float(record.strike_times[0, first - 1]))
    far = summarise(record, torch.tensor([list(V0)]), v_star=path[-1] + 0.01)
    assert far["steps_to_converge"] is None and far["final_distance_to_fixed_point"] > 1e-3


def test_a_zero_gain_keeps_gradients_finite(float64):
    k = torch.tensor([0.0, 4.0], requires_grad=True)
    w = SimplestWalker(gamma=GAMMA, hip=SwingLegPD(k))
    v_next, _, fallen = w.stride(torch.tensor([[0.15, -0.16], [0.15, -0.16]]), dt=0.02)
    (grad,) = torch.autograd.grad(v_next.sum(), k)
    assert not fallen.any() and torch.isfinite(grad).all() and grad[1] != 0


def test_fixed_point_from_a_start_that_falls_reports_it(float64):
    from plants import fixed_point

    fp = fixed_point(SimplestWalker(gamma=GAMMA), torch.tensor([[0.4, 0.0]]), dt=0.02)  # falls backward
    assert not fp.converged.any() and torch.isnan(fp.residual).all()


def test_basin_walks_the_smnf_with_the_settings_it_is_given(tmp_path, capsys):
    from train.walker.__main__ import main as walker_main

    slow = tmp_path / "slow.json"  # no input, and a resting level far below threshold
    slow.write_text(json.dumps({"settings": {"rest": -5.0, "in_exc": 0.0}}))
    argv = ["basin", "--controller", "smnf-tuned", "--grid", "3", "--t-end", "3", "--out"]
    shipped = walker_main(argv + [str(tmp_path / "a")])
    given = walker_main(argv + [str(tmp_path / "b"), "--settings", str(slow)])
    assert given["settings"] == str(slow) and "settings" not in shipped
    assert given["walked"] != shipped["walked"]  # the given settings are the ones that walked
    saved = json.loads((tmp_path / "b" / "basin_smnf-tuned.json").read_text())
    assert saved["settings"] == str(slow) and saved["walked"] == given["walked"]
    capsys.readouterr()
    for controller, settings, says in (("sf", slow, "has none"), ("smnf-tuned", tmp_path / "none.json", "none.json")):
        with pytest.raises(SystemExit) as stop:
            walker_main(["basin", "--controller", controller, "--settings", str(settings), "--out", str(tmp_path / "c")])
        assert stop.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:") and says in err[0], err
