"""The neuralfields peer benchmark: both models take the same Euler step, and the harness runs.

Skipped without the ``neuralfields`` package (a benchmark-only peer).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

pytest.importorskip("neuralfields")

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # `bench` is a package at the repository root
    sys.path.insert(0, str(ROOT))

from bench.peers import neuralfields_step as bench  # noqa: E402


def test_equivalence_small_field():
    """One step (zero and periodic boundary), the output layer and a 2-step trajectory agree in float64."""
    check = bench.equivalence(sizes=(8, 17), batch=3, small=9)
    assert check["passed"], check
    assert check["max_abs_diff"] <= bench.TOL64
    assert set(check["one_step_zero"]) == {"8", "17"}
    assert check["two_steps"] <= bench.TOL64


def test_peer_detaches_its_state():
    """No gradient reaches u0 through the peer; its kernel gradient is torchfield's last-step-only one."""
    check = bench.equivalence(sizes=(8,), batch=2, small=8)
    assert check["grad_u0"]["peer"] is None
    assert check["grad_u0"]["ours_norm"] > 0
    assert check["grad_kernel"]["peer_vs_ours_last_step_only"] <= 1e-10
    assert check["grad_kernel"]["peer_vs_ours_bptt"] > 1e-6


def test_float32_step_matches():
    """The timed float32 configuration agrees to float tolerance."""
    n = 32
    ours, peer = bench.build_pair(bench.kernel_values(n), n)
    u, s = bench.states(n, 5, torch.float32)
    du, dout = bench.step_diff(ours, peer, u, s)
    assert du <= bench.TOL32 and dout <= bench.TOL32


def test_run_tiny():
    """The harness in a tiny configuration returns well-formed rows and leaves the thread count as it was."""
    threads = torch.get_num_threads()
    result = bench.run(quick=True, sizes=(16,), batches=(1, 4), threads=1)
    assert torch.get_num_threads() == threads
    assert result["name"] == "field step vs neuralfields"
    assert result["check"]["passed"]
    assert [row["case"] for row in result["rows"]] == ["n=16 batch=1", "n=16 batch=4"]
    for row in result["rows"]:
        assert row["ours_us"] > 0 and row["peer_us"] > 0
        assert row["speedup"] == pytest.approx(row["peer_us"] / row["ours_us"])
        assert row["target"] == (">= 1x" if row["batch"] == 1 else ">= 2x")
        assert isinstance(row["met"], bool)
        assert row["max_abs_diff_float32"] <= bench.TOL32
    assert all(isinstance(note, str) for note in result["notes"])


def test_profile_note():
    """A missed target gets a profile and a note naming the ops that cost the most."""
    n = 8
    ours, _ = bench.build_pair(bench.kernel_values(n), n)
    u, s = bench.states(n, 1, torch.float32)
    with torch.no_grad():
        prof = bench.profile_step(lambda: ours.step(u, s, dt=bench.DT, method="euler"), calls=3)
    assert prof["ops_us"] > 0 and prof["top"]
    row = {"case": "n=8 batch=1", "target": ">= 1x", "speedup": 0.5, "ours_conv": "matrix", "ours_us": 50.0,
           "threads": 2, "foreign_cores": 1.0, "profile": {"ours": prof, "peer": prof}}
    note = bench.miss_note(row)
    assert "missed" in note and "--threads 1" in note
