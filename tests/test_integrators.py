"""Integrators: convergence order as a log-log slope against tight references."""

import math

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

import torchfield as tf
from torchfield.integrators import DOP853, DOPRI5, RK4, Euler, ExplicitRK, Midpoint, get_integrator, integrate


def slope(dts, errors):
    return np.polyfit(np.log(dts), np.log(errors), 1)[0]


@pytest.mark.parametrize("integrator, order", [(Euler(), 1), (Midpoint(), 2), (RK4(), 4), (DOPRI5, 5)])
def test_order_on_a_nonautonomous_ode(integrator, order):
    # y' = -y + sin(3 t) y^2 / (1 + y^2): nonlinear and time-dependent, so the t argument is exercised
    f = lambda t, y: -y + math.sin(3 * t) * y**2 / (1 + y**2)  # noqa: E731
    ref = solve_ivp(lambda t, y: f(t, y), (0, 2), [1.5], method="DOP853", rtol=1e-14, atol=1e-15).y[0, -1]
    # halved steps from where each order is asymptotic, with errors well above rounding
    dts = [0.1, 0.05, 0.025, 0.0125] if order == 5 else [0.2, 0.1, 0.05, 0.025]
    errors = []
    for dt in dts:
        traj = integrate(lambda t, y: f(t, y), torch.tensor([1.5], dtype=torch.float64), dt=dt,
                         steps=round(2 / dt), method=integrator)
        errors.append(abs(traj[-1, 0].item() - ref))
    assert slope(dts, errors) == pytest.approx(order, abs=0.2)


@pytest.mark.parametrize("method, order", [("euler", 1), ("rk4", 4)])
def test_field_converges_at_the_integrators_order(method, order, float64):
    """A smooth 2D field against scipy's solve_ivp on the same right-hand side (rtol 1e-12)."""
    field = tf.NeuralField((6, 5), tf.MexicanHat(2.0, 1.0, 1.0, 2.0, radius=2), tau=0.5, rest=-0.2,
                           activation=tf.Sigmoid(beta=2.0), boundary="periodic")
    u0 = torch.linspace(-1, 1, 30).reshape(1, 6, 5)
    stim = 0.3 * torch.cos(torch.arange(30.0)).reshape(1, 6, 5)

    def rhs(t, y):
        with torch.no_grad():
            return field.derivative(torch.from_numpy(y).reshape(1, 6, 5), stim).flatten().numpy()

    ref = solve_ivp(rhs, (0, 1), u0.flatten().numpy(), rtol=1e-12, atol=1e-13, method="DOP853").y[:, -1]
    dts = [0.1, 0.05, 0.025, 0.0125] if order == 4 else [0.02, 0.01, 0.005, 0.0025]
    errors = []
    for dt in dts:
        u = u0.clone()
        with torch.no_grad():
            for _ in range(round(1 / dt)):
                u = field.step(u, stim, dt=dt, method=method)
        errors.append(np.abs(u.flatten().numpy() - ref).max())
    assert slope(dts, errors) == pytest.approx(order, abs=0.15)
    assert errors[-1] < (1e-9 if order == 4 else 1e-3)


def test_integrate_trajectory_and_bad_arguments():
    traj = integrate(lambda t, y: -y, torch.ones(2), dt=0.1, steps=10, method="rk4")
    assert traj.shape == (11, 2)
    torch.testing.assert_close(traj[-1], torch.full((2,), math.exp(-1.0)), rtol=1e-6, atol=0)
    with pytest.raises(ValueError, match="`method`"):
        get_integrator("dopri8")
    with pytest.raises(ValueError, match="`dt`"):
        integrate(lambda t, y: -y, torch.ones(2), dt=-0.1, steps=3)
    with pytest.raises(ValueError, match="`steps`"):
        integrate(lambda t, y: -y, torch.ones(2), dt=0.1, steps=-1)
    assert get_integrator("rk4").order == 4 and get_integrator(Euler()).order == 1


