"""CartPole: physics against independent derivations, integration against scipy, invariants,
batching, gradients, dtype handling and input validation.

References used here are written from scratch in numpy, not copied from the library:

* Lagrangian of a cart (mass M, position x) carrying a pole of mass m whose centre of mass is
  at distance l from the pivot, angle theta from upright, positive toward +x:

      T = 1/2 (M + m) x_dot^2 + m l cos(theta) x_dot theta_dot + 1/2 I theta_dot^2
      V = m g l cos(theta)

  with I = m l^2 (point mass on a massless rod) or I = 4/3 m l^2 (uniform rod of half-length l,
  inertia about the pivot). The generalised forces are F on x and the cart-to-pole torque tau on
  theta (the cart cannot rotate, so the reaction torque does no virtual work). Lagrange gives

      [ M + m        m l cos ] [ x_dd  ]   [ F   + m l theta_dot^2 sin ]
      [ m l cos      I       ] [ th_dd ] = [ tau + m g l sin           ]

  solved here by Cramer's rule.
* Gymnasium's CartPole update (its cartpole.py), written out literally.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from plants import CartPole, wrap_angle

PARAMS = dict(M=1.0, m=0.1, l=0.5, g=9.81)
POLES = ("point", "rod")


# ----------------------------------------------------------------------------------------------
# independent references
# ----------------------------------------------------------------------------------------------

def lagrange_rhs(state, F, *, M, m, l, g, tau=0.0, pole="point"):
    """Vectorised numpy right-hand side of the Lagrangian equations above; state (..., 4)."""
    state = np.asarray(state, dtype=np.float64)
    x_dot, th, th_dot = state[..., 2], state[..., 1], state[..., 3]
    s, c = np.sin(th), np.cos(th)
    inertia = m * l**2 * (4.0 / 3.0 if pole == "rod" else 1.0)
    a11, a12, a22 = M + m, m * l * c, inertia
    b1 = F + m * l * th_dot**2 * s
    b2 = tau + m * g * l * s
    det = a11 * a22 - a12 * a12
    x_dd = (a22 * b1 - a12 * b2) / det
    th_dd = (a11 * b2 - a12 * b1) / det
    return np.stack([x_dot, th_dot, x_dd, th_dd], axis=-1)


def gymnasium_rhs(state, F, *, M, m, l, g):
    """Gymnasium's cartpole.py acceleration formulas (tau = 0), literally."""
    state = np.asarray(state, dtype=np.float64)
    x_dot, th, th_dot = state[..., 2], state[..., 1], state[..., 3]
    s, c = np.sin(th), np.cos(th)
    total = M + m
    temp = (F + m * l * th_dot**2 * s) / total
    th_acc = (g * s - c * temp) / (l * (4.0 / 3.0 - m * c**2 / total))
    x_acc = temp - m * l * th_acc * c / total
    return np.stack([x_dot, th_dot, x_acc, th_acc], axis=-1)


def energy_np(state, *, M, m, l, g, pole="point"):
    x_dot, th, th_dot = state[..., 2], state[..., 1], state[..., 3]
    inertia = m * l**2 * (4.0 / 3.0 if pole == "rod" else 1.0)
    return (0.5 * (M + m) * x_dot**2 + m * l * x_dot * th_dot * np.cos(th)
            + 0.5 * inertia * th_dot**2 + m * g * l * np.cos(th))


def reference(s0, F, T, *, pole, t_eval=None, rtol=1e-10, atol=1e-12, tau=0.0):
    """DOP853 solution of the Lagrangian ODE with a constant force."""
    sol = solve_ivp(lambda t, y: lagrange_rhs(y, F, pole=pole, tau=tau, **PARAMS), (0.0, T), s0,
                    method="DOP853", rtol=rtol, atol=atol, t_eval=t_eval)
    assert sol.success
    return sol.y.T


def slope(dts, errors):
    return np.polyfit(np.log(dts), np.log(errors), 1)[0]


def rollout(cp, s0, force, dt, T, method="rk4", every=None):
    """Fixed steps with a constant force; returns the states every `every` seconds (incl. t=0)."""
    s = torch.as_tensor(np.asarray(s0, dtype=np.float64))
    f = None if force is None else torch.as_tensor(np.asarray(force, dtype=np.float64))
    n = round(T / dt)
    k = n if every is None else round(every / dt)
    out = [s]
    with torch.no_grad():
        for i in range(n):
            s = cp.step(s, f, dt=dt, method=method)
            if (i + 1) % k == 0:
                out.append(s)
    return torch.stack(out).numpy()


# ----------------------------------------------------------------------------------------------
# 1. the equations of motion
# ----------------------------------------------------------------------------------------------

