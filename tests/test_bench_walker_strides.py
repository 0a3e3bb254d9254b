"""bench/peers/walker_strides.py: the torchdiffeq event scheme, and a tiny run of the harness."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("torchdiffeq")
pytest.importorskip("scipy")
ROOT = str(Path(__file__).resolve().parents[1])
if ROOT not in sys.path:  # bench/ is a package at the repository root, not installed
    sys.path.insert(0, ROOT)

from bench.peers import walker_strides as ws  # noqa: E402
from bench.plant_speed import RTOL_STAR, scipy_stride, walker_states  # noqa: E402


@pytest.mark.parametrize("which", ["first", "late_scuff"])
def test_torchdiffeq_stride_matches_scipy(which):
    """v' and the step time from odeint_event (dopri5 rtol 1e-10) match scipy DOP853 rtol 1e-12, for a
    state whose scuff is at theta > 0 and one whose scuff is at theta < 0."""
    v = walker_states(1).numpy()[0] if which == "first" else np.array(ws.LATE_SCUFF_STATE)
    with torch.no_grad():
        v_tde, t_tde, g = ws.tde_stride(v, rtol=1e-10)
        theta_scuff = ws.scuff_theta(v)
    v_sc, t_sc, _, _ = scipy_stride(v, method="DOP853", rtol=RTOL_STAR, atol=RTOL_STAR * 1e-2)
    assert np.abs(v_tde - v_sc).max() < 1e-7
    assert abs(t_tde - t_sc) < 1e-7
    assert abs(g) < 1e-9 and v_tde[0] > 0  # the event lies on phi = 2 theta, with theta < 0 (v' = -theta)
    assert (theta_scuff > 0) == (which == "first")


def test_guard_is_needed():
    """A plain ``phi - 2 theta`` event returns at the start, where it is zero."""
    from torchdiffeq import odeint_event

    y0 = ws._start_state(walker_states(1).numpy()[0])
    t0 = torch.zeros((), dtype=torch.float64)
    with torch.no_grad():
        t_event, _ = odeint_event(ws.walker_rhs, y0, t0, event_fn=lambda t, y: y[1] - 2 * y[0], method="dopri5")
    assert float(t_event) == 0.0


def test_tiny_run_is_well_formed():
    threads = torch.get_num_threads()
    out = ws.run(batch=8, scipy_states=2, tde_states=1, check_states=1, repeats=3, target=0.005,
                 log=lambda msg: None)
    assert torch.get_num_threads() == threads
    assert out["name"] == "walker strides vs scipy and torchdiffeq"
    check = out["check"]
    assert check["fixed_point"]["residual_inf"] < 1e-10
    assert check["torchdiffeq_vs_scipy"]["ok"]
    assert check["headline_dt"] in ws.TORCH_DTS and check["headline_dt_below_target"]
    rows = out["rows"]
    assert [r["peer"] for r in rows][:3] == ["scipy"] * 3 and "torchdiffeq" in [r["peer"] for r in rows]
    keys = {"case", "ours_strides_per_s", "peer_strides_per_s", "speedup", "fixed_point_error_ours",
            "fixed_point_error_peer", "target", "met"}
    for r in rows:
        assert keys <= set(r)
        for k in ("ours_strides_per_s", "peer_strides_per_s", "speedup"):
            assert math.isfinite(r[k]) and r[k] > 0
        assert r["fixed_point_error_ours"] < ws.FP_ERROR_TARGET and r["fixed_point_error_peer"] < ws.FP_ERROR_TARGET
        assert (r["target"] is None) == (r["met"] is None)
    assert out["notes"] and all(isinstance(n, str) for n in out["notes"])
