"""The Gymnasium cart-pole benchmark: same trajectories under the same integrator, and a tiny run."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("gymnasium")

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # `bench` is a top-level folder, not an installed package
    sys.path.insert(0, str(ROOT))

from bench.peers import gym_cartpole as gc  # noqa: E402
from torchfield.integrators import RK4, Euler  # noqa: E402


def test_euler_trajectories_match_gymnasium():
    check = gc.check_trajectories(steps=40, n=8)
    assert check["equivalent"]
    assert check["gym_single_vs_gym_vector_float64"] == 0.0
    assert check["ours_euler_float64_vs_gym_state_float64"] < 1e-12
    assert check["ours_euler_float64_vs_gym_vector_state_float64"] < 1e-12
    assert check["ours_euler_float32_vs_gym_state_float64"] < 1e-4
    # the trajectories went somewhere (poles fell), and RK4 is a different integrator
    assert check["max_abs_state"] > 1.0
    assert check["ours_rk4_vs_gym_euler_float64 (integrator difference, not an error)"] > 1e-3


def test_one_step_is_gymnasium_step_with_state_order_swapped():
    starts = gc.start_states(5, seed=3, spread=0.5)
    actions = np.array([[0, 1, 1, 0, 1]])
    gym_states, gym_obs = gc.gym_single_trajectory(starts, actions)
    ours = gc.our_trajectory(starts, actions, Euler(), torch.float64)
    np.testing.assert_allclose(ours, gym_states, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(gym_obs[1], gym_states[1].astype(np.float32))
    rk4 = gc.our_trajectory(starts, actions, RK4(), torch.float64)
    assert np.abs(rk4[1] - gym_states[1]).max() > 1e-6  # RK4 is not Euler


def test_float64_plant_has_unrounded_constants():
    plant = gc.make_plant(torch.float64)
    assert plant.m.dtype == torch.float64 and plant.m.item() == 0.1 and plant.g.item() == 9.8
    assert plant.pole == "rod"


def test_tiny_run_returns_well_formed_rows():
    result = gc.run(quick=True, batches=(1, 8), chunk=5, repeats=1, sample_s=0.002, check_steps=10, check_states=4)
    json.dumps(result)  # serialisable
    assert result["name"] == "cart-pole vs Gymnasium"
    assert result["check"]["equivalent"]
    cases = [r["case"] for r in result["rows"]]
    assert "batch=1" in cases and "batch=8" in cases and len(cases) == len(set(cases)) == 6
    for row in result["rows"]:
        for key in ("ours_steps_per_s", "peer_steps_per_s", "cost_ratio"):
            assert isinstance(row[key], float) and math.isfinite(row[key]) and row[key] > 0
        assert "Euler (gym)" in row["integrators"]
        assert row["target"] is None and row["met"] is None  # the 1.5x target applies at batch 4096 only
    assert result["profile"] is None
    assert all(isinstance(n, str) for n in result["notes"])


def test_target_row_and_profile_at_the_target_batch():
    result = gc.run(quick=True, batches=(gc.TARGET_BATCH,), chunk=2, repeats=1, sample_s=0.002, check_steps=2,
                    check_states=2, profile=True, compiled=False)
    head = result["rows"][0]
    assert head["case"] == f"batch={gc.TARGET_BATCH}" and head["target"] == gc.TARGET
    assert head["met"] == (head["cost_ratio"] <= gc.TARGET)
    prof = result["profile"]
    # four stage evaluations per RK4 step (the held force is prepared once, so under 4x a standalone call)
    assert 4 * prof["aten_ops_per_derivative"] > prof["aten_ops_per_rk4_step"] > 2 * prof["aten_ops_per_derivative"]
    assert any(n.startswith("budget:") for n in result["notes"])