def random_states(n, seed):
    rng = np.random.default_rng(seed)
    states = np.column_stack([
        rng.uniform(-3, 3, n),                  # x
        rng.uniform(-math.pi, math.pi, n),      # theta, every quadrant
        rng.uniform(-3, 3, n),                  # x_dot
        rng.uniform(-8, 8, n),                  # theta_dot
    ])
    forces = rng.uniform(-9.5, 9.5, n)          # inside force_limit: no clipping
    return states, forces


@pytest.mark.parametrize("pole", POLES)
def test_derivative_matches_the_lagrangian(float64, pole):
    cp = CartPole(pole=pole, **PARAMS)
    states, forces = random_states(200, seed=1)
    got = cp.derivative(torch.tensor(states), torch.tensor(forces)).numpy()
    want = lagrange_rhs(states, forces, pole=pole, **PARAMS)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_rod_derivative_matches_gymnasium(float64):
    cp = CartPole(pole="rod", **PARAMS)
    states, forces = random_states(200, seed=2)
    got = cp.derivative(torch.tensor(states), torch.tensor(forces)).numpy()
    want = gymnasium_rhs(states, forces, **PARAMS)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    # and Gymnasium's formulas are the Lagrangian with I = 4/3 m l^2 (a check on the reference)
    np.testing.assert_allclose(want, lagrange_rhs(states, forces, pole="rod", **PARAMS), rtol=1e-12, atol=1e-12)


def test_point_and_rod_differ_in_inertia(float64):
    # the two models must really be different at a tilted state (guards against a silent fallback)
    s = torch.tensor([[0.0, 0.5, 0.0, 1.0]])
    point = CartPole(pole="point", **PARAMS).derivative(s)[0, 3].item()
    rod = CartPole(pole="rod", **PARAMS).derivative(s)[0, 3].item()
    assert abs(point - rod) > 1.0


@pytest.mark.parametrize("pole", POLES)
@pytest.mark.parametrize("tau", [0.7, -0.25])
def test_derivative_with_pole_torque_matches_the_lagrangian(float64, pole, tau):
    cp = CartPole(pole=pole, tau=tau, **PARAMS)
    states, forces = random_states(200, seed=3)
    got = cp.derivative(torch.tensor(states), torch.tensor(forces)).numpy()
    want = lagrange_rhs(states, forces, pole=pole, tau=tau, **PARAMS)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    # the torque reacts on the cart: upright at rest, x_dd = -tau cos / (l M) for the point mass
    # (eq. 3-9's "tau / (m l^2) on theta_dd alone" would give x_dd = 0)
    rest = cp.derivative(torch.zeros(1, 4))[0].numpy()
    inertia = (4.0 / 3.0 if pole == "rod" else 1.0)
    M, m, l = PARAMS["M"], PARAMS["m"], PARAMS["l"]
    expected_xdd = -tau * l * m / (m * l**2 * (M + m) * inertia - (m * l) ** 2) * 1.0
    assert rest[2] == pytest.approx(expected_xdd, rel=1e-12)
    assert np.sign(rest[2]) == -np.sign(tau) and np.sign(rest[3]) == np.sign(tau)


@pytest.mark.parametrize("pole", POLES)
def test_sign_conventions(float64, pole):
    cp = CartPole(pole=pole, **PARAMS)
    M, m, l, g = PARAMS["M"], PARAMS["m"], PARAMS["l"], PARAMS["g"]
    k = 4.0 / 3.0 if pole == "rod" else 1.0
    # positive force on a resting upright pole: cart accelerates to +x, pole falls back (theta_dd < 0)
    d = cp.derivative(torch.zeros(1, 4), torch.tensor([5.0]))[0]
    assert d[2].item() > 0 and d[3].item() < 0
    assert d[2].item() == pytest.approx(5.0 * k / (k * (M + m) - m), rel=1e-12)
    assert d[3].item() == pytest.approx(-5.0 / (l * (k * (M + m) - m)), rel=1e-12)
    # gravity: a pole tilted to +theta falls further; above horizontal it pushes the cart to -x,
    # below horizontal (cos < 0) to +x
    for theta in (0.05, 1.0, 2.5):
        d = cp.derivative(torch.tensor([[0.0, theta, 0.0, 0.0]]))[0]
        assert d[3].item() > 0
        assert np.sign(d[2].item()) == -np.sign(math.cos(theta))
        d_neg = cp.derivative(torch.tensor([[0.0, -theta, 0.0, 0.0]]))[0]
        assert d_neg[3].item() == pytest.approx(-d[3].item(), rel=1e-14)   # mirror symmetry
    # small angle: theta_dd ~ g (M + m) theta / (l (k (M + m) - m))
    d = cp.derivative(torch.tensor([[0.0, 1e-6, 0.0, 0.0]]))[0]
    assert d[3].item() == pytest.approx(g * (M + m) * 1e-6 / (l * (k * (M + m) - m)), rel=1e-9)
    # the kinematic rows are the velocities
    s = torch.tensor([[0.3, 0.2, -1.5, 2.5]])
    d = cp.derivative(s)[0]
    assert d[0].item() == -1.5 and d[1].item() == 2.5


