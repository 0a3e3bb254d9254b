"""The hybrid-system simulator against analytic answers: a bouncing ball, event rates, the walker on
it with either integrator, ``Plant.step`` across a heel strike, and the gain laws behind one protocol."""

import math

import pytest
import torch

from plants import CartPole, ConstantGain, GainSchedule, SimplestWalker, StrikePolicy, SwingLegPD
from plants.events import Event
from plants.hybrid import HybridSystem, first_event, simulate
from plants.hybrid import step as hybrid_step
from plants.plant import ZeroOrderHold
from torchfield.integrators import get_integrator

G = 9.81
E = 0.8  # coefficient of restitution
V_STAR = (0.20031090, -0.19983247)  # Garcia et al. 1998, gamma = 0.009
V0 = (0.02, -0.39)  # the thesis's start, gamma = 0.004


class Ball(HybridSystem):
    """``y = (height, velocity)``: free fall, and ``v -> -e v`` when the height crosses zero falling."""

    def __init__(self, e: float = E) -> None:
        self.e = e
        self.event = Event(lambda y: y[:, 0], direction=-1)

    def flow(self, q):
        return lambda t, y: torch.stack([y[:, 1], torch.full_like(y[:, 1], -G)], dim=1)

    def jump(self, y, q):
        return torch.stack([torch.zeros_like(y[:, 0]), -self.e * y[:, 1]], dim=1), q


def dropped(h0: torch.Tensor) -> torch.Tensor:
    return torch.stack([h0, torch.zeros_like(h0)], dim=1)


def slope(dts, errors) -> float:
    x, y = torch.log(torch.tensor(dts)), torch.log(torch.tensor(errors))
    return float(((x - x.mean()) * (y - y.mean())).sum() / ((x - x.mean()) ** 2).sum())


# --- the bouncing ball -----------------------------------------------------------------------


def test_rk4_impact_is_the_free_fall_time_per_sample_with_its_gradient(float64):
    # RK4 is exact on the ball's quadratic flight, so only the root finder's tolerance is left
    h0 = torch.tensor([0.05, 0.3, 1.0, 2.5], requires_grad=True)  # impacts in different steps
    y_plus, t_hit, missed = first_event(Ball(), dropped(h0), None, dt=0.01, max_time=2.0,
                                        integrator=get_integrator("rk4"))
    h = h0.detach()
    assert not missed.any()
    torch.testing.assert_close(t_hit.detach(), torch.sqrt(2 * h / G), rtol=0, atol=1e-12)
    torch.testing.assert_close(y_plus[:, 1].detach(), E * torch.sqrt(2 * G * h), rtol=0, atol=1e-12)
    assert (y_plus[:, 0] == 0).all()
    # implicit-function gradients: dt/dh0 = 1/sqrt(2 g h0); the rebound speed e sqrt(2 g h0) has
    # d/dh0 = e g / sqrt(2 g h0), which only the event-time term (-g dt/dh0) carries
    dt_dh, = torch.autograd.grad(t_hit.sum(), h0, retain_graph=True)
    dv_dh, = torch.autograd.grad(y_plus[:, 1].sum(), h0)
    torch.testing.assert_close(dt_dh, 1 / torch.sqrt(2 * G * h), rtol=1e-9, atol=0)
    torch.testing.assert_close(dv_dh, E * G / torch.sqrt(2 * G * h), rtol=1e-9, atol=0)


def test_euler_impact_time_converges_at_first_order(float64):
    h0 = torch.tensor([0.05, 0.3, 1.0, 2.5])
    exact = torch.sqrt(2 * h0 / G)
    dts = [0.02, 0.01, 0.005, 0.0025]
    errors = []
    for dt in dts:
        _, t_hit, missed = first_event(Ball(), dropped(h0), None, dt=dt, max_time=2.0,
                                       integrator=get_integrator("euler"))
        assert not missed.any()
        err = t_hit - exact
        assert (err > 0).all()  # Euler's height lags the fall: it lands late
        errors.append(float(err.abs().max()))
    assert 0.9 < slope(dts, errors) < 1.1
    assert errors[-1] < 2e-3


