"""The chapter-3 controllers, run metrics, and the commands of ``python -m train.cartpole``."""

import json
import math

import pytest
import torch

from train.cartpole import CONTROLLERS, handtuned, run_metrics, settle_time, upright
from train.cartpole.__main__ import main


def test_settle_time_definition():
    dt = 0.1
    theta = torch.tensor([0.5, 0.2, 0.04, 0.06, 0.03, 0.01, 0.0])
    assert settle_time(upright(theta), dt) == pytest.approx(0.4)  # inside from sample 4 (t = 0.4 s) to the end
    assert settle_time(upright(torch.tensor([0.5, 0.01, 0.2])), dt) is None
    assert settle_time(upright(torch.zeros(5)), dt) == 0.0
    assert settle_time(upright(torch.tensor([2 * math.pi + 0.01, 2 * math.pi])), dt) == 0.0  # wrapped
    assert upright(torch.tensor([0.09, -0.09]), 0.1).all() and not upright(torch.tensor([0.06])).any()
    x = torch.tensor([0.0, 1.0, 1.95, 2.05, 2.0])  # the goal task's arrival: near x = 2 with the pole up
    assert settle_time(((x - 2.0).abs() < 0.1) & upright(torch.zeros(5), 0.1), 0.5) == pytest.approx(1.0)


def test_run_metrics_values():
    states = torch.zeros(5, 4)
    states[:, 0] = torch.tensor([0.0, -1.0, 2.0, -3.0, 1.0])
    forces = torch.tensor([1.0, -2.0, 3.0, 0.0])
    m = run_metrics(states, forces, 0.5)
    assert m["max_abs_x"] == 3.0 and m["final_abs_theta"] == 0.0 and m["settle_time"] == 0.0
    assert m["integral_force2"] == pytest.approx((1 + 4 + 9) * 0.5)
    expected_f1 = 100 - 100 / ((math.pi**4 + 2) * 2.0) * (1 + 2 + 3 + 1) / 10 * 0.5
    assert m["f1"] == pytest.approx(expected_f1, rel=1e-6)


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
@pytest.mark.parametrize("batch", [1, 5])
def test_controller_output_shape_and_force_limit(name, batch):
    ctl = CONTROLLERS[name](force_limit=7.0)
    g = torch.Generator().manual_seed(batch)
    obs = torch.randn(batch, 4, generator=g) * 2
    state = ctl.initial_state(batch)
    for _ in range(5):
        step = ctl.act(state, obs)
        state = step.state
    assert step.action.shape == (batch,)
    assert step.action.abs().max() <= 7.0


def test_handtuned_stabilises_from_pi_over_6():
    """The thesis's claim (section 3.7): from pi/6 the hand-tuned field settles within about a second or two."""
    metrics = main(["evaluate", "--controller", "handtuned", "--theta0", str(math.pi / 6), "--t-end", "6"])
    assert metrics["settle_time"] is not None and metrics["settle_time"] < 2.5
    assert metrics["final_abs_theta"] < 0.05


def test_evaluate_writes_json(tmp_path):
    out = tmp_path / "run.json"
    main(["evaluate", "--controller", "direct", "--theta0", "0.3", "--t-end", "1", "--json", str(out)])
    data = json.loads(out.read_text())
    assert {"f1", "settle_time", "final_abs_theta", "max_abs_x", "integral_force2"} <= set(data)
    assert 0 <= data["f1"] <= 100
    with pytest.raises(SystemExit):
        main(["evaluate", "--controller", "nope"])
    assert handtuned().representation.rest.item() == pytest.approx(-0.7)


