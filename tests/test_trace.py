"""The memory trace: closed-form build-up and decay, holding while silent, its input, bad arguments."""

import math

import pytest
import torch

import torchfield as tf

F64 = torch.float64


def _run(trace, p, activity, steps, dt, method):
    for _ in range(steps):
        p = trace.step(p, activity, dt=dt, method=method)
    return p


@pytest.mark.parametrize("method, tol", [("rk4", 1e-9), ("euler", 2e-3)])
def test_the_trace_builds_and_decays_as_the_closed_form_says(method, tol):
    trace = tf.MemoryTrace(6, tau_build=0.4, tau_decay=3.0, dtype=F64)
    activity = torch.zeros(2, 6, dtype=F64)
    activity[:, 2] = 0.9  # one active cell, at 0.9
    p = _run(trace, trace.initial_state(2), activity, 100, 0.01, method)  # 1 s of build-up
    built = 0.9 * (1 - math.exp(-1.0 / 0.4))
    torch.testing.assert_close(p[:, 2], torch.full((2,), built, dtype=F64), rtol=tol, atol=tol)
    assert torch.equal(p[:, [0, 1, 3, 4, 5]], torch.zeros(2, 5, dtype=F64))  # nothing where nothing fired
    moved = torch.zeros(2, 6, dtype=F64)
    moved[:, 4] = 0.9  # the activity moves elsewhere: the old place decays, the new one builds
    q = _run(trace, p, moved, 200, 0.01, method)  # 2 s
    torch.testing.assert_close(q[:, 2], p[:, 2] * math.exp(-2.0 / 3.0), rtol=tol, atol=tol)
    torch.testing.assert_close(q[:, 4], torch.full((2,), 0.9 * (1 - math.exp(-2.0 / 0.4)), dtype=F64),
                               rtol=tol, atol=tol)


def test_a_silent_field_holds_its_trace_and_each_sample_is_its_own():
    trace = tf.MemoryTrace(5, tau_build=0.2, tau_decay=1.0, dtype=F64)
    p = torch.rand(2, 5, dtype=F64)
    activity = torch.zeros(2, 5, dtype=F64)
    activity[1, 0] = 1.0  # sample 0 is silent, sample 1 is active at cell 0
    q = trace.step(p, activity, dt=0.1)
    assert torch.equal(q[0], p[0])  # held
    assert bool((q[1, 1:] < p[1, 1:]).all()) and q[1, 0] > p[1, 0]  # decays elsewhere, builds toward 1 at 0


def test_the_trace_feeds_back_through_its_kernel():
    p = torch.zeros(1, 9, dtype=F64)
    p[0, 4] = 1.0
    plain = tf.MemoryTrace(9, 0.2, 1.0, amplitude=2.0, dtype=F64)
    torch.testing.assert_close(plain.input(p), 2.0 * p)
    spread = tf.MemoryTrace(9, 0.2, 1.0, amplitude=2.0, kernel=tf.Gaussian(1.0, 1.0, radius=2, normalized=True),
                            dtype=F64)
    w = tf.Gaussian(1.0, 1.0, radius=2, normalized=True).double().weight(1).detach()
    torch.testing.assert_close(spread.input(p)[0, 2:7], 2.0 * w)
    assert float(spread.input(p).detach().sum()) == pytest.approx(2.0)


def test_the_spreading_operator_is_built_once_and_rebuilt_when_the_kernel_changes():
    trace = tf.MemoryTrace(9, 0.2, 1.0, kernel=tf.Gaussian(1.0, 1.0, radius=2), dtype=F64)
    p = torch.rand(2, 9, dtype=F64)
    with torch.no_grad():
        first = trace.input(p)
        operator = trace.spread._memo["spread"][2]
        torch.testing.assert_close(trace.input(p), first)
        assert trace.spread._memo["spread"][2] is operator  # reused over a long run
        trace.kernel.amplitude.fill_(3.0)
        torch.testing.assert_close(trace.input(p), 3.0 * first)  # a changed kernel is seen


def test_gradients_reach_the_traces_kernel():
    trace = tf.MemoryTrace(9, 0.2, 1.0, kernel=tf.Gaussian(1.0, 1.0, radius=2), dtype=F64)
    p = torch.rand(1, 9, dtype=F64)
    trace.input(p).sum().backward()
    assert trace.kernel.amplitude.grad is not None and float(trace.kernel.amplitude.grad) > 0


