"""The neuralfields comparison: both models take the same Euler step before anything is timed.

Skipped without the ``neuralfields`` package (a peer of the ``bench`` extra).
"""

import pytest
import torch

pytest.importorskip("neuralfields")

from bench import field_vs_neuralfields as bench  # noqa: E402


def test_equivalence_in_float64():
    """One step (zero and periodic boundary), the output layer and a two-step trajectory agree."""
    check = bench.equivalence(sizes=(8, 17), batch=3, small=9)
    assert check["passed"]
    assert check["one_step"] <= bench.TOL64 and check["one_step_periodic"] <= bench.TOL64
    assert check["two_steps"] <= bench.TOL64


def test_peer_detaches_its_state():
    """No gradient reaches u0 through the peer; its kernel gradient is torchfield's last-step-only one."""
    check = bench.equivalence(sizes=(8,), batch=2, small=8)
    assert check["peer_grad_u0_exists"] is False
    assert check["peer_grad_w_vs_ours_last_step"] <= 1e-10
    assert check["peer_grad_w_vs_ours_bptt"] > 1e-6


def test_a_mismatched_peer_is_caught():
    """The check can fail: a peer with another resting level differs by about that amount."""
    n = 8
    ours, peer = bench.build_pair(bench.kernel_values(n), n, dtype=torch.float64)
    with torch.no_grad():
        peer.resting_level.fill_(bench.REST + 0.1)
    diff = bench.step_diff(ours, peer, *bench.states(n, 2, torch.float64))
    assert diff == pytest.approx(0.1 * bench.DT / bench.TAU, rel=1e-6)


def test_tiny_run():
    result = bench.run(quick=True, sizes=(16,), batches=(1, 4))
    assert result["check"]["passed"] and result["check"]["float32_within_tol"]
    assert [row["case"] for row in result["rows"]] == ["n=16 batch=1", "n=16 batch=4"]
    for row in result["rows"]:
        assert row["speedup"] == pytest.approx(row["peer_us"] / row["ours_us"])
        assert row["met"] == (row["speedup"] >= (1.0 if row["case"].endswith("=1") else 2.0))
        assert row["max_abs_diff_float32"] <= bench.TOL32
