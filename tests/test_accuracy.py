"""Steps chosen by accuracy: each tolerance's strides are within it of scipy at rtol 1e-12."""

import math

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from plants import SimplestWalker, SwingLegPD, accuracy
from plants.accuracy import CANDIDATES, COARSEST, DEFAULT_TOL, FINEST, choose, choose_step

GAMMA = 0.009
STATES = [(0.20031090, -0.19983247), (0.1914, -0.1924), (0.2075, -0.2061), (0.1907, -0.1918), (0.2064, -0.2050)]


def scipy_stride(v, k=None, phi_ref=-0.3):
    """One stride by DOP853 at rtol 1e-12 with a terminal heel-strike event (theta < 0, rising)."""
    theta, theta_dot = v

    def rhs(t, y):
        th, ph, thd, phd = y
        torque = 0.0 if k is None else k * (phi_ref - ph) - math.sqrt(k) * phd
        s = math.sin(th - GAMMA)
        return [thd, phd, s, s + math.sin(ph) * (thd**2 - math.cos(th - GAMMA)) + torque]

    def strike(t, y):
        return y[1] - 2 * y[0] if y[0] < 0 else -1.0

    strike.terminal, strike.direction = True, 1
    y0 = [theta, 2 * theta, theta_dot, (1 - math.cos(2 * theta)) * theta_dot]
    sol = solve_ivp(rhs, (0.0, 10.0), y0, method="DOP853", rtol=1e-12, atol=1e-13, events=strike)
    assert sol.status == 1
    th, _, thd, _ = sol.y_events[0][0]
    return np.array([-th, math.cos(2 * th) * thd]), sol.t_events[0][0]


@pytest.fixture(scope="module")
def reference():
    return np.stack([scipy_stride(v)[0] for v in STATES])


@pytest.mark.parametrize("method", ["rk4", "dopri5"])
@pytest.mark.parametrize("tol", [1e-5, 1e-7, 1e-9])
def test_each_tolerance_bounds_the_stride_error(float64, reference, method, tol):
    walker = SimplestWalker(gamma=GAMMA, method=method)
    v = torch.tensor(STATES)
    v_next, step_time, fallen = walker.stride(v, tol=tol)
    assert not fallen.any()
    error = np.abs(v_next.numpy() - reference).max()
    assert error <= tol
    # and the step is not needlessly fine: the next coarser one misses tol on some state
    dt = choose_step(walker, v, tol)
    if dt < accuracy.COARSEST:
        coarser = walker.stride(v, dt=2 * dt)[0].numpy()
        assert np.abs(coarser - reference).max() > tol / 50


def test_the_default_is_the_default_tolerance(float64, reference):
    walker = SimplestWalker(gamma=GAMMA)
    v = torch.tensor(STATES)
    v_next = walker.stride(v)[0]
    assert torch.equal(v_next, walker.stride(v, tol=DEFAULT_TOL)[0])
    integrator, dt = choose(walker, v, DEFAULT_TOL)
    assert torch.equal(v_next, SimplestWalker(gamma=GAMMA, method=integrator).stride(v, dt=dt)[0])
    assert np.abs(v_next.numpy() - reference).max() <= DEFAULT_TOL


@pytest.mark.parametrize("tol", [1e-5, 1e-8, 1e-10])
def test_without_a_method_the_cheapest_integrator_that_meets_the_tolerance_is_chosen(float64, reference, tol):
    walker = SimplestWalker(gamma=GAMMA)
    v = torch.tensor(STATES)
    integrator, dt = choose(walker, v, tol)
    assert integrator.name in CANDIDATES
    error = np.abs(walker.stride(v, tol=tol)[0].numpy() - reference).max()
    assert error <= tol
    for name in CANDIDATES:  # no candidate's own step for tol costs fewer evaluations a second
        other = SimplestWalker(gamma=GAMMA, method=name)
        assert integrator.stages / dt <= other.integrator.stages / choose_step(other, v, tol)