def test_evolve_two_generations_is_reproducible_and_resumable(tmp_path):
    args = ["evolve", "--generations", "2", "--population", "6", "--t-end", "0.5", "--no-progress"]
    a = main([*args, "--out", str(tmp_path / "a")])
    b = main([*args, "--out", str(tmp_path / "b")])
    assert a["best_f1"] == b["best_f1"]
    sa = torch.load(tmp_path / "a" / "evolved.pt", weights_only=True)
    sb = torch.load(tmp_path / "b" / "evolved.pt", weights_only=True)
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    c = main(["evolve", "--generations", "3", "--population", "6", "--t-end", "0.5", "--no-progress",
              "--out", str(tmp_path / "a"), "--resume"])
    assert c["generations"] == 3 and c["best_f1"] >= a["best_f1"]


def test_compare_writes_a_table_and_figures(tmp_path):
    table = main(["compare", "--out", str(tmp_path), "--t-end", "0.5"])
    data = json.loads((tmp_path / "compare.json").read_text())
    assert data == json.loads(json.dumps(table)) and {"direct", "handtuned"} <= set(data)
    assert [r["theta0"] for r in data["handtuned"]] == pytest.approx([math.pi / 6, math.pi / 3, math.pi])
    for name in ("fig3-5_traces", "fig3-7_input_layer", "fig3-8_processing_layer", "fig3-9_states", "pole_strip",
                 "track"):
        assert (tmp_path / f"{name}.png").stat().st_size > 5000


def test_shipped_evolved_kernels_load_safely_and_beat_handtuned_from_pi():
    from train.cartpole.experiments import PARAMS, evaluate

    state = torch.load(PARAMS / "evolved.pt", weights_only=True)
    assert {"input_connection.kernel.values", "representation.kernel.values"} <= set(state)
    evolved = evaluate("evolved", math.pi, t_end=10.0)
    hand = evaluate("handtuned", math.pi, t_end=10.0)
    assert evolved["f1"] > hand["f1"] + 20  # swings up; the hand-tuned field does not
    assert evolved["settle_time"] is not None and evolved["settle_time"] < 10.0  # and stays within 0.05 rad


def test_robustness_reports_rates_per_variant():
    from train.cartpole.experiments import robustness

    report = robustness(["direct"], t_end=3.0, thetas=4, omegas=2)
    rates = report["success"]["direct"]
    assert report["starts"] == 8
    assert set(rates) == {"nominal", "m-20%", "m+20%", "l-20%", "l+20%", "overall"}
    assert all(0.0 <= r <= 1.0 for r in rates.values())
    assert rates["nominal"] in {k / 8 for k in range(9)}


def test_robustness_and_evaluate_take_the_callers_own_controllers():
    from train.cartpole.controllers import direct
    from train.cartpole.experiments import HeldUp, evaluate, robustness

    settings = dict(t_end=2.0, thetas=4, omegas=2)
    mine = robustness(["mine"], given={"mine": direct()}, **settings)
    library = robustness(["direct"], **settings)
    assert mine["success"]["mine"] == library["success"]["direct"]
    assert evaluate("mine", 0.3, t_end=1.0, given={"mine": direct()})["f1"] == evaluate("direct", 0.3, t_end=1.0)["f1"]
    assert "mine" not in CONTROLLERS
    # the rows of one controller and plant, split in two, score as they do together
    problem = HeldUp([direct()], [__import__("plants").CartPole()], 4.0)
    rows = torch.tensor([[0.0, 0.0, 0.0, t, 0.0, w] for t in (-2.5, -0.05, 0.02, 0.3, 1.5) for w in (-0.2, 0.0)])
    whole = problem.evaluate(rows).fitness
    assert torch.equal(torch.cat([problem.evaluate(rows[:3]).fitness, problem.evaluate(rows[3:]).fitness]), whole)
    assert set(whole.tolist()) <= {0.0, 1.0, 2.0} and whole.max() >= 1


