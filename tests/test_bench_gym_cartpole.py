"""The Gymnasium comparison: the same trajectories under the same Euler before anything is timed."""

import math

import numpy as np
import pytest
import torch

pytest.importorskip("gymnasium")

from bench import cartpole_vs_gymnasium as gc  # noqa: E402


def test_euler_trajectories_match_gymnasium():
    check = gc.check_trajectories(steps=40, n=8)
    assert check["passed"]
    assert check["gym_single_vs_vector"] == 0.0
    assert check["ours_euler_float64_vs_gym"] < 1e-12
    assert check["ours_euler_float32_vs_gym"] < 1e-4
    # the trajectories went somewhere (poles fell), and RK4 is another integrator
    assert check["max_abs_state"] > 1.0
    assert check["ours_rk4_float64_vs_gym"] > 1e-3


def test_one_step_is_gymnasium_step_with_state_order_swapped():
    starts = gc.start_states(5, seed=3, spread=0.5)
    actions = np.array([[0, 1, 1, 0, 1]])
    single, _ = gc.gym_trajectories(starts, actions)
    np.testing.assert_allclose(gc.our_trajectory(starts, actions, "euler", torch.float64), single, rtol=0, atol=1e-14)
    assert np.abs(gc.our_trajectory(starts, actions, "rk4", torch.float64)[1] - single[1]).max() > 1e-6


def test_float64_plant_has_unrounded_constants():
    plant = gc.make_plant(torch.float64)
    assert plant.m.dtype == torch.float64 and plant.m.item() == 0.1 and plant.g.item() == 9.8


def test_tiny_run_grades_the_target_batch(monkeypatch):
    monkeypatch.setattr(gc, "TARGET_BATCH", 8)
    result = gc.run(quick=True, batches=(1, 8), chunk=3, check_steps=10)
    assert result["check"]["passed"]
    assert [r["case"] for r in result["rows"]] == [
        "batch=1 ours rk4 vs CartPoleEnv euler", "batch=1 ours euler vs CartPoleEnv euler",
        "batch=1 ours rk4 compiled vs CartPoleEnv euler",
        "batch=8 ours rk4 vs CartPoleVectorEnv euler", "batch=8 ours euler vs CartPoleVectorEnv euler",
        "batch=8 ours rk4 compiled vs CartPoleVectorEnv euler"]
    for row in result["rows"]:
        assert math.isfinite(row["cost_ratio"]) and row["cost_ratio"] > 0
        assert row["cost_ratio"] == pytest.approx(row["ours_us_per_step"] / row["peer_us_per_step"])
    head, fused = result["rows"][3], result["rows"][5]
    for row in (head, fused):
        assert row["met"] == (row["cost_ratio"] <= gc.TARGET)
    assert [r["met"] for r in result["rows"]].count(None) == 4
    assert any("profile" in n for n in result["notes"]) == (head["met"] is False or fused["met"] is False)