def bounce_times(h0: float, t_end: float) -> tuple[list[float], list[float]]:
    """Analytic impact times and rebound speeds up to ``t_end``: t_1 = u/g, then flights 2 e^k u / g."""
    u = math.sqrt(2 * G * h0)
    times, speeds = [u / G], [E * u]
    while True:
        t_next = times[-1] + 2 * speeds[-1] / G
        if t_next > t_end:
            return times, speeds
        times.append(t_next)
        speeds.append(E * speeds[-1])


def test_bounces_follow_the_geometric_series(float64):
    h0 = [0.5, 1.0, 2.0]
    dt, steps = 0.01, 250
    t_end = dt * steps
    traj = simulate(Ball(), dropped(torch.tensor(h0)), None, dt=dt, steps=steps, integrator=get_integrator("rk4"))
    for i, h in enumerate(h0):
        times, speeds = bounce_times(h, t_end)
        assert min(2 * s / G for s in speeds) > 5 * dt  # one event per step is enough here
        assert abs(t_end - (times[-1] + 2 * speeds[-1] / G)) > 1e-3  # no impact at the horizon
        n = len(times)
        assert int(traj.events[i]) == n
        torch.testing.assert_close(traj.event_times[i, :n], torch.tensor(times), rtol=0, atol=1e-10)
        torch.testing.assert_close(traj.event_states[i, :n, 1], torch.tensor(speeds), rtol=0, atol=1e-10)
        assert torch.isnan(traj.event_times[i, n:]).all()
        tau, u = t_end - times[-1], speeds[-1]
        torch.testing.assert_close(traj.y[i], torch.tensor([u * tau - 0.5 * G * tau**2, u - G * tau]),
                                   rtol=0, atol=1e-10)
    assert traj.events.tolist() == [9, 4, 3]  # the three samples bounce differently often in one batch
    assert not traj.stopped.any()


# --- event rates ----------------------------------------------------------------------------


def test_event_rate_is_the_condition_gradient_along_the_velocity(float64):
    g = torch.Generator().manual_seed(0)
    state, velocity = torch.randn(5, 3, generator=g), torch.randn(5, 3, generator=g)
    curved = Event(lambda y: y[:, 0] ** 2 + torch.sin(y[:, 1]))
    want = 2 * state[:, 0] * velocity[:, 0] + torch.cos(state[:, 1]) * velocity[:, 1]
    torch.testing.assert_close(curved.rate(state, velocity), want, rtol=1e-14, atol=1e-14)

    def plane(y):
        return 3 * y[:, 0] - 2 * y[:, 1] + 0.5 * y[:, 2] + 0.7

    shortcut, jvp = Event(plane, affine=True), Event(plane)
    want = 3 * velocity[:, 0] - 2 * velocity[:, 1] + 0.5 * velocity[:, 2]
    torch.testing.assert_close(shortcut.rate(state, velocity), want, rtol=1e-14, atol=1e-14)
    torch.testing.assert_close(jvp.rate(state, velocity), want, rtol=1e-14, atol=1e-14)
    # the walker's heel-strike plane is declared affine: its shortcut equals the JVP
    walker = SimplestWalker()
    s4, v4 = torch.randn(5, 4, generator=g), torch.randn(5, 4, generator=g)
    torch.testing.assert_close(walker.event.rate(s4, v4), Event(walker.strike_condition).rate(s4, v4),
                               rtol=1e-14, atol=1e-14)


# --- the walker on the simulator --------------------------------------------------------------