def test_a_trace_kernel_wider_than_the_grid_is_refused():
    with pytest.raises(ValueError, match="`radius`=9 cells is wider"):
        tf.MemoryTrace(9, 0.2, 1.0, kernel=tf.Gaussian(1.0, 1.0, radius=9))
    ring = tf.MemoryTrace(10, 0.2, 1.0, kernel=tf.Gaussian(1.0, 1.0), boundary="periodic", dtype=F64)
    assert ring.spread.radius == 5  # radius=None spans the ring, the opposite cell once
    one = torch.zeros(1, 10, dtype=F64)
    one[0, 0] = 1.0
    w = tf.Gaussian(1.0, 1.0).double().weight(1, 1.0, 5).detach()
    expected = torch.cat([w[5:], w[1:5]])  # offsets 0..5 then -4..-1 around the ring
    torch.testing.assert_close(ring.input(one)[0].detach(), expected)


def test_a_field_with_a_trace_is_preactivated_where_it_was_active():
    field = tf.NeuralField(21, tf.MexicanHat(1.0, 1.0, 0.5, 4.0, radius=10), tau=0.1, rest=-1.0,
                           activation=tf.Sigmoid(beta=4.0)).double()
    trace = tf.MemoryTrace(21, tau_build=0.5, tau_decay=10.0, amplitude=0.8, dtype=F64)
    u, p = field.initial_state(1), trace.initial_state(1)
    bump = torch.exp(-0.5 * ((torch.arange(21, dtype=F64) - 6) / 1.5) ** 2)[None] * 3.0
    with torch.no_grad():
        for _ in range(200):  # 2 s with a stimulus at cell 6: the trace builds there
            u = field.step(u, bump + trace.input(p), dt=0.01)
            p = trace.step(p, field.activation(u), dt=0.01)
    assert int(p.argmax()) == 6 and float(p[0, 6]) > 0.5
    assert float(trace.input(p)[0, 6]) > 10 * float(trace.input(p)[0, 15])  # primed at 6, not elsewhere


def test_bad_trace_arguments_are_refused():
    for name, kwargs in (("tau_build", {"tau_build": 0.0}), ("tau_decay", {"tau_decay": -1.0}),
                         ("tau_build", {"tau_build": math.nan})):
        args = {"tau_build": 0.2, "tau_decay": 1.0, **kwargs}
        with pytest.raises(ValueError, match=f"`{name}`"):
            tf.MemoryTrace(5, **args)
    with pytest.raises(TypeError, match="`kernel`"):
        tf.MemoryTrace(5, 0.2, 1.0, kernel="gaussian")
    trace = tf.MemoryTrace(5, 0.2, 1.0)
    with pytest.raises(ValueError, match="`activity`"):
        trace.step(trace.initial_state(1), torch.zeros(1, 4), dt=0.1)
    with pytest.raises((ValueError, TypeError), match="`dt`"):
        trace.step(trace.initial_state(1), torch.zeros(1, 5), dt=-0.1)


def test_a_trace_step_longer_than_its_time_constants_is_refused():
    trace = tf.MemoryTrace(4, tau_build=0.1, tau_decay=2.0, dtype=F64)
    p, activity = trace.initial_state(1), torch.ones(1, 4, dtype=F64)
    assert float(trace.step(p, activity, dt=0.1).max()) == pytest.approx(1.0)  # at tau_build: at most the target
    with pytest.raises(ValueError, match="`dt`=2.0 is longer than the trace's `tau_build`=0.1"):
        trace.step(p, activity, dt=2.0)  # Euler would take the trace to 20
    slow_decay = tf.MemoryTrace(4, tau_build=1.0, tau_decay=0.5, dtype=F64)
    with pytest.raises(ValueError, match="`tau_decay`"):
        slow_decay.step(p, activity, dt=0.8)


def test_activity_that_is_not_finite_makes_its_samples_trace_nan_and_no_other():
    trace = tf.MemoryTrace(3, tau_build=0.2, tau_decay=1.0, dtype=F64)
    p = torch.full((3, 3), 0.5, dtype=F64)
    activity = torch.tensor([[1.0, 0.0, 0.0], [math.nan, 0.0, 0.0], [0.0, -math.inf, 0.0]], dtype=F64)
    with tf.no_validation():
        q = trace.step(p, activity, dt=0.1)
    assert torch.isfinite(q[0]).all() and torch.isnan(q[1:]).all()
