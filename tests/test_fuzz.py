"""Property fuzzing of constructors and calls: every call either succeeds with finite outputs or
raises ValueError / TypeError whose message names the offending argument (in backticks).

Values are drawn from a mix of ordinary magnitudes and edge cases (NaN, +-inf, 0, negatives,
1e-300, 1e39, wrong types). Finite outputs are demanded only where the arguments are ordinary
(a stable explicit step, moderate magnitudes): an explicit step with ``dt / tau = 1e6`` may
legitimately overflow, and that is numerics, not validation.
"""

from __future__ import annotations

import math
from collections import Counter

import pytest
import torch
from conftest import LinearFeedback
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from plants.cartpole import CartPole
from plants.hip import SwingLegPD
from plants.walker import SimplestWalker
from torchfield import Connection, NeuralField, no_validation
from torchfield.coding import ArgmaxDecoder, CentroidDecoder, ValueMapDecoder, VectorCoder
from torchfield.kernels import ArrayKernel, Gaussian, MexicanHat, WizardHat
from train.problems.fitness import stability_f1
from train.problems.params import ParameterSpace
from train.problems.problem import RolloutProblem
from train.problems.rollout import ClosedLoop

FUZZ = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SLOW = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
TALLY: Counter = Counter()  # cases, clean errors: printed by the last test (pytest -s)

EDGE = [math.nan, math.inf, -math.inf, 0.0, -1.0, 1e-300, 1e-39, 1e39, 1e300]
ordinary = st.floats(0.05, 5.0)
edgy = st.one_of(ordinary, st.sampled_from(EDGE), st.floats(allow_nan=True, allow_infinity=True))
anything = st.one_of(edgy, st.sampled_from([None, "1.0", True, [1.0]]))
signed = st.one_of(st.floats(-3.0, 3.0), st.sampled_from(EDGE))
dtypes = st.sampled_from([torch.float32, torch.float64])


def ok(x) -> bool:
    """An ordinary positive number."""
    return isinstance(x, float) and 0.05 <= x <= 5.0


def calm(x) -> bool:
    return isinstance(x, float) and math.isfinite(x) and abs(x) <= 3.0


def attempt(fn, names):
    """``fn()``, or ``None`` after a clean ValueError/TypeError naming one of ``names``."""
    TALLY["cases"] += 1
    try:
        return fn()
    except (ValueError, TypeError) as error:
        message = str(error)
        assert any(f"`{n}" in message for n in names), f"{type(error).__name__} names none of {names}: {message}"
        TALLY["clean errors"] += 1
        return None


def finite(*tensors) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in tensors)


# -- kernels ---------------------------------------------------------------------------------
def kernel_from(kind, a, b, c, dtype):
    if kind == "wizard":
        return WizardHat(a, b, c, radius=3, dtype=dtype)
    if kind == "gauss":
        return Gaussian(a, b, radius=3, dtype=dtype)
    if kind == "mexican":
        return MexicanHat(a, b, c, 2.0, radius=3, dtype=dtype)
    return ArrayKernel([a, b, c], dtype=dtype)


KERNEL_ARGS = ["k", "delta", "h0", "amplitude", "sigma", "a_exc", "s_exc", "a_inh", "values", "radius"]


@FUZZ
@given(st.sampled_from(["wizard", "gauss", "mexican", "array"]), anything, anything, signed, dtypes,
       st.sampled_from([1, 2]), st.one_of(ordinary, st.sampled_from(EDGE)))
def test_kernels(kind, a, b, c, dtype, ndim, spacing):
    kernel = attempt(lambda: kernel_from(kind, a, b, c, dtype), KERNEL_ARGS)
    if kernel is None:
        return
    w = attempt(lambda: kernel.weight(ndim, spacing), ["spacing"])
    if w is not None and all(calm(x) or ok(x) for x in (a, b, c)) and ok(spacing):
        assert finite(w)


# -- fields ----------------------------------------------------------------------------------
shapes = st.one_of(st.integers(-1, 12), st.tuples(st.integers(1, 5), st.integers(1, 5)), st.just("8"))


