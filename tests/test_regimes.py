"""The one-layer regimes of dynamic field theory, each with its measured number."""

import json

import pytest
import torch

from train import regimes


@pytest.fixture(scope="module")
def measured():
    return regimes.measure()


def test_without_interaction_a_peak_forms_exactly_at_minus_h(measured):
    resolution = 8.0 / 10**4  # four rounds of ten intervals over [0, 8]
    assert measured["minus_h"] == 5.0
    assert 5.0 <= measured["no_interaction_threshold"] <= 5.0 + resolution


def test_interaction_lowers_the_threshold_and_gives_hysteresis(measured):
    detect, reverse = measured["detection_threshold"], measured["reverse_threshold"]
    assert 3.0 < reverse < detect < 5.0  # excitation helps the peak form, and holds it further down
    assert measured["hysteresis_width"] == pytest.approx(detect - reverse) and measured["hysteresis_width"] > 0.5
    # bisection's answer really is the edge: just above it a peak forms, just below it does not
    field = regimes.one_layer(*regimes.SETTINGS["detection"])
    amps = torch.tensor([detect - 0.01, detect + 0.01], dtype=torch.float64)
    peaks = regimes.steady(field, amps[:, None] * regimes.bump(50.0)[None]).amax(dim=1) > 0
    assert peaks.tolist() == [False, True]


def test_strong_excitation_holds_a_memory_the_weaker_field_forgets(measured):
    assert measured["memory_persistence"] == 2000.0  # the whole time after the stimulus
    assert measured["memory_persistence_without_interaction"] < 100.0


def test_global_inhibition_selects_one_peak_at_the_stronger_stimulus(measured):
    assert measured["selection_peaks"] == 1 and abs(measured["selection_winner"] - 30) <= 1
    without = regimes.selection(regimes.one_layer(*regimes.SETTINGS["detection"]))
    assert without["peaks"] == 2  # without global inhibition both stimuli get a peak


def test_the_command_writes_its_numbers_and_figure(tmp_path, monkeypatch, measured):
    monkeypatch.setattr(regimes, "measure", lambda: measured)
    numbers = regimes.main(["--out", str(tmp_path)])
    assert json.loads((tmp_path / "regimes.json").read_text()) == numbers
    assert (tmp_path / "regimes.png").stat().st_size > 5000