def test_rk4_stride_maps_garcias_point_onto_itself(float64):
    v = torch.tensor([V_STAR])
    v_next, step_time, fallen = SimplestWalker(gamma=0.009, method="rk4").stride(v, dt=0.01)
    assert not fallen.any()
    assert (v_next - v).abs().max() < 1e-6
    assert step_time.item() == pytest.approx(3.8824, abs=1e-3)  # Garcia's period


def test_euler_stride_converges_to_the_rk4_stride_at_first_order(float64):
    v = torch.tensor([V_STAR])
    reference, t_ref, _ = SimplestWalker(gamma=0.009, method="rk4").stride(v, dt=0.0025)
    dts, errors = [0.01, 0.005, 0.0025], []
    euler = SimplestWalker(gamma=0.009, method="euler")
    for dt in dts:
        v_next, step_time, fallen = euler.stride(v, dt=dt)
        assert not fallen.any()
        errors.append(float((v_next - reference).abs().max()))
    assert 0.9 < slope(dts, errors) < 1.1
    assert errors[-1] < 1e-3


@pytest.mark.parametrize("method", ["rk4", "euler", "dopri5"])
def test_stride_gradients_match_central_differences(method, float64):
    v0 = torch.tensor([V_STAR, [0.19, -0.2]])
    walker = SimplestWalker(gamma=0.009, method=method)
    walker.gamma.requires_grad_()
    v = v0.clone().requires_grad_()
    v_next, step_time, fallen = walker.stride(v, dt=0.01)
    assert not fallen.any()
    dtime_dv, = torch.autograd.grad(step_time.sum(), v, retain_graph=True)  # samples are independent
    dv_dgamma, = torch.autograd.grad(v_next[:, 1].sum(), walker.gamma)

    eps = 1e-6
    fd_v = torch.zeros_like(v0)
    with torch.no_grad():
        for j in range(2):
            e = torch.zeros_like(v0)
            e[:, j] = eps
            fd_v[:, j] = (walker.stride(v0 + e, dt=0.01)[1] - walker.stride(v0 - e, dt=0.01)[1]) / (2 * eps)

        def theta_dot_next(gamma):
            return SimplestWalker(gamma=gamma, method=method).stride(v0, dt=0.01)[0][:, 1].sum()

        fd_gamma = (theta_dot_next(0.009 + eps) - theta_dot_next(0.009 - eps)) / (2 * eps)
    torch.testing.assert_close(dtime_dv, fd_v, rtol=1e-5, atol=0)
    assert dv_dgamma.item() == pytest.approx(fd_gamma.item(), rel=1e-5)


@pytest.mark.parametrize("method", ["rk4", "euler", "dopri5"])
def test_effort_gradient_wrt_per_sample_gains_matches_central_differences(method, float64):
    v0 = torch.tensor([V0]).repeat(3, 1)
    k = torch.tensor([60.0, 100.0, 150.0], requires_grad=True)

    def walk(gains):
        return SimplestWalker(gamma=0.004, hip=SwingLegPD(gains), method=method).rollout(v0, 5.0, dt=0.01)

    record = walk(k)
    assert not record.fallen.any() and (record.strikes >= 5).all()
    grad, = torch.autograd.grad(record.effort.sum(), k)
    eps = 1e-4
    with torch.no_grad():
        up, down = walk(k.detach() + eps), walk(k.detach() - eps)
    assert torch.equal(up.strikes, record.strikes) and torch.equal(down.strikes, record.strikes)
    fd = (up.effort - down.effort) / (2 * eps)
    torch.testing.assert_close(grad, fd, rtol=1e-5, atol=0)


# --- Plant.step ------------------------------------------------------------------------------


def bisect_strike(f, x: torch.Tensor, dt: float, integrator) -> float:
    """The strike offset in the step from one state ``(1, 4)``, by plain bisection on the RK4 step."""
    lo, hi = 0.0, dt
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        y = integrator.step(f, 0.0, x, mid)
        if float(SimplestWalker.strike_condition(y)[0]) < 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@pytest.mark.parametrize("torque", [None, (0.3, -0.2, 0.1)])