@pytest.mark.parametrize("pole", POLES)
def test_momentum_and_work_with_torque_and_force(float64, pole):
    """dE/dt = F x_dot + tau theta_dot and dp/dt = F, p = (M+m) x_dot + m l cos theta_dot: the torque
    does work on the pole but is internal to cart+pole, so it never changes horizontal momentum."""
    M, m, l = PARAMS["M"], PARAMS["m"], PARAMS["l"]
    F, tau = 1.5, 0.2
    cp = CartPole(pole=pole, tau=tau, **PARAMS)
    s0 = np.array([[0.0, 0.4, 0.3, -0.5], [0.2, math.pi - 0.3, 0.0, 0.0]])
    traj = rollout(cp, s0, np.full(2, F), 0.005, 2.0)
    s1 = traj[-1]
    e0, e1 = (cp.energy(torch.tensor(s)).numpy() for s in (s0, s1))
    work = F * (s1[:, 0] - s0[:, 0]) + tau * (s1[:, 1] - s0[:, 1])
    assert np.abs(tau * (s1[:, 1] - s0[:, 1])).min() > 0.02       # the torque did real work
    np.testing.assert_allclose(e1 - e0, work, rtol=0, atol=5e-8)  # RK4 error at dt = 0.005: ~1.3e-8
    p = lambda s: (M + m) * s[:, 2] + m * l * np.cos(s[:, 1]) * s[:, 3]  # noqa: E731
    np.testing.assert_allclose(p(s1) - p(s0), F * 2.0, rtol=0, atol=5e-8)


@pytest.mark.parametrize("pole", POLES)
def test_energy_formula(float64, pole):
    cp = CartPole(pole=pole, **PARAMS)
    states, _ = random_states(50, seed=4)
    np.testing.assert_allclose(cp.energy(torch.tensor(states)).numpy(),
                               energy_np(states, pole=pole, **PARAMS), rtol=1e-13, atol=1e-13)


# ----------------------------------------------------------------------------------------------
# 2. integration against scipy, and convergence order
# ----------------------------------------------------------------------------------------------

TRAJ_STATES = np.array([
    [0.0, math.pi / 3, 0.0, 0.0],          # falls over and swings through the bottom
    [0.5, math.pi - 0.05, -0.3, 0.2],      # near hanging
    [-0.2, 0.1, 0.4, -0.6],                # near upright: falls and whirls round (theta to ~7.7 rad)
])


@pytest.mark.parametrize("pole", POLES)
def test_rk4_matches_solve_ivp_with_constant_force(float64, pole):
    """dt = 0.01 over 3 s against DOP853 (rtol 1e-10, atol 1e-12, itself good to ~1e-9).

    The bound is established, not guessed: RK4's global error is C dt^4 + O(dt^5), so
    (y_dt - y_dt/2) * 16/15 estimates it (Richardson). The measured error must equal that
    estimate to 10% (it does to 3-5%): the only discrepancy left is RK4's own truncation error.
    """
    cp = CartPole(pole=pole, **PARAMS)
    T, dt, every = 3.0, 0.01, 0.05
    forces = np.array([3.0, -2.0, 0.0])
    got = rollout(cp, TRAJ_STATES, forces, dt, T, every=every)
    half = rollout(cp, TRAJ_STATES, forces, dt / 2, T, every=every)
    ts = np.linspace(0.0, T, round(T / every) + 1)
    want = np.stack([reference(TRAJ_STATES[i], forces[i], T, pole=pole, t_eval=ts) for i in range(3)], 1)
    err = np.abs(got - want).max(axis=0)                    # (state, component), max over time
    estimate = (16.0 / 15.0) * np.abs(got - half).max(axis=0)
    assert (estimate > 1e-9).all()
    np.testing.assert_allclose(err, estimate, rtol=0.1, atol=1e-8)
    # absolute: the falling pole and the hanging pole stay within 1e-6 over 3 s; the whirling pole
    # (theta_dot up to 9 rad/s) within 5e-5
    assert err[:2].max() < 1e-6, err
    assert err[2].max() < 5e-5, err


FEEDBACK_LAWS = {
    # the brief's law: pushes the cart away from the lean (destabilising), mostly saturated
    "minus_10_theta": lambda x, th, xd, thd: -10.0 * th,
    # a PD law that catches a pole leaning to +theta by driving the cart under it
    "pd_catch": lambda x, th, xd, thd: 25.0 * th + 4.0 * thd + 0.5 * x + 1.0 * xd,
}


