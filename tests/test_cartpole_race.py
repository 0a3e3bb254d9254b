"""The equal-wall-time race of evolution and backprop on the cart-pole."""

import json

import pytest
import torch

from train.cartpole.__main__ import main as cartpole_main
from train.cartpole.problem import start_states
from train.cartpole.race import backprop, evolution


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
