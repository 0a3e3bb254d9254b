"""NeuralField: the lateral sum against eq. 3-4 written out, FFT vs direct, gradients, module behaviour."""

import itertools
import math

import pytest
import torch
from torch.autograd import gradcheck

import torchfield as tf
from torchfield.convolution import Lateral

torch.manual_seed(0)


def explicit_lateral(a, profile, radius, boundary, cell):
    """sum_j w(|x_i - x_j|) a_j * cell over the ball of `radius` cells, as plain loops (eq. 3-4)."""
    shape = a.shape[1:]
    out = torch.zeros_like(a)
    for i in itertools.product(*map(range, shape)):
        for j in itertools.product(*map(range, shape)):
            offset = []
            for ii, jj, n in zip(i, j, shape):
                d = ii - jj
                if boundary == "periodic":
                    d = (d + n // 2) % n - n // 2  # shortest way round the ring
                offset.append(d)
            dist = math.sqrt(sum(o * o for o in offset))
            if dist <= radius + 1e-9:
                out[(slice(None),) + i] += profile(dist) * a[(slice(None),) + j] * cell
    return out


# (3, 9) with radius 4: the stencil is wider than the first axis
CASES = [((9,), "zero"), ((9,), "periodic"), ((5, 6), "zero"), ((3, 9), "zero"), ((7, 7), "periodic"),
         ((7, 8), "periodic")]


@pytest.mark.parametrize("shape, boundary", CASES)
@pytest.mark.parametrize("conv", ["direct", "fft", "matrix"])
def test_lateral_equals_explicit_double_sum(shape, boundary, conv, float64):
    spacing = 0.5
    radius = 3 if boundary == "periodic" else 4
    kernel = tf.WizardHat(k=2.0, delta=1.2, h0=0.3, radius=radius).double()
    field = tf.NeuralField(shape, kernel, boundary=boundary, spacing=spacing, conv=conv,
                           activation=tf.Identity()).double()
    a = torch.randn((2,) + shape, dtype=torch.float64)
    lateral = field.lateral_operator()(a)
    expected = explicit_lateral(a, lambda d: 2.0 * math.exp(-((d * spacing) / 1.2) ** 2) - 0.3, radius, boundary,
                                field.cell)
    torch.testing.assert_close(lateral, expected, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("shape, boundary", CASES)
def test_derivative_is_eq_3_4(shape, boundary, float64):
    kernel = tf.ArrayKernel([1.0, 0.4, -0.3, -0.2]).double()
    field = tf.NeuralField(shape, kernel, tau=0.1, rest=-0.5, boundary=boundary,
                           activation=tf.Sigmoid(beta=3.0)).double()
    u = torch.randn((3,) + shape, dtype=torch.float64)
    s = torch.randn((3,) + shape, dtype=torch.float64)
    f = torch.sigmoid(3.0 * u)
    values = [1.0, 0.4, -0.3, -0.2]
    lat = explicit_lateral(f, lambda d: values[round(d)] if round(d) <= 3 else 0.0, 3.5, boundary, 1.0)
    expected = (-u + lat - 0.5 + s) / 0.1
    torch.testing.assert_close(field.derivative(u, s), expected, rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("boundary", ["zero", "periodic"])
@pytest.mark.parametrize("shape, radius", [((64,), 20), ((200,), 99), ((24, 20), 9), ((33, 33), 16)])
def test_fft_and_matrix_paths_equal_direct_float32(shape, radius, boundary):
    if boundary == "periodic":
        radius = min(radius, (min(shape) - 1) // 2)
    kernel = tf.MexicanHat(1.0, 2.0, 0.5, 5.0, radius=radius)
    a = torch.rand((5,) + shape)
    weight = kernel.weight(len(shape))
    direct = Lateral(weight, shape, boundary, "direct")(a)
    fft = Lateral(weight, shape, boundary, "fft")(a)
    matrix = Lateral(weight, shape, boundary, "matrix")(a)
    assert fft.dtype == torch.float32
    torch.testing.assert_close(fft, direct, rtol=0, atol=1e-5 * max(1.0, direct.abs().max().item()))
    torch.testing.assert_close(matrix, direct, rtol=0, atol=1e-5 * max(1.0, direct.abs().max().item()))


@pytest.mark.parametrize("shape, radius, batch, expected", [
    ((21,), 10, 4096, "matrix"),        # the thesis's field: one small GEMM
    ((17, 17), 8, 256, "matrix"),       # the walker's field
    ((4096,), 200, 256, "fft"),         # a wide kernel on a long field
    ((128, 128), 16, 16, "fft"),
    ((4096,), 2, 256, "direct"),        # a narrow stencil on a long field
])
def test_auto_picks_by_cost(shape, radius, batch, expected):
    op = Lateral(tf.WizardHat(1.0, 2.0, 0.1, radius=radius).weight(len(shape)), shape, "zero", "auto")
    assert op.choose(batch) == expected
    assert Lateral(op.weight, shape, "zero", "fft").choose(batch) == "fft"  # explicit choices are kept


@pytest.mark.parametrize("shape", [(21,), (200,), (2048,), (2049,), (4096,), (17, 17), (33, 33), (128, 128)])
@pytest.mark.parametrize("boundary", ["zero", "periodic"])
def test_auto_plan_is_the_cheapest_algorithm_at_every_batch(shape, boundary):
    """The plan worked out at construction gives what minimising the cost model per call gives."""
    from torchfield.conv_choice import auto_plan, candidates, cost, planned

    widest = max(shape) - 1 if boundary == "zero" else (min(shape) - 1) // 2
    dense = list(range(0, 2500)) + sorted({int(1.1**k) for k in range(220)})
    for radius in sorted({0, 2, 4, 8, 16, 99, 200, widest} & set(range(widest + 1))):
        plan = auto_plan(shape, radius, boundary)
        edges = [b for first, _ in plan for b in range(max(first - 3, 0), first + 4)]
        for batch in dense + edges:
            best = min(candidates(shape), key=lambda m: cost(m, shape, radius, boundary, batch))
            assert planned(plan, batch) == best, (shape, radius, batch, plan)


def test_riemann_sum_converges_to_the_integral(float64):
    # f(u) = 1 on a long field: the centre cell sees int w = amplitude * sigma * sqrt(2 pi)
    errors = []
    for spacing in (0.5, 0.25, 0.125):
        n = int(40 / spacing) + 1
        kernel = tf.Gaussian(amplitude=1.0, sigma=1.0, radius=int(8 / spacing)).double()
        field = tf.NeuralField(n, kernel, activation=tf.Identity(), spacing=spacing).double()
        lat = field.lateral_operator()(torch.ones(1, n, dtype=torch.float64))[0, n // 2]
        errors.append(abs(lat.item() - math.sqrt(2 * math.pi)))
    assert errors[-1] < 1e-12  # the trapezoid rule is spectrally accurate for a Gaussian
    # in 2D the integral is 2 pi sigma^2
    spacing = 0.25
    n = int(16 / spacing) + 1
    kernel = tf.Gaussian(1.0, 1.0, radius=int(7 / spacing)).double()
    field = tf.NeuralField((n, n), kernel, activation=tf.Identity(), spacing=spacing).double()
    lat = field.lateral_operator()(torch.ones(1, n, n, dtype=torch.float64))[0, n // 2, n // 2]
    assert lat.item() == pytest.approx(2 * math.pi, rel=1e-6)


def _smooth_field(shape, boundary="zero", conv="auto"):
    kernel = tf.MexicanHat(1.5, 1.0, 0.6, 2.0, radius=2)
    return tf.NeuralField(shape, kernel, tau=0.7, rest=-0.3, activation=tf.Sigmoid(beta=2.0),
                          boundary=boundary, conv=conv).double()


@pytest.mark.parametrize("shape", [(7,), (4, 5)])
@pytest.mark.parametrize("conv", ["direct", "fft", "matrix"])
@pytest.mark.parametrize("method", ["derivative", "step"])
def test_gradcheck_wrt_state_kernel_tau_and_rest(shape, conv, method, float64):
    field = _smooth_field(shape, conv=conv)
    names = [n for n, _ in field.named_parameters()]
    assert {"tau", "rest", "kernel.a_exc", "kernel.s_exc", "kernel.a_inh", "kernel.s_inh"} <= set(names)
    values = [p.detach().clone().requires_grad_(True) for _, p in field.named_parameters()]
    u = torch.randn((2,) + shape, requires_grad=True)
    s = torch.randn((2,) + shape, requires_grad=True)

    call = _Method(field, method)

    def run(u, s, *values):
        params = {f"field.{n}": v for n, v in zip(names, values)}
        return torch.func.functional_call(call, params, (u, s))

    assert gradcheck(run, (u, s, *values))


class _Method(torch.nn.Module):
    """Exposes ``field.derivative`` or ``field.step`` as ``forward``, for ``functional_call``."""

    def __init__(self, field, method):
        super().__init__()
        self.field, self.method = field, method

    def forward(self, u, s):
        if self.method == "derivative":
            return self.field.derivative(u, s)
        return self.field.step(u, s, dt=0.05, method="rk4")


def test_gradcheck_periodic_2d_rk4_and_euler():
    field = _smooth_field((5, 5), boundary="periodic")
    u = torch.randn(1, 5, 5, dtype=torch.float64, requires_grad=True)
    for method in ("euler", "rk4"):
        assert gradcheck(lambda u, method=method: field.step(u, dt=0.1, method=method), (u,))


def test_forward_equals_repeated_steps_and_backpropagates():
    field = _smooth_field((11,))
    stimuli = torch.randn(6, 3, 11, dtype=torch.float64)
    traj = field(stimuli, dt=0.05)
    assert traj.shape == (6, 3, 11)
    u = field.initial_state(3)
    for t in range(6):
        u = field.step(u, stimuli[t], dt=0.05)
        torch.testing.assert_close(traj[t], u)
    traj[-1].sum().backward()
    assert field.tau.grad is not None and torch.isfinite(field.tau.grad)
    assert field.kernel.a_exc.grad.abs() > 0


def test_initial_state_is_rest_and_an_equilibrium():
    field = tf.NeuralField(10, tf.WizardHat(1.0, 2.0, 0.1, radius=3), rest=-0.4)
    u = field.initial_state(4)
    assert u.shape == (4, 10) and torch.all(u == -0.4)
    assert torch.all(field.derivative(u) == 0)


def test_module_conventions():
    field = tf.NeuralField((6, 6), tf.WizardHat(1.0, 2.0, 0.1, radius=2), tau=0.5, rest=-0.1)
    names = {n for n, _ in field.named_parameters()}
    assert names == {"tau", "rest", "kernel.k", "kernel.delta", "kernel.h0"}
    sd = field.state_dict()
    other = tf.NeuralField((6, 6), tf.WizardHat(0.0, 1.0, 0.0, radius=2))
    other.load_state_dict(sd)
    u = torch.randn(2, 6, 6)
    torch.testing.assert_close(other.derivative(u), field.derivative(u))
    f64 = field.to(torch.float64)
    assert all(p.dtype == torch.float64 for p in f64.parameters())
    assert f64.step(torch.zeros(1, 6, 6, dtype=torch.float64), dt=0.1).dtype == torch.float64
    # freezing tau keeps it out of the gradient
    f64.tau.requires_grad_(False)
    f64.step(torch.randn(1, 6, 6, dtype=torch.float64), dt=0.1).sum().backward()
    assert f64.tau.grad is None and f64.rest.grad is not None


def test_rest_can_be_a_map():
    rest = torch.linspace(-1, 0, 8)
    field = tf.NeuralField(8, tf.WizardHat(1.0, 1.0, 0.0, radius=2), rest=rest, tau=2.0)
    u = torch.full((1, 8), -5.0)
    torch.testing.assert_close(field.derivative(u)[0], (5.0 + rest) / 2.0)


class TestBadInput:
    field = tf.NeuralField(8, tf.WizardHat(1.0, 1.0, 0.0, radius=2))

    @pytest.mark.parametrize("u", [torch.zeros(8), torch.zeros(2, 9), torch.zeros(2, 8, 1)])
    def test_wrong_state_shape(self, u):
        with pytest.raises(ValueError, match="`u` must have shape"):
            self.field.derivative(u)

    def test_wrong_dtype_and_type(self):
        with pytest.raises(TypeError, match="dtype"):
            self.field.derivative(torch.zeros(2, 8, dtype=torch.float64))
        with pytest.raises(TypeError, match="torch.Tensor"):
            self.field.derivative([[0.0] * 8])

    def test_wrong_device(self):
        with pytest.raises(ValueError, match="device|on meta"):
            self.field.derivative(torch.zeros(2, 8, device="meta"))

    @pytest.mark.parametrize("dt", [0.0, -0.1, float("nan"), float("inf"), torch.tensor(-1.0)])
    def test_bad_dt(self, dt):
        with pytest.raises(ValueError, match="`dt`"):
            self.field.step(torch.zeros(1, 8), dt=dt)

    def test_dt_type(self):
        with pytest.raises(TypeError, match="`dt`"):
            self.field.step(torch.zeros(1, 8), dt="0.1")

    def test_nan_stimulus(self):
        s = torch.zeros(1, 8)
        s[0, 3] = float("nan")
        with pytest.raises(ValueError, match="`stimulus` holds 1 NaN"):
            self.field.step(torch.zeros(1, 8), s, dt=0.1)
        with pytest.raises(ValueError, match="`stimuli`"):
            self.field(s[None].expand(3, 1, 8), dt=0.1)
        with tf.no_validation():  # explicitly opted out: no check, NaN propagates
            assert torch.isnan(self.field.step(torch.zeros(1, 8), s, dt=0.1)).any()

    def test_stimulus_shape(self):
        with pytest.raises(ValueError, match="does not broadcast"):
            self.field.step(torch.zeros(2, 8), torch.zeros(3, 8), dt=0.1)
        with pytest.raises(ValueError, match="`stimuli` must have shape"):
            self.field(torch.zeros(3, 8), dt=0.1)

    def test_unknown_method_and_boundary(self):
        with pytest.raises(ValueError, match="`method`"):
            self.field.step(torch.zeros(1, 8), dt=0.1, method="rk45")
        with pytest.raises(ValueError, match="`boundary`"):
            tf.NeuralField(8, tf.WizardHat(1.0, 1.0, 0.0, radius=2), boundary="reflect")
        with pytest.raises(ValueError, match="`conv`"):
            tf.NeuralField(8, tf.WizardHat(1.0, 1.0, 0.0, radius=2), conv="winograd")

    @pytest.mark.parametrize("tau", [0.0, -1.0, float("nan")])
    def test_bad_tau(self, tau):
        with pytest.raises(ValueError, match="`tau`"):
            tf.NeuralField(8, tf.WizardHat(1.0, 1.0, 0.0, radius=2), tau=tau)

    def test_radius_wider_than_field(self):
        with pytest.raises(ValueError, match="wider than"):
            tf.NeuralField(8, tf.WizardHat(1.0, 1.0, 0.0, radius=8))
        with pytest.raises(ValueError, match="wider than"):
            tf.NeuralField(8, tf.WizardHat(1.0, 1.0, 0.0, radius=5), boundary="periodic")
        assert tf.NeuralField(8, tf.WizardHat(1.0, 1.0, 0.0)).radius == 7  # None spans the field
        # on an even ring the widest kernel reaches the opposite cell (counted once)
        assert tf.NeuralField(8, tf.WizardHat(1.0, 1.0, 0.0), boundary="periodic").radius == 4
        assert tf.NeuralField(9, tf.WizardHat(1.0, 1.0, 0.0), boundary="periodic").radius == 4

    @pytest.mark.parametrize("shape", [0, (3, 0), (2, 2, 2), 2.5, "8"])
    def test_bad_shape(self, shape):
        with pytest.raises((ValueError, TypeError), match="`shape`"):
            tf.NeuralField(shape, tf.WizardHat(1.0, 1.0, 0.0, radius=0))

    def test_bad_rest_and_kernel(self):
        with pytest.raises(ValueError, match="`rest`"):
            tf.NeuralField(8, tf.WizardHat(1.0, 1.0, 0.0, radius=2), rest=torch.zeros(7))
        with pytest.raises(TypeError, match="`kernel`"):
            tf.NeuralField(8, torch.ones(3))


def test_connection_is_a_kernel_sum_of_the_source():
    conn = tf.Connection(9, tf.WizardHat(1.0, 2.0, 0.1, radius=4), spacing=0.5)
    src = torch.rand(2, 9)
    expected = explicit_lateral(src, lambda d: math.exp(-((d * 0.5) / 2.0) ** 2) - 0.1, 4, "zero", 0.5)
    torch.testing.assert_close(conn(src), expected, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="grid shape"):
        conn(torch.rand(2, 10))


def test_two_layer_composition_matches_eq_2_1(float64):
    """A field driven by a connection from another field: tau u2' = -u2 + w22*f(u2) + w21*f(u1) + h."""
    w21, w22 = tf.Gaussian(1.0, 1.5, radius=3).double(), tf.WizardHat(0.5, 1.0, 0.05, radius=3).double()
    act = tf.Sigmoid(2.0).double()
    conn = tf.Connection(12, w21, activation=act).double()
    field = tf.NeuralField(12, w22, tau=0.5, rest=-0.2, activation=act).double()
    u1, u2 = torch.randn(2, 12, dtype=torch.float64), torch.randn(2, 12, dtype=torch.float64)
    got = field.derivative(u2, conn(u1))
    l21 = explicit_lateral(torch.sigmoid(2 * u1), lambda d: math.exp(-0.5 * (d / 1.5) ** 2), 3, "zero", 1.0)
    l22 = explicit_lateral(torch.sigmoid(2 * u2), lambda d: 0.5 * math.exp(-(d**2)) - 0.05, 3, "zero", 1.0)
    torch.testing.assert_close(got, (-u2 + l22 + l21 - 0.2) / 0.5)


def test_prepared_operator_follows_parameter_changes_without_grad():
    """The no-grad cache of the prepared kernel must see every way of changing a parameter."""
    field = tf.NeuralField(16, tf.WizardHat(1.0, 2.0, 0.1, radius=4), activation=tf.Sigmoid(1.0))
    u = torch.randn(3, 16)
    with torch.no_grad():
        before = field.derivative(u)
        assert torch.equal(field.derivative(u), before)  # cache hit, same answer
        field.kernel.k.data.fill_(2.0)  # untracked by autograd's version counter
        after_data = field.derivative(u)
        field.tau.copy_(torch.tensor(0.5))
        after_copy = field.derivative(u)
    fresh = tf.NeuralField(16, tf.WizardHat(2.0, 2.0, 0.1, radius=4), tau=0.5, activation=tf.Sigmoid(1.0))
    assert not torch.allclose(after_data, before)
    torch.testing.assert_close(after_copy, fresh.derivative(u))
    field.load_state_dict(tf.NeuralField(16, tf.WizardHat(1.0, 2.0, 0.1, radius=4),
                                         activation=tf.Sigmoid(1.0)).state_dict())
    with torch.no_grad():
        torch.testing.assert_close(field.derivative(u), before)


@pytest.mark.parametrize("shape", [(9,), (4, 5)])
def test_fused_add_equals_separate_add(shape):
    weight = tf.WizardHat(1.0, 2.0, 0.1, radius=3).weight(len(shape))
    a = torch.randn((3,) + shape)
    reference = Lateral(weight, shape, "zero", "direct")(a)
    for add in (torch.tensor(0.7), torch.randn(shape), torch.randn((3,) + shape), torch.randn((1,) + shape)):
        for method in ("matrix", "fft", "direct"):
            got = Lateral(weight, shape, "zero", method)(a, add=add)
            torch.testing.assert_close(got, reference + add, rtol=1e-5, atol=1e-5)


def test_prepared_operator_follows_settings_and_inference_mode():
    field = tf.NeuralField(16, tf.WizardHat(1.0, 2.0, 0.1, radius=4), activation=tf.Sigmoid(1.0))
    u = torch.randn(2, 16)
    with torch.no_grad():
        before = field.derivative(u)
        field.spacing = 0.5
        after = field.derivative(u)
    assert not torch.allclose(before, after)
    with torch.inference_mode():
        field.derivative(u)
    s = torch.randn(2, 16, requires_grad=True)
    field.requires_grad_(False)
    field.derivative(u, s).sum().backward()  # nothing cached from inference mode
    assert s.grad is not None


@pytest.mark.parametrize("weight, shape, boundary, match", [
    (torch.ones(4), (8,), "zero", "odd side"),
    (torch.ones(3, 5), (8, 8), "zero", "square stencil"),
    (torch.ones(3), (8, 8), "zero", "one axis per grid axis"),
    (torch.ones(11), (8,), "periodic", "wraps onto itself"),
    (torch.ones(21), (8,), "zero", "wider than the field"),
])
def test_lateral_rejects_bad_stencils(weight, shape, boundary, match):
    with pytest.raises(ValueError, match=match):
        Lateral(weight, shape, boundary, "auto")
    with pytest.raises(ValueError, match="`method`"):
        Lateral(torch.ones(3), (8,), "zero", "winograd")


def test_a_default_dt_batch_first_and_the_final_state_as_a_recurrent_layer_offers():
    kernel = tf.WizardHat(1.0, 2.0, 0.1, radius=5)
    field = tf.NeuralField(12, kernel, tau=0.5, rest=-0.3, dt=0.05)
    plain = tf.NeuralField(12, kernel, tau=0.5, rest=-0.3)
    stimuli = torch.rand(7, 3, 12, generator=torch.Generator().manual_seed(0))
    ref = plain(stimuli, dt=0.05)
    assert torch.equal(field(stimuli), ref)
    assert torch.equal(field.step(field.initial_state(3), stimuli[0]), ref[0])
    assert torch.equal(field(stimuli, dt=0.1), plain(stimuli, dt=0.1))  # a call's dt wins
    states, last = field(stimuli, return_state=True)
    assert torch.equal(states, ref) and torch.equal(last, ref[-1])
    first = tf.NeuralField(12, kernel, tau=0.5, rest=-0.3, dt=0.05, batch_first=True)
    out, last_bf = first(stimuli.transpose(0, 1), return_state=True)
    assert out.shape == (3, 7, 12) and torch.equal(out, ref.transpose(0, 1)) and torch.equal(last_bf, ref[-1])
    empty, kept = field(stimuli[:0], return_state=True)
    assert empty.shape == (0, 3, 12) and torch.equal(kept, field.initial_state(3))
    assert "dt=0.05" in repr(field) and "batch_first=True" in repr(first)
    with pytest.raises(ValueError, match="pass `dt=` or build the field"):
        plain(stimuli)
    with pytest.raises(ValueError, match="pass `dt=` or build the field"):
        plain.step(plain.initial_state(1))
    with pytest.raises(ValueError, match=r"\(B, T, 12\)"):
        first(stimuli[0])
    with pytest.raises(TypeError, match="`batch_first`"):
        tf.NeuralField(12, kernel, batch_first=1)
    with pytest.raises((ValueError, TypeError), match="`dt`"):
        tf.NeuralField(12, kernel, dt=-0.1)


def _rk4_by_hand(rhs, u, dt):
    k1 = rhs(u)
    k2 = rhs(u + dt / 2 * k1)
    k3 = rhs(u + dt / 2 * k2)
    k4 = rhs(u + dt * k3)
    return u + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


@pytest.mark.parametrize("shape", [(9,), (4, 5)])
@pytest.mark.parametrize("spacing", [1.0, 0.5])
def test_global_inhibition_is_in_every_stage_of_every_integrator(shape, spacing):
    kernel = tf.MexicanHat(1.5, 1.0, 0.6, 2.0, radius=2)
    field = tf.NeuralField(shape, kernel, tau=0.7, rest=-0.3, activation=tf.Sigmoid(beta=2.0), spacing=spacing,
                           global_inhibition=0.4).double()
    plain = tf.NeuralField(shape, kernel, tau=0.7, rest=-0.3, activation=tf.Sigmoid(beta=2.0), spacing=spacing).double()
    g = torch.Generator().manual_seed(1)
    u = torch.randn((3, *shape), generator=g, dtype=torch.float64)
    s = torch.randn((3, *shape), generator=g, dtype=torch.float64)
    dims = tuple(range(1, len(shape) + 1))
    cell = spacing ** len(shape)

    def rhs(v):  # eq. with the global term, from the field without it
        total = field.activation(v).sum(dim=dims, keepdim=True)
        return plain.derivative(v, s) - 0.4 * cell * total / 0.7

    torch.testing.assert_close(field.derivative(u, s), rhs(u), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(field.step(u, s, dt=0.1, method="rk4"), _rk4_by_hand(rhs, u, 0.1), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(field.step(u, s, dt=0.1, method="euler"), u + 0.1 * rhs(u), rtol=1e-12, atol=1e-12)
    # adding the term to the stimulus once per step is Euler's answer, not RK4's
    frozen = -0.4 * cell * field.activation(u).sum(dim=dims, keepdim=True)
    assert (plain.step(u, s + frozen, dt=0.1) - field.step(u, s, dt=0.1)).abs().max() > 1e-6


def test_global_inhibition_equals_a_constant_kernel_that_reaches_every_cell():
    n = 10  # a finite field: radius n - 1 reaches every cell from every cell
    field = tf.NeuralField(n, tf.ArrayKernel([0.0]), rest=-0.2, activation=tf.Sigmoid(beta=3.0),
                           global_inhibition=0.25).double()
    constant = tf.NeuralField(n, tf.ArrayKernel([-0.25] * n), rest=-0.2, activation=tf.Sigmoid(beta=3.0)).double()
    u = torch.randn(4, n, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    torch.testing.assert_close(field.step(u, dt=0.05), constant.step(u, dt=0.05), rtol=1e-12, atol=1e-12)


def test_global_inhibition_is_a_learnable_parameter_with_a_checked_value():
    field = tf.NeuralField(7, tf.Gaussian(1.0, 1.0, radius=2), activation=tf.Sigmoid(beta=2.0),
                           global_inhibition=0.3).double()
    assert "global_inhibition" in dict(field.named_parameters()) and "global_inhibition=0.3" in repr(field)
    assert "global_inhibition" not in dict(tf.NeuralField(7, tf.Gaussian(1.0, 1.0, radius=2)).named_parameters())
    u = torch.randn(2, 7, dtype=torch.float64)

    def step(c: torch.Tensor) -> torch.Tensor:
        return torch.func.functional_call(field, {"global_inhibition": c}, (u[None],), {"dt": 0.1})

    assert gradcheck(step, (torch.tensor(0.3, dtype=torch.float64, requires_grad=True),))
    for bad in (-0.1, math.nan):
        with pytest.raises(ValueError, match="`global_inhibition`"):
            tf.NeuralField(7, tf.Gaussian(1.0, 1.0, radius=2), global_inhibition=bad)


def _linear_field(n, sigma, boundary="zero", noise_kernel=None, tau=0.5):
    # w = 0: every cell is an Ornstein-Uhlenbeck process du = -u/tau dt + sigma dW
    return tf.NeuralField(n, tf.ArrayKernel([0.0]), tau=tau, rest=0.0, boundary=boundary, noise=sigma,
                          noise_kernel=noise_kernel).double()


@pytest.mark.parametrize("dt", [0.05, 0.01])
def test_noise_gives_the_stationary_variance_of_a_linear_field(dt):
    tau, sigma = 0.5, 0.8
    field = _linear_field(16, sigma, tau=tau)
    g = torch.Generator().manual_seed(3)
    u = field.initial_state(2000)
    with torch.no_grad():
        for _ in range(round(8 * tau / dt)):  # 8 time constants: the start is forgotten to e^-8
            u = field.step(u, dt=dt, generator=g)
    a = 1 - dt / tau
    exact = sigma**2 * dt / (1 - a**2)  # Euler-Maruyama's own stationary variance of the OU process
    assert float(u.var()) == pytest.approx(exact, rel=0.04)
    assert abs(float(u.mean())) < 0.05
    # and the continuous one, sigma^2 tau / 2, within the scheme's O(dt) bias
    assert exact / (sigma**2 * tau / 2) == pytest.approx(1 / (1 - dt / (2 * tau)))


def test_correlated_noise_scales_the_variance_by_the_kernel_and_correlates_neighbours():
    kernel = tf.Gaussian(1.0, 1.5, radius=4, normalized=True)
    field = _linear_field(24, 1.0, boundary="periodic", noise_kernel=kernel)
    g = torch.Generator().manual_seed(4)
    u = field.initial_state(3000)
    with torch.no_grad():
        for _ in range(200):
            u = field.step(u, dt=0.02, generator=g)
    w = kernel.double().weight(1).detach()
    a = 1 - 0.02 / 0.5
    var = 0.02 / (1 - a**2) * float((w**2).sum())
    assert float(u.var()) == pytest.approx(var, rel=0.05)
    lag1 = float((w[:-1] * w[1:]).sum() / (w**2).sum())
    measured = float((u * torch.roll(u, 1, dims=1)).mean() / (u * u).mean())
    assert measured == pytest.approx(lag1, abs=0.03)


def test_noise_is_reproducible_from_a_generator_and_checked():
    field = _linear_field(8, 0.3)
    stimuli = torch.zeros(5, 4, 8, dtype=torch.float64)
    a = field(stimuli, dt=0.1, generator=torch.Generator().manual_seed(7))
    b = field(stimuli, dt=0.1, generator=torch.Generator().manual_seed(7))
    c = field(stimuli, dt=0.1, generator=torch.Generator().manual_seed(8))
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert not torch.equal(a[:, 0], a[:, 1])  # every sample draws its own noise
    quiet = _linear_field(8, 0.0)
    assert torch.equal(quiet(stimuli, dt=0.1), torch.zeros_like(stimuli))  # no noise: nothing moves at rest
    with pytest.raises(ValueError, match="Euler-Maruyama"):
        field.step(field.initial_state(1), dt=0.1, method="rk4")
    assert "noise=0.3" in repr(field)
    with pytest.raises(ValueError, match="`noise`"):
        _linear_field(8, -0.1)
    with pytest.raises(TypeError, match="`noise_kernel`"):
        tf.NeuralField(8, tf.ArrayKernel([0.0]), noise=0.1, noise_kernel="gaussian")


@pytest.mark.parametrize("shape", [(8,), (6, 6), (6, 10)])
@pytest.mark.parametrize("conv", ["direct", "fft", "matrix"])
def test_a_periodic_kernel_reaches_the_opposite_cell_once(shape, conv):
    r = min(shape) // 2  # on an even ring, offset n/2 is the cell opposite
    weight = tf.ArrayKernel(torch.arange(1.0, r + 2.0, dtype=torch.float64)).weight(len(shape))
    a = torch.randn((3, *shape), dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    out = Lateral(weight, shape, "periodic", conv)(a)
    # by hand: every cell j once, with the weight of its ring offset from i (the stencil's -r side)
    index = [torch.arange(n) for n in shape]
    expected = torch.zeros_like(a)
    for i in itertools.product(*index):
        for j in itertools.product(*index):
            offset = [((jj - ii + n // 2) % n) - n // 2 for ii, jj, n in zip(i, j, shape)]  # in [-n/2, n/2)
            if all(abs(o) <= r for o in offset):
                w = weight[tuple(r + o for o in offset)]
                expected[(slice(None), *i)] += w * a[(slice(None), *j)]
    torch.testing.assert_close(out, expected, rtol=1e-12, atol=1e-12)


def test_global_inhibition_equals_a_whole_ring_constant_kernel():
    n = 10
    field = tf.NeuralField(n, tf.ArrayKernel([0.0]), rest=-0.2, activation=tf.Sigmoid(beta=3.0), boundary="periodic",
                           global_inhibition=0.25).double()
    ring = tf.NeuralField(n, tf.ArrayKernel([-0.25] * (n // 2 + 1)), rest=-0.2, activation=tf.Sigmoid(beta=3.0),
                          boundary="periodic").double()
    assert ring.radius == n // 2
    u = torch.randn(4, n, dtype=torch.float64, generator=torch.Generator().manual_seed(6))
    torch.testing.assert_close(field.step(u, dt=0.05), ring.step(u, dt=0.05), rtol=1e-12, atol=1e-12)