def test_plant_step_across_a_heel_strike_takes_the_post_strike_branch(torque, float64):
    walker = SimplestWalker(gamma=0.009)
    rk4 = walker.integrator
    dt = 0.01
    record = walker.rollout(torch.tensor([V_STAR, [0.19, -0.2]]), 5.0, dt=dt)  # passive
    n = torch.floor(record.strike_times[:, 0] / dt).long()
    before = torch.stack([record.states[n[0], 0], record.states[n[1], 1], record.states[100, 0]])  # last: mid-stride
    action = None if torque is None else torch.tensor(torque)
    after = walker.step(before, action, dt=dt)

    unjumped = rk4.step(lambda t, y: walker.derivative(y, action), 0.0, before, dt)
    assert (unjumped[:2, 0] < 0).all() and (after[:2, 0] > 0).all()  # the new stance leg leans forward
    assert torch.equal(after[2], unjumped[2])  # no strike in this step: the plain integration
    torch.testing.assert_close(after, hybrid_step(ZeroOrderHold(walker), before, action, dt, rk4).y, rtol=0, atol=0)
    # an independent reference: bisect the strike on RK4's step, jump, integrate the rest
    for i in range(2):
        a = None if action is None else action[i:i + 1]

        def f(t, y, a=a):
            return walker.derivative(y, a)

        x = before[i:i + 1]
        s = bisect_strike(f, x, dt, rk4)
        want = rk4.step(f, 0.0, walker.transition(rk4.step(f, 0.0, x, s)), dt - s)
        torch.testing.assert_close(after[i:i + 1], want, rtol=0, atol=1e-10)
    if torque is None:  # the same step the walk itself took on the grid
        torch.testing.assert_close(after[:2], torch.stack([record.states[n[0] + 1, 0], record.states[n[1] + 1, 1]]),
                                   rtol=0, atol=0)


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_cartpole_step_is_one_integrator_step(method, float64):
    plant = CartPole(method=method)
    g = torch.Generator().manual_seed(1)
    state, force = torch.randn(3, 4, generator=g), torch.tensor([2.0, -5.0, 0.0])
    want = get_integrator(method).step(lambda t, y: plant.derivative(y, force), 0.0, state, 0.025)
    assert torch.equal(plant.step(state, force, dt=0.025), want)
    other = "rk4" if method == "euler" else "euler"
    want_other = get_integrator(other).step(lambda t, y: plant.derivative(y, force), 0.0, state, 0.025)
    assert torch.equal(plant.step(state, force, dt=0.025, method=other), want_other)
    assert not torch.equal(want, want_other)


# --- gain laws ---------------------------------------------------------------------------------


class FlatSchedule(GainSchedule):
    """A schedule with a one-dimensional state that never moves, reading gain 30."""

    state_size = 1

    def context(self, v):
        return v.new_zeros(v.shape[0], 1)

    def initial_state(self, v, context):
        return v.new_full((v.shape[0], 1), 0.25)

    def rate(self, z, context):
        return torch.zeros_like(z)

    def gain(self, z, context):
        return torch.full_like(z[:, 0], 30.0)


def test_gain_laws_that_encode_one_constant_walk_identically(float64):
    v0 = torch.tensor([V0, [0.15, -0.16], [0.1, -0.3]])
    laws = {"constant": ConstantGain(30.0), "policy": StrikePolicy(lambda v: torch.full_like(v[:, 0], 30.0)),
            "schedule": FlatSchedule()}
    records = {name: SimplestWalker(gamma=0.004, hip=SwingLegPD(law)).rollout(v0, 8.0, dt=0.02, record_hip=True)
               for name, law in laws.items()}
    ref = records["constant"]
    assert ref.strikes.max() >= 2 and ref.effort.min() > 0
    standing = torch.arange(ref.t.shape[0])[:, None] < ref.fall_time.nan_to_num(math.inf)[None, :] / 0.02 - 0.5
    assert (ref.gain[standing] == 30.0).all()
    for name in ("policy", "schedule"):
        rec = records[name]
        for field in ("states", "torque", "gain", "effort", "strikes", "fallen"):
            assert torch.equal(getattr(rec, field), getattr(ref, field)), (name, field)
        for field in ("strike_times", "poincare", "fall_time"):
            torch.testing.assert_close(getattr(rec, field), getattr(ref, field), rtol=0, atol=0, equal_nan=True)
    assert (records["schedule"].hip_states == 0.25).all()  # its state never moved


