"""NaN and dtype boundaries: a NaN is refused where validation is on and propagates as NaN under
``no_validation()``, never turned into a believable number; scalars are checked as stored."""

import math

import pytest
import torch
from conftest import LinearFeedback

from plants.cartpole import CartPole
from torchfield import Connection, NeuralField, no_validation
from torchfield.coding import ArgmaxDecoder, CentroidDecoder, ValueMapDecoder, VectorCoder
from torchfield.kernels import ArrayKernel, Gaussian, MexicanHat, WizardHat
from train.fitness import stability_f1
from train.problem import RolloutProblem

NAN = float("nan")


def coders():
    return [
        VectorCoder(5, -1.0, 1.0),
        VectorCoder(5, -1.0, 1.0, centres="cells", clip=False),
        VectorCoder(5, -1.0, 1.0, mode="soft"),
        VectorCoder((3, 4), (-1.0, -1.0), (1.0, 1.0)),
    ]


@pytest.mark.parametrize("coder", coders(), ids=["hard", "cells", "soft", "2d"])
def test_coder_refuses_nan_and_propagates_it_unchecked(coder):
    x = torch.tensor([[0.3, NAN]]) if coder.ndim == 2 else torch.tensor([0.3, NAN])
    with pytest.raises(ValueError, match="`x`"):
        coder(x)
    with no_validation():
        code = coder(x)
    bad = code[-1]
    assert torch.isnan(bad).all()  # the NaN sample codes NaN, not all zeros
    if coder.ndim == 1:
        assert torch.isfinite(code[0]).all() and code[0].max() > 0


decoders = [
    ("centroid", lambda: CentroidDecoder(5, -1.0, 1.0), (5,)),
    ("argmax", lambda: ArgmaxDecoder(5, -1.0, 1.0), (5,)),
    ("valuemap", lambda: ValueMapDecoder([1.0, 2.0, 3.0, 4.0, 5.0]), (5,)),
    ("centroid2d", lambda: CentroidDecoder((3, 3), (-1.0, -1.0), (1.0, 1.0)), (3, 3)),
    ("argmax2d", lambda: ArgmaxDecoder((3, 3), (-1.0, -1.0), (1.0, 1.0)), (3, 3)),
]


@pytest.mark.parametrize("make, shape", [d[1:] for d in decoders], ids=[d[0] for d in decoders])
def test_decoder_refuses_nan_and_propagates_it_unchecked(make, shape):
    decoder = make()
    a = torch.zeros((3, *shape))
    a[0].view(-1)[1] = 1.0
    a[1].view(-1)[1] = NAN  # one NaN cell among zeros: the argmax would pick it, the centroid fall back
    a[2] = NAN
    with pytest.raises(ValueError, match="`activity`"):
        decoder(a)
    with no_validation():
        out = decoder(a)
    assert torch.isfinite(out[0]).all()
    assert torch.isnan(out[1]).all() and torch.isnan(out[2]).all()


def test_quiet_field_still_decodes_to_fallback():
    assert CentroidDecoder(5, -1.0, 1.0, fallback=0.25)(torch.zeros(2, 5)).tolist() == [0.25, 0.25]
    assert ValueMapDecoder([1.0, 2.0])(torch.zeros(1, 2)).tolist() == [0.0]


@pytest.mark.parametrize("values", [[1.0, NAN], [float("inf"), 0.0], [1.0, -float("inf")]])
def test_array_kernel_refuses_non_finite_values(values):
    with pytest.raises(ValueError, match="`values`"):
        ArrayKernel(values)
    with pytest.raises(ValueError, match="`values`"):
        ArrayKernel(torch.tensor(values))


def test_kernel_values_checked_in_their_dtype():
    with pytest.raises(ValueError, match="`values`.*float32"):
        ArrayKernel([1.0, 1e39], dtype=torch.float32)
    assert ArrayKernel([1.0, 1e39], dtype=torch.float64).values[1].item() == 1e39
    with pytest.raises(ValueError, match="`k`.*float32"):
        WizardHat(1e39, 1.0, 0.1, dtype=torch.float32)
    with pytest.raises(ValueError, match="`delta`.*float32"):
        WizardHat(1.0, 1e-300, 0.1, dtype=torch.float32)
    with pytest.raises(ValueError, match="`scale`"):
        Gaussian(1.0, 1.0, radius=2) * 1e40


@pytest.mark.parametrize("make, name", [
    (lambda v: WizardHat(v, 1.0, 0.1), "k"),
    (lambda v: WizardHat(1.0, 1.0, v), "h0"),
    (lambda v: Gaussian(torch.tensor(v), 1.0), "amplitude"),
    (lambda v: MexicanHat(1.0, 1.0, v, 2.0), "a_inh"),
])
@pytest.mark.parametrize("v", [NAN, float("inf")])
def test_parametric_kernels_refuse_non_finite_parameters(make, name, v):
    with pytest.raises(ValueError, match=f"`{name}`"):
        make(v)


def _field(**kw):
    return NeuralField(kw.pop("shape", 8), WizardHat(1.0, 1.0, 0.1, radius=2), **kw)