def test_given_controllers_and_held_up_rows_are_checked():
    """``given`` as a list, a value that is no controller and an unknown name raised bare
    TypeError/AttributeError/KeyError; HeldUp picked controller -1 (the last) or 0.7 (the first)
    silently."""
    from plants import CartPole
    from train.cartpole.controllers import direct
    from train.cartpole.experiments import HeldUp, evaluate, load_controller, robustness

    for given in (["mine"], {"mine": "direct"}, {"mine": torch.nn.Linear(4, 1)}):
        with pytest.raises(TypeError, match="`given` must map names to controllers"):
            evaluate("mine", 0.1, t_end=0.5, given=given)
    with pytest.raises(ValueError, match=r"unknown controller 'nope'.*direct.*or a name in `given` \('mine'\)"):
        load_controller("nope", given={"mine": direct()})
    with pytest.raises(ValueError, match="unknown controller 'nope'"):
        evaluate("nope", 0.1, t_end=0.5)
    problem = HeldUp([direct()], [CartPole()], 3.0)
    for key in ([-1.0, 0.0], [0.7, 0.0], [0.0, 1.0], [math.nan, 0.0]):
        with pytest.raises(ValueError, match="`population`'s first two columns must be whole indices"):
            problem.evaluate(torch.tensor([[*key, 0.0, 0.05, 0.0, 0.0]]))
    with pytest.raises(ValueError, match=r"`population` must be \(P, 6\)"):
        problem.evaluate(torch.zeros(1, 5))
    with pytest.raises(TypeError, match="`given` must map names"):
        robustness(["mine"], t_end=0.5, thetas=2, omegas=1, given={"mine": torch.nn.Linear(4, 1)})

