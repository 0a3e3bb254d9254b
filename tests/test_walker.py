"""The simplest walker: Garcia's published gait, scipy with events, gradients through heel strikes."""

import math

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from plants import Event, SimplestWalker, SwingLegPD, fixed_point, hermite_root, locate, newton_root

LONG = (0.20031090, -0.19983247)  # Garcia et al. 1998, gamma = 0.009
SHORT = (0.19393737, -0.20386693)


def on_grid(t: float, dt: float) -> float:
    """The first time of the grid of ``dt`` at or after ``t``: a walk's ``t_end`` is a whole number of steps."""
    return math.ceil(t / dt) * dt


def scipy_walk(v, gamma, strikes, k=None, phi_ref=-0.3, t_end=None):
    """Reference: solve_ivp (DOP853, rtol 1e-12) stride by stride with a terminal heel-strike event.

    Returns strike times, post-impact points and, when ``t_end`` is given, the integral of T^2
    up to ``t_end`` (a fifth state).
    """
    theta, theta_dot = v
    y = [theta, 2 * theta, theta_dot, (1 - math.cos(2 * theta)) * theta_dot, 0.0]
    t0, times, points = 0.0, [], []

    def rhs(t, y):
        th, ph, thd, phd, _ = y
        torque = 0.0 if k is None else k * (phi_ref - ph) - math.sqrt(k) * phd
        s = math.sin(th - gamma)
        return [thd, phd, s, s + math.sin(ph) * (thd**2 - math.cos(th - gamma)) + torque, torque**2]

    def strike(t, y):  # the swing foot ahead: theta < 0 (g is negative whenever theta crosses 0)
        return y[1] - 2 * y[0] if y[0] < 0 else -1.0

    strike.terminal, strike.direction = True, 1
    while len(times) < strikes or (t_end is not None and t0 < t_end):
        stop = t0 + 10 if t_end is None else min(t0 + 10, t_end)
        sol = solve_ivp(rhs, (t0, stop), y, method="DOP853", rtol=1e-12, atol=1e-13, events=strike)
        if sol.status == 0:  # reached t_end
            return np.array(times), np.array(points), sol.y[4, -1]
        assert sol.status == 1, "scipy walker fell"
        t0, (th, _, thd, _, effort) = sol.t_events[0][0], sol.y_events[0][0]
        c = math.cos(2 * th)
        y = [-th, -2 * th, c * thd, c * (1 - c) * thd, effort]
        times.append(t0)
        points.append((-th, c * thd))
    return np.array(times), np.array(points)


def test_garcia_fixed_point_and_period(float64):
    walker = SimplestWalker(gamma=0.009)
    fp = fixed_point(walker, torch.tensor([[0.2, -0.2], [0.194, -0.204]]), dt=0.005)
    assert fp.converged.all()
    np.testing.assert_allclose(fp.v[0].numpy(), LONG, atol=2e-8)
    np.testing.assert_allclose(fp.v[1].numpy(), SHORT, atol=2e-8)
    assert fp.step_time[0].item() == pytest.approx(3.8825, abs=1e-3)
    # long-period gait stable, short-period gait unstable (Garcia et al.)
    assert fp.multipliers[0].abs().max() < 1 < fp.multipliers[1].abs().max()


def test_a_fixed_point_from_a_guess_that_falls_has_no_multipliers(float64):
    walker = SimplestWalker(gamma=0.009)
    fp = fixed_point(walker, torch.tensor([[0.2, -0.2], [0.2, 0.6]]), dt=0.005)  # the second falls backwards
    assert fp.converged.tolist() == [True, False]
    assert torch.isnan(fp.multipliers[1].abs()).all() and torch.isnan(fp.jacobian[1]).all()
    assert math.isnan(float(fp.residual[1])) and math.isnan(float(fp.step_time[1]))
    np.testing.assert_allclose(fp.v[0].numpy(), LONG, atol=2e-8)  # the other sample is untouched
    assert fp.multipliers[0].abs().max() < 1


def test_stride_maps_the_published_point_onto_itself(float64):
    walker = SimplestWalker(gamma=0.009)
    v = torch.tensor([LONG])
    v_next, period, fallen = walker.stride(v, dt=0.005)
    assert not fallen.any()
    assert (v_next - v).abs().max().item() < 1e-7  # the published digits are 8 places
    assert period.item() == pytest.approx(3.8825, abs=5e-4)


