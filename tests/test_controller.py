"""LayeredController: shapes, decoded actions, pure `act` vs stateful forward, 2D fields,
gradients to kernel parameters, grid validation, dtype conversion."""

import copy

import pytest
import torch

import torchfield as tf
from torchfield.kernels import Gaussian, WizardHat

F64 = torch.float64
N = 21  # cells of the 1D representation, coding theta + 0.5 omega over [-1, 1] (pitch 0.1)


def force_of(v):
    """The force the ArgmaxDecoder over [-10, 10] reads for a bump on the cell nearest to v."""
    return 10.0 * torch.round(torch.as_tensor(v) * 10) / 10


def make_1d(activation=None, decoder=None, action_connection=True, **field_kwargs):
    coder = tf.VectorCoder(N, -1.0, 1.0, weights=[1.0, 0.5])
    kwargs = dict(tau=0.1, rest=-0.5, activation=activation)
    kwargs.update(field_kwargs)
    field = tf.NeuralField(N, WizardHat(k=1.0, delta=2.0, h0=0.2, radius=10), **kwargs)
    inp = tf.Connection(N, Gaussian(amplitude=5.0, sigma=1.0, radius=3))
    out = tf.Connection(N, Gaussian(amplitude=1.0, sigma=1.5, radius=4)) if action_connection else None
    decoder = tf.ArgmaxDecoder(N, -10.0, 10.0) if decoder is None else decoder
    return tf.LayeredController(coder, field, decoder, input_connection=inp, action_connection=out)


def make_direct(action_connection=None):
    coder = tf.VectorCoder(N, -1.0, 1.0, weights=[1.0, 0.5])
    return tf.LayeredController.direct(coder, tf.ArgmaxDecoder(N, -10.0, 10.0), action_connection=action_connection)


def observations(batch, seed=0):
    gen = torch.Generator().manual_seed(seed)
    return torch.stack([torch.rand(batch, generator=gen) * 1.2 - 0.6, torch.rand(batch, generator=gen) - 0.5], dim=1)


def snapshot(module):
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def same_state_dict(module, snap):
    now = module.state_dict()
    return now.keys() == snap.keys() and all(torch.equal(now[k], snap[k]) for k in snap)


# -- shapes and decoded values -------------------------------------------------------------------


@pytest.mark.parametrize("batch", [1, 7])
@pytest.mark.parametrize("variant", ["layered", "direct"])
def test_output_shapes(batch, variant):
    ctl = make_1d() if variant == "layered" else make_direct()
    obs = observations(batch)
    step = ctl.act(ctl.initial_state(batch), obs)
    assert isinstance(step, tf.ControllerStep)
    assert step.action.shape == (batch,)
    assert step.input.shape == (batch, N)
    assert step.rates.shape == (batch, N)
    if variant == "layered":
        assert step.state.shape == (batch, N)
    else:
        assert step.state is None and ctl.initial_state(batch) is None
    ctl.reset(batch)
    assert ctl(obs).shape == (batch,)