@FUZZ
@given(shapes, st.sampled_from(["wizard", "gauss", "array"]), edgy, signed, st.one_of(ordinary, st.sampled_from(EDGE)),
       st.sampled_from(["zero", "periodic", "reflect"]), dtypes,
       st.one_of(st.floats(0.001, 0.2), st.sampled_from(EDGE)), st.sampled_from([None, "zeros", "nan", "wrong-shape"]))
def test_fields(shape, kind, tau, rest, spacing, boundary, dtype, dt, stimulus):
    kernel = kernel_from(kind, 1.0, 0.8, 0.1, dtype)
    names = ["shape", "tau", "rest", "spacing", "boundary", "radius"]
    field = attempt(lambda: NeuralField(shape, kernel, tau=tau, rest=rest, spacing=spacing, boundary=boundary,
                                        dtype=dtype), names)
    if field is None:
        return
    u = field.initial_state(3)
    s = {None: None, "zeros": torch.zeros_like(u), "nan": torch.full_like(u, math.nan),
         "wrong-shape": torch.zeros(3, 99, dtype=dtype)}[stimulus]
    out = attempt(lambda: field.step(u, s, dt=dt), ["dt", "stimulus", "u"])
    if out is not None and ok(tau) and calm(rest) and ok(spacing) and dt <= 0.2:
        assert finite(out)
    if stimulus == "nan":
        assert out is None  # refused, never stepped into believable numbers
        with no_validation():
            assert torch.isnan(field.step(u, s, dt=0.05)).all()


@FUZZ
@given(st.integers(1, 10), anything, dtypes)
def test_connections(n, spacing, dtype):
    kernel = Gaussian(1.0, 1.0, radius=2, dtype=dtype)
    conn = attempt(lambda: Connection(n, kernel, spacing=spacing), ["spacing", "radius"])
    if conn is not None:
        out = conn(torch.rand(2, n, dtype=dtype))
        if ok(spacing):
            assert finite(out)


# -- coders and decoders ---------------------------------------------------------------------
@FUZZ
@given(st.one_of(st.integers(-1, 9), st.tuples(st.integers(1, 4), st.integers(1, 4))), signed, signed,
       st.sampled_from(["hard", "soft", "fuzzy"]), st.sampled_from(["nodes", "cells"]), st.booleans(),
       st.lists(st.one_of(st.floats(-5, 5), st.sampled_from([math.nan, math.inf])), min_size=1, max_size=4))
def test_coders(shape, low, high, mode, centres, clip, values):
    two = isinstance(shape, tuple)
    lo, hi = ((low, low), (high, high)) if two else (low, high)
    coder = attempt(lambda: VectorCoder(shape, lo, hi, mode=mode, centres=centres, clip=clip),
                    ["shape", "low", "high", "mode", "centres", "width", "n"])
    if coder is None:
        return
    x = torch.tensor(values)
    x = torch.stack([x, x.flip(0)], dim=1) if two else x
    code = attempt(lambda: coder(x), ["x"])
    if code is not None:
        assert finite(code)
    with no_validation():
        code = coder(x)
    rows = ~torch.isfinite(x).all(dim=1) if two else ~torch.isfinite(x)
    nan_rows = torch.isnan(x).any(dim=1) if two else torch.isnan(x)
    assert torch.isnan(code[nan_rows]).all()  # NaN in, NaN out: never an all-zero code
    assert finite(code[~rows])
    for decoder in (CentroidDecoder(coder.shape, lo, hi, centres=centres), ArgmaxDecoder(coder.shape, lo, hi)):
        value = attempt(lambda decoder=decoder: decoder(code), ["activity"])
        if value is not None:
            assert finite(value)
        with no_validation():
            value = decoder(code)
        assert torch.isnan(value[nan_rows]).all() and finite(value[~rows])


@FUZZ
@given(st.lists(signed, min_size=1, max_size=6), st.lists(st.one_of(st.floats(0, 3), st.sampled_from(EDGE)),
                                                        min_size=1, max_size=6))
def test_value_map_decoder(values, activity):
    decoder = attempt(lambda: ValueMapDecoder(values), ["values", "fallback"])
    if decoder is None:
        return
    a = torch.tensor(activity)[None, :]
    out = attempt(lambda: decoder(a), ["activity"])
    if out is not None and all(calm(v) for v in values):
        assert finite(out)