@pytest.mark.parametrize("tau, stored", [(1e-300, "0.0"), (1e39, "inf"), (1e-39, "1e-39")])
def test_tau_checked_in_the_field_dtype(tau, stored):
    with pytest.raises(ValueError, match="`tau`.*torch.float32") as info:
        _field(tau=tau, dtype=torch.float32)
    assert "stored as" in str(info.value)
    field = _field(tau=tau, dtype=torch.float64)  # representable there
    assert field.tau.item() == tau


def test_tau_checked_again_when_the_field_is_cast():
    field = _field(tau=1e5, dtype=torch.float32)
    with pytest.raises(ValueError, match="`tau`=100000.0 is not .* in torch.float16 .stored as inf"):
        field.half()
    assert field.tau.dtype == torch.float32 and field.tau.item() == 1e5  # the refused cast changed nothing
    assert field.to(torch.bfloat16).tau.dtype == torch.bfloat16  # 1e5 is finite there
    with pytest.raises(ValueError, match="`spacing`"):
        _field(shape=(4, 4), spacing=1e-4, dtype=torch.float32).half()  # cell 1e-8 is 0 in float16


def test_spacing_and_rest_checked_in_the_field_dtype():
    with pytest.raises(ValueError, match="`spacing"):
        _field(shape=(4, 4), spacing=1e-30, dtype=torch.float32)  # cell measure 1e-60 is 0
    with pytest.raises(ValueError, match="`spacing`"):
        Connection(8, Gaussian(1.0, 1.0, radius=2), spacing=1e-300)
    with pytest.raises(ValueError, match="`rest`"):
        _field(rest=1e39, dtype=torch.float32)
    with pytest.raises(ValueError, match="`rest`"):
        _field(rest=NAN)


def test_dt_checked_against_the_state_dtype():
    field = _field(dtype=torch.float32)
    u = field.initial_state(2)
    with pytest.raises(ValueError, match="`dt`.*float32"):
        field.step(u, dt=1e-300)
    with pytest.raises(ValueError, match="`dt`.*float32"):
        field(torch.zeros(3, 2, 8), dt=1e-300)
    field64 = _field(dtype=torch.float64)
    assert torch.isfinite(field64.step(field64.initial_state(1), dt=1e-300)).all()
    with pytest.raises(ValueError, match="`dt`.*float32"):
        CartPole().step(torch.zeros(2, 4), dt=1e-300)
    with pytest.raises(ValueError, match="`dt`=1e-300 .*float32"):  # a float64 tensor dt, rounded to the state
        field.step(u, dt=torch.tensor(1e-300, dtype=torch.float64))


@pytest.mark.parametrize("name, value", [("M", 1e39), ("l", 1e-300), ("g", 1e-50)])
def test_cartpole_constants_checked_as_stored(name, value):
    with pytest.raises(ValueError, match=f"`{name}`"):
        CartPole(**{name: value})


def test_field_step_under_no_validation_propagates_nan():
    field = _field(rest=-0.5, dtype=torch.float64)
    u = field.initial_state(2)
    s = torch.zeros(2, 8, dtype=torch.float64)
    s[1, 3] = NAN
    with no_validation():
        out = field.step(u, s, dt=0.05)
    assert torch.isfinite(out[0]).all() and math.isnan(out[1, 3].item())



def _cartpole_problem(x0=None, **kw):
    x0 = torch.tensor([[0.0, 0.2, 0.0, 0.0], [0.0, -0.1, 0.0, 0.0]]) if x0 is None else x0
    return RolloutProblem(LinearFeedback(), CartPole(), x0, t_end=kw.pop("t_end", 0.5), dt=kw.pop("dt", 0.025),
                          fitness=lambda s, a, dt: stability_f1(s, dt))


@pytest.mark.parametrize("bad", [NAN, float("inf")])
def test_rollout_problem_refuses_non_finite_initial_states(bad):
    with pytest.raises(ValueError, match="`initial_states`"):
        _cartpole_problem(torch.tensor([[0.0, bad, 0.0, 0.0]]))


@pytest.mark.parametrize("kw, name", [({"dt": 0.0}, "`dt`"), ({"dt": -0.1}, "`dt`"), ({"t_end": NAN}, "`t_end`"),
                                      ({"x0": torch.zeros(0, 4)}, "`initial_states`")])
def test_rollout_problem_refuses_bad_arguments(kw, name):
    with pytest.raises(ValueError, match=name):
        _cartpole_problem(**kw)


@pytest.mark.parametrize("method", ["evaluate", "evaluate_loop"])
def test_nan_individuals_are_diverged_and_worst(method):
    problem = _cartpole_problem()
    evaluate = getattr(problem, method)
    population = problem.space.get().repeat(3, 1)
    population[1, 0] = NAN
    result = evaluate(population)
    assert result.diverged.tolist() == [False, True, False]
    assert result.fitness[1] == -math.inf and torch.isfinite(result.fitness[[0, 2]]).all()
    everything = evaluate(torch.full_like(population, NAN))
    assert everything.diverged.all() and (everything.fitness == -math.inf).all()
    with pytest.raises(ValueError, match="`population`"):
        evaluate(population[:0])