@pytest.mark.parametrize("k", [None, 4.0])
def test_matches_scipy_through_three_heel_strikes(k, float64):
    v0 = (0.21, -0.21) if k is None else (0.25, -0.3)
    hip = None if k is None else SwingLegPD(k)
    walker = SimplestWalker(gamma=0.009, hip=hip)
    ref_t, ref_v = scipy_walk(v0, 0.009, 3, k)
    rec = walker.rollout(torch.tensor([v0]), t_end=on_grid(ref_t[-1] + 0.5, 0.01), dt=0.01)
    assert rec.strikes.item() == 3 and not rec.fallen.any()
    np.testing.assert_allclose(rec.strike_times[0].numpy(), ref_t, atol=1e-7)
    np.testing.assert_allclose(rec.poincare[0].numpy(), ref_v, atol=1e-7)


def test_strike_times_converge_at_fourth_order(float64):
    walker = SimplestWalker(gamma=0.009, hip=SwingLegPD(4.0))
    v0 = (0.25, -0.3)
    ref_t, ref_v = scipy_walk(v0, 0.009, 3, 4.0)
    dts, errors = [0.08, 0.04, 0.02, 0.01], []
    for dt in dts:
        rec = walker.rollout(torch.tensor([v0]), t_end=on_grid(ref_t[-1] + 0.5, dt), dt=dt)
        errors.append(max(np.abs(rec.strike_times[0].numpy() - ref_t).max(),
                          np.abs(rec.poincare[0].numpy() - ref_v).max()))
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert slope == pytest.approx(4.0, abs=0.35), errors


def test_event_located_to_1e10_in_time(float64):
    root = locate(lambda s: s**3 - 0.02, torch.tensor([-0.02]), torch.tensor([1.0 - 0.02]), 1.0, xtol=1e-12)
    assert abs(root.item() - 0.02 ** (1 / 3)) < 1e-11
    # the walker's path: a Hermite guess, then safeguarded Newton
    c = torch.tensor([0.02, 0.125])  # roots of s^3 - c on [0, 1]
    g0, g1 = -c, 1 - c
    guess = hermite_root(g0, g1, torch.zeros(2), torch.full((2,), 3.0))  # the interpolant is the cubic itself
    exact = c ** (1 / 3)
    assert (guess - exact).abs().max() < 0.05
    roots = newton_root(lambda s: (s**3 - c, 3 * s**2), guess, g0, 1.0, xtol=1e-14)
    torch.testing.assert_close(roots, exact, rtol=0, atol=1e-12)
    # inside the walker: the strike time agrees with scipy's (located to ~1e-13) far below the RK4 error
    walker = SimplestWalker(gamma=0.009)
    ref_t, _ = scipy_walk(LONG, 0.009, 1)
    _, t_fine, _ = walker.stride(torch.tensor([LONG]), dt=0.0025)
    assert abs(t_fine.item() - ref_t[0]) < 1e-10


def test_batch_equals_one_at_a_time(float64):
    walker = SimplestWalker(gamma=0.009, hip=SwingLegPD(torch.tensor([2.0, 5.0, 0.5, 8.0, 3.0])))
    v = torch.tensor([[0.2, -0.2], [0.25, -0.3], [0.18, -0.19], [0.3, -0.35], [0.22, -0.25]])
    rec = walker.rollout(v, t_end=9.0, dt=0.01)
    for i in range(5):
        solo = SimplestWalker(gamma=0.009, hip=SwingLegPD(walker.hip.law.k[i]))
        one = solo.rollout(v[i : i + 1], t_end=9.0, dt=0.01)
        n = one.strikes.item()
        assert rec.strikes[i].item() == n
        torch.testing.assert_close(rec.strike_times[i, :n], one.strike_times[0, :n], rtol=0, atol=1e-12)
        torch.testing.assert_close(rec.poincare[i, :n], one.poincare[0, :n], rtol=0, atol=1e-12)
        torch.testing.assert_close(rec.states[:, i], one.states[:, 0], rtol=0, atol=1e-12)
    # strike times differ from sample to sample: each walker has its own events
    assert rec.strike_times[:, 0].unique().numel() == 5


