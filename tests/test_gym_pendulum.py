"""Evolving a torchfield controller on Gymnasium's Pendulum-v1 through the policy adapter."""

import json

import numpy as np
import pytest
import torch

gym = pytest.importorskip("gymnasium")

from train.gym_pendulum import HELD_OUT, main, make_env, pendulum_controller, pendulum_problem  # noqa: E402
from train.gym_problem import episode_returns, random_returns  # noqa: E402
from train.runner import make_trainer  # noqa: E402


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
    problem = pendulum_problem(grid=5, episodes=2, max_steps=40, seed=0)
    start = float(problem.evaluate(problem.space.get()[None]).fitness[0])
    trainer = make_trainer(problem, "cmaes", population=4, sigma=0.5, seed=0)
    for _ in range(3):
        trainer.step()
    assert trainer.best_fitness > start + 1.0


def test_the_command_writes_a_curve_and_a_result_that_reloads(tmp_path):
    out = tmp_path / "run"
    result = main(["--generations", "2", "--population", "4", "--episodes", "1", "--eval-episodes", "2",
                   "--max-steps", "20", "--grid", "5", "--out", str(out), "--no-progress"])
    assert (out / "learning_curve.png").stat().st_size > 0
    assert len((out / "log.jsonl").read_text().splitlines()) == 2
    saved = json.loads((out / "result.json").read_text())
    assert saved["generations"] == 2 and saved["evaluations"] == 8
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
    assert exit_info.value.code == 0 and out.startswith("usage: python -m train.gym_pendulum") and "--episodes" in out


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