# -- plants ----------------------------------------------------------------------------------
cart_args = st.fixed_dictionaries({}, optional={
    "M": anything, "m": edgy, "l": edgy, "g": edgy, "force_limit": edgy, "tau": signed, "wrap": edgy,
    "pole": st.sampled_from(["point", "rod", "x"]),
})


@FUZZ
@given(cart_args, st.lists(signed, min_size=4, max_size=8), st.one_of(signed, st.none()),
       st.one_of(st.floats(0.001, 0.05), st.sampled_from(EDGE)))
def test_cartpole(kw, state, action, dt):
    names = ["M", "m", "l", "g", "force_limit", "tau", "wrap", "pole"]
    plant = attempt(lambda: CartPole(**kw), names)
    if plant is None:
        return
    x = torch.tensor(state[:4] * 2).reshape(2, 4)
    a = None if action is None else torch.tensor([action, action])
    out = attempt(lambda: plant.step(x, a, dt=dt), ["dt", "state", "action"])
    sane = all(ok(v) for k, v in kw.items() if k in ("M", "m", "l", "g", "force_limit", "wrap"))
    if out is not None and sane and calm(kw.get("tau", 0.0)) and dt <= 0.05:
        assert finite(out)


@SLOW
@given(st.one_of(st.floats(-0.02, 0.02), st.sampled_from(EDGE)), st.one_of(st.floats(0.0, 3.0), st.sampled_from(EDGE)),
       st.one_of(st.floats(-0.5, 0.0), st.sampled_from(EDGE)), st.lists(signed, min_size=2, max_size=2))
def test_walker(gamma, k_phi, phi_ref, v):
    hip = attempt(lambda: SwingLegPD(k_phi, phi_ref=phi_ref), ["k_phi", "phi_ref"])
    if hip is None:
        return
    walker = attempt(lambda: SimplestWalker(gamma, hip, max_step_time=2.0), ["gamma", "hip", "max_step_time"])
    if walker is None:
        return
    out = attempt(lambda: walker.stride(torch.tensor([v]), dt=0.02), ["v", "dt"])
    if out is not None:
        v_next, step_time, fallen = out
        assert fallen.dtype == torch.bool
        assert finite(v_next[~fallen], step_time[~fallen])  # NaN only where the walker fell


# -- problems --------------------------------------------------------------------------------
@SLOW
@given(st.lists(signed, min_size=4, max_size=4), st.one_of(st.floats(0.1, 0.3), st.sampled_from(EDGE)),
       st.one_of(st.floats(0.01, 0.05), st.sampled_from(EDGE)), st.integers(0, 3),
       st.lists(st.one_of(st.floats(-40, 5), st.sampled_from([math.nan, math.inf])), min_size=4, max_size=4))
def test_rollout_problem(x0, t_end, dt, population_size, individual):
    problem = attempt(lambda: RolloutProblem(ClosedLoop(LinearFeedback(), CartPole(), t_end=t_end, dt=dt),
                                             torch.tensor([x0]), lambda s, a, dt: stability_f1(s, dt)),
                      ["starts", "t_end", "dt"])
    if problem is None:
        return
    population = torch.tensor([individual] * population_size).reshape(population_size, 4)
    result = attempt(lambda: problem.evaluate(population), ["population"])
    if result is None:
        assert population_size == 0
        return
    bad_rows = ~torch.isfinite(population).all(dim=1)
    assert result.diverged[bad_rows].all()
    assert bool(((result.fitness == -math.inf) == result.diverged).all())  # -inf iff diverged
    assert finite(result.fitness[~result.diverged])


@FUZZ
@given(st.dictionaries(st.sampled_from(["gains", "nothing"]), st.tuples(signed, signed), max_size=2),
       st.lists(signed, min_size=0, max_size=6))
def test_parameter_space(bounds, vector):
    space = attempt(lambda: ParameterSpace(LinearFeedback(), bounds=bounds), ["bounds", "names", "gains", "nothing"])
    if space is None:
        return
    x = torch.tensor(vector)
    attempt(lambda: space.set(x), ["x"])


def test_fuzz_tally():
    """Runs last in this file: reports how many cases were tried and refused cleanly."""
    print(f"\nfuzz: {TALLY['cases']} calls, {TALLY['clean errors']} clean ValueError/TypeError")
    assert TALLY["cases"] > 0 or pytest.skip("run with the rest of the file")
