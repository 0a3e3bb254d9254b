"""The core under torch.compile, torch.export and the meta device; device=/dtype= and exact dtype casts."""

import contextlib
import logging
import warnings

import pytest
import torch
import torch._dynamo  # registers the compiler's loggers, which tracing_messages listens to
from torch import nn

import torchfield as tf
from torchfield import conv_choice, convolution, lattice

F64 = torch.float64
META = torch.device("meta")


class Step(nn.Module):
    """One RK4 step of a field, as a module for torch.export."""

    def __init__(self, field: tf.NeuralField) -> None:
        super().__init__()
        self.field = field

    def forward(self, u: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        return self.field.step(u, s, dt=0.05)


def smooth_field(shape, radius, k=1.0, **kwargs):
    """A Sigmoid field (no threshold for rounding to flip a cell)."""
    return tf.NeuralField(shape, tf.WizardHat(k, 2.0, 0.1, radius=radius, dtype=F64), tau=0.4, rest=-0.3,
                          activation=tf.Sigmoid(2.0, dtype=F64), dtype=F64, **kwargs)


@contextlib.contextmanager
def tracing_messages():
    """Collect every warning and every torch log record (warning and up) raised in the block.

    Dynamo reports what it cannot trace in user code (an ``lru_cache``, ``min(key=...)``) this
    way. Left out: torch's notice that its own ``torch.jit.script_method`` is deprecated,
    raised from inside torch/jit while the compiler loads.
    """
    found: list[str] = []

    class Handler(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            found.append(f"{record.name}: {record.getMessage()}")

    # torch's loggers (torch._dynamo, torch._inductor...) stop propagation at their own handlers
    handler = Handler(logging.WARNING)
    loggers = [log for name, log in logging.Logger.manager.loggerDict.items() if isinstance(log, logging.Logger)
               and (name == "torch" or name.startswith("torch.") and not log.propagate)]
    for log in loggers:
        log.addHandler(handler)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            yield found
        found += [f"{w.filename}: {w.message}" for w in caught if "torch/jit/" not in w.filename.replace("\\", "/")]
    finally:
        for log in loggers:
            log.removeHandler(handler)


@pytest.mark.parametrize("shape, radius, algorithm", [((2500,), 2, "direct"), ((4, 5), 3, "matrix")])
def test_compiled_step_under_auto_matches_eager_without_warnings(shape, radius, algorithm):
    field = smooth_field(shape, radius)
    assert field.lateral_operator().choose(3) == algorithm  # beyond the matrix limit and below it
    g = torch.Generator().manual_seed(0)
    u = -0.3 + 0.5 * torch.randn((3, *shape), generator=g, dtype=F64)
    s = torch.rand((3, *shape), generator=g, dtype=F64)
    torch._dynamo.reset()
    with tracing_messages() as messages:
        compiled = torch.compile(lambda u, s: field.step(u, s, dt=0.05), fullgraph=True)
        got = compiled(u, s)
    torch.testing.assert_close(got, field.step(u, s, dt=0.05), rtol=0, atol=1e-13)
    assert not torch.equal(got, u)  # the step moved the state
    assert messages == []


def test_two_exports_of_same_shaped_fields_give_their_own_eager_outputs():
    g = torch.Generator().manual_seed(1)
    u = -0.3 + 0.5 * torch.randn(2, 4, 5, generator=g, dtype=F64)
    s = torch.rand(2, 4, 5, generator=g, dtype=F64)
    outputs = []
    with tracing_messages() as messages:
        for k in (1.0, 1.7):  # the second export must not reuse the first one's tensors
            field = smooth_field((4, 5), 3, k=k)
            program = torch.export.export(Step(field), (u, s))
            out = program.module()(u, s)
            torch.testing.assert_close(out, field.step(u, s, dt=0.05), rtol=0, atol=1e-13)
            outputs.append(out)
    assert (outputs[0] - outputs[1]).abs().max() > 1e-3
    assert messages == []


def test_cost_model_runs_at_construction_only(monkeypatch):
    field = tf.NeuralField(21, tf.WizardHat(1.0, 2.0, 0.1, radius=10), activation=tf.Sigmoid(1.0))
    before = field.step(torch.zeros(4, 21), dt=0.05)

    def refuse(*args):
        raise AssertionError("the cost model ran during a step")

    for module in (conv_choice, convolution, lattice):
        monkeypatch.setattr(module, "auto_plan", refuse, raising=False)
    monkeypatch.setattr(conv_choice, "cost", refuse)
    # with gradients on, each step builds its operator afresh
    torch.testing.assert_close(field.step(torch.zeros(4, 21), dt=0.05), before)
    assert field.lateral_operator().choose(4096) == "matrix"


def check_meta_forward(field: tf.NeuralField) -> None:
    assert all(t.is_meta for t in list(field.parameters()) + list(field.buffers()))
    text = repr(field)
    assert "meta" in text and "radius=" in text
    u = field.initial_state(3)
    assert u.is_meta and u.shape == (3, *field.shape)
    stimulus = torch.zeros((3, *field.shape), device=META)
    out = field.step(u, stimulus, dt=0.1)
    assert out.is_meta and out.shape == u.shape
    assert field.derivative(u, stimulus).shape == u.shape
    trajectory = field(torch.zeros((5, 3, *field.shape), device=META), dt=0.1)
    assert trajectory.is_meta and trajectory.shape == (5, 3, *field.shape)
    with pytest.raises(ValueError, match="does not broadcast"):  # shapes are still checked
        field.step(u, torch.zeros((3, 7, 7), device=META), dt=0.1)


@pytest.mark.parametrize("shape", [(9,), (4, 5)])
def test_field_built_on_meta_has_repr_and_forward(shape):
    with torch.device("meta"):
        field = tf.NeuralField(shape, tf.WizardHat(1.0, 2.0, 0.1, radius=3), tau=0.5, rest=-0.3)
    check_meta_forward(field)


@pytest.mark.parametrize("conv", ["auto", "direct", "fft", "matrix"])
def test_real_field_moved_to_meta_has_repr_and_forward(conv):
    kernel = tf.MexicanHat(1.0, 1.0, 0.5, 2.0, radius=3) - 0.5 * tf.ArrayKernel([0.2, 0.1])
    field = tf.NeuralField((5, 6), kernel, rest=torch.linspace(-1, 0, 30).reshape(5, 6),
                           activation=tf.Sigmoid(2.0), conv=conv)
    assert "k=" not in repr(field) and "a_exc=1" in repr(field)  # real values while readable
    check_meta_forward(field.to("meta"))


def every_tensor(module: nn.Module) -> list[tuple[str, torch.Tensor]]:
    return list(module.named_parameters()) + list(module.named_buffers())


def builders(**factory):
    """One of each module that makes tensors, built with ``factory`` (device=, dtype=)."""
    return {
        "WizardHat": lambda: tf.WizardHat(1.0, 2.0, 0.1, radius=3, **factory),
        "Gaussian": lambda: tf.Gaussian(1.0, 0.7, radius=3, **factory),
        "MexicanHat": lambda: tf.MexicanHat(1.0, 1.0, 0.5, 2.0, radius=3, **factory),
        "ArrayKernel": lambda: tf.ArrayKernel([1.0, 0.1, -0.3], **factory),
        "ScaledKernel": lambda: 0.1 * tf.Gaussian(1.0, 0.7, radius=3, **factory),
        "NeuralField": lambda: tf.NeuralField((4, 5), tf.WizardHat(1.0, 2.0, 0.1, radius=3), tau=0.1,
                                              rest=-0.3, **factory),
        "NeuralField(Sigmoid, rest map)": lambda: tf.NeuralField(
            7, tf.ArrayKernel([0.3, 0.1]), rest=[-0.1 * i for i in range(7)], activation=tf.Sigmoid(0.3), **factory),
        "Connection": lambda: tf.Connection(7, tf.Gaussian(0.3, 1.1, radius=2), activation=tf.TanhRate(0.7),
                                            **factory),
        "VectorCoder": lambda: tf.VectorCoder((5, 6), (-0.3, 0.0), (0.7, 1.1), weights=[[1.0, 0.1], [0.0, 0.3]],
                                              **factory),
        "VectorCoder(cells)": lambda: tf.VectorCoder(21, -1.0, 0.7, centres="cells", **factory),
        "ArgmaxDecoder": lambda: tf.ArgmaxDecoder(11, -0.1, 0.3, fallback=0.1, **factory),
        "CentroidDecoder": lambda: tf.CentroidDecoder((5, 6), (-0.3, 0.0), (0.7, 1.1), centres="cells", **factory),
        "ValueMapDecoder": lambda: tf.ValueMapDecoder([[0.1, 0.2], [0.3, 0.4]], fallback=0.1, **factory),
        "ValueMapDecoder(learnable)": lambda: tf.ValueMapDecoder([0.1, 0.2], learnable=True, **factory),
        "Heaviside": lambda: tf.Heaviside(0.1, **factory),
    }


@pytest.mark.parametrize("name", list(builders()))
@pytest.mark.parametrize("device", ["cpu", "meta"])
def test_device_and_dtype_arguments_are_honoured(name, device):
    module = builders(device=device, dtype=F64)[name]()
    tensors = every_tensor(module)
    assert tensors
    for tname, t in tensors:
        assert (t.dtype, t.device.type) == (F64, device), f"{name}.{tname}"
    assert builders()[name]().state_dict().keys() == module.state_dict().keys()


@pytest.mark.parametrize("name", list(builders()))
def test_cast_after_construction_equals_construction_in_that_dtype(name):
    make = builders()[name]
    built64 = dict(every_tensor(builders(dtype=F64)[name]()))
    cast = dict(every_tensor(make().double()))
    for tname, t in built64.items():
        assert torch.equal(cast[tname], t), f"{name}.{tname}: {(cast[tname] - t).abs().max().item():.3g}"
    built32 = dict(every_tensor(make()))
    back = dict(every_tensor(builders(dtype=F64)[name]().float()))
    for tname, t in built32.items():
        assert t.dtype == torch.float32 and torch.equal(back[tname], t), f"{name}.{tname}"


def test_kernel_weights_follow_the_module_dtype_exactly():
    cast = tf.NeuralField(21, tf.WizardHat(1.0, 2.0, 0.1, radius=10), tau=0.1, rest=-0.3).double()
    direct = tf.NeuralField(21, tf.WizardHat(1.0, 2.0, 0.1, radius=10), tau=0.1, rest=-0.3, dtype=F64)
    w_cast, w_direct = (f.kernel.weight(1) for f in (cast, direct))
    assert w_cast.dtype == F64
    assert (w_cast - w_direct).abs().max() <= 1e-15
    assert cast.kernel.h0.item() == 0.1 and cast.rest.item() == -0.3  # no float32 rounding (4e-9, 1e-8)
    assert tf.ArrayKernel([1.0, 0.1, -0.3]).double().values.tolist() == [1.0, 0.1, -0.3]
    assert tf.ValueMapDecoder([0.1, 0.7]).double().values.tolist() == [0.1, 0.7]
    coder = tf.VectorCoder(3, -0.1, 0.1, weights=[0.3, 0.7]).double()
    assert coder.axis0.tolist() == [-0.1, 0.0, 0.1] and coder.weights.tolist() == [[0.3, 0.7]]
    # a kernel stored in float32 rounds 0.1 by ~1.5e-9, which the cast would otherwise keep
    assert abs(float(torch.tensor(0.1, dtype=torch.float32)) - 0.1) > 1e-9


def test_changed_parameters_are_cast_as_they_stand():
    kernel = tf.WizardHat(1.0, 2.0, 0.1, radius=3)
    with torch.no_grad():
        kernel.k.add_(0.1)  # trained: its float32 value is the value now
    kept = kernel.k.detach().clone()
    kernel.double()
    assert kernel.k.item() == kept.item() and kernel.k.item() != 1.1
    assert kernel.h0.item() == 0.1  # untouched: exact
    loaded = tf.WizardHat(0.0, 1.0, 0.0, radius=3)
    loaded.load_state_dict(tf.WizardHat(0.3, 1.0, 0.0, radius=3).state_dict())
    assert loaded.double().k.item() == float(torch.tensor(0.3))  # loaded values are not construction values


def test_a_compiled_smnf_walk_matches_the_eager_walk(float64):
    from plants import SimplestWalker
    from train.walker.controllers import hip
    from train.walker.kmap import GAMMA

    v = torch.tensor([[0.02, -0.39], [0.25, 0.1]])  # the second falls backwards (past 0.3 rad) at 0.35 s
    walks = []
    for compiled in (False, True):
        walker = SimplestWalker(gamma=GAMMA, hip=hip("smnf"), fall_angle=0.3, compiled=compiled)
        with torch.no_grad(), tf.no_validation():
            walks.append([walker.rollout(v, 1.0, dt=0.01), walker.rollout(v, 0.5, dt=0.01),  # the second reuses it
                          walker.rollout(v, 0.3, dt=0.01, record_hip=True)])  # a recording of its own
    for eager, fused in zip(*walks):
        assert eager.strikes.tolist() == fused.strikes.tolist() and eager.fallen.tolist() == fused.fallen.tolist()
        assert torch.allclose(eager.states, fused.states, rtol=0, atol=1e-12)
        assert torch.allclose(eager.strike_times.nan_to_num(), fused.strike_times.nan_to_num(), rtol=0, atol=1e-12)
        assert (eager.hip_states is None) == (fused.hip_states is None)
        if eager.hip_states is not None:
            assert torch.allclose(eager.hip_states, fused.hip_states, rtol=0, atol=1e-12)
    assert walks[0][0].fallen.tolist() == [False, True] and walks[0][0].strikes.tolist() == [1, 0]
