"""Firing-rate functions: exact Heaviside step with a sigmoid surrogate gradient, Sigmoid, TanhRate,
and their behaviour under torch.func (vmap, grad, functional_call over stacked field parameters)."""

import copy
import math

import pytest
import torch
from torch.autograd import gradcheck
from torch.func import functional_call, grad, stack_module_state, vmap

import torchfield as tf
from torchfield.kernels import Gaussian, WizardHat

F64 = torch.float64


@pytest.fixture
def f64():
    """Build modules in float64 from the start (a float32 threshold buffer cast later is not 0.4)."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(F64)
    yield
    torch.set_default_dtype(previous)


def sigmoid_by_hand(x):
    return 1.0 / (1.0 + math.exp(-x))


# -- Heaviside -------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [torch.float32, F64])
@pytest.mark.parametrize("threshold", [0.0, 0.3, -1.25])
def test_heaviside_forward_is_the_exact_step(dtype, threshold):
    h = tf.Heaviside(threshold=threshold, beta=4.0)
    t = torch.tensor(threshold, dtype=torch.float32).to(dtype)  # the buffer is float32
    above = torch.nextafter(t, torch.tensor(math.inf, dtype=dtype))
    below = torch.nextafter(t, torch.tensor(-math.inf, dtype=dtype))
    u = torch.stack([t, above, below, t + 5.0, t - 5.0, t + 1e-3, t - 1e-3])
    out = h(u)
    assert out.dtype == dtype
    assert out.tolist() == [0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0]  # u == threshold does not fire


def test_heaviside_forward_is_binary_on_random_input():
    h = tf.Heaviside(threshold=0.1)
    u = torch.randn(1000, generator=torch.Generator().manual_seed(0))
    out = h(u)
    assert torch.equal(out, (u > 0.1).float())
    assert set(out.unique().tolist()) == {0.0, 1.0}


@pytest.mark.parametrize("beta, threshold", [(10.0, 0.0), (2.5, 0.4), (50.0, -0.2)])
def test_heaviside_backward_is_the_sigmoid_derivative(beta, threshold, f64):
    h = tf.Heaviside(threshold=threshold, beta=beta)
    values = [-1.0, -0.3, threshold, threshold + 0.01, 0.0, 0.25, 0.9]
    u = torch.tensor(values, dtype=F64, requires_grad=True)
    upstream = torch.linspace(0.5, 2.0, len(values), dtype=F64)
    h(u).backward(upstream)
    expected = []
    for x, g in zip(values, upstream.tolist(), strict=True):
        s = sigmoid_by_hand(beta * (x - threshold))
        expected.append(g * beta * s * (1 - s))
    assert torch.allclose(u.grad, torch.tensor(expected, dtype=F64), rtol=1e-12, atol=1e-15)
    # the peak of the surrogate is beta / 4, at the threshold
    assert u.grad[2].item() / upstream[2].item() == pytest.approx(beta / 4, rel=1e-12)


def test_heaviside_threshold_is_a_fixed_buffer():
    h = tf.Heaviside(threshold=0.5, beta=3.0)
    assert list(h.parameters()) == []
    assert "threshold" in dict(h.named_buffers())
    assert h.threshold.item() == 0.5 and h.beta == 3.0


@pytest.mark.parametrize("beta", [0.0, -1.0, math.inf])
def test_heaviside_rejects_a_bad_beta(beta):
    with pytest.raises(ValueError):
        tf.Heaviside(beta=beta)


def test_heaviside_under_vmap_and_grad():
    h = tf.Heaviside(threshold=0.2, beta=6.0).double()
    u = torch.randn(5, 8, dtype=F64, generator=torch.Generator().manual_seed(1))
    assert torch.equal(vmap(h)(u), h(u))
    assert torch.equal(vmap(h, in_dims=1, out_dims=1)(u), h(u))

    s = torch.sigmoid(6.0 * (u - 0.2))
    slope = 6.0 * s * (1 - s)
    g = grad(lambda x: (h(x) * torch.arange(1.0, 9.0, dtype=F64)).sum())(u[0])
    assert torch.allclose(g, slope[0] * torch.arange(1.0, 9.0, dtype=F64))
    # per-sample gradients: vmap of grad
    per_sample = vmap(grad(lambda x: h(x).sum()))(u)
    assert torch.allclose(per_sample, slope)
    # and grad of a vmapped function
    g2 = grad(lambda x: vmap(h)(x).pow(2).sum())(u)  # h^2 = h, so the same slope times 2 h
    assert torch.allclose(g2, 2 * h(u) * slope)


# -- Sigmoid and TanhRate --------------------------------------------------------------------


def test_sigmoid_values_match_the_formula():
    f = tf.Sigmoid(beta=2.5, threshold=0.3)
    values = [-2.0, 0.0, 0.3, 0.7, 4.0]
    out = f(torch.tensor(values))
    expected = [sigmoid_by_hand(2.5 * (x - 0.3)) for x in values]
    assert out.tolist() == pytest.approx(expected, abs=1e-6)
    assert out[2].item() == 0.5


def test_tanh_rate_values_match_the_formula():
    f = tf.TanhRate(mu=1.7)
    values = [-3.0, -0.5, 0.0, 0.2, 2.0]
    out = f(torch.tensor(values))
    expected = [0.5 * (1 + math.tanh(1.7 * x)) for x in values]
    assert out.tolist() == pytest.approx(expected, abs=1e-6)
    assert out[2].item() == 0.5


def test_sigmoid_and_tanh_parameters_are_learnable():
    assert set(dict(tf.Sigmoid().named_parameters())) == {"beta", "threshold"}
    assert set(dict(tf.TanhRate().named_parameters())) == {"mu"}
    f = tf.Sigmoid(beta=2.0, threshold=0.5).double()
    u = torch.tensor([1.5], dtype=F64)
    f(u).sum().backward()
    s = sigmoid_by_hand(2.0 * 1.0)
    assert f.beta.grad.item() == pytest.approx(1.0 * s * (1 - s), rel=1e-12)  # d/dbeta = (u - t) s (1 - s)
    assert f.threshold.grad.item() == pytest.approx(-2.0 * s * (1 - s), rel=1e-12)


@pytest.mark.parametrize(
    "cls, kwargs", [(tf.Sigmoid, {"beta": 0.0}), (tf.Sigmoid, {"beta": -2.0}), (tf.TanhRate, {"mu": 0.0})]
)
def test_rates_reject_non_positive_steepness(cls, kwargs):
    with pytest.raises(ValueError):
        cls(**kwargs)


@pytest.mark.parametrize("module", [tf.Sigmoid(beta=1.7, threshold=-0.2), tf.TanhRate(mu=0.8)], ids=["sigmoid", "tanh"])
def test_rates_gradcheck_in_float64(module):
    module = module.double()
    names = [n for n, _ in module.named_parameters()]
    params = tuple(p.detach().clone().requires_grad_(True) for _, p in module.named_parameters())
    u = torch.randn(3, 4, dtype=F64, generator=torch.Generator().manual_seed(2), requires_grad=True)

    def f(u, *ps):
        return functional_call(module, dict(zip(names, ps, strict=True)), (u,))

    assert gradcheck(f, (u,) + params)
    assert torch.autograd.gradgradcheck(f, (u,) + params)


def test_heaviside_gradcheck_matches_its_surrogate_not_the_step():
    # the step's true derivative is 0 almost everywhere: the numerical check must fail
    h = tf.Heaviside(beta=3.0).double()
    u = torch.tensor([0.3, -0.4], dtype=F64, requires_grad=True)
    assert not gradcheck(h, (u,), raise_exception=False)


# -- a field step under torch.func -----------------------------------------------------------


ACTIVATIONS = [tf.Sigmoid(beta=3.0, threshold=0.1), tf.Heaviside(beta=5.0)]


class Stepper(torch.nn.Module):
    """forward = one NeuralField.step, so functional_call can reach it."""

    def __init__(self, field, dt=0.05):
        super().__init__()
        self.field = field
        self.dt = dt

    def forward(self, u, stimulus):
        return self.field.step(u, stimulus, dt=self.dt)


def make_fields(activation, conv):
    fields = []
    for i in range(4):
        kernel = WizardHat(k=1.0 + 0.4 * i, delta=1.5 + 0.5 * i, h0=0.05 * i, radius=8)
        fields.append(
            tf.NeuralField(21, kernel, tau=0.3 + 0.2 * i, rest=-0.2, activation=copy.deepcopy(activation), conv=conv)
        )
    return [Stepper(f) for f in fields]


@pytest.mark.parametrize("activation", ACTIVATIONS, ids=["sigmoid", "heaviside"])
@pytest.mark.parametrize("conv", ["direct", "fft"])
def test_field_step_under_functional_call_and_vmap(activation, conv):
    steppers = make_fields(activation, conv)
    params, buffers = stack_module_state(steppers)
    assert params["field.tau"].shape == (4,) and params["field.kernel.k"].shape == (4,)
    base = copy.deepcopy(steppers[0]).to("meta")
    gen = torch.Generator().manual_seed(3)
    u = torch.randn(3, 21, generator=gen)
    stimulus = 2.0 * torch.rand(3, 21, generator=gen)

    def run(p, b):
        return functional_call(base, (p, b), (u, stimulus))

    out = vmap(run)(params, buffers)
    ref = torch.stack([s(u, stimulus) for s in steppers])
    assert out.shape == (4, 3, 21)
    assert torch.allclose(out, ref, atol=1e-6)
    # the four parameter sets really differ: the results are not all the same
    assert (ref[1:] - ref[:1]).abs().amax() > 1e-2


@pytest.mark.parametrize("activation", ACTIVATIONS, ids=["sigmoid", "heaviside"])
def test_per_parameter_set_gradients_under_vmap_of_grad(activation):
    steppers = make_fields(activation, "direct")
    params, buffers = stack_module_state(steppers)
    base = copy.deepcopy(steppers[0]).to("meta")
    gen = torch.Generator().manual_seed(4)
    u = torch.randn(2, 21, generator=gen)
    stimulus = torch.rand(2, 21, generator=gen)
    target = torch.rand(2, 21, generator=gen)

    def loss(p, b):
        return ((functional_call(base, (p, b), (u, stimulus)) - target) ** 2).sum()

    grads = vmap(grad(loss))(params, buffers)
    for i, s in enumerate(steppers):
        s.zero_grad()
        ((s(u, stimulus) - target) ** 2).sum().backward()
        for name, p in s.named_parameters():
            assert torch.allclose(grads[name][i], p.grad, rtol=1e-4, atol=1e-6), (i, name)
    assert grads["field.kernel.k"].abs().min() > 0
    assert grads["field.tau"].abs().min() > 0


def test_connection_under_vmap_over_kernel_parameters():
    conns = [tf.Connection(15, Gaussian(amplitude=1.0 + i, sigma=0.5 + 0.5 * i, radius=5)) for i in range(3)]
    params, buffers = stack_module_state(conns)
    base = copy.deepcopy(conns[0]).to("meta")
    src = torch.rand(2, 15, generator=torch.Generator().manual_seed(5))
    out = vmap(lambda p, b: functional_call(base, (p, b), (src,)))(params, buffers)
    assert torch.allclose(out, torch.stack([c(src) for c in conns]), atol=1e-6)