def _central(fn, x, eps=1e-6):
    cols = []
    for j in range(x.numel()):
        d = torch.zeros_like(x).flatten()
        d[j] = eps
        d = d.reshape(x.shape)
        cols.append((fn(x + d) - fn(x - d)) / (2 * eps))
    return torch.stack(cols, dim=-1)


def test_stride_gradients_match_finite_differences(float64):
    walker = SimplestWalker(gamma=0.009, hip=SwingLegPD(3.0))
    v = torch.tensor([[0.22, -0.24]], requires_grad=True)

    def out(v):
        v_next, t, _ = walker.stride(v, dt=0.01)
        return torch.cat([v_next[0], t])

    jac = torch.autograd.functional.jacobian(out, v)[:, 0, :]
    with torch.no_grad():
        fd = _central(out, v.detach())
    torch.testing.assert_close(jac, fd, rtol=1e-6, atol=1e-8)
    assert jac[2].abs().min() > 1e-3  # the event time itself depends on v


def test_gradients_wrt_gamma_and_per_sample_gains(float64):
    k = torch.tensor([2.0, 6.0], requires_grad=True)
    walker = SimplestWalker(gamma=0.009, hip=SwingLegPD(k))
    walker.gamma.requires_grad_(True)
    v = torch.tensor([[0.22, -0.24], [0.26, -0.3]])
    v_next, t, _ = walker.stride(v, dt=0.01)
    loss = (v_next**2).sum() + t.sum()
    g_gamma, g_k = torch.autograd.grad(loss, (walker.gamma, k))

    def loss_at(gamma, gains):
        w = SimplestWalker(gamma=gamma, hip=SwingLegPD(gains))
        with torch.no_grad():
            vn, tt, _ = w.stride(v, dt=0.01)
        return ((vn**2).sum() + tt.sum()).item()

    eps = 1e-6
    fd_gamma = (loss_at(0.009 + eps, k.detach()) - loss_at(0.009 - eps, k.detach())) / (2 * eps)
    assert g_gamma.item() == pytest.approx(fd_gamma, rel=1e-6)
    for i in range(2):
        d = torch.zeros(2)
        d[i] = eps
        fd = (loss_at(0.009, k.detach() + d) - loss_at(0.009, k.detach() - d)) / (2 * eps)
        assert g_k[i].item() == pytest.approx(fd, rel=1e-6)


def test_post_impact_gradient_matches_finite_differences(float64):
    """The gradient of the state just after the first strike (rollout record) w.r.t. the start."""
    walker = SimplestWalker(gamma=0.009, hip=SwingLegPD(3.0))

    def first_point(v):
        rec = walker.rollout(v, t_end=4.5, dt=0.01)
        return torch.cat([rec.poincare[0, 0], rec.strike_times[0, :1]])

    v = torch.tensor([[0.22, -0.24]])
    jac = torch.autograd.functional.jacobian(first_point, v)[:, 0, :]
    with torch.no_grad():
        fd = _central(first_point, v)
    torch.testing.assert_close(jac, fd, rtol=1e-6, atol=1e-8)


def test_falls_are_flagged_and_the_rest_walk_on(float64):
    walker = SimplestWalker(gamma=0.009)
    v = torch.tensor([[0.2003109, -0.1998325], [0.2, -0.05], [0.2, -0.9], [0.21, -0.21]])
    rec = walker.rollout(v, t_end=12.0, dt=0.01)
    # too little energy: falls backward; far too much: the stance leg passes pi/2 forward
    assert rec.fallen.tolist() == [False, True, True, False]
    assert torch.isfinite(rec.states).all()
    assert rec.strikes[0].item() == 3 and rec.strikes[3].item() == 3
    solo = walker.rollout(v[:1], t_end=12.0, dt=0.01)
    torch.testing.assert_close(rec.states[:, 0], solo.states[:, 0], rtol=0, atol=1e-12)
    v_next, t, fallen = walker.stride(v, dt=0.01)
    assert fallen.tolist() == [False, True, True, False]
    assert torch.isnan(v_next[1]).all() and torch.isfinite(v_next[0]).all()


