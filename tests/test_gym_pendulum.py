"""Evolving a torchfield controller on Gymnasium's Pendulum-v1 through the policy adapter."""

import json
import math

import numpy as np
import pytest
import torch

gym = pytest.importorskip("gymnasium")

from train.pendulum.experiments import (  # noqa: E402
    HELD_OUT,
    energy_shaped,
    episode_angles,
    main,
    make_env,
    pendulum_controller,
    pendulum_problem,
    swing_up_torque,
)
from train.problems.gym_problem import GymProblem, episode_returns, random_returns  # noqa: E402
from train.runs.methods import make_trainer  # noqa: E402


def test_episode_returns_match_a_plain_gymnasium_loop():
    problem = pendulum_problem(grid=5, episodes=2, max_steps=30, seed=7)
    x = torch.linspace(-2, 2, problem.dim, dtype=torch.float64)
    got = problem.returns(x)
    policy = problem.policy
    for i, seed in enumerate((7, 8)):
        env = make_env()
        obs, _ = env.reset(seed=seed)
        policy.reset()
        total = 0.0
        for _ in range(30):
            obs, r, *_ = env.step(policy(obs))
            total += r
        assert got[i] == pytest.approx(total, rel=1e-12)


def test_random_returns_are_seeded():
    a = random_returns(make_env, [1, 2, 3], 25)
    assert np.array_equal(a, random_returns(make_env, [1, 2, 3], 25))
    assert not np.array_equal(a, random_returns(make_env, [4, 5, 6], 25))


def test_a_few_cmaes_generations_raise_the_return():
    problem = pendulum_problem(grid=5, episodes=2, max_steps=40, seed=0, start="zero")
    start = float(problem.evaluate(problem.space.get()[None]).fitness[0])
    trainer = make_trainer(problem, "cmaes", population=4, sigma=0.5, seed=0)
    for _ in range(3):
        trainer.step()
    assert trainer.best_fitness > start + 1.0


def test_the_command_writes_a_curve_and_a_result_that_reloads(tmp_path):
    out = tmp_path / "run"
    result = main(["--generations", "2", "--population", "4", "--episodes", "1", "--eval-episodes", "2",
                   "--max-steps", "20", "--grid", "5", "--out", str(out), "--no-progress"])
    assert (out / "learning_curve.png").stat().st_size > 0 and (out / "episodes.png").stat().st_size > 0
    assert len((out / "log.jsonl").read_text().splitlines()) == 2
    saved = json.loads((out / "result.json").read_text())
    assert saved["generations"] == 2 and saved["evaluations"] == 8 and saved["start"] == "energy"
    assert 0.0 <= saved["held_up"] <= 1.0 and saved["zero_map"]["episodes"] == 2
    assert saved["trained"]["mean"] == pytest.approx(result["trained"]["mean"])
    ctl = pendulum_controller(5)
    ctl.load_state_dict(torch.load(out / "controller.pt"))
    problem = pendulum_problem(grid=5, episodes=1, max_steps=20, seed=0)
    again = problem.returns(ctl.decoder.values.detach().flatten(), range(HELD_OUT, HELD_OUT + 2))
    assert float(again.mean()) == pytest.approx(saved["trained"]["mean"], rel=1e-12)


def test_episode_returns_stop_at_termination():
    from plants.envs import CartPoleEnv

    envs = [CartPoleEnv(termination="balance") for _ in range(3)]
    got = episode_returns(lambda obs: np.full((3, 1), 10.0, dtype=np.float32), envs, [0, 1, 2], 500)
    assert (got < 60).all()  # a full push topples the pole within 1.5 s; each step while up scores 1