@pytest.mark.parametrize("pole", POLES)
@pytest.mark.parametrize("law", sorted(FEEDBACK_LAWS))
def test_rk4_matches_solve_ivp_with_state_feedback(float64, pole, law):
    """A state-dependent force, passed unclipped (the plant clips it to 10 N) and held over each
    step (zero-order hold, as `step` does). The reference integrates the same sampled system:
    one DOP853 solve per 0.01 s step, with the force computed from the reference's own state and
    clipped here.

    The bound is Richardson's again: a second run holds each sample of the force over two RK4
    half-steps, so both runs discretise the same sampled system and (y_dt - y_dt/2) * 16/15
    estimates the dt run's error."""
    feedback = FEEDBACK_LAWS[law]
    cp = CartPole(pole=pole, **PARAMS)
    T, dt = 2.0, 0.01
    s0 = np.array([[0.0, math.pi / 3, 0.0, 0.0], [0.5, math.pi - 0.05, -0.3, 0.2], [0.0, 0.3, 0.0, 0.0]])
    s = half = torch.tensor(s0)
    ref = s0.copy()
    err, estimate, clipped, free = np.zeros(len(s0)), np.zeros(len(s0)), 0, 0
    for _ in range(round(T / dt)):
        s = cp.step(s, feedback(*s.unbind(1)), dt=dt)
        a = feedback(*half.unbind(1))
        half = cp.step(cp.step(half, a, dt=dt / 2), a, dt=dt / 2)
        raw = feedback(*ref.T)
        clipped += int((np.abs(raw) > 10.0).sum())
        free += int((np.abs(raw) < 9.0).sum())
        f = np.clip(raw, -10.0, 10.0)
        ref = np.stack([
            solve_ivp(lambda t, y, f=f[i]: lagrange_rhs(y, f, pole=pole, **PARAMS), (0.0, dt), ref[i],
                      method="DOP853", rtol=1e-10, atol=1e-12).y[:, -1]
            for i in range(len(ref))
        ])
        err = np.maximum(err, np.abs(s.numpy() - ref).max(axis=1))
        estimate = np.maximum(estimate, (16.0 / 15.0) * np.abs(s.numpy() - half.numpy()).max(axis=1))
    assert clipped > 20 and free > 20          # both sides of the clip were exercised
    np.testing.assert_allclose(err, estimate, rtol=0.1, atol=1e-8)
    # measured (max over 2 s): point mass 1.8e-6 (-10 theta) and 4.3e-6 (PD, the pole released at
    # pi/3), rod <= 7.8e-7; the measured error is the Richardson estimate to 6%
    assert err.max() < 1e-5, err


CONVERGENCE_STATES = np.array([
    [0.0, math.pi - 0.3, 0.0, 0.0],
    [0.2, 0.4, 0.5, -1.0],
    [0.0, math.pi / 3, 0.0, 0.0],
    [0.5, math.pi - 0.05, -0.3, 0.2],
])
CONVERGENCE_FORCES = np.array([2.0, -1.0, 3.0, 1.0])


@pytest.mark.parametrize("pole", POLES)
@pytest.mark.parametrize("method, order, tol", [("rk4", 4, 0.3), ("euler", 1, 0.2)])
def test_convergence_order(float64, pole, method, order, tol):
    """Error (max over a shared 0.04 s grid and components) vs dt, over 1 s, against a tight DOP853.

    The whole-trajectory error is used: the final-state error alone is pre-asymptotic for the
    falling pole at these step sizes (its RK4 slope is 3.6 at T = 1 s)."""
    cp = CartPole(pole=pole, **PARAMS)
    T, dts = 1.0, [0.04, 0.02, 0.01, 0.005]
    ts = np.linspace(0.0, T, 26)
    want = np.stack([reference(CONVERGENCE_STATES[i], CONVERGENCE_FORCES[i], T, pole=pole, t_eval=ts,
                               rtol=1e-13, atol=1e-14) for i in range(len(CONVERGENCE_STATES))], 1)
    errors = np.array([
        np.abs(rollout(cp, CONVERGENCE_STATES, CONVERGENCE_FORCES, dt, T, method=method, every=0.04)
               - want).max(axis=(0, 2))
        for dt in dts
    ])                                                 # (len(dts), n_states)
    slopes = [slope(dts, errors[:, i]) for i in range(errors.shape[1])]
    for i, sl in enumerate(slopes):
        assert sl == pytest.approx(order, abs=tol), (i, slopes, errors[:, i])
    if method == "rk4":
        assert errors[-1].max() < 5e-8          # measured 2.7e-8 (point), 1.3e-8 (rod) at dt = 0.005
    else:
        assert errors[-1].max() < 0.5           # measured 0.31 (point), 0.15 (rod)


# ----------------------------------------------------------------------------------------------
# 3. energy conservation
# ----------------------------------------------------------------------------------------------