def test_bptt_command_trains_with_finite_gradients(tmp_path):
    summary = main(["bptt", "--iterations", "2", "--t-end", "0.5", "--out", str(tmp_path), "--no-progress"])
    log = [json.loads(x) for x in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert summary["iterations"] == 2 and len(log) == 2
    assert all(math.isfinite(h["grad_norm"]) and h["grad_norm"] > 0 for h in log)
    state = torch.load(tmp_path / "bptt.pt", weights_only=True)
    assert state["input_connection.kernel.values"].shape == (21,)


def test_rnn_random_fails_and_the_shipped_rnn_stabilises_pi_over_6():
    from train.cartpole.experiments import evaluate
    from train.cartpole.rnn import FuzzyRNN, fuzzy3

    mu = fuzzy3(torch.tensor([-1.0, -0.25, 0.0, 0.25, 1.0]), 0.5)
    torch.testing.assert_close(mu.sum(1), torch.ones(5))
    torch.testing.assert_close(mu[1], torch.tensor([0.5, 0.5, 0.0]))
    rnn = FuzzyRNN(order=3, force_limit=5.0)
    step = rnn.act(rnn.initial_state(2), torch.randn(2, 4))
    assert step.action.shape == (2,) and step.action.abs().max() <= 5.0 and step.state.shape == (2, 3)
    assert evaluate("rnn-random", math.pi / 6, t_end=10.0)["settle_time"] is None
    trained = evaluate("rnn", math.pi / 6, t_end=10.0)
    assert trained["settle_time"] is not None and trained["settle_time"] < 3.0


def test_goal_task_reaches_the_goal_with_the_pole_up(tmp_path):
    report = main(["goal", "--controller", "evolved", "--x-goal", "2.0", "--json", str(tmp_path / "g.json")])
    assert report["arrival_time"] is not None and report["arrival_time"] < 10.0
    assert report["final_x_error"] < 0.1 and json.loads((tmp_path / "g.json").read_text()) == report


def test_two_expert_rnn_goal_run_keeps_the_pole_up():
    from train.cartpole.experiments import goal

    report = goal("rnn-experts", 2.0, t_end=10.0)
    assert report["max_abs_theta"] < 0.2  # the stability expert holds the pole while the positioning one acts
    assert set(report) >= {"arrival_time", "final_x_error", "integral_force2"}
    assert report["final_x_error"] < 0.5  # the positioning expert, which sees the cart's velocity, gets there


def test_positioning_expert_sees_the_cart_velocity_as_three_fuzzy_sets():
    from train.cartpole.rnn import FuzzyRNN, fuzzy3

    rnn = FuzzyRNN(error_width=2.0, velocity_width=1.0)
    assert rnn.w_in.shape == (4, 10)  # v, position error and velocity, 3 sets each, and the bias
    rnn.x_goal = 2.0
    obs = torch.tensor([[0.5, 0.1, -0.4, 0.2]])
    u = rnn.act(rnn.initial_state(1), obs).input
    v = obs[:, 1] + 0.5 * obs[:, 3]
    expected = torch.cat([fuzzy3(v, 0.5), fuzzy3(2.0 - obs[:, 0], 2.0), fuzzy3(-obs[:, 2], 1.0), torch.ones(1, 1)], 1)
    torch.testing.assert_close(u, expected)
    assert FuzzyRNN(error_width=2.0).w_in.shape == (4, 7)
    with pytest.raises(ValueError, match="`velocity_width` needs `error_width`"):
        FuzzyRNN(velocity_width=1.0)
    with pytest.raises(ValueError, match="`velocity_width`"):
        FuzzyRNN(error_width=2.0, velocity_width=0.0)


@pytest.mark.parametrize("command", [[], ["evaluate"], ["compare"], ["robustness"], ["evolve"], ["bptt"], ["goal"]])
def test_every_help_prints(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([*command, "--help"])
    assert exit_info.value.code == 0 and "usage" in capsys.readouterr().out


def test_upright_on_track_scores_the_pole_up_until_the_cart_leaves():
    from train.cartpole.problem import upright_on_track

    fitness = upright_on_track(limit=2.4, sharpness=8.0)
    states = torch.zeros(11, 3, 4, dtype=torch.float64)
    states[:, 1, 1] = math.pi / 2  # lying flat: (1/2)^8 of full marks
    states[6:, 2, 0] = torch.tensor([2.5, 0.0, 0.0, 0.0, 0.0], dtype=torch.float64)  # off once, at step 6 of 10
    score = fitness(states, None, 0.1)
    assert torch.allclose(score, torch.tensor([100.0, 100 / 256, 50.0], dtype=torch.float64))
    for bad in ({"limit": 0.0}, {"limit": math.nan}, {"sharpness": -1.0}):
        with pytest.raises(ValueError):
            upright_on_track(**bad)


def test_tracking_is_the_robust_field_coding_the_cart_under_a_planner_with_learned_gains():
    from train.cartpole.controllers import robust, tracking

    ctl, plain = tracking(), robust()
    ctl.stabiliser.load_state_dict(plain.state_dict())
    assert {"kp", "kd", "lean", "stabiliser.coder.weights"} <= set(dict(ctl.named_parameters()))
    centred = torch.tensor([[0.0, 0.1, 0.0, 0.05], [0.0, -0.2, 0.0, 0.3]])  # the cart at rest at 0: no shift
    assert torch.equal(ctl.act(ctl.initial_state(2), centred).action, plain.act(plain.initial_state(2), centred).action)
    far = torch.tensor([[50.0, 0.0, 0.0, 0.0], [-3.0, 0.0, -40.0, 0.0], [0.2, 0.0, 0.1, 0.0]])
    ref = ctl.reference(far)
    assert torch.allclose(ref[:2], torch.tensor([-0.05, 0.05]))  # however far or fast: at most `lean`
    assert torch.allclose(ref[2], torch.tensor(-0.02 * 0.2 - 0.02 * 0.1))
    with torch.no_grad():
        ctl.lean.fill_(-0.3)  # a search may flip a sign; the magnitude is used
        ctl.stabiliser.coder.weights[0, 0] = 0.5  # and the code may carry the cart
    assert torch.allclose(ctl.reference(far)[:2], torch.tensor([-0.3, 0.3]))
    assert not torch.equal(ctl.act(ctl.initial_state(2), centred + torch.tensor([0.2, 0, 0, 0])).input,
                           plain.act(plain.initial_state(2), centred + torch.tensor([0.2, 0, 0, 0])).input)


def test_robustness_on_track_counts_only_runs_that_keep_the_cart_on_it():
    from train.cartpole.experiments import robustness

    report = robustness(["evolved"], t_end=10.0, thetas=2, omegas=1)
    up, held = report["success"]["evolved"], report["success_on_track"]["evolved"]
    assert report["track"] == 2.4 and set(held) == set(up)
    assert all(held[k] <= up[k] for k in up)
    assert held["overall"] < up["overall"]  # the evolved field swings up from pi, but far off the track


def test_evolve_tracking_saves_kernels_and_planner_gains_that_load_safely(tmp_path):
    from train.cartpole.controllers import tracking

    summary = main(["evolve", "--controller", "tracking", "--generations", "2", "--population", "4", "--t-end", "0.5",
                    "--starts", "grid", "--compile", "off", "--no-progress", "--out", str(tmp_path)])
    saved = torch.load(tmp_path / "tracking.pt", weights_only=True)
    ctl = tracking()
    ctl.load_state_dict(saved)
    assert summary["params"] == str(tmp_path / "tracking.pt") and 0 <= summary["best_upright_on_track"] <= 100
    assert {"kp", "kd", "lean"} <= set(saved) and all(saved[n].shape == () for n in ("kp", "kd", "lean"))


def test_wide_starts_hold_out_every_robustness_start():
    from train.cartpole.problem import start_states

    wide = start_states("wide")
    assert wide.shape == (48, 4) and torch.all(wide[:, [0, 2]] == 0)
    assert len({(round(float(t), 6), float(w)) for t, w in wide[:, [1, 3]]}) == 48
    test = torch.cartesian_prod(torch.linspace(-math.pi, math.pi, 13)[1:], torch.linspace(-2.0, 2.0, 5))
    gaps = torch.cdist(wide[:, [1, 3]], test)  # (theta0, omega0) of each training start to each test start
    assert gaps.min() > 0.05  # every robustness start is held out
    with pytest.raises(ValueError, match="`kind`"):
        start_states("everywhere")


def test_training_plants_are_seeded_draws_off_every_test_variant():
    from plants import CartPole
    from train.cartpole.problem import SPREAD, training_plants

    assert len(training_plants("nominal")) == 1
    plants = training_plants("randomised", seed=3)
    again = training_plants("randomised", seed=3)
    assert len(plants) == 5 and torch.equal(plants[0].m, CartPole().m) and torch.equal(plants[0].l, CartPole().l)
    drawn = torch.tensor([[float(p.m) / 0.1, float(p.l) / 0.5] for p in plants[1:]])
    assert torch.equal(drawn, torch.tensor([[float(p.m) / 0.1, float(p.l) / 0.5] for p in again[1:]]))
    assert (drawn - 1).abs().max() <= SPREAD and ((drawn - 1).abs() > 1e-3).all()  # both move: no test variant
    other = training_plants("randomised", seed=4)
    assert float(other[1].m) != float(plants[1].m)
    with pytest.raises(ValueError, match="`kind`"):
        training_plants("heavy")


def test_a_problem_on_several_plants_scores_the_mean_over_them():
    from plants import CartPole
    from train.cartpole.controllers import robust
    from train.cartpole.problem import cartpole_problem, start_states

    starts = start_states("thesis")
    plants = [CartPole(), CartPole(m=0.12, l=0.45)]
    both = cartpole_problem(robust(), starts, t_end=1.0, plants=plants)
    x = both.space.get()[None].repeat(3, 1) + 0.05 * torch.randn(3, both.dim, generator=torch.Generator().manual_seed(0))
    each = [cartpole_problem(robust(), starts, t_end=1.0, plants=[p]).evaluate(x).fitness for p in plants]
    assert torch.allclose(both.evaluate(x).fitness, (each[0] + each[1]) / 2, atol=1e-4)
    with pytest.raises(ValueError, match="`plants`"):
        cartpole_problem(robust(), starts, t_end=1.0, plants=[])


def test_angle_wrapped_reads_a_turned_pole_as_the_robust_coder_does():
    from train.cartpole.controllers import AngleWrapped, evolvable, robust

    wrapped, native = AngleWrapped(evolvable()), robust()
    native.load_state_dict(wrapped.controller.state_dict())
    x = torch.tensor([[0.3, 0.1 + 2 * math.pi, -0.2, 0.05], [1.0, -0.2 - 4 * math.pi, 0.4, 0.3]])
    a, b = wrapped.act(wrapped.initial_state(2), x), native.act(native.initial_state(2), x)
    assert torch.equal(a.action, b.action) and torch.equal(a.state, b.state)
    plain = evolvable().act(evolvable().initial_state(2), x)
    assert not torch.equal(plain.input, a.input)  # unwrapped, a turned pole saturates the code


def test_robustness_with_a_wrapped_angle_rescues_runs_that_turn_round():
    from train.cartpole.experiments import robustness

    plain = robustness(["direct"], t_end=10.0, thetas=4, omegas=2)
    wrapped = robustness(["direct"], t_end=10.0, thetas=4, omegas=2, wrap_angle=True)
    assert wrapped["angle"] == "wrapped" and plain["angle"] != "wrapped"
    assert wrapped["success"]["direct"]["overall"] > plain["success"]["direct"]["overall"]


def test_evolve_robust_on_randomised_plants_saves_a_periodic_field(tmp_path):
    from train.cartpole.controllers import robust
    from train.runs.checkpoint import load_checkpoint

    summary = main(["evolve", "--controller", "robust", "--plants", "randomised", "--generations", "2",
                    "--population", "4", "--t-end", "0.5", "--compile", "off", "--no-progress", "--out", str(tmp_path)])
    ctl = robust()
    ctl.load_state_dict(torch.load(tmp_path / "robust.pt", weights_only=True))
    assert summary["params"] == str(tmp_path / "robust.pt") and 0 <= summary["best_f1"] <= 100
    assert ctl.coder.periods == (None, 2 * math.pi, None, None)
    assert load_checkpoint(tmp_path / "checkpoint.pt")["config"]["plants"] == "randomised"


def test_robustness_figure_counts_the_plants_each_start_succeeds_on(tmp_path, monkeypatch):
    from train.cartpole import figures
    from train.cartpole.experiments import robustness

    seen = {}
    monkeypatch.setattr(figures, "robustness_map", lambda counts, *rest: seen.update(counts=counts, rest=rest))
    report = robustness(["direct", "robust"], t_end=10.0, thetas=3, omegas=2, figure=tmp_path / "r.png")
    for name in ("direct", "robust"):
        counts = seen["counts"][name]
        assert counts.shape == (2, 3, 2) and bool((counts[1] <= counts[0]).all()) and int(counts.max()) <= 5
        assert float(counts[0].sum()) / (5 * 6) == pytest.approx(report["success"][name]["overall"])
        assert float(counts[1].sum()) / (5 * 6) == pytest.approx(report["success_on_track"][name]["overall"])
    monkeypatch.undo()
    main(["robustness", "--t-end", "0.5", "--figure", str(tmp_path / "r.png")])  # the real drawing, through the CLI
    assert (tmp_path / "r.png").stat().st_size > 5000


def test_shipped_robust_field_balances_from_nine_in_ten_held_out_starts():
    from plants import CartPole
    from train.cartpole.experiments import load_controller, rollout
    from train.cartpole.metrics import upright
    from train.cartpole.problem import pole_starts

    x0 = pole_starts(torch.linspace(-math.pi, math.pi, 13)[1:], torch.linspace(-2.0, 2.0, 5))  # the robustness grid
    rates = {}
    for name in ("robust", "evolved"):
        states, _ = rollout(load_controller(name), CartPole(l=0.4), x0, 10.0)  # the hardest test variant
        rates[name] = float(upright(states[-80:, :, 1], 0.1).all(dim=0).float().mean())
    assert rates["robust"] >= 0.9 > 0.5 > rates["evolved"]  # 55 of 60 against 23 of 60 when recorded
