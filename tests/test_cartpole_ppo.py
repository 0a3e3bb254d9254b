"""The PPO baseline: equal env-step accounting, PPO's actor as a controller, its reward as F1, and a
table that comes from the chapter's evaluation code."""

import functools
import json
import math
import re

import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3")
pytest.importorskip("gymnasium")
# the tests share one tiny comparison (a module fixture): keep them on one worker, so it runs once
pytestmark = pytest.mark.xdist_group("ppo")

from stable_baselines3 import PPO  # noqa: E402

from plants import CartPole  # noqa: E402
from train.cartpole import ppo as bp  # noqa: E402
from train.cartpole.controllers import CONTROLLERS  # noqa: E402
from train.cartpole.experiments import evaluate  # noqa: E402
from train.cartpole.problem import start_states  # noqa: E402
from train.problems.fitness import stability_f1  # noqa: E402

TINY = ["--steps", "8000", "--population", "2", "--starts", "thesis", "--plants", "nominal", "--num-envs", "10",
        "--points", "1", "--epochs", "1", "--batch-size", "200"]


@pytest.fixture(scope="module", autouse=True)
def short_robustness():
    """Every scoring here, the command's and the tests' own, runs the held-out robustness for 4 s
    (held up over the final 2 s) rather than 10 s: the tests compare those scores with each other
    and with the table, never with a recorded value."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(bp, "robustness", functools.partial(bp.robustness, t_end=4.0))
        yield


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, short_robustness):
    """One end-to-end run of the command at a tiny budget: 2 generations x 2 x 5 starts x 1 plant x 400 steps."""
    out = tmp_path_factory.mktemp("ppo")
    bp.main([*TINY, "--seed", "0", "--out", str(out)])
    return out, json.loads((out / "ppo.json").read_text())


def test_command_writes_table_json_and_figure(tiny):
    out, result = tiny
    assert (out / "ppo.png").stat().st_size > 10_000
    names = [r["controller"] for r in result["rows"]]
    assert names == ["PPO (sb3)", "field (robust family, HAEA)", "field, untrained kernels",
                     "shipped robust (reference)"]
    text = (out / "ppo.md").read_text()
    for row in result["rows"]:  # every number in the table is the JSON's, as formatted
        line = next(line for line in text.splitlines() if line.startswith(f"| {row['controller']} |"))
        assert f"| {row['f1_pi6']:.1f} |" in line and f"| {100 * row['robustness']:.1f}% |" in line
        assert f"| {row['env_steps']:,} |" in line
    for row in result["rows"]:
        assert 0 <= row["robustness"] <= 1 and row["f1_pi6"] <= 100


def test_env_steps_are_equal_and_counted(tiny):
    _, result = tiny
    ppo, field, untrained, shipped = result["rows"]
    # counted by PPO's env and by the evolution problem's evaluations, against the formula
    assert ppo["env_steps"] == field["env_steps"] == result["budget"]["env_steps"] == bp.evolution_steps(2, 2, 5, 1)
    assert result["curves"]["ppo"]["0"][-1]["steps"] == ppo["env_steps"]
    assert result["curves"]["field"]["0"][-1]["steps"] == field["env_steps"]
    assert untrained["env_steps"] == 0
    assert shipped["env_steps"] == 300 * 32 * 48 * 5 * 400


def test_shipped_row_is_what_evaluate_gives(tiny):
    _, result = tiny
    shipped = result["rows"][-1]
    assert shipped["f1_pi6"] == pytest.approx(evaluate("robust", math.pi / 6, wrap_angle=True)["f1"], abs=1e-9)
    assert shipped["f1_pi"] == pytest.approx(evaluate("robust", math.pi, wrap_angle=True)["f1"], abs=1e-9)


def test_saved_ppo_policy_scores_as_the_json_says(tiny):
    out, result = tiny
    model = PPO.load(out / "ppo_seed0.zip", device="cpu")
    scores = bp.score({"ppo-saved": lambda: bp.PPOController(model.policy)})["ppo-saved"]
    row = result["rows"][0]
    for key in ("f1_pi6", "f1_pi", "robustness", "robustness_on_track"):
        assert scores[key] == pytest.approx(row[key], abs=1e-6), key
    assert "ppo-saved" not in CONTROLLERS  # the library's controllers are left as they were


def test_saved_field_scores_as_the_json_says(tiny):
    out, result = tiny
    controller = bp.robust(seed=0)
    controller.load_state_dict(torch.load(out / "field_seed0.pt", weights_only=True))
    scores = bp.score({"field-saved": lambda: controller})["field-saved"]
    assert scores["f1_pi6"] == pytest.approx(result["rows"][1]["f1_pi6"], abs=1e-6)
    assert scores["robustness"] == pytest.approx(result["rows"][1]["robustness"], abs=1e-9)


def test_controller_acts_as_predict_deterministic():
    starts = start_states("thesis")
    model = PPO("MlpPolicy", bp.plants_env(starts, [CartPole()], 4, seed=1), n_steps=400, batch_size=400, seed=3,
                device="cpu")
    model.learn(1600)  # parameters moved off their initialisation
    obs = torch.tensor(np.random.default_rng(0).normal(size=(64, 4)) * [1.0, 3.0, 2.0, 6.0], dtype=torch.float32)
    with torch.no_grad():
        ours = bp.PPOController(model.policy).act(None, obs).action
    theirs, _ = model.predict(bp.features(obs).numpy(), deterministic=True)
    assert ours.shape == (64,)
    np.testing.assert_allclose(ours.numpy(), bp.FORCE * theirs[:, 0], rtol=0, atol=1e-5)
    assert (np.abs(theirs) < 1).any() and np.unique(theirs).size > 2  # not all clipped to one bound


def test_reward_sums_to_f1():
    starts = start_states("thesis")
    task = bp.F1Task(CartPole(m=0.11, l=0.45), starts)
    state, rewards, states = starts.clone(), [], [starts.clone()]
    g = torch.Generator().manual_seed(0)
    for _ in range(bp.EPISODE):
        state, reward, _ = task.step(state, 2 * torch.rand(starts.shape[0], generator=g) - 1)
        rewards.append(reward), states.append(state)
    f1 = stability_f1(torch.stack(states), bp.DT)
    torch.testing.assert_close(torch.stack(rewards).sum(dim=0) * 100 / bp.EPISODE, f1, rtol=0, atol=1e-3)
    assert float(f1.min()) < 99  # the poles moved, so the check had something to compare


def test_vec_env_resets_in_the_step_that_ends_an_episode():
    starts = start_states("thesis")
    env = bp.plants_env(starts, [CartPole(), CartPole(l=0.6)], 3, seed=0)
    obs = env.reset()
    assert obs.shape == (6, 5) and env.num_envs == 6
    for t in range(bp.EPISODE):
        env.step_async(np.zeros((6, 1), dtype=np.float32))
        obs, rewards, dones, infos = env.step_wait()
        assert dones.all() == (t == bp.EPISODE - 1)
    assert env.steps == 6 * bp.EPISODE
    assert all(i["TimeLimit.truncated"] and i["terminal_observation"].shape == (5,) for i in infos)
    starting = bp.features(starts).numpy()  # each new episode starts at one of the starts
    assert all(np.abs(starting - o).max(axis=1).min() < 1e-6 for o in obs)


def test_score_refuses_a_name_the_library_uses():
    built = []
    with pytest.raises(ValueError, match="the library's; pick others"):
        bp.score({"robust": lambda: built.append(1)})
    assert not built  # refused before anything is built or scored


@pytest.mark.parametrize("argv, message", [
    (["--steps", "100"], "at least one generation"),
    (["--steps", "x"], "must be a whole number"),
    (["--num-envs", "7"], "multiple of the 5 training plants"),
    (["--starts", "everywhere"], "invalid choice"),
    # refused before any training: a repeated seed replaced its first run's files and curves; a
    # negative seed and a minibatch of 1 failed in PPO's setup after the field's training, a traceback
    (["--seed", "0", "0"], "must each be given once"),
    (["--seed", "-1"], r"--seed: must be at least 0"),
    (["--seed", "4294967296"], r"--seed: must be at most 4294967295"),
    (["--batch-size", "1"], "--batch-size.* must be at least 2"),
])
def test_bad_input_is_one_line_and_exit_2(argv, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        bp.main([*argv, "--out", str(tmp_path / "o")])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err and re.search(message, err)
