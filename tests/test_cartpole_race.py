"""The equal-wall-time race of evolution and backprop on the cart-pole."""

import json

import pytest
import torch

import torchfield as tf
from plants import CartPole
from train.cartpole.__main__ import main as cartpole_main
from train.cartpole.problem import f1_with_swing_energy, start_states
from train.cartpole.race import backprop, evolution, gradient_architecture
from train.problems.fitness import stability_f1


def test_each_method_spends_its_budget_and_its_best_never_falls(float64):
    starts = start_states("thesis")
    haea = evolution(1.0, t_end=0.5, starts=starts, population=4, seed=0, compiled=False)
    assert haea[-1]["seconds"] >= 1.0 and (len(haea) == 1 or haea[-2]["seconds"] < 1.0)  # stops once spent
    assert all(b["best"] >= a["best"] for a, b in zip(haea, haea[1:]))
    grad = backprop(1.0, t_end=0.5, starts=starts, horizons=(0.25, 0.5), truncate=10, lr=0.02, width=None, seed=0)
    assert [e["horizon"] for e in grad] == [0.0, 0.25, 0.5]
    assert grad[0]["seconds"] == 0.0 and grad[-1]["seconds"] >= 1.0
    assert all(b["best"] == max(b["f1"], a["best"]) for a, b in zip(grad, grad[1:]))  # the best so far


def test_race_command_writes_json_and_a_figure_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "race"
    threads = torch.get_num_threads()
    argv = ["race", "--seconds", "0.5", "--t-end", "0.3", "--starts", "thesis", "--population", "4",
            "--horizons", "0.3", "--compile", "off", "--out", str(out)]
    summary = cartpole_main(argv)
    saved = json.loads((out / "race.json").read_text())
    assert saved["haea"]["best"] == summary["haea_best_f1"] and saved["bptt"]["best"] == summary["bptt_best_f1"]
    assert saved["haea"]["generations"] == len(saved["haea"]["log"]) >= 1
    assert (out / "race.png").stat().st_size > 10_000
    assert saved["threads"] == 1  # the race runs on one thread, and gives the process its threads back
    assert torch.get_num_threads() == threads
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:
        cartpole_main(argv)
    assert stop.value.code == 2
    assert "already holds a race" in capsys.readouterr().err


def test_swing_energy_loss_is_f1_upright_and_a_full_penalty_hanging(float64):
    dt = 0.025
    upright = torch.zeros(5, 2, 4)
    hanging = upright.clone()
    hanging[..., 1] = torch.pi
    for weight in (0.0, 0.5, 2.0):
        loss = f1_with_swing_energy(weight)
        assert torch.allclose(loss(upright, None, dt), stability_f1(upright, dt))
        assert torch.allclose(loss(hanging, None, dt), stability_f1(hanging, dt) - 100 * weight)


def test_swing_energy_counts_the_pole_model_inertia(float64):
    # spinning upright: e = (I/m) omega^2 / (4 g l), with I/m = l^2 (point) or 4/3 l^2 (rod)
    states = torch.zeros(3, 1, 4)
    states[..., 3] = 2.0
    for pole, ratio in (("point", 1.0), ("rod", 4.0 / 3.0)):
        plant = CartPole(l=0.8, g=9.0, pole=pole)
        e = ratio * 0.8**2 * 4.0 / (4 * 9.0 * 0.8)
        penalty = stability_f1(states, 0.1) - f1_with_swing_energy(1.0, plant)(states, None, 0.1)
        assert torch.allclose(penalty, torch.tensor([100 * e**2], dtype=torch.float64))


@pytest.mark.parametrize("weight", [-0.1, float("nan"), float("inf"), True, "1"])
def test_swing_energy_refuses_a_bad_weight(weight):
    with pytest.raises(ValueError, match="`weight`"):
        f1_with_swing_energy(weight)


def test_same_architecture_evolves_the_gradient_controller_and_backprop_takes_firing_and_energy(float64):
    starts = start_states("thesis")
    ctl = gradient_architecture(0, firing=10.0)
    assert isinstance(ctl.representation.activation, tf.Sigmoid)
    ours = evolution(0.2, t_end=0.3, starts=starts, population=4, seed=0, compiled=False, controller=ctl)
    default = evolution(0.2, t_end=0.3, starts=starts, population=4, seed=0, compiled=False)
    assert abs(ours[0]["best"] - default[0]["best"]) > 0.1  # another architecture, another fitness
    grad = backprop(0.5, t_end=0.3, starts=starts, horizons=(0.3,), truncate=6, lr=0.02, width=None, seed=0,
                    firing=10.0, energy=1.0)
    assert grad[-1]["best"] >= grad[0]["f1"] and all(torch.isfinite(torch.tensor(e["f1"])) for e in grad)


def test_race_records_its_firing_energy_and_architecture(tmp_path):
    out = tmp_path / "race"
    cartpole_main(["race", "--seconds", "0.3", "--t-end", "0.2", "--starts", "thesis", "--population", "4",
                   "--horizons", "0.2", "--compile", "off", "--firing", "10", "--energy", "0.5",
                   "--same-architecture", "--out", str(out)])
    saved = json.loads((out / "race.json").read_text())
    assert saved["haea"]["architecture"] == "bptt's"
    assert saved["bptt"]["firing"] == 10.0 and saved["bptt"]["energy"] == 0.5


@pytest.mark.parametrize("flag, value", [("--firing", "steep"), ("--firing", "-3"), ("--energy", "-1"),
                                         ("--energy", "nan")])
def test_race_refuses_bad_firing_and_energy_in_one_line(tmp_path, capsys, flag, value):
    with pytest.raises(SystemExit) as stop:
        cartpole_main(["race", flag, value, "--out", str(tmp_path / "r")])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error:") and flag in err[-1], err