class Blowup(HybridSystem):
    """``dy/dt = p y^3``, stopped once a state is no longer finite."""

    def __init__(self, p: torch.Tensor, max_gap: float | None = None) -> None:
        self.p, self.max_gap = p, max_gap

    def flow(self, q):
        return lambda t, y: self.p * y**3

    def terminal(self, y):
        return ~torch.isfinite(y).all(dim=1)


def test_a_sample_stopped_at_inf_leaves_the_others_gradients_finite():
    p = torch.tensor(1.0, requires_grad=True)
    y0 = torch.tensor([[10.0], [0.1]])  # the first blows up to inf within a few steps
    traj = simulate(Blowup(p), y0, None, dt=0.1, steps=20, integrator=get_integrator("euler"))
    assert traj.stopped.tolist() == [True, False] and traj.y[0, 0] > 1e10  # frozen before its step to inf
    (grad,) = torch.autograd.grad(traj.y[1, 0], p)
    # the survivor alone, simulated by itself, gives the same finite gradient
    alone = simulate(Blowup(p), y0[1:], None, dt=0.1, steps=20, integrator=get_integrator("euler"))
    (expected,) = torch.autograd.grad(alone.y[0, 0], p)
    assert torch.isfinite(grad) and torch.allclose(grad, expected, rtol=1e-6)


def test_max_gap_stops_after_the_gap_not_a_rounding_error_before():
    never = Blowup(torch.tensor(0.0), max_gap=0.7)
    never.terminal = lambda y: None
    y0 = torch.ones(1, 1, dtype=torch.float64)
    traj = simulate(never, y0, None, dt=0.1, steps=10, integrator=get_integrator("euler"))
    assert traj.stop_step.tolist() == [8]  # 0.8 is past 0.7; 7 * 0.1 = 0.7000000000000001 is not


def test_dopri5_stride_converges_at_fifth_order_with_its_events(float64):
    v = torch.tensor([V_STAR])
    reference, _, _ = SimplestWalker(gamma=0.009, method="rk4").stride(v, dt=0.002)
    walker = SimplestWalker(gamma=0.009, method="dopri5")
    dts = [0.4, 0.2, 0.1]
    errors = [float((walker.stride(v, dt=dt)[0] - reference).abs().max()) for dt in dts]
    assert 4.5 < slope(dts, errors) < 5.8  # the located event keeps the scheme's order
    assert errors[1] < 1e-7  # dt 0.2 is within the 1e-7 fixed-point budget


def test_finite_rows_is_isfinite_all_along_each_row():
    from plants.hybrid import finite_rows

    g = torch.Generator().manual_seed(0)
    y = torch.randn(200, 5, generator=g, dtype=torch.float64) * 10.0 ** torch.randint(-300, 300, (200, 5), generator=g)
    specials = torch.tensor([math.nan, math.inf, -math.inf, -0.0, 1.7e308], dtype=torch.float64)
    picks = torch.rand(200, 5, generator=g) < 0.1
    y = torch.where(picks, specials[torch.randint(0, 5, (200, 5), generator=g)], y)
    assert torch.equal(finite_rows(y), torch.isfinite(y).all(dim=1))
    assert finite_rows(torch.zeros(3, 0, dtype=torch.float64)).all()
