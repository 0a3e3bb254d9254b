"""The walker comparison: scipy's and torchdiffeq's strides agree with each other and with ours."""

import math

import numpy as np
import pytest
import torch

pytest.importorskip("torchdiffeq")
pytest.importorskip("scipy")

from bench import walker_strides as ws  # noqa: E402


def scuff_theta(v) -> float:
    """``theta`` where ``phi - 2 theta`` falls through zero (the scuff), by odeint_event."""
    from torchdiffeq import odeint_event

    def scuff(t, y):
        return torch.where(y[3] - 2.0 * y[2] < 0.0, y[1] - 2.0 * y[0], torch.ones_like(y[0]))

    y0 = torch.tensor(ws.post_impact(v), dtype=torch.float64)
    _, sol = odeint_event(ws.walker_rhs, y0, torch.zeros((), dtype=torch.float64), event_fn=scuff,
                          method="dopri5", rtol=1e-10, atol=1e-12)
    return float(sol[-1, 0])


@pytest.mark.parametrize("which", ["first", "late_scuff"])
def test_torchdiffeq_stride_matches_scipy(which):
    """The guarded event finds the strike whether the scuff falls at theta > 0 or at theta < 0."""
    v = ws.walker_states(1).numpy()[0] if which == "first" else np.array(ws.LATE_SCUFF_STATE)
    with torch.no_grad():
        assert (scuff_theta(v) > 0) == (which == "first")
        v_tde = ws.tde_stride(v, rtol=1e-10)
    assert np.abs(v_tde - ws.scipy_stride(v)).max() < ws.AGREEMENT_TOL
    assert v_tde[0] > 0  # the strike has theta < 0, and v' = -theta


def test_unguarded_event_returns_at_the_start():
    from torchdiffeq import odeint_event

    y0 = torch.tensor(ws.post_impact(ws.walker_states(1).numpy()[0]), dtype=torch.float64)
    with torch.no_grad():
        t_event, _ = odeint_event(ws.walker_rhs, y0, torch.zeros((), dtype=torch.float64),
                                  event_fn=lambda t, y: y[1] - 2 * y[0], method="dopri5")
    assert float(t_event) == 0.0


def test_continuous_fixed_point_is_garcias():
    v_star, residual = ws.continuous_fixed_point()
    assert residual < 1e-12
    assert np.abs(v_star - ws.GARCIA_V_STAR).max() < 1e-7  # Garcia's values have 8 digits


def test_our_stride_converges_to_the_scipy_reference():
    """The fixed-point error of our RK4 stride falls about as dt^4."""
    v_star, _ = ws.continuous_fixed_point()
    walker = ws.make_walker()
    with torch.no_grad():
        errors = [np.abs(walker.stride(torch.from_numpy(v_star[None]), dt=dt)[0][0].numpy() - v_star).max()
                  for dt in (0.2, 0.1)]
    assert 8 < errors[0] / errors[1] < 200 and errors[1] < 1e-7


def test_tiny_run():
    out = ws.run(quick=True, batches=(8, 16), dts=(0.2, 0.1), scipy_states=2, tde_states=1)
    check = out["check"]
    assert check["passed"] and check["headline_dt"] == 0.2 and check["torchdiffeq_vs_ref"] < ws.AGREEMENT_TOL
    rows = {r["config"]: r for r in out["rows"]}
    assert {"rk4 dt=0.2 B=8", "rk4 dt=0.2 B=16", "rk4 dt=0.1 B=8", "DOP853 rtol=1e-10", "RK45 rtol=1e-06"} <= set(rows)
    assert sum(r["side"] == "torchdiffeq" for r in rows.values()) == 2
    head = rows["rk4 dt=0.2 B=8"]
    dop853 = rows["DOP853 rtol=1e-10"]["strides_per_s"]
    assert head["x DOP853 rtol=1e-10"] == pytest.approx(head["strides_per_s"] / dop853)
    matched = rows[head["matched scipy"]]
    assert matched["fixed_point_error"] <= head["fixed_point_error"]
    assert head["met"] == (head["x matched scipy"] >= ws.RATIO_TARGET)
    for r in rows.values():
        assert math.isfinite(r["strides_per_s"]) and r["strides_per_s"] > 0
        # each configuration's per-sample answer is as close to the reference as its fixed-point error says
        assert r["max_abs_diff_vs_ref"] < 100 * max(r["fixed_point_error"], 1e-10)