def test_the_default_strides_on_dop853_at_the_coarsest_step_within_the_default_tolerance(float64, reference):
    walker = SimplestWalker(gamma=GAMMA)
    v = torch.tensor(STATES)
    integrator, dt = choose(walker, v, DEFAULT_TOL)
    assert (integrator.name, dt) == ("dop853", COARSEST)
    assert np.abs(walker.stride(v)[0].numpy() - reference).max() < 1e-10  # its error is far below the bound
    assert walker.integrator.name == "rk4"  # steps and walks on a given grid keep RK4
    assert walker.rollout(v[:1], 1.0).t[1].item() == pytest.approx(0.01)


def test_a_stateless_hip_law_is_held_to_the_tolerance(float64):
    k = 4.0
    walker = SimplestWalker(gamma=GAMMA, hip=SwingLegPD(k))
    v = torch.tensor(STATES[:2])
    ref = np.stack([scipy_stride(s, k=k)[0] for s in STATES[:2]])
    for tol in (1e-6, 1e-9):
        assert np.abs(walker.stride(v, tol=tol)[0].numpy() - ref).max() <= tol


def test_the_choice_is_kept_per_parameter_values(float64, monkeypatch):
    walker = SimplestWalker(gamma=GAMMA, hip=SwingLegPD(4.0))
    v = torch.tensor(STATES[:2])
    first = choose_step(walker, v, 1e-8)
    assert choose_step(walker, v, 1e-8) == first
    assert len(accuracy._CHOSEN[walker]) == 1
    with torch.no_grad():
        walker.gamma.fill_(0.004)
    choose_step(walker, v, 1e-8)
    assert len(accuracy._CHOSEN[walker]) == 2  # new values, a new estimate
    monkeypatch.setattr(accuracy, "KEPT", 2)
    choose_step(walker, v, 1e-6)
    assert len(accuracy._CHOSEN[walker]) == 2  # the oldest choice made room


def test_walk_takes_a_tolerance(float64):
    walker = SimplestWalker(gamma=GAMMA)
    v = torch.tensor(STATES[:1])
    integrator, dt = choose(walker, v, 1e-7)
    record = walker.rollout(v, 8.0, tol=1e-7)
    assert record.t[1].item() == pytest.approx(dt)
    same = SimplestWalker(gamma=GAMMA, method=integrator).rollout(v, 8.0, dt=dt)
    assert torch.equal(record.strike_times, same.strike_times)
    assert walker.rollout(v, 1.0).t[1].item() == pytest.approx(0.01)  # a walk's default grid


def test_unreachable_tolerance_is_refused_with_the_best_estimate(float64):
    walker = SimplestWalker(gamma=GAMMA, method="rk4")
    with pytest.raises(ValueError, match=r"no grid step down to .* `tol`=1e-18 .* smallest estimate"):
        walker.stride(torch.tensor(STATES[:1]), tol=1e-18)
    assert FINEST == pytest.approx(accuracy.COARSEST / 2**accuracy.HALVINGS)


@pytest.mark.parametrize("bad, kind", [(True, TypeError), ("1e-8", TypeError), (0.0, ValueError),
                                       (-1e-8, ValueError), (math.nan, ValueError), (math.inf, ValueError)])
def test_bad_tolerances(float64, bad, kind):
    walker = SimplestWalker(gamma=GAMMA)
    with pytest.raises(kind, match="`tol`"):
        walker.stride(torch.tensor(STATES[:1]), tol=bad)


def test_step_and_tolerance_together_are_refused(float64):
    walker = SimplestWalker(gamma=GAMMA)
    with pytest.raises(ValueError, match="`dt` or the error bound `tol`, not both"):
        walker.stride(torch.tensor(STATES[:1]), dt=0.01, tol=1e-8)
    with pytest.raises(ValueError, match="not both"):
        walker.rollout(torch.tensor(STATES[:1]), 1.0, dt=0.01, tol=1e-8)
