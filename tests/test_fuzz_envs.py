"""Property tests of the environments' ``reset``/``step`` and of ``torchfield.schedule.run``.

Every call either refuses its input with a ValueError/TypeError naming the argument, or
returns what its contract says: observations of the space's shape and dtype, finite while
the episode runs, rewards that are finite numbers, bool flags; ``run`` ends at ``t_end``
exactly, records at the times it promises, and equals the same steps taken one by one.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from plants.envs import CartPoleEnv, CartPoleVectorEnv, WalkerEnv, WalkerStrideEnv
from torchfield import Gaussian, NeuralField
from torchfield.schedule import Schedule, Stimulus, run

FUZZ = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SLOW = settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
EDGE = [math.nan, math.inf, -math.inf, 0.0, -1e300, 1e300]
numbers = st.one_of(st.floats(-20.0, 20.0), st.sampled_from(EDGE))
actions = st.one_of(
    numbers.map(lambda a: np.array([a], dtype=np.float32)),
    numbers.map(lambda a: np.array([a], dtype=np.float64)),
    numbers,
    st.sampled_from([None, "1.0", [0.1, 0.2], np.zeros(3, dtype=np.float32), np.array([1 + 2j]), True]),
)
seeds = st.one_of(st.none(), st.integers(0, 2**32 - 1), st.sampled_from([-1, 2**70, 1.5, "3"]))


def refused(fn, names):
    """``fn()``, or ``None`` after a ValueError/TypeError whose message names one of ``names``."""
    try:
        return fn()
    except (ValueError, TypeError) as error:
        assert any(f"`{n}" in str(error) for n in names), f"names none of {names}: {error}"
        return None


def check_step(env, out, single=True):
    obs, reward, terminated, truncated, info = out
    assert obs.shape == env.observation_space.shape and obs.dtype == env.observation_space.dtype
    assert isinstance(info, dict)
    if single:
        assert isinstance(terminated, bool) and isinstance(truncated, bool) and isinstance(reward, float)
        assert math.isfinite(reward)
        if not terminated:
            assert np.isfinite(obs).all()  # a running episode never shows NaN as a state
    else:
        assert terminated.dtype == bool and truncated.dtype == bool and np.isfinite(reward).all()


def play(env, actions):
    """Step a single environment through ``actions`` until its episode ends; each step's output
    obeys the contract or its action is refused naming it."""
    for action in actions:
        out = refused(lambda a=action: env.step(a), ["action"])
        if out is None:
            continue
        check_step(env, out)
        if out[2] or out[3]:
            break


@FUZZ
@given(seeds, st.lists(actions, min_size=1, max_size=6), st.sampled_from([None, "upright", "bounds"]))
def test_cartpole_env_steps_or_refuses(seed, steps, termination):
    env = refused(lambda: CartPoleEnv(termination=termination), ["termination"])
    if env is None:
        return
    start = refused(lambda: env.reset(seed=seed), ["seed"])
    if start is None:
        return
    assert np.isfinite(start[0]).all()
    play(env, steps)


@FUZZ
@given(st.integers(1, 4), seeds, st.lists(st.one_of(numbers, st.sampled_from([math.nan])), min_size=1, max_size=4),
       st.sampled_from(["batch", "single", "wrong"]))
def test_cartpole_vector_env_steps_or_refuses(n, seed, values, layout):
    env = CartPoleVectorEnv(n)
    if refused(lambda: env.reset(seed=seed), ["seed"]) is None:
        return
    for value in values:
        action = {"batch": np.full((n, 1), value, dtype=np.float32), "single": np.float32(value),
                  "wrong": np.zeros((n + 1, 1), dtype=np.float32)}[layout]
        out = refused(lambda a=action: env.step(a), ["action", "actions"])
        if out is None:
            continue
        check_step(env, out, single=False)
        running = ~(out[2] | out[3])
        assert np.isfinite(out[0][running]).all()


@SLOW
@given(st.sampled_from(["torque", "gain"]), seeds, st.lists(actions, min_size=1, max_size=3),
       st.one_of(st.floats(0.001, 0.1), st.sampled_from([0.0, -0.01, 0.5, math.nan])))
def test_walker_env_steps_or_refuses(mode, seed, steps, dt):
    env = refused(lambda: (WalkerEnv if mode == "torque" else WalkerStrideEnv)(dt=dt), ["dt"])
    if env is None:
        return
    if refused(lambda: env.reset(seed=seed), ["seed"]) is None:
        return
    play(env, steps)


# -- schedule.run ------------------------------------------------------------------------------
intervals = st.lists(st.tuples(st.floats(0.0, 0.4), st.floats(0.01, 0.4)), min_size=1, max_size=3).map(
    lambda pairs: [(on, on + length) for on, length in pairs])


def _sorted_disjoint(pairs):
    out = []
    for on, off in sorted(pairs):
        if out and on < out[-1][1]:
            continue
        out.append((on, off))
    return out


@FUZZ
@given(st.lists(st.tuples(st.one_of(st.floats(-2.0, 2.0), st.just("bump")), intervals), min_size=0, max_size=3),
       st.integers(1, 40), st.sampled_from([0.01, 0.02, 0.05]), st.one_of(st.none(), st.integers(1, 7)),
       st.one_of(st.none(), st.lists(st.floats(0.0, 1.0), max_size=4)), st.one_of(st.none(), st.floats(1e-3, 1.0)))
def test_run_ends_at_t_end_records_as_promised_and_equals_the_steps(stimuli, steps, dt, every, times, tol):
    field = NeuralField(9, Gaussian(1.0, 1.0, radius=2, dtype=torch.float64), tau=0.1, rest=-0.5,
                        dtype=torch.float64)
    bump = torch.exp(-((torch.arange(9.0, dtype=torch.float64) - 4) ** 2))
    schedule = Schedule(*[Stimulus(bump if pattern == "bump" else pattern, _sorted_disjoint(pairs))
                          for pattern, pairs in stimuli])
    t_end = steps * dt
    times = None if times is None else [t * t_end for t in times]
    u0 = field.initial_state(2) + torch.tensor([[0.0], [0.3]], dtype=torch.float64)
    if every is not None and times is not None:
        with pytest.raises(ValueError, match="`times` or `every`"):
            run(field, u0, schedule, t_end=t_end, dt=dt, every=every, times=times)
        return
    history = run(field, u0, schedule, t_end=t_end, dt=dt, every=every, times=times, tol=tol)
    u, frozen, steady = u0, torch.zeros(2, dtype=torch.bool), torch.full((2,), math.inf, dtype=torch.float64)
    ends = []
    for k in range(steps):  # the same steps, one by one
        value = schedule(k * dt)
        stimulus = None if isinstance(value, float) and value == 0 else torch.as_tensor(value, dtype=torch.float64)
        if tol is not None:
            rate = field.derivative(u, stimulus).abs().amax(dim=1)
            newly = (rate < tol) & ~frozen
            steady[newly] = k * dt
            frozen |= newly
            if bool(frozen.all()):
                break
        u = torch.where(frozen[:, None], u, field.step(u, stimulus, dt=dt))
        ends.append(u)
    torch.testing.assert_close(history.final, u, rtol=1e-12, atol=1e-12)
    assert torch.equal(torch.isinf(history.steady_at), torch.isinf(steady))
    if every is not None and tol is None:
        expected = [(k + 1) * dt for k in range(steps) if (k + 1) % every == 0]
        torch.testing.assert_close(history.times, torch.tensor(expected, dtype=torch.float64), rtol=0, atol=1e-12)
    if times is not None and tol is None:
        assert len(history.times) == len(times)
        for got, asked in zip(history.times.tolist(), sorted(times)):
            assert asked - 1e-9 <= got < asked + dt + 1e-9  # the first step ending at or after each time
    if tol is None:
        assert len(ends) == steps  # the run reached t_end exactly


@FUZZ
@given(st.floats(0.011, 1.0), st.sampled_from([0.01, 0.02, 0.05]))
def test_run_refuses_a_t_end_that_is_not_a_whole_number_of_steps(t_end, dt):
    field = NeuralField(5, Gaussian(1.0, 1.0, radius=1, dtype=torch.float64), tau=0.1, dtype=torch.float64)
    steps = t_end / dt
    if abs(steps - round(steps)) < 1e-9 * max(1.0, steps):
        run(field, field.initial_state(1), None, t_end=t_end, dt=dt)  # a whole number: runs
        return
    with pytest.raises(ValueError, match="`t_end`"):
        run(field, field.initial_state(1), None, t_end=t_end, dt=dt)