def test_the_command_has_help(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    out = capsys.readouterr().out
    assert exit_info.value.code == 0 and out.startswith("usage: python -m train.pendulum") and "--episodes" in out


@pytest.mark.parametrize("argv", [
    ["--generations", "-1"], ["--population", "3"], ["--episodes", "0"], ["--grid", "2"], ["--sigma", "nan"],
    ["--sigma", "0"], ["--max-steps", "2.5"], ["--method", "bptt"], ["--seed", "abc"], ["--device", "gpu"],
    ["--out", "FILE"], ["--out", "/proc/torchfield-x"], ["--resume", "--out", "EMPTY"], ["--no-such-option"],
])
def test_the_command_refuses_bad_input_in_one_line(argv, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "FILE").write_text("not a folder")
    (tmp_path / "EMPTY").mkdir()
    with pytest.raises(SystemExit) as exit_info:
        main(argv + ["--no-progress"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and err.startswith("error: ") and err.count("\n") == 1, err
    assert not (tmp_path / "EMPTY" / "log.jsonl").exists()


def test_the_swing_up_law_pumps_energy_brakes_beyond_it_and_catches_at_the_top():
    theta = torch.tensor([math.pi, math.pi, 2.0, 0.1, 0.0])
    omega = torch.tensor([0.1, -0.1, 7.9, 0.0, 0.5])
    torque = swing_up_torque(theta, omega)
    # hanging, E = omega^2 / 6 - 10: T = -E omega pushes with the swing
    pump = 0.1 * (10 - 0.1**2 / 6)
    assert torque[0] == pytest.approx(pump, rel=1e-6) and torque[1] == pytest.approx(-pump, rel=1e-6)
    energy = 7.9**2 / 6 + 5 * (math.cos(2.0) - 1)
    assert energy > 0 and torque[2] == -2.0  # beyond the top's energy it brakes, at the limit
    assert torque[3] == pytest.approx(-1.0) and torque[4] == pytest.approx(-1.0)  # PD: -10 theta - 2 omega
    grid = swing_up_torque(torch.linspace(-math.pi, math.pi, 101)[:, None], torch.linspace(-8, 8, 101)[None, :])
    assert grid.abs().max() <= 2.0


def test_the_energy_shaped_map_fits_the_law_and_swings_up_and_holds_on_held_out_episodes():
    ctl = pendulum_controller(13)
    rmse = energy_shaped(ctl)
    assert rmse < 0.5  # N m, of a law mostly at +-2
    problem = pendulum_problem(grid=13, episodes=1, max_steps=200, seed=0)
    torch.testing.assert_close(problem.space.get(), ctl.decoder.values.detach().flatten(), rtol=0, atol=0)
    seeds = range(HELD_OUT, HELD_OUT + 6)
    returns = problem.returns(problem.space.get(), seeds)
    assert returns.mean() > -250, returns  # random torques: about -1250; zero torque: about -1280
    angles = episode_angles(problem, problem.space.get(), seeds)
    assert (np.abs(angles[-40:]) < 0.1).all()  # every episode upright for its last 2 s
    assert problem.returns(torch.zeros(problem.dim, dtype=torch.float64), seeds).mean() < -900


def test_the_batched_population_equals_one_candidate_at_a_time_with_a_diverged_one():
    problem = pendulum_problem(grid=5, episodes=3, max_steps=25, seed=2, start="zero")
    g = torch.Generator().manual_seed(0)
    population = 2 * torch.randn(5, problem.dim, generator=g, dtype=torch.float64)
    population[2, 4] = math.nan
    batched, loop = problem.evaluate(population), problem.evaluate_loop(population)
    assert batched.diverged.tolist() == loop.diverged.tolist() == [False, False, True, False, False]
    assert batched.fitness[2] == -math.inf
    keep = [0, 1, 3, 4]
    torch.testing.assert_close(batched.fitness[keep], loop.fitness[keep], rtol=1e-12, atol=0)
    assert batched.fitness[keep].unique().numel() == 4  # four different controllers, not one repeated
    assert torch.equal(problem.space.get(), torch.zeros(problem.dim, dtype=torch.float64))  # the module is untouched


def test_a_stateful_field_controller_is_batched_over_the_population_too():
    import torchfield as tf
    from plants.envs import CartPoleEnv
    from train.problems.params import ParameterSpace

    coder = tf.VectorCoder(11, -0.5, 0.5, weights=[0.0, 1.0, 0.0, 0.3], mode="soft", width=0.1)
    field = tf.NeuralField(11, tf.Gaussian(1.0, 2.0, radius=3), tau=0.1, rest=-0.1)
    ctl = tf.LayeredController(coder, field, tf.ValueMapDecoder(torch.linspace(-10, 10, 11)),
                               input_connection=tf.Connection(11, tf.Gaussian(1.0, 1.0, radius=2)), dt=0.025)
    space = ParameterSpace(ctl, ["input_connection.kernel.amplitude", "representation.rest"])
    problem = GymProblem(ctl, lambda: CartPoleEnv(termination="balance"), space=space, episodes=2, max_steps=60)
    population = space.get()[None] + torch.tensor([[0.0, 0.0], [0.5, -0.2], [-0.4, 0.3]], dtype=space.get().dtype)
    batched, loop = problem.evaluate(population), problem.evaluate_loop(population)
    torch.testing.assert_close(batched.fitness, loop.fitness, rtol=1e-6, atol=0)
    assert batched.fitness.unique().numel() > 1


def test_the_fitted_map_barely_jumps_across_the_coders_seam_at_hanging():
    from train.pendulum.experiments import scaled_angle_and_speed

    ctl = pendulum_controller(13)
    energy_shaped(ctl)
    below = math.pi - 1e-9  # just either side of hanging down, where theta / pi wraps from 1 to -1
    for omega in (-2.0, -0.5, 0.0, 0.5, 2.0):
        obs = torch.tensor([[math.cos(below), math.sin(below), omega], [math.cos(below), -math.sin(below), omega]],
                           dtype=torch.float64)
        assert scaled_angle_and_speed(obs)[:, 0].tolist() == pytest.approx([1.0, -1.0])
        with torch.no_grad():
            torque = ctl.act(None, scaled_angle_and_speed(obs)).action
        assert abs(float(torque[0] - torque[1])) < 0.5, (omega, torque)  # the two end columns fit one law


def test_bad_settings_name_the_argument():
    with pytest.raises(ValueError, match="`grid` must be a whole number >= 2"):
        pendulum_controller(1)
    with pytest.raises(ValueError, match="`samples`"):
        energy_shaped(pendulum_controller(5), samples=0)
    with pytest.raises(ValueError, match="`ridge`"):
        energy_shaped(pendulum_controller(5), ridge=-1.0)
    with pytest.raises(ValueError, match="`start` must be one of"):
        pendulum_problem(grid=5, episodes=1, max_steps=5, seed=0, start="swing")