def test_walk_ends_at_t_end_on_a_given_or_chosen_step(float64):
    walker = SimplestWalker(gamma=0.009)
    rec = walker.rollout(torch.tensor([LONG]), t_end=0.9, dt=0.3)  # 0.9 / 0.3 is 3.0000000000000004
    assert rec.t[-1].item() == pytest.approx(0.9, abs=1e-12) and rec.t.shape[0] == 4
    chosen = walker.rollout(torch.tensor([LONG]), t_end=4.01, tol=1e-6)  # the ladder's steps are 0.4 / 2**k
    assert chosen.t[-1].item() == pytest.approx(4.01, abs=1e-12)
    steps = chosen.t.shape[0] - 1
    assert 4.01 / steps < walker.rollout(torch.tensor([LONG]), t_end=4.0, tol=1e-6).t[1].item() * (1 + 1e-12)
    _, ref_v = scipy_walk(LONG, 0.009, 1)  # tol bounds the error of the stride's Poincare point
    np.testing.assert_allclose(chosen.poincare[0, 0].numpy(), ref_v[0], atol=1e-6, rtol=0)


def test_scuffing_and_post_impact_do_not_trigger(float64):
    walker = SimplestWalker(gamma=0.009)
    rec = walker.rollout(torch.tensor([LONG]), t_end=19.92, dt=0.01)  # five periods of 3.8825 s and a half second
    assert rec.strikes.item() == 5  # one strike per period, none at mid-stance or just after impact
    gaps = torch.diff(rec.strike_times[0])
    torch.testing.assert_close(gaps, torch.full_like(gaps, 3.88246375), atol=1e-6, rtol=0)


def test_gain_policy_is_read_once_per_step_and_effort_integrates_torque(float64):
    calls = []

    def policy(v):
        calls.append(v.detach().clone())
        return 20.0 + 100.0 * v[:, 0]

    walker = SimplestWalker(gamma=0.009, hip=SwingLegPD(policy))
    v0 = torch.tensor([[0.25, -0.3]])
    rec = walker.rollout(v0, t_end=10.0, dt=0.005)
    assert len(calls) == rec.strikes.item() + 1  # the start, then each heel strike
    torch.testing.assert_close(calls[1], rec.poincare[:, 0])
    # the running integral of T^2 is integrated with the state, across the torque's jumps at impact
    _, _, effort = scipy_walk((0.25, -0.3), 0.009, 0, k=4.0, t_end=10.0)
    fixed = SimplestWalker(gamma=0.009, hip=SwingLegPD(4.0)).rollout(v0, t_end=10.0, dt=0.005)
    assert fixed.effort.item() == pytest.approx(effort, rel=1e-8)
    assert rec.effort.item() > fixed.effort.item() > 0


class TestBadInput:
    def test_gamma_tensor_with_grad_is_refused(self):
        with pytest.raises(ValueError, match="requires_grad_"):
            SimplestWalker(gamma=torch.tensor(0.009, requires_grad=True))

    def test_gamma_range(self):
        for gamma in (0.1, -0.2, float("nan")):
            with pytest.raises(ValueError, match="`gamma`"):
                SimplestWalker(gamma=gamma)

    def test_negative_or_bad_gains(self):
        with pytest.raises(ValueError, match="`k_phi`"):
            SwingLegPD(-1.0)
        with pytest.raises(ValueError, match="`k_phi`"):
            SwingLegPD(torch.tensor([1.0, -2.0]))
        with pytest.raises(ValueError, match="`k_phi`"):
            SwingLegPD(torch.ones(2, 2))

    def test_shapes_nan_and_dt(self):
        walker = SimplestWalker()
        with pytest.raises(ValueError, match="`v` must have shape"):
            walker.stride(torch.zeros(3))
        with pytest.raises(ValueError, match="`v` holds"):
            walker.stride(torch.tensor([[float("nan"), 0.0]]))
        with pytest.raises(TypeError, match="dtype"):
            walker.stride(torch.zeros(1, 2, dtype=torch.float64))
        for dt in (0.0, -0.01, float("nan")):
            with pytest.raises(ValueError, match="`dt`"):
                walker.stride(torch.zeros(1, 2), dt=dt)
        with pytest.raises(ValueError, match="`t_end`"):
            walker.rollout(torch.zeros(1, 2), t_end=-1.0)
        with pytest.raises(ValueError, match=r"`t_end`=1.005 is not a whole number of steps of `dt`=0.01"):
            walker.rollout(torch.zeros(1, 2), t_end=1.005, dt=0.01)

    def test_event_direction(self):
        with pytest.raises(ValueError, match="`direction`"):
            Event(lambda y: y[:, 0], direction=2)