# swings of at most ~0.5 rad about hanging
GENTLE = np.array([[0.0, math.pi - 0.3, 0.0, 0.0], [0.3, math.pi - 0.2, 1.0, -0.5], [0.0, math.pi - 0.5, 0.3, 0.4]])
# large swings, and poles released near upright that fall through the bottom at ~7.7 rad/s
LARGE = np.array([[0.0, math.pi - 1.0, 0.2, 0.5], [0.3, math.pi - 0.5, 1.0, -2.0],
                  [0.0, math.pi / 3, 0.0, 0.0], [0.0, 0.2, 0.0, 1.0]])


def energy_drift(cp, s0, dt, T):
    """max_t |E(t) - E(0)| / |E(0)| per sample, with F = tau = 0."""
    s = torch.tensor(s0)
    e0 = cp.energy(s)
    drift = torch.zeros_like(e0)
    with torch.no_grad():
        for _ in range(round(T / dt)):
            s = cp.step(s, None, dt=dt)
            drift = torch.maximum(drift, (cp.energy(s) - e0).abs())
    return (drift / e0.abs()).numpy()


@pytest.mark.parametrize("pole", POLES)
def test_energy_drift_converges_at_rk4_order(float64, pole):
    """The energy error of RK4 is O(dt^4); on near-harmonic swings its dt^4 coefficient nearly
    averages out (for a linear oscillator RK4's energy error is O(dt^5) exactly), so the fitted
    slope lies between 4 and 5 here."""
    cp = CartPole(pole=pole, **PARAMS)
    s0 = np.concatenate([GENTLE, LARGE])
    assert np.abs(energy_np(s0, pole=pole, **PARAMS)).min() > 0.05   # relative drift well defined
    dts = [0.04, 0.02, 0.01, 0.005]
    drift = np.array([energy_drift(cp, s0, dt, 2.0) for dt in dts])
    slopes = [slope(dts, drift[:, i]) for i in range(len(s0))]
    for i, sl in enumerate(slopes):
        assert 3.7 <= sl <= 5.3, (i, slopes, drift[:, i])


@pytest.mark.parametrize("pole", POLES)
def test_energy_drift_bound_at_dt_0_005(float64, pole):
    """Relative drift over 5 s at dt = 0.005 (measured: gentle <= 4.3e-10, large <= 1.2e-8)."""
    cp = CartPole(pole=pole, **PARAMS)
    gentle = energy_drift(cp, GENTLE, 0.005, 5.0)
    assert gentle.max() < 1e-9, gentle
    large = energy_drift(cp, LARGE, 0.005, 5.0)
    assert large.max() < 3e-8, large
    # and the motion is real: energy is conserved while theta moves a lot
    s = rollout(cp, GENTLE, None, 0.005, 5.0, every=0.05)
    assert np.ptp(s[:, :, 1], axis=0).min() > 0.3


# ----------------------------------------------------------------------------------------------
# 4. clipping and wrapping
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("pole", POLES)
def test_force_is_clipped_at_force_limit(float64, pole):
    cp = CartPole(pole=pole, **PARAMS)              # force_limit = 10
    states, _ = random_states(8, seed=5)
    s = torch.tensor(states)
    full = lambda f: cp.derivative(s, torch.full((8,), f))  # noqa: E731
    assert torch.equal(full(100.0), full(10.0))
    assert torch.equal(full(-1e6), full(-10.0))
    assert not torch.equal(full(9.0), full(10.0))
    np.testing.assert_allclose(full(100.0).numpy(), lagrange_rhs(states, 10.0, pole=pole, **PARAMS),
                               rtol=1e-12, atol=1e-12)
    # a custom limit
    cp2 = CartPole(pole=pole, force_limit=3.0, **PARAMS)
    assert torch.equal(cp2.derivative(s, torch.full((8,), 7.0)), cp.derivative(s, torch.full((8,), 3.0)))
    # force(): the clipped value
    assert cp.force(torch.tensor([-20.0, 4.0, 20.0]), 3).tolist() == [-10.0, 4.0, 10.0]


def test_wrap_maps_x_into_the_track_and_leaves_the_rest(float64):
    plain = CartPole(**PARAMS)
    wrapped = CartPole(wrap=5.0, **PARAMS)
    x = torch.tensor([-23.7, -15.0, -5.0, -4.999, 0.0, 3.2, 4.999, 5.0, 7.5, 15.0, 101.3])
    s = torch.stack([x, torch.linspace(-2, 2, 11), torch.linspace(-3, 3, 11), torch.linspace(1, -1, 11)], 1)
    a = torch.linspace(-8, 8, 11)
    u = plain.step(s, a, dt=0.02)
    w = wrapped.step(s, a, dt=0.02)
    assert torch.equal(w[:, 1:], u[:, 1:])
    assert bool(((w[:, 0] >= -5.0) & (w[:, 0] < 5.0)).all()), w[:, 0]
    # same position modulo the track length 10
    np.testing.assert_allclose(np.remainder(u[:, 0].numpy() + 5.0, 10.0) - 5.0, w[:, 0].numpy(), atol=1e-12)
    k = (u[:, 0] - w[:, 0]) / 10.0
    np.testing.assert_allclose(k.numpy(), np.round(k.numpy()), atol=1e-12)
    # the boundary: x = 5 maps to -5, x = -5 stays
    edge = wrapped.post_step(torch.tensor([[5.0, 0, 0, 0], [-5.0, 0, 0, 0], [15.0, 0, 0, 0]]))
    assert edge[:, 0].tolist() == [-5.0, -5.0, -5.0]
    # wrap inside the physics would change the dynamics: the wrapped state's derivative is the same
    assert torch.equal(plain.derivative(w, a)[:, 1:], plain.derivative(u, a)[:, 1:])


