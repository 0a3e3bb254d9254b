"""Backprop through the cart-pole loop: where the loop passes gradient, and how the norm grows with horizon."""

import json
import subprocess
import sys

import torch

from train.cartpole.gradients import controller, horizon_norms, loop_sensitivity


def test_only_a_soft_coder_passes_gradient_from_the_state_to_the_force():
    upright = torch.zeros(11, 4)
    upright[:, 1] = torch.linspace(-0.2, 0.2, 11)
    assert torch.all(loop_sensitivity(controller("hard"), upright) == 0)
    assert torch.all(loop_sensitivity(controller("soft"), upright) > 0)
    hanging = torch.tensor([[0.0, 3.0, 0.0, 0.0]])  # beyond the code's range: the code saturates
    assert torch.all(loop_sensitivity(controller("soft"), hanging) == 0)


def test_gradient_norm_grows_with_the_horizon():
    rows = horizon_norms([0.5, 4.0])["rows"]
    for coder in ("hard", "soft"):
        short, long = (r for r in rows if r["coder"] == coder)
        for name, norm in short["norms"].items():
            assert 0 < norm < 100 and long["norms"][name] > 10 * norm, (coder, name)


def test_gradients_command_writes_json(tmp_path):
    out = tmp_path / "g.json"
    proc = subprocess.run([sys.executable, "-m", "train.cartpole", "gradients", "--t-end", "0.25", "--json", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(out.read_text())["rows"]
    assert {r["coder"] for r in rows} == {"hard", "soft"} and all(r["t_end"] == 0.25 for r in rows)


def test_bptt_command_takes_a_coder_and_the_grid(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "train.cartpole", "bptt", "--coder", "soft", "--starts", "grid",
                           "--iterations", "1", "--t-end", "0.5", "--out", str(tmp_path), "--no-progress"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["iterations"] == 1 and 0 < summary["best_f1"] <= 100


def test_a_sigmoid_field_s_gradient_predicts_f1_and_a_heaviside_field_s_f1_is_a_staircase(float64):
    (smooth,) = horizon_norms([0.5], coders=("soft",), firing=10.0, steps=(1e-4,))["rows"]
    (step,) = smooth["along_gradient"]
    assert step["predicted"] > 1e-6 and abs(step["measured"] - step["predicted"]) < 0.02 * step["predicted"]
    (stairs,) = horizon_norms([0.5], coders=("soft",), steps=(1e-4,))["rows"]
    (step,) = stairs["along_gradient"]
    assert step["predicted"] > 1e-6 and step["measured"] == 0.0  # no cell crosses threshold: F1 does not move