def test_integrators_are_stateless_and_differentiable():
    y0 = torch.tensor([0.7], dtype=torch.float64, requires_grad=True)
    rk4 = get_integrator("rk4")
    # d y(T) / d y0 for y' = -y is exp(-T), reproduced to RK4 accuracy through the graph
    y = y0
    for _ in range(10):
        y = rk4.step(lambda t, y: -y, 0.0, y, 0.1)
    (grad,) = torch.autograd.grad(y.sum(), y0)
    assert grad.item() == pytest.approx(math.exp(-1.0), rel=1e-6)
    assert torch.autograd.gradcheck(lambda y: rk4.step(lambda t, y: torch.sin(y) * y, 0.0, y, 0.3), (y0,))


def test_a_tableau_reproduces_rk4_and_refuses_a_malformed_one():
    classical = ExplicitRK("rk4-tableau", 4, a=[[], [0.5], [0.0, 0.5], [0.0, 0.0, 1.0]],
                           b=[1 / 6, 1 / 3, 1 / 3, 1 / 6], c=[0.0, 0.5, 0.5, 1.0])
    y = torch.tensor([[1.5, -0.3]], dtype=torch.float64)
    f = lambda t, y: -y + math.sin(3 * t) * y**2  # noqa: E731
    assert torch.allclose(classical.step(f, 0.1, y, 0.2), RK4().step(f, 0.1, y, 0.2), rtol=1e-15, atol=0)
    steps = torch.tensor([[0.1], [0.2]], dtype=torch.float64)  # per-sample steps, as event location uses
    both = DOPRI5.step(lambda t, y: -y, 0.0, y.expand(2, 2), steps)
    assert torch.allclose(both[1], DOPRI5.step(lambda t, y: -y, 0.0, y[0], 0.2), rtol=1e-15, atol=0)
    assert get_integrator("dopri5") is DOPRI5 and DOPRI5.order == 5
    assert [m.stages for m in (Euler(), Midpoint(), RK4(), DOPRI5, get_integrator("dop853"))] == [1, 2, 4, 6, 12]
    with pytest.raises(ValueError, match="Butcher tableau"):
        ExplicitRK("bad", 2, a=[[], [0.5, 0.5]], b=[0.0, 1.0], c=[0.0, 0.5])


def test_dop853_is_consistent_and_matches_scipy_on_one_step():
    method = get_integrator("dop853")
    assert isinstance(method, DOP853)
    # one step of y' = y errs from e^h by the ninth-order term: local order 9, global 8
    hs = [0.8, 0.4, 0.2]
    local = [abs(method.step(lambda t, y: y, 0.0, torch.ones(1, dtype=torch.float64), h).item() - math.exp(h))
             for h in hs]
    assert slope(hs, local) == pytest.approx(9, abs=0.3)
    assert method.order == 8 and len(method.a) == len(method.b) == len(method.c) == 12
    assert all(abs(sum(row) - c) < 1e-14 for row, c in zip(method.a, method.c))  # row sums are the nodes
    assert abs(sum(method.b) - 1.0) < 1e-14
    # one fixed step against scipy's own DOP853 forced to the same step
    f = lambda t, y: np.array([y[1], -np.sin(y[0])])  # noqa: E731
    solver = __import__("scipy.integrate", fromlist=["DOP853"]).DOP853(f, 0.0, [1.0, 0.0], 1.0, first_step=0.25,
                                                                       rtol=1e3, atol=1e3)
    solver.step()
    assert solver.t == pytest.approx(0.25, abs=1e-15)
    ours = method.step(lambda t, y: torch.stack([y[1], -torch.sin(y[0])]), 0.0, torch.tensor([1.0, 0.0],
                       dtype=torch.float64), 0.25)
    np.testing.assert_allclose(ours.numpy(), solver.y, rtol=0, atol=1e-15)
