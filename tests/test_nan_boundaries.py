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
from train.problems.fitness import stability_f1
from train.problems.problem import RolloutProblem
from train.problems.rollout import ClosedLoop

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
    return RolloutProblem(ClosedLoop(LinearFeedback(), CartPole(), t_end=kw.pop("t_end", 0.5), dt=kw.pop("dt", 0.025)),
                          x0, lambda s, a, dt: stability_f1(s, dt))


@pytest.mark.parametrize("bad", [NAN, float("inf")])
def test_rollout_problem_refuses_non_finite_starts(bad):
    with pytest.raises(ValueError, match="`starts`"):
        _cartpole_problem(torch.tensor([[0.0, bad, 0.0, 0.0]]))


@pytest.mark.parametrize("kw, name", [({"dt": 0.0}, "`dt`"), ({"dt": -0.1}, "`dt`"), ({"t_end": NAN}, "`t_end`"),
                                      ({"x0": torch.zeros(0, 4)}, "`starts`")])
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


# -- a NaN potential fires NaN, never "nothing" --------------------------------------------------

from torchfield import Heaviside, Identity, Sigmoid  # noqa: E402

INF = float("inf")


def _potentials(**kw):
    return torch.tensor([NAN, -INF, -1.0, 0.0, 0.2, 0.3, INF], **kw)


def _expected(u, threshold):
    return torch.where(torch.isnan(u), u, (u > threshold).to(u.dtype))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_heaviside_keeps_nan_in_every_path(dtype):
    h = Heaviside(threshold=0.2, beta=5.0, dtype=dtype)
    u = _potentials(dtype=dtype)
    want = _expected(u, torch.tensor(0.2, dtype=dtype))
    assert torch.isnan(want[0]) and want[1:].tolist() == [0.0, 0.0, 0.0, 0.0, 1.0, 1.0]
    with torch.no_grad():  # the plain step
        assert torch.equal(h(u).isnan(), want.isnan()) and torch.equal(h(u).nan_to_num(), want.nan_to_num())
    g = u.clone().requires_grad_()  # the surrogate forward
    out = h(g)
    assert torch.equal(out.isnan(), want.isnan()) and torch.equal(out.detach().nan_to_num(), want.nan_to_num())
    # inside a transform: the plain step under vmap, the surrogate under vmap(grad)
    forward = torch.func.vmap(h)(u[None].expand(3, -1))
    assert torch.isnan(forward[:, 0]).all() and torch.equal(forward[:, 1:], want[1:].expand(3, -1))
    def surrogate(x):
        y = h(x)
        return y.nan_to_num().sum(), y

    _, inside = torch.func.vmap(torch.func.grad(surrogate, has_aux=True))(u[None].expand(2, -1))
    assert torch.isnan(inside[:, 0]).all() and torch.equal(inside[:, 1:], want[1:].expand(2, -1))


def test_heaviside_surrogate_gradient_unchanged_for_finite_potentials():
    h = Heaviside(threshold=0.1, beta=4.0, dtype=torch.float64)
    u = torch.linspace(-2.0, 2.0, 41, dtype=torch.float64, requires_grad=True)
    h(u).sum().backward()
    s = torch.sigmoid(4.0 * (u.detach() - 0.1))
    assert torch.equal(u.grad, 4.0 * s * (1 - s))
    assert torch.equal(h(u).detach(), (u.detach() > 0.1).to(torch.float64))


def test_nan_field_reads_out_nan_under_no_validation():
    field = _field(rest=-0.5)
    u = field.initial_state(2)
    u[1, 3] = NAN
    with no_validation():
        rates = field.activation(field.step(u, dt=0.05))
    assert torch.isfinite(rates[0]).all() and torch.isnan(rates[1]).any()
    decoded = ArgmaxDecoder(8, -1.0, 1.0)
    with no_validation():
        out = decoded(rates)
    assert torch.isfinite(out[0]) and torch.isnan(out[1])


# -- constructor arguments ---------------------------------------------------------------------