def test_wrap_just_below_the_lower_edge(float64):
    cp = CartPole(wrap=5.0, **PARAMS)
    x = float(np.nextafter(-5.0, -np.inf))
    out = cp.post_step(torch.tensor([[x, 0.0, 0.0, 0.0]]))[0, 0].item()
    assert -5.0 <= out < 5.0, out


def test_wrap_angle(float64):
    pi = math.pi
    theta = torch.tensor([0.0, 0.5, -0.5, pi, -pi, 3 * pi, -3 * pi, 2 * pi, 1.5 * pi, -1.5 * pi, 7.0, -7.0, 100.0])
    w = wrap_angle(theta)
    assert bool(((w > -pi) & (w <= pi)).all()), w
    # equal modulo 2 pi
    k = (theta - w) / (2 * pi)
    np.testing.assert_allclose(k.numpy(), np.round(k.numpy()), atol=1e-12)
    assert w[3].item() == pi and w[4].item() == pi                   # -pi maps to +pi
    assert w[8].item() == pytest.approx(-0.5 * pi, abs=1e-15)
    assert w[9].item() == pytest.approx(0.5 * pi, abs=1e-15)
    assert w[10].item() == pytest.approx(7.0 - 2 * pi, abs=1e-15)
    # identity inside the range, differentiable with slope 1
    t = torch.tensor([0.3, -2.0, 3.0], requires_grad=True)
    out = wrap_angle(t)
    assert torch.allclose(out, t.detach(), atol=1e-15, rtol=0)
    out.sum().backward()
    assert t.grad.tolist() == [1.0, 1.0, 1.0]
    # float32 keeps its dtype and range
    w32 = wrap_angle(torch.tensor([4.0, -4.0, 10.0], dtype=torch.float32))
    assert w32.dtype == torch.float32
    np.testing.assert_allclose(w32.numpy(), [4.0 - 2 * pi, 2 * pi - 4.0, 10.0 - 4 * pi], atol=1e-6)


def test_wrap_angle_just_above_pi(float64):
    theta = float(np.nextafter(math.pi, 4.0))
    out = wrap_angle(torch.tensor([theta])).item()
    assert -math.pi < out <= math.pi, out


# ----------------------------------------------------------------------------------------------
# 5. batching
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("pole", POLES)
@pytest.mark.parametrize("method", ["rk4", "euler", "midpoint"])
def test_batch_equals_one_at_a_time(float64, pole, method):
    cp = CartPole(pole=pole, wrap=2.0, tau=0.1, **PARAMS)
    states, _ = random_states(5, seed=6)
    s = torch.tensor(states)
    a = torch.tensor([-12.0, -3.0, 0.0, 4.5, 30.0])          # two of them clipped
    batched = s
    singles = [s[i:i + 1] for i in range(5)]
    for _ in range(20):
        batched = cp.step(batched, a, dt=0.02, method=method)
        singles = [cp.step(singles[i], a[i:i + 1], dt=0.02, method=method) for i in range(5)]
    assert torch.equal(batched, torch.cat(singles))
    assert torch.equal(cp.energy(batched), torch.cat([cp.energy(x) for x in singles]))
    assert not torch.equal(batched[0], batched[1])
    # (B, 1) actions are the same as (B,), and one action broadcasts over the batch
    assert torch.equal(cp.step(s, a[:, None], dt=0.02), cp.step(s, a, dt=0.02))
    assert torch.equal(cp.step(s, torch.tensor([2.0]), dt=0.02), cp.step(s, torch.full((5,), 2.0), dt=0.02))
    assert torch.equal(cp.step(s, torch.tensor(2.0), dt=0.02), cp.step(s, torch.full((5,), 2.0), dt=0.02))
    assert torch.equal(cp.step(s, None, dt=0.02), cp.step(s, torch.zeros(5), dt=0.02))


