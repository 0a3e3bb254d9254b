"""Timed stimuli and boosts, the history recorder and the steady-state stop, against closed forms."""

import math

import pytest
import torch

import torchfield as tf

F64 = torch.float64


def _linear(n=4, tau=0.2):
    # w = 0, h = 0: each cell is tau du/dt = -u + s, solvable by hand
    return tf.NeuralField(n, tf.ArrayKernel([0.0]), tau=tau, rest=0.0).double()


def test_a_timed_stimulus_drives_the_field_as_the_closed_form_says():
    field = _linear()
    pattern = torch.tensor([0.0, 1.0, 2.0, -1.0], dtype=F64)
    history = tf.run(field, field.initial_state(1), tf.Stimulus(pattern, [(0.5, 1.5)]), t_end=3.0, dt=0.01,
                     times=[0.5, 1.0, 1.5, 2.5])
    assert history.times.tolist() == pytest.approx([0.5, 1.0, 1.5, 2.5])
    rise = lambda t: 1 - math.exp(-(t - 0.5) / 0.2)  # noqa: E731
    expected = [0.0, rise(1.0), rise(1.5), rise(1.5) * math.exp(-1.0 / 0.2)]
    for k, value in enumerate(expected):
        torch.testing.assert_close(history.states[k, 0], value * pattern, rtol=1e-6, atol=1e-8)  # RK4 at dt / tau = 0.05
    torch.testing.assert_close(history.final, history.states[-1] * math.exp(-0.5 / 0.2), rtol=1e-6, atol=1e-8)  # RK4 at dt / tau = 0.05


def test_a_boost_is_homogeneous_and_stimuli_add():
    field = _linear(3)
    bump = torch.tensor([0.0, 1.0, 0.0], dtype=F64)
    schedule = tf.Schedule(tf.Stimulus(bump, [(0.0, 10.0)]), tf.Stimulus(0.5, [(0.0, 1.0), (2.0, 3.0)]))
    assert torch.equal(torch.as_tensor(schedule(0.5)), bump + 0.5) and torch.equal(schedule(1.5), bump)
    history = tf.run(field, field.initial_state(2), schedule, t_end=1.0, dt=0.01, every=50)
    assert history.times.tolist() == pytest.approx([0.5, 1.0]) and history.states.shape == (2, 2, 3)
    torch.testing.assert_close(history.final[0], (bump + 0.5) * (1 - math.exp(-1.0 / 0.2)), rtol=1e-6, atol=1e-8)  # RK4 at dt / tau = 0.05


def test_the_steady_state_stop_freezes_each_sample_when_its_rate_falls_below_tol():
    field = _linear(1, tau=0.5)
    drive = torch.tensor([[1.0], [4.0]], dtype=F64)  # two samples, two amplitudes
    tol = 0.01
    history = tf.run(field, field.initial_state(2), tf.Stimulus(drive, [(0.0, 100.0)]), t_end=20.0, dt=0.001, tol=tol)
    # |du/dt| = (s/tau) e^{-t/tau} < tol from t* = tau ln(s / (tau tol))
    for b, s in enumerate((1.0, 4.0)):
        t_star = 0.5 * math.log(s / (0.5 * tol))
        assert float(history.steady_at[b]) == pytest.approx(t_star, abs=0.002)
        rate = abs(float(s - history.final[b, 0])) / 0.5
        assert rate < tol and rate > 0.9 * tol  # frozen right where it became steady
    silent = tf.run(field, field.initial_state(1), None, t_end=1.0, dt=0.01, tol=tol)
    assert float(silent.steady_at[0]) == 0.0  # at rest from the start


def test_bad_schedules_and_runs_are_refused():
    with pytest.raises(ValueError, match="increasing order and not overlap"):
        tf.Stimulus(1.0, [(0.0, 2.0), (1.0, 3.0)])
    with pytest.raises(ValueError, match="increasing order and not overlap"):
        tf.Stimulus(1.0, [(2.0, 3.0), (0.0, 1.0)])
    with pytest.raises(ValueError, match="on < off"):
        tf.Stimulus(1.0, [(1.0, 1.0)])
    with pytest.raises(ValueError, match="`intervals`"):
        tf.Stimulus(1.0, [1.0, 2.0])
    with pytest.raises(TypeError, match="`pattern`"):
        tf.Stimulus("strong", [(0.0, 1.0)])
    with pytest.raises(TypeError, match="stimulus 0"):
        tf.Schedule((1.0, [(0.0, 1.0)]))
    field = _linear()
    u0 = field.initial_state(1)
    with pytest.raises(ValueError, match="not both"):
        tf.run(field, u0, None, t_end=1.0, dt=0.1, times=[0.5], every=2)
    with pytest.raises(ValueError, match="`times`"):
        tf.run(field, u0, None, t_end=1.0, dt=0.1, times=[2.0])
    with pytest.raises(ValueError, match="`t_end`"):
        tf.run(field, u0, None, t_end=0.01, dt=0.1)
    with pytest.raises(ValueError, match="`tol`"):
        tf.run(field, u0, None, t_end=1.0, dt=0.1, tol=-1.0)
    with pytest.raises(ValueError, match="`every`"):
        tf.run(field, u0, None, t_end=1.0, dt=0.1, every=0)


def test_a_run_ends_at_t_end_or_is_refused():
    field = _linear(8)
    u0 = torch.zeros(1, 8, dtype=torch.float64)
    history = tf.run(field, u0, None, t_end=0.9, dt=0.3, every=1)  # 0.9 / 0.3 is 2.9999999999999996: three steps
    assert history.times.tolist() == pytest.approx([0.3, 0.6, 0.9])
    with pytest.raises(ValueError, match=r"`t_end`=1.0 is not a whole number of steps of `dt`=0.3 .*0.9 or 1.2"):
        tf.run(field, u0, None, t_end=1.0, dt=0.3)
    with pytest.raises(ValueError, match="`tol`"):
        tf.run(field, u0, None, t_end=0.9, dt=0.3, tol=True)  # not taken as 1