@pytest.mark.parametrize("make, name, error", [
    (lambda: Heaviside(threshold=NAN), "threshold", ValueError),
    (lambda: Heaviside(threshold=INF), "threshold", ValueError),
    (lambda: Heaviside(threshold="x"), "threshold", TypeError),
    (lambda: Heaviside(threshold=1e39, dtype=torch.float32), "threshold", ValueError),
    (lambda: Sigmoid(threshold=NAN), "threshold", ValueError),
    (lambda: Sigmoid(threshold=-INF), "threshold", ValueError),
    (lambda: Sigmoid(beta=1e39, dtype=torch.float32), "beta", ValueError),
    (lambda: _field(tau=torch.tensor([1.0, 2.0])), "tau", ValueError),
    (lambda: _field(rest="low"), "rest", TypeError),
    (lambda: _field(activation="heaviside"), "activation", TypeError),
    (lambda: _field(activation=1.0), "activation", TypeError),
    (lambda: _field(activation=Heaviside), "activation", TypeError),  # the class, not an instance
    (lambda: _field(device="gpu:7"), "device", ValueError),
    (lambda: Connection(8, Gaussian(1.0, 1.0, radius=2), activation="relu"), "activation", TypeError),
    (lambda: Gaussian(1.0, 1.0, radius=2) * torch.tensor([1.0, 2.0]), "scale", ValueError),
    (lambda: Gaussian(1.0, 1.0, radius=2).weight(spacing=NAN), "spacing", ValueError),
    (lambda: Gaussian(1.0, 1.0, radius=2).weight(spacing=0.0), "spacing", ValueError),
    (lambda: VectorCoder((3, 3), -1.0, 1.0), "low", ValueError),
    (lambda: VectorCoder(5, -1.0, 1.0, width="a"), "width", TypeError),
    (lambda: VectorCoder(5, -1.0, 1.0, amplitude="a"), "amplitude", TypeError),
    (lambda: VectorCoder(5, -1.0, 1.0, weights=[NAN, 1.0]), "weights", ValueError),
    (lambda: VectorCoder(5, -1.0, 1.0, weights=[1.0, 1e39], dtype=torch.float32), "weights", ValueError),
    (lambda: CentroidDecoder(5, -1.0, 1.0, eps=NAN), "eps", ValueError),
    (lambda: ArgmaxDecoder(5, -1.0, 1.0, eps=-1.0), "eps", ValueError),
    (lambda: ArgmaxDecoder(5, -1.0, 1.0, eps="x"), "eps", TypeError),
    (lambda: CentroidDecoder(5, -1.0, 1.0, fallback=NAN), "fallback", ValueError),
    (lambda: ValueMapDecoder([NAN, 1.0]), "values", ValueError),
    (lambda: ValueMapDecoder([]), "values", ValueError),
    (lambda: ValueMapDecoder([1.0, -INF]), "values", ValueError),
    (lambda: ValueMapDecoder([1.0, 2.0], fallback=NAN), "fallback", ValueError),
    (lambda: ValueMapDecoder([1.0, 2.0], fallback="x"), "fallback", TypeError),
    (lambda: ValueMapDecoder([1.0, 2.0], eps=NAN), "eps", ValueError),
])
def test_constructor_arguments_refused_by_name(make, name, error):
    with pytest.raises(error, match=f"`{name}`"):
        make()


def test_activations_accepted_as_modules_or_callables():
    assert _field(activation=Sigmoid(2.0)).activation.beta.item() == 2.0
    field = _field(activation=torch.tanh, dtype=torch.float64)  # a function is kept as it is
    assert field.activation is torch.tanh
    assert isinstance(Connection(8, Gaussian(1.0, 1.0, radius=2)).activation, Identity)
    assert ArgmaxDecoder(5, -1.0, 1.0, eps=0.0).eps == 0.0


# -- states and sources --------------------------------------------------------------------------

def _bad(value, shape=(2, 8)):
    x = torch.zeros(shape)
    x[1, 3] = value
    return x


@pytest.mark.parametrize("value", [NAN, INF, -INF])
def test_field_refuses_non_finite_states(value):
    field = _field(rest=-0.5)
    with pytest.raises(ValueError, match="`u`"):
        field.step(_bad(value), dt=0.05)
    with pytest.raises(ValueError, match="`u`"):
        field.derivative(_bad(value))
    with pytest.raises(ValueError, match="`u0`"):
        field(torch.zeros(3, 2, 8), _bad(value), dt=0.05)
    with pytest.raises(ValueError, match="`source`"):
        Connection(8, Gaussian(1.0, 1.0, radius=2))(_bad(value))
    with no_validation():
        out = field.step(_bad(value), dt=0.05)
        lateral = Connection(8, Gaussian(1.0, 1.0, radius=2))(_bad(value))
    assert torch.isfinite(out[0]).all() and not torch.isfinite(out[1]).all()
    assert torch.isfinite(lateral[0]).all() and not torch.isfinite(lateral[1]).all()


def test_state_checks_skipped_inside_transforms():
    field = _field(rest=-0.5)
    u = _bad(NAN)
    out = torch.func.vmap(lambda x: field.step(x[None], dt=0.05)[0])(u)  # values cannot be read there
    assert torch.isfinite(out[0]).all() and torch.isnan(out[1]).any()


@pytest.mark.parametrize("value", [INF, -INF])
@pytest.mark.parametrize("coder", coders() + [VectorCoder(5, -1.0, 1.0, clip=False)],
                         ids=["hard", "cells", "soft", "2d", "hard-noclip"])
def test_coder_codes_inf_as_nan_unchecked(coder, value):
    x = torch.tensor([[0.3, value]]) if coder.ndim == 2 else torch.tensor([0.3, value])
    with pytest.raises(ValueError, match="`x`"):
        coder(x)
    with no_validation():
        code = coder(x)
    assert torch.isnan(code[-1]).all()
    if coder.ndim == 1:
        assert torch.isfinite(code[0]).all() and code[0].max() > 0


@pytest.mark.parametrize("shape", [(5,), (3, 3)])
@pytest.mark.parametrize("value", [INF, -INF])
def test_argmax_decodes_inf_as_nan_unchecked(shape, value):
    decoder = ArgmaxDecoder(shape[0], -1.0, 1.0) if len(shape) == 1 else ArgmaxDecoder(shape, (-1.0,) * 2, (1.0,) * 2)
    a = torch.zeros((2, *shape))
    a[0].view(-1)[1] = 1.0
    a[1].view(-1)[1] = value
    with no_validation():
        out = decoder(a)
    assert torch.isfinite(out[0]).all() and torch.isnan(out[1]).all()