# ----------------------------------------------------------------------------------------------
# 6. gradients
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("pole", POLES)
def test_gradcheck_wrt_state_and_action(float64, pole):
    cp = CartPole(pole=pole, tau=0.2, wrap=5.0, **PARAMS)
    states, _ = random_states(3, seed=7)
    s = torch.tensor(states, requires_grad=True)
    a = torch.tensor([1.0, -4.0, 7.0], requires_grad=True)    # inside the limit: smooth
    assert torch.autograd.gradcheck(lambda s, a: cp.step(s, a, dt=0.05), (s, a))
    assert torch.autograd.gradgradcheck(lambda s, a: cp.step(s, a, dt=0.05), (s, a))
    # through several steps
    def roll(s):
        for _ in range(5):
            s = cp.step(s, a.detach(), dt=0.05)
        return s
    assert torch.autograd.gradcheck(roll, (s,))
    # beyond the limit the force has no gradient
    a_out = torch.tensor([20.0, -30.0, 5.0], requires_grad=True)
    cp.step(s.detach(), a_out, dt=0.05)[:, 2].sum().backward()
    assert a_out.grad[0].item() == 0.0 and a_out.grad[1].item() == 0.0 and a_out.grad[2].item() > 0.0


@pytest.mark.parametrize("pole", POLES)
def test_gradcheck_wrt_physical_parameters(float64, pole):
    states, _ = random_states(3, seed=8)
    s = torch.tensor(states)
    a = torch.tensor([1.0, -4.0, 7.0])
    names = ("M", "m", "l", "g", "tau")
    cp = CartPole(pole=pole, tau=0.3, **PARAMS)

    def step_with(*values):
        for name, value in zip(names, values):
            setattr(cp, name, value)                # assigning to a registered buffer replaces it
        return cp.step(s, a, dt=0.05)

    inputs = tuple(getattr(cp, n).detach().clone().requires_grad_(True) for n in names)
    assert torch.autograd.gradcheck(step_with, inputs)
    assert set(dict(cp.named_buffers())) >= set(names)     # still buffers


@pytest.mark.parametrize("pole", POLES)
def test_buffer_requires_grad_gives_finite_difference_gradient(float64, pole):
    states, _ = random_states(4, seed=9)
    s = torch.tensor(states)
    a = torch.tensor([1.0, -2.0, 3.0, 0.5])

    def loss(cp):
        x = s
        for _ in range(10):
            x = cp.step(x, a, dt=0.02)
        return (x**2).sum()

    for name in ("m", "l", "M"):
        cp = CartPole(pole=pole, **PARAMS)
        getattr(cp, name).requires_grad_(True)
        loss(cp).backward()
        grad = getattr(cp, name).grad.item()
        h = 1e-6
        with torch.no_grad():
            vals = []
            for sign in (1, -1):
                p = dict(PARAMS)
                p[name] += sign * h
                vals.append(loss(CartPole(pole=pole, **p)).item())
        fd = (vals[0] - vals[1]) / (2 * h)
        assert grad == pytest.approx(fd, rel=1e-6, abs=1e-8), name
        assert abs(grad) > 1e-3


# ----------------------------------------------------------------------------------------------
# 7. dtype and state_dict
# ----------------------------------------------------------------------------------------------

def test_to_float64_converts_buffers_and_state_dict():
    cp = CartPole(M=1.2, m=0.15, l=0.6, g=9.8, force_limit=12.0, tau=0.05)
    assert torch.get_default_dtype() == torch.float32
    assert all(b.dtype == torch.float32 for b in cp.buffers())
    sd = cp.state_dict()
    assert set(sd) == {"M", "m", "l", "g", "force_limit", "tau"}
    assert {k: round(v.item(), 6) for k, v in sd.items()} == \
        {"M": 1.2, "m": 0.15, "l": 0.6, "g": 9.8, "force_limit": 12.0, "tau": 0.05}
    # float32 stepping works and agrees with float64 to float32 precision
    s32 = torch.tensor([[0.1, 0.3, -0.2, 0.5]])
    out32 = cp.step(s32, torch.tensor([2.0]), dt=0.01)
    assert out32.dtype == torch.float32
    cp64 = cp.to(torch.float64)
    assert cp64 is cp
    assert all(b.dtype == torch.float64 for b in cp.buffers())
    assert cp.M.item() == pytest.approx(1.2, rel=1e-7)
    out64 = cp.step(s32.double(), torch.tensor([2.0], dtype=torch.float64), dt=0.01)
    assert out64.dtype == torch.float64
    np.testing.assert_allclose(out32.numpy(), out64.numpy(), rtol=1e-6, atol=1e-6)
    with pytest.raises(TypeError, match="`state`"):
        cp.step(s32, None, dt=0.01)
    # load_state_dict carries the physics
    other = CartPole().double()
    other.load_state_dict(cp.state_dict())
    s = torch.tensor([[0.1, 0.3, -0.2, 0.5]], dtype=torch.float64)
    assert torch.equal(other.derivative(s, torch.tensor([3.0], dtype=torch.float64)),
                       cp.derivative(s, torch.tensor([3.0], dtype=torch.float64)))
    # .double() / .float() round trip
    assert cp.float().M.dtype == torch.float32