def test_layered_action_reads_the_coded_value():
    ctl = make_1d()
    obs = torch.tensor([[0.2, 0.4], [-0.5, 0.2], [0.0, 0.0], [0.61, 0.18]])  # v = 0.4, -0.4, 0.0, 0.7
    ctl.reset(4)
    first = ctl(obs)
    for _ in range(29):
        last = ctl(obs)
    expected = torch.tensor([4.0, -4.0, 0.0, 7.0])
    assert torch.equal(first, expected)
    assert torch.equal(last, expected)
    # a settled bump of a few cells, centred on the coded cell
    rates = ctl.representation.activation(ctl.state)
    assert 3 <= rates.sum(dim=1).min() and rates.sum(dim=1).max() <= 7
    assert torch.equal(rates.argmax(dim=1) + rates.sum(dim=1).long() // 2, torch.tensor([14, 6, 10, 17]))


def test_direct_action_is_the_coded_cell():
    ctl = make_direct()
    obs = observations(200, seed=1)
    step = ctl.act(None, obs)
    v = obs[:, 0] + 0.5 * obs[:, 1]
    assert torch.equal(step.input, step.rates)  # no representation: decoded from the input layer
    assert torch.allclose(step.action, force_of(v), atol=1e-5)
    assert (step.action - 10 * v).abs().max() <= 0.5 + 1e-5  # half a force cell


def test_direct_with_action_connection_keeps_the_peak():
    ctl = make_direct(tf.Connection(N, Gaussian(amplitude=1.0, sigma=1.0, radius=3)))
    obs = torch.tensor([[0.3, 0.0], [-0.1, -0.4]])  # v = 0.3, -0.3
    step = ctl.act(None, obs)
    assert torch.equal(step.rates, step.input)
    assert torch.allclose(step.action, torch.tensor([3.0, -3.0]))


# -- pure act vs stateful forward -------------------------------------------------------------------


@pytest.mark.parametrize("variant", ["layered", "direct"])
def test_act_is_pure(variant):
    ctl = make_1d() if variant == "layered" else make_direct()
    ctl.reset(5)
    held = ctl.state
    before = snapshot(ctl)
    obs = observations(5, seed=2)
    # a non-trivial state: a few steps in
    state = ctl.initial_state(5)
    for _ in range(3):
        state = ctl.act(state, obs).state
    state_copy = None if state is None else state.clone()
    one = ctl.act(state, obs)
    two = ctl.act(state, obs)
    for a, b in zip(one, two, strict=True):
        assert (a is None and b is None) or torch.equal(a, b)
    assert same_state_dict(ctl, before)
    assert ctl.state is held  # the held state is untouched
    if state is not None:
        assert torch.equal(state, state_copy)  # the given state is not modified in place
        assert not torch.equal(one.state, state)  # ... and the step did move the field


def test_reset_and_forward_match_a_manual_act_loop():
    ctl = make_1d()
    twin = copy.deepcopy(ctl)
    obs_seq = [observations(7, seed=s) for s in range(12)]
    ctl.reset(7)
    actions = [ctl(o) for o in obs_seq]
    state = twin.initial_state(7)
    manual = []
    for o in obs_seq:
        step = twin.act(state, o)
        state = step.state
        manual.append(step.action)
    assert torch.equal(torch.stack(actions), torch.stack(manual))
    assert torch.equal(ctl.state, state)
    # a later reset starts from rest again
    ctl.reset(7)
    assert torch.equal(ctl.state, twin.initial_state(7))
    assert torch.equal(ctl(obs_seq[0]), manual[0])


def test_the_representation_carries_memory_between_steps():
    ctl = make_1d()
    a, b = torch.tensor([[0.4, 0.0]]), torch.tensor([[-0.4, 0.0]])
    ctl.reset(1)
    for _ in range(20):
        ctl(a)
    after_a = ctl.act(ctl.state, b).state
    fresh = ctl.act(ctl.initial_state(1), b).state
    assert not torch.allclose(after_a, fresh)


@pytest.mark.parametrize("variant", ["layered", "direct"])
def test_forward_before_reset_raises(variant):
    ctl = make_1d() if variant == "layered" else make_direct()
    with pytest.raises(ValueError, match="call `controller.reset"):
        ctl(observations(3))
    ctl.reset(3)
    with pytest.raises(ValueError):
        ctl(observations(4))  # batch differs from reset()
    assert ctl(observations(3)).shape == (3,)


# -- 2D -------------------------------------------------------------------------------------------------


def make_2d(direct=False):
    shape, low, high = (17, 17), (-1.0, -1.0), (1.0, 1.0)  # pitch 0.125
    coder = tf.VectorCoder(shape, low, high)
    grid = torch.linspace(-1.0, 1.0, 17)
    values = grid[:, None] + 2.0 * grid[None, :]  # W(x, y) = x + 2 y
    decoder = tf.ValueMapDecoder(values)
    if direct:
        return tf.LayeredController.direct(coder, decoder), grid, values
    field = tf.NeuralField(shape, WizardHat(k=1.0, delta=1.5, h0=0.1, radius=5), tau=0.1, rest=-0.5)
    inp = tf.Connection(shape, Gaussian(amplitude=5.0, sigma=1.0, radius=2))
    return tf.LayeredController(coder, field, decoder, input_connection=inp, dt=0.025), grid, values


def test_2d_controller_decodes_the_value_map():
    ctl, grid, values = make_2d()
    points = torch.tensor([[0.25, -0.5], [-0.375, 0.125], [0.0, 0.0]])  # on cells, away from the edges
    ctl.reset(3)
    for _ in range(10):
        action = ctl(points)
    step = ctl.act(ctl.state, points)
    assert step.state.shape == (3, 17, 17) and step.action.shape == (3,)
    # thesis eq. 4-7 by hand, from the rates the action was read from
    r = step.rates
    by_hand = (values * r).sum(dim=(1, 2)) / r.sum(dim=(1, 2))
    assert r.sum(dim=(1, 2)).min() > 0
    assert torch.allclose(step.action, by_hand, atol=1e-6)
    # a bump symmetric about the coded cell reads W there, x + 2 y, on a linear map
    assert torch.allclose(action, points[:, 0] + 2 * points[:, 1], atol=1e-4)


def test_2d_direct_controller_reads_the_map_at_the_coded_cell():
    ctl, grid, values = make_2d(direct=True)
    points = torch.rand(50, 2, generator=torch.Generator().manual_seed(3)) * 2 - 1
    i = (points[:, 0:1] - grid).abs().argmin(dim=1)
    j = (points[:, 1:2] - grid).abs().argmin(dim=1)
    assert torch.allclose(ctl.act(None, points).action, values[i, j], atol=1e-6)


# -- gradients -------------------------------------------------------------------------------------------


def centroid_sigmoid_controller():
    return make_1d(activation=tf.Sigmoid(beta=4.0, threshold=0.0), decoder=tf.CentroidDecoder(N, -10.0, 10.0))


def test_gradients_flow_from_the_action_to_the_kernels():
    ctl = centroid_sigmoid_controller()
    obs = observations(4, seed=4)
    state = ctl.initial_state(4)
    for _ in range(5):
        step = ctl.act(state, obs)
        state = step.state
    loss = ((step.action - 2.0) ** 2).mean()
    loss.backward()
    for name in [
        "representation.kernel.k",
        "representation.kernel.delta",
        "representation.kernel.h0",
        "representation.tau",
        "representation.rest",
        "representation.activation.beta",
        "input_connection.kernel.amplitude",
        "input_connection.kernel.sigma",
        "action_connection.kernel.sigma",
    ]:
        g = dict(ctl.named_parameters())[name].grad
        assert g is not None, name
        assert torch.isfinite(g).all(), name
        assert g.abs().sum() > 0, name


def test_gradient_to_a_kernel_parameter_matches_finite_differences():
    previous = torch.get_default_dtype()
    torch.set_default_dtype(F64)
    try:
        ctl = centroid_sigmoid_controller()
    finally:
        torch.set_default_dtype(previous)
    obs = observations(3, seed=5).to(F64)

    def rollout(k):
        ctl.representation.kernel.k.data.fill_(k)
        state = ctl.initial_state(3)
        for _ in range(4):
            step = ctl.act(state, obs)
            state = step.state
        return step.action.sum()

    k0 = 1.0
    ctl.zero_grad()
    rollout(k0).backward()
    analytic = ctl.representation.kernel.k.grad.item()
    eps = 1e-6
    with torch.no_grad():
        numeric = (rollout(k0 + eps) - rollout(k0 - eps)).item() / (2 * eps)
    assert analytic != 0
    assert analytic == pytest.approx(numeric, rel=1e-5, abs=1e-9)


def test_heaviside_controller_trains_through_the_surrogate():
    ctl = make_1d(decoder=tf.CentroidDecoder(N, -10.0, 10.0))  # default Heaviside field
    obs = observations(4, seed=6)
    ctl.act(ctl.initial_state(4), obs).action.sum().backward()
    g = ctl.input_connection.kernel.amplitude.grad
    assert g is not None and torch.isfinite(g) and g != 0


# -- validation ---------------------------------------------------------------------------------------------


def test_mismatched_grids_raise():
    coder21 = tf.VectorCoder(N, -1.0, 1.0)
    coder17 = tf.VectorCoder(17, -1.0, 1.0)
    field = tf.NeuralField(N, WizardHat(1.0, 2.0, 0.2, radius=10))
    conn21 = tf.Connection(N, Gaussian(1.0, 1.0, radius=3))
    conn17 = tf.Connection(17, Gaussian(1.0, 1.0, radius=3))
    dec = tf.ArgmaxDecoder(N, -1.0, 1.0)
    with pytest.raises(ValueError):
        tf.LayeredController(coder17, field, dec, input_connection=conn21)
    with pytest.raises(ValueError):
        tf.LayeredController(coder21, field, dec, input_connection=conn17)
    with pytest.raises(ValueError):
        tf.LayeredController(tf.VectorCoder((N, N), (-1.0, -1.0), (1.0, 1.0)), field, dec, input_connection=conn21)
    with pytest.raises(ValueError):
        tf.LayeredController(coder21, field, dec)  # no input connection
    ok = tf.LayeredController(coder21, field, dec, input_connection=conn21)
    assert ok.act(ok.initial_state(1), torch.zeros(1)).action.shape == (1,)


@pytest.mark.parametrize("what", ["action_connection", "decoder"])
def test_mismatched_output_grid_raises_valueerror_by_the_first_step(what):
    coder = tf.VectorCoder(N, -1.0, 1.0)
    field = tf.NeuralField(N, WizardHat(1.0, 2.0, 0.2, radius=10))
    conn = tf.Connection(N, Gaussian(1.0, 1.0, radius=3))
    dec = tf.ArgmaxDecoder(17 if what == "decoder" else N, -1.0, 1.0)
    out = tf.Connection(17, Gaussian(1.0, 1.0, radius=3)) if what == "action_connection" else None
    with pytest.raises(ValueError):
        ctl = tf.LayeredController(coder, field, dec, input_connection=conn, action_connection=out)
        ctl.act(ctl.initial_state(2), torch.zeros(2))


def test_direct_rejects_a_decoder_of_another_grid_by_the_first_step():
    with pytest.raises(ValueError):
        ctl = tf.LayeredController.direct(tf.VectorCoder(N, -1.0, 1.0), tf.CentroidDecoder(17, -1.0, 1.0))
        ctl.act(None, torch.zeros(2))


def test_bad_dt_raises():
    coder = tf.VectorCoder(N, -1.0, 1.0)
    field = tf.NeuralField(N, WizardHat(1.0, 2.0, 0.2, radius=10))
    conn = tf.Connection(N, Gaussian(1.0, 1.0, radius=3))
    for dt in (0.0, -0.1):
        with pytest.raises(ValueError):
            tf.LayeredController(coder, field, tf.ArgmaxDecoder(N, -1.0, 1.0), input_connection=conn, dt=dt)


# -- dtype ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("variant", ["layered", "direct"])
def test_to_float64_converts_everything(variant):
    ref = centroid_sigmoid_controller() if variant == "layered" else make_direct()
    ctl = copy.deepcopy(ref).to(F64)
    tensors = list(ctl.parameters()) + list(ctl.buffers())
    assert len(tensors) > 0 and all(t.dtype == F64 for t in tensors)
    obs = observations(6, seed=7)
    state = ctl.initial_state(6)
    ref_state = ref.initial_state(6)
    for _ in range(5):
        step = ctl.act(state, obs.to(F64))
        ref_step = ref.act(ref_state, obs)
        state, ref_state = step.state, ref_step.state
    assert step.action.dtype == F64 and step.rates.dtype == F64 and step.input.dtype == F64
    if variant == "layered":
        assert step.state.dtype == F64
    assert torch.allclose(step.action, ref_step.action.to(F64), atol=1e-4)
    with pytest.raises(TypeError):
        ctl.act(state, obs)  # a float32 observation into a float64 controller
    ctl.reset(6)
    assert ctl(obs.to(F64)).dtype == F64


def test_to_float64_after_reset_converts_the_held_state():
    # regression: the held state was a plain attribute, left float32 by `.to(float64)`
    ctl = make_1d()
    ctl.reset(2)
    ctl.to(F64)
    assert ctl.state.dtype == F64
    action = ctl(observations(2).to(F64))
    assert action.dtype == F64 and ctl.state.dtype == F64
    assert "state" not in ctl.state_dict()  # runtime state, not a saved parameter