# ----------------------------------------------------------------------------------------------
# 8. bad input
# ----------------------------------------------------------------------------------------------

@pytest.fixture
def cp64(float64):
    return CartPole(**PARAMS)


@pytest.mark.parametrize("shape", [(4,), (2, 3), (2, 5), (1, 4, 1)])
def test_bad_state_shape(cp64, shape):
    with pytest.raises(ValueError, match=r"`state` must have shape \(B, 4\)"):
        cp64.step(torch.zeros(shape), None, dt=0.01)


def test_bad_state_type_dtype_and_values(cp64):
    with pytest.raises(TypeError, match="`state` has dtype torch.float32"):
        cp64.step(torch.zeros(2, 4, dtype=torch.float32), None, dt=0.01)
    with pytest.raises(TypeError, match="`state` must be a torch.Tensor"):
        cp64.step([[0.0, 0.0, 0.0, 0.0]], None, dt=0.01)
    for bad in (float("nan"), float("inf")):
        s = torch.zeros(3, 4)
        s[1, 2] = bad
        with pytest.raises(ValueError, match="`state` holds 1 NaN or infinite"):
            cp64.step(s, None, dt=0.01)


@pytest.mark.parametrize("dt", [0.0, -0.01, float("nan"), float("inf"), torch.tensor(-1.0)])
def test_bad_dt_value(cp64, dt):
    with pytest.raises(ValueError, match="`dt` must be positive and finite"):
        cp64.step(torch.zeros(1, 4), None, dt=dt)


@pytest.mark.parametrize("dt", ["0.01", True, None])
def test_bad_dt_type(cp64, dt):
    with pytest.raises(TypeError, match="`dt`"):
        cp64.step(torch.zeros(1, 4), None, dt=dt)


def test_bad_method(cp64):
    with pytest.raises(ValueError, match="`method`"):
        cp64.step(torch.zeros(1, 4), None, dt=0.01, method="dopri8")


@pytest.mark.parametrize("name", ["M", "m", "l", "g", "force_limit"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
def test_non_positive_constants(float64, name, value):
    with pytest.raises(ValueError, match=re.escape(f"`{name}` must be positive")):
        CartPole(**{name: value})


@pytest.mark.parametrize("name", ["M", "m", "l", "g", "force_limit"])
def test_non_numeric_constants(float64, name):
    with pytest.raises(TypeError, match=re.escape(f"`{name}`")):
        CartPole(**{name: "1.0"})
    with pytest.raises(TypeError, match=re.escape(f"`{name}`")):
        CartPole(**{name: True})


def test_bad_pole_and_wrap(float64):
    with pytest.raises(ValueError, match="`pole` must be one of 'point', 'rod'"):
        CartPole(pole="uniform")
    for wrap in (0.0, -5.0, float("nan")):
        with pytest.raises(ValueError, match="`wrap`"):
            CartPole(wrap=wrap)


@pytest.mark.parametrize("shape", [(3,), (2,), (3, 1), (4, 2)])
def test_action_of_wrong_batch_size(cp64, shape):
    with pytest.raises(ValueError, match=r"`action` must have shape \(B,\) or \(B, 1\) with B=4"):
        cp64.step(torch.zeros(4, 4), torch.ones(shape), dt=0.01)


def test_python_float_action(cp64):
    s = torch.tensor([[0.0, 0.2, 0.0, 0.0], [0.0, -0.2, 0.0, 0.0]])
    assert torch.equal(cp64.step(s, 3.0, dt=0.01), cp64.step(s, torch.tensor(3.0), dt=0.01))


def test_nan_action_is_rejected(cp64):
    with pytest.raises(ValueError, match="`action`"):
        cp64.step(torch.zeros(2, 4), torch.tensor([1.0, float("nan")]), dt=0.01)


def test_nan_tau_is_rejected(float64):
    with pytest.raises(ValueError, match="`tau`"):
        CartPole(tau=float("nan"))


@pytest.mark.parametrize("pole", ["point", "rod"])
@pytest.mark.parametrize("tau", [0.0, 0.3])
def test_fused_rates_equal_the_tensor_formulas(float64, pole, tau):
    """The fused float-coefficient stages and the tensor-buffer ones are the same equations."""
    cp = CartPole(pole=pole, tau=tau)
    g = torch.Generator().manual_seed(3)
    state = torch.randn(64, 4, generator=g)
    force = 15.0 * torch.randn(64, generator=g)  # some beyond the limit: both clip the same way
    fused = cp.with_input(force, 64)(state)
    tensor = cp._rates_tensor(cp.force(force, 64))(state)
    torch.testing.assert_close(fused, tensor, rtol=1e-13, atol=1e-12)
    cp.m.requires_grad_(True)  # a constant that needs a gradient takes the tensor path
    torch.testing.assert_close(cp.derivative(state, force), tensor, rtol=1e-13, atol=1e-12)
