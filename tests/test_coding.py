"""Vector coding and decoding: hard and soft codes, round trips, fallbacks, gradients, validation."""

import contextlib
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import torchfield as tf

F64 = torch.float64


@contextlib.contextmanager
def default_dtype(dtype):
    previous = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        yield
    finally:
        torch.set_default_dtype(previous)


@pytest.fixture
def f64():
    """Build modules in float64 from the start: grids and maps built in float32 and then cast
    carry float32 rounding (about 1e-7 relative), which the half-pitch bounds below would see."""
    with default_dtype(F64):
        yield


def nodes(n, lo, hi):
    """Cell positions for centres="nodes", written out."""
    return [lo + i * (hi - lo) / (n - 1) for i in range(n)]


def cells(n, lo, hi):
    """Cell positions for centres="cells", written out."""
    return [lo + (i + 0.5) * (hi - lo) / n for i in range(n)]


# -- hard (one-hot) codes ---------------------------------------------------------------


@pytest.mark.parametrize(
    "centres, value, index",
    [
        # 21 nodes on [-1, 1]: pitch 0.1, node i at -1 + 0.1 i; 0 is the middle node
        ("nodes", 0.0, 10),
        ("nodes", 0.33, 13),  # nearest node 0.3
        ("nodes", 0.37, 14),  # nearest node 0.4
        ("nodes", -1.0, 0),
        ("nodes", 1.0, 20),
        # 20 cells on [-1, 1]: pitch 0.1, centre i at -0.95 + 0.1 i; cell i holds [-1 + 0.1 i, -0.9 + 0.1 i)
        ("cells", 0.01, 10),
        ("cells", -0.01, 9),
        ("cells", 0.37, 13),
        ("cells", -1.0, 0),
        ("cells", 1.0, 19),  # the top end floors to n and is kept in the last cell
    ],
)
def test_hard_code_1d_is_one_hot_at_the_right_cell(centres, value, index):
    n = 21 if centres == "nodes" else 20
    coder = tf.VectorCoder(n, -1.0, 1.0, centres=centres, amplitude=2.5)
    code = coder(torch.tensor([value]))
    assert code.shape == (1, n)
    expected = torch.zeros(1, n)
    expected[0, index] = 2.5
    assert torch.equal(code, expected)


def test_cell_positions_match_the_documented_formulas():
    assert torch.allclose(tf.VectorCoder(11, -2.0, 3.0).axis0, torch.tensor(nodes(11, -2.0, 3.0)))
    assert torch.allclose(tf.VectorCoder(10, -2.0, 3.0, centres="cells").axis0, torch.tensor(cells(10, -2.0, 3.0)))
    assert tf.VectorCoder(11, -2.0, 3.0).pitch == [pytest.approx(0.5)]
    assert tf.VectorCoder(10, -2.0, 3.0, centres="cells").pitch == [pytest.approx(0.5)]


@pytest.mark.parametrize("centres", ["nodes", "cells"])
def test_hard_code_2d_is_one_hot_at_the_right_cell(centres):
    # 2D axes with different sizes and ranges: (9, 13) on [0, 8] x [-6, 6] (nodes: pitch 1 on both)
    shape, low, high = (9, 13), (0.0, -6.0), (8.0, 6.0)
    coder = tf.VectorCoder(shape, low, high, centres=centres)
    points = torch.tensor([[2.2, 3.4], [7.9, -5.9], [0.1, 0.2]])
    code = coder(points)
    assert code.shape == (3, 9, 13)
    pos0 = torch.tensor((nodes if centres == "nodes" else cells)(9, 0.0, 8.0))
    pos1 = torch.tensor((nodes if centres == "nodes" else cells)(13, -6.0, 6.0))
    for b, (x, y) in enumerate(points.tolist()):
        i = int((pos0 - x).abs().argmin())
        j = int((pos1 - y).abs().argmin())
        expected = torch.zeros(9, 13)
        expected[i, j] = 1.0
        assert torch.equal(code[b], expected), (b, i, j)


# -- linear combinations -----------------------------------------------------------------


def test_weights_code_a_linear_combination_1d():
    # theta + 0.5 omega, the cart-pole coding
    coder = tf.VectorCoder(21, -1.0, 1.0, weights=[1.0, 0.5])
    x = torch.tensor([[0.2, 0.4], [-0.3, -0.82], [0.1, 0.0]])  # v = 0.4, -0.71, 0.1
    assert torch.allclose(coder.value(x), torch.tensor([[0.4], [-0.71], [0.1]]))
    code = coder(x)
    assert code.argmax(dim=1).tolist() == [14, 3, 11]
    assert torch.equal(code.sum(dim=1), torch.ones(3))
    # the same code as coding the combined value directly
    plain = tf.VectorCoder(21, -1.0, 1.0)
    assert torch.equal(code, plain(torch.tensor([0.4, -0.71, 0.1])))


def test_weights_code_a_linear_combination_2d():
    # v1 = x0 + x2, v2 = 2 x1 - x2 on a 11x11 node grid over [-5, 5]^2 (pitch 1)
    w = [[1.0, 0.0, 1.0], [0.0, 2.0, -1.0]]
    coder = tf.VectorCoder((11, 11), (-5.0, -5.0), (5.0, 5.0), weights=w)
    x = torch.tensor([[1.0, 0.5, 1.1], [-2.0, -1.0, 0.2]])  # v = (2.1, -0.1), (-1.8, -2.2)
    code = coder(x)
    rows = [divmod(int(k), 11) for k in code.flatten(1).argmax(dim=1)]
    assert rows == [(7, 5), (3, 3)]
    assert torch.equal(code.flatten(1).sum(dim=1), torch.ones(2))


def test_weights_need_the_right_input_width():
    coder = tf.VectorCoder(21, -1.0, 1.0, weights=[1.0, 0.5])
    with pytest.raises(ValueError):
        coder(torch.zeros(4, 3))
    with pytest.raises(ValueError):
        coder(torch.zeros(4))


def test_learned_weights_are_a_parameter_with_the_gradient_of_the_code():
    x = torch.tensor([[0.2, 0.1], [-0.3, 0.4]], dtype=torch.float64)
    coder = tf.VectorCoder(21, -1.0, 1.0, weights=[1.0, 0.5], learn_weights=True, mode="soft", dtype=torch.float64)
    assert [n for n, _ in coder.named_parameters()] == ["weights"] and "weights" in coder.state_dict()
    fixed = tf.VectorCoder(21, -1.0, 1.0, weights=[1.0, 0.5], mode="soft", dtype=torch.float64)
    assert list(fixed.parameters()) == [] and torch.equal(coder(x), fixed(x))  # the same code either way

    def code(w: torch.Tensor) -> torch.Tensor:
        return torch.func.functional_call(coder, {"weights": w}, (x,))

    assert torch.autograd.gradcheck(code, (coder.weights.detach().clone().requires_grad_(True),))


def test_learned_weights_need_weights_and_a_bool():
    with pytest.raises(ValueError, match="needs `weights`"):
        tf.VectorCoder(21, -1.0, 1.0, learn_weights=True)
    with pytest.raises(TypeError, match="`learn_weights`"):
        tf.VectorCoder(21, -1.0, 1.0, weights=[1.0], learn_weights=1)


def test_periodic_input_codes_a_turn_round_as_the_same_value():
    periods = [None, 2 * math.pi, None, None]
    coder = tf.VectorCoder(21, -0.25, 0.25, weights=[0.0, 1.0, 0.0, 0.5], periods=periods, dtype=F64)
    plain = tf.VectorCoder(21, -0.25, 0.25, weights=[0.0, 1.0, 0.0, 0.5], dtype=F64)
    x = torch.tensor([[0.3, 0.1, -0.2, 0.05], [1.0, -0.2, 0.4, 0.3]], dtype=F64)
    for turns in (-3, -1, 1, 2):
        turned = x.clone()
        turned[:, 1] += 2 * math.pi * turns
        assert torch.allclose(coder.value(turned), plain.value(x), atol=1e-12)
        assert torch.equal(coder(turned), plain(x))
    assert torch.equal(coder(x), plain(x))  # within half a period nothing changes
    # exactly half a period off keeps its sign: a pole hanging at pi is coded at pi
    hanging = torch.tensor([[0.0, math.pi, 0.0, 0.0], [0.0, -math.pi, 0.0, 0.0]], dtype=F64)
    assert torch.equal(coder.value(hanging), plain.value(hanging))
    assert "periods=(None, 6.28" in repr(coder)


def test_periodic_input_without_weights_and_in_2d():
    ring = tf.VectorCoder(11, -0.5, 0.5, periods=[1.0], dtype=F64)
    assert torch.allclose(ring.value(torch.tensor([0.9, -0.7, 0.2], dtype=F64)).ravel(),
                          torch.tensor([-0.1, 0.3, 0.2], dtype=F64), atol=1e-12)
    torus = tf.VectorCoder((9, 9), (-1.0, -1.0), (1.0, 1.0), periods=[2.0, None], dtype=F64)
    p = torch.tensor([[1.5, 1.5], [-0.25, 0.5]], dtype=F64)
    assert torch.allclose(torus.value(p), torch.tensor([[-0.5, 1.5], [-0.25, 0.5]], dtype=F64), atol=1e-12)


def test_periodic_learned_weights_have_the_gradient_of_the_code():
    x = torch.tensor([[0.2, 7.0], [-0.3, -4.0]], dtype=F64)  # the angle more than half a turn off
    coder = tf.VectorCoder(21, -1.0, 1.0, weights=[0.5, 0.2], learn_weights=True, periods=[None, 2 * math.pi],
                           mode="soft", dtype=F64)

    def code(w: torch.Tensor) -> torch.Tensor:
        return torch.func.functional_call(coder, {"weights": w}, (x,))

    assert torch.autograd.gradcheck(code, (coder.weights.detach().clone().requires_grad_(True),))


@pytest.mark.parametrize("periods, match", [([1.0], "sequence of 2"), ("ab", "sequence of 2"),
                                            ([None, -1.0], r"periods\[1\]"), ([None, math.nan], r"periods\[1\]"),
                                            (3.0, "sequence of 2")])
def test_periods_are_checked(periods, match):
    with pytest.raises(ValueError, match=match):
        tf.VectorCoder(21, -1.0, 1.0, weights=[1.0, 0.5], periods=periods)


# -- clipping ------------------------------------------------------------------------------


@pytest.mark.parametrize("centres", ["nodes", "cells"])
def test_clip_puts_out_of_range_values_in_the_end_cells(centres):
    n = 21 if centres == "nodes" else 20
    coder = tf.VectorCoder(n, -1.0, 1.0, centres=centres)
    code = coder(torch.tensor([-7.0, -1.3, 1.3, 42.0]))
    assert code.argmax(dim=1).tolist() == [0, 0, n - 1, n - 1]
    assert torch.equal(code.sum(dim=1), torch.ones(4))


def test_clip_centres_a_soft_bump_on_the_range_end():
    coder = tf.VectorCoder(21, -1.0, 1.0, mode="soft")
    code = coder(torch.tensor([3.0]))
    assert torch.allclose(code, coder(torch.tensor([1.0])))
    assert code[0, -1] == pytest.approx(1.0)


@pytest.mark.parametrize("centres", ["nodes", "cells"])
def test_no_clip_gives_an_all_zero_hard_code_out_of_range(centres):
    n = 21 if centres == "nodes" else 20
    coder = tf.VectorCoder(n, -1.0, 1.0, centres=centres, clip=False)
    code = coder(torch.tensor([-7.0, -1.3, 1.3, 42.0, 0.0]))
    assert torch.equal(code[:4], torch.zeros(4, n))
    assert code[4].sum() == 1.0  # an in-range value is still coded


def test_no_clip_nodes_just_beyond_the_end_is_all_zero():
    # regression: a value within half a pitch beyond an end node used to round onto that node
    coder = tf.VectorCoder(21, -1.0, 1.0, clip=False)  # pitch 0.1
    code = coder(torch.tensor([1.03, -1.03, 1.0, -1.0]))
    assert torch.equal(code[:2], torch.zeros(2, 21))
    assert code[2, 20] == 1.0 and code[3, 0] == 1.0  # the ends themselves are in range


def test_no_clip_cells_top_end_is_coded():
    coder = tf.VectorCoder(20, -1.0, 1.0, centres="cells", clip=False)
    code = coder(torch.tensor([1.0, -1.0]))
    assert code[0, 19] == 1.0 and code[1, 0] == 1.0
    assert torch.equal(code.sum(dim=1), torch.ones(2))


def test_no_clip_2d_one_coordinate_out_of_range_is_all_zero():
    coder = tf.VectorCoder((5, 5), (-1.0, -1.0), (1.0, 1.0), clip=False)
    code = coder(torch.tensor([[0.0, 3.0], [-3.0, 0.0], [0.0, 0.0]]))
    assert torch.equal(code[:2], torch.zeros(2, 5, 5))
    assert code[2, 2, 2] == 1.0


def test_no_clip_soft_bump_is_off_centre():
    coder = tf.VectorCoder(21, -1.0, 1.0, mode="soft", clip=False)
    v = 1.25
    code = coder(torch.tensor([v]))
    pos = torch.tensor(nodes(21, -1.0, 1.0))
    assert torch.allclose(code[0], torch.exp(-0.5 * ((pos - v) / 0.1) ** 2), atol=1e-6)
    assert code[0, -1] < 0.05  # the peak lies outside the field


# -- soft codes ---------------------------------------------------------------------------


@pytest.mark.parametrize("centres", ["nodes", "cells"])
def test_soft_code_1d_matches_the_gaussian_formula(centres):
    n, lo, hi, width, amp = 15, -3.0, 4.0, 0.8, 1.7
    coder = tf.VectorCoder(n, lo, hi, mode="soft", width=width, amplitude=amp, centres=centres)
    values = [-2.9, 0.3, 3.2]
    code = coder(torch.tensor(values))
    pos = (nodes if centres == "nodes" else cells)(n, lo, hi)
    for b, v in enumerate(values):
        expected = torch.tensor([amp * math.exp(-((p - v) ** 2) / (2 * width**2)) for p in pos])
        assert torch.allclose(code[b], expected, atol=1e-6)


def test_soft_width_defaults_to_one_pitch():
    assert tf.VectorCoder(21, -1.0, 1.0, mode="soft").width == pytest.approx(0.1)
    assert tf.VectorCoder((11, 5), (0.0, 0.0), (10.0, 2.0), mode="soft").width == pytest.approx(0.5)


@pytest.mark.parametrize("centres", ["nodes", "cells"])
def test_soft_code_2d_is_the_product_of_axis_bumps(centres):
    shape, low, high, width = (7, 9), (-1.0, 0.0), (1.0, 4.0), 0.4
    coder = tf.VectorCoder(shape, low, high, mode="soft", width=width, centres=centres)
    v = (0.25, 1.3)
    code = coder(torch.tensor([v]))[0]
    fn = nodes if centres == "nodes" else cells
    for i, x in enumerate(fn(7, -1.0, 1.0)):
        for j, y in enumerate(fn(9, 0.0, 4.0)):
            expected = math.exp(-((x - v[0]) ** 2 + (y - v[1]) ** 2) / (2 * width**2))
            assert code[i, j].item() == pytest.approx(expected, abs=1e-6)


def test_soft_centroid_decode_has_unit_gradient_in_the_interior(f64):
    coder = tf.VectorCoder(21, -1.0, 1.0, mode="soft").double()
    decoder = tf.CentroidDecoder(21, -1.0, 1.0).double()
    v = torch.linspace(-0.6, 0.6, 25, dtype=F64, requires_grad=True)
    out = decoder(coder(v))
    (grad,) = torch.autograd.grad(out.sum(), v)
    assert torch.allclose(grad, torch.ones_like(grad), atol=1e-3)
    assert torch.allclose(out, v.detach(), atol=1e-4)


def test_soft_centroid_decode_2d_has_identity_jacobian_in_the_interior(f64):
    coder = tf.VectorCoder((17, 17), (-1.0, -1.0), (1.0, 1.0), mode="soft").double()
    decoder = tf.CentroidDecoder((17, 17), (-1.0, -1.0), (1.0, 1.0)).double()
    point = torch.tensor([0.13, -0.31], dtype=F64)
    jac = torch.autograd.functional.jacobian(lambda p: decoder(coder(p[None]))[0], point)
    assert torch.allclose(jac, torch.eye(2, dtype=F64), atol=1e-3)


def test_soft_code_gradient_matches_finite_differences(f64):
    coder = tf.VectorCoder(9, -1.0, 1.0, mode="soft", width=0.3, weights=[1.0, 0.5]).double()
    x = torch.tensor([[0.1, -0.4], [0.5, 0.3]], dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(coder, (x,))


# -- round trips ------------------------------------------------------------------------------


@pytest.mark.parametrize("centres", ["nodes", "cells"])
@pytest.mark.parametrize("decoder_cls", [tf.ArgmaxDecoder, tf.CentroidDecoder])
@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_round_trip_1d_dense_sweep(centres, decoder_cls, mode, f64):
    n, lo, hi = 21, -2.0, 3.0
    pitch = (hi - lo) / (n - 1 if centres == "nodes" else n)
    coder = tf.VectorCoder(n, lo, hi, mode=mode, centres=centres)
    decoder = decoder_cls(n, lo, hi, centres=centres)
    if mode == "soft" and decoder_cls is tf.CentroidDecoder:
        # a bump cut off by the range end has a biased centroid: keep three widths inside
        lo, hi = lo + 3 * pitch, hi - 3 * pitch
    v = torch.linspace(lo, hi, 4001, dtype=F64)
    err = (decoder(coder(v)) - v).abs().max().item()
    assert err <= pitch / 2 + 1e-9


@pytest.mark.parametrize("centres", ["nodes", "cells"])
@pytest.mark.parametrize("decoder_cls", [tf.ArgmaxDecoder, tf.CentroidDecoder])
def test_round_trip_2d_random(centres, decoder_cls, f64):
    shape, low, high = (9, 14), (-1.0, 0.0), (1.0, 7.0)
    div = [s - 1 if centres == "nodes" else s for s in shape]
    pitch = torch.tensor([(h - l) / d for l, h, d in zip(low, high, div, strict=True)], dtype=F64)
    coder = tf.VectorCoder(shape, low, high, centres=centres)
    decoder = decoder_cls(shape, low, high, centres=centres)
    gen = torch.Generator().manual_seed(1)
    u = torch.rand(3000, 2, generator=gen, dtype=F64)
    v = torch.tensor(low, dtype=F64) + u * (torch.tensor(high, dtype=F64) - torch.tensor(low, dtype=F64))
    out = decoder(coder(v))
    assert out.shape == (3000, 2)
    assert ((out - v).abs() <= pitch / 2 + 1e-9).all()


def test_round_trip_2d_soft_centroid_interior(f64):
    coder = tf.VectorCoder((17, 17), (-1.0, -1.0), (1.0, 1.0), mode="soft").double()
    decoder = tf.CentroidDecoder((17, 17), (-1.0, -1.0), (1.0, 1.0)).double()
    gen = torch.Generator().manual_seed(2)
    v = (torch.rand(500, 2, generator=gen, dtype=F64) - 0.5) * 1.2  # within [-0.6, 0.6]^2
    assert (decoder(coder(v)) - v).abs().max() < 0.01 * 0.125


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(2, 60),
    lo=st.floats(-50.0, 50.0),
    span=st.floats(0.5, 100.0),
    centres=st.sampled_from(["nodes", "cells"]),
    fractions=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=20),
)
def test_round_trip_1d_property(n, lo, span, centres, fractions):
    hi = lo + span
    pitch = span / (n - 1 if centres == "nodes" else n)
    with default_dtype(F64):
        coder = tf.VectorCoder(n, lo, hi, centres=centres)
        decoders = [cls(n, lo, hi, centres=centres) for cls in (tf.ArgmaxDecoder, tf.CentroidDecoder)]
    v = torch.tensor([lo + f * span for f in fractions], dtype=F64).clamp(lo, hi)
    code = coder(v)
    assert torch.equal(code.sum(dim=1), torch.ones(len(fractions), dtype=F64))
    for decoder in decoders:
        out = decoder(code)
        assert ((out - v).abs() <= pitch / 2 * (1 + 1e-9) + 1e-9).all()


# -- decoders ---------------------------------------------------------------------------------


def test_value_map_decoder_is_eq_4_7_by_hand(f64):
    gen = torch.Generator().manual_seed(3)
    values = torch.randn(5, 6, generator=gen, dtype=F64)
    activity = torch.rand(3, 5, 6, generator=gen, dtype=F64)
    decoder = tf.ValueMapDecoder(values)
    out = decoder(activity)
    assert out.shape == (3,)
    for b in range(3):
        num = sum(values[i, j].item() * activity[b, i, j].item() for i in range(5) for j in range(6))
        den = sum(activity[b, i, j].item() for i in range(5) for j in range(6))
        assert out[b].item() == pytest.approx(num / den, rel=1e-12)


def test_value_map_decoder_averages_another_map_with_its_fallback(f64):
    gen = torch.Generator().manual_seed(4)
    own, other = torch.randn(4, 5, generator=gen, dtype=F64), torch.randn(4, 5, generator=gen, dtype=F64)
    decoder = tf.ValueMapDecoder(own, fallback=2.5)
    activity = torch.rand(3, 4, 5, generator=gen, dtype=F64)
    activity[2] = 0.0  # a quiet field: the fallback
    assert torch.equal(decoder.average(activity, own), decoder(activity))
    assert torch.allclose(decoder.average(activity, other)[:2], tf.ValueMapDecoder(other)(activity)[:2], rtol=1e-14)
    assert decoder.average(activity, other)[2].item() == 2.5
    with pytest.raises(ValueError, match="map's shape"):
        decoder.average(activity, torch.zeros(5, 4, dtype=F64))


def test_decoders_traced_read_the_same_means_as_eager(f64):
    """Traced code takes the weighted sums as products and row sums; the values agree to rounding."""
    gen = torch.Generator().manual_seed(5)
    values = torch.randn(6, 7, generator=gen, dtype=F64)
    activity = torch.rand(4, 6, 7, generator=gen, dtype=F64)
    activity[3] = 0.0
    value_map, centroid = tf.ValueMapDecoder(values, fallback=-1.0), tf.CentroidDecoder((6, 7), (0.0, 0.0), (1.0, 2.0))
    for decoder in (value_map, centroid):
        traced = torch.compile(decoder, backend="eager", fullgraph=True)
        assert torch.allclose(traced(activity), decoder(activity), rtol=1e-14, atol=1e-15)


def test_value_map_decoder_1d_and_one_hot_reads_the_map():
    values = torch.tensor([3.0, -1.0, 7.0, 2.0])
    decoder = tf.ValueMapDecoder(values)
    activity = torch.tensor([[0.0, 0.0, 4.0, 0.0], [1.0, 1.0, 0.0, 0.0]])
    assert torch.allclose(decoder(activity), torch.tensor([7.0, 1.0]))


def test_value_map_decoder_learnable_gets_a_gradient():
    decoder = tf.ValueMapDecoder(torch.zeros(3, 3), learnable=True)
    assert isinstance(decoder.values, torch.nn.Parameter)
    activity = torch.zeros(1, 3, 3)
    activity[0, 1, 2] = 2.0
    activity[0, 0, 0] = 2.0
    decoder(activity).sum().backward()
    expected = torch.zeros(3, 3)
    expected[1, 2] = expected[0, 0] = 0.5
    assert torch.allclose(decoder.values.grad, expected)
    assert "values" not in dict(tf.ValueMapDecoder(torch.zeros(3, 3)).named_parameters())


def test_centroid_decoder_is_the_weighted_mean_position():
    decoder = tf.CentroidDecoder(5, 0.0, 4.0)  # nodes 0..4
    activity = torch.tensor([[1.0, 0.0, 0.0, 3.0, 0.0], [0.0, 2.0, 2.0, 0.0, 0.0]])
    assert torch.allclose(decoder(activity), torch.tensor([(0 * 1 + 3 * 3) / 4, 1.5]))


def test_argmax_decoder_picks_the_peak_position_2d():
    decoder = tf.ArgmaxDecoder((4, 5), (0.0, -2.0), (3.0, 2.0))  # nodes 0..3 and -2..2
    activity = torch.zeros(2, 4, 5)
    activity[0, 3, 1] = 1.0
    activity[1, 1, 4] = 0.5
    activity[1, 0, 0] = 0.2
    assert torch.allclose(decoder(activity), torch.tensor([[3.0, -1.0], [1.0, 2.0]]))


def _fallback_cases():
    # (decoder, activity with no usable peak / zero sum, expected output)
    zero1 = torch.zeros(3, 11)
    cancel1 = torch.zeros(3, 11)
    cancel1[:, 2], cancel1[:, 7] = 1.0, -1.0
    zero2 = torch.zeros(2, 5, 6)
    cases = [
        ("argmax-default", tf.ArgmaxDecoder(11, -1.0, 3.0), zero1, torch.full((3,), 1.0)),
        (
            "argmax-flat",
            tf.ArgmaxDecoder(11, -1.0, 3.0, fallback=0.25),
            torch.full((3, 11), 0.7),
            torch.full((3,), 0.25),
        ),
        ("argmax-2d", tf.ArgmaxDecoder((5, 6), (0.0, 0.0), (4.0, 10.0)), zero2, torch.tensor([[2.0, 5.0]] * 2)),
        ("centroid-default", tf.CentroidDecoder(11, -1.0, 3.0), zero1, torch.full((3,), 1.0)),
        ("centroid-cancel", tf.CentroidDecoder(11, -1.0, 3.0, fallback=-0.5), cancel1, torch.full((3,), -0.5)),
        (
            "centroid-2d",
            tf.CentroidDecoder((5, 6), (0.0, 0.0), (4.0, 10.0), fallback=[1.0, 9.0]),
            zero2,
            torch.tensor([[1.0, 9.0]] * 2),
        ),
        ("valuemap-default", tf.ValueMapDecoder(torch.arange(11.0) + 1), zero1, torch.zeros(3)),
        ("valuemap-cancel", tf.ValueMapDecoder(torch.arange(11.0) + 1, fallback=4.0), cancel1, torch.full((3,), 4.0)),
        ("valuemap-2d", tf.ValueMapDecoder(torch.ones(5, 6), fallback=-2.0), zero2, torch.full((2,), -2.0)),
    ]
    return [pytest.param(*case[1:], id=case[0]) for case in cases]


@pytest.mark.parametrize("decoder, activity, expected", _fallback_cases())
def test_decoders_return_the_fallback_with_a_finite_gradient(decoder, activity, expected):
    activity = activity.clone().requires_grad_(True)
    out = decoder(activity)
    assert not torch.isnan(out).any()
    assert torch.allclose(out, expected)
    if isinstance(decoder, tf.ArgmaxDecoder):
        assert not out.requires_grad  # documented as not differentiable: no graph to a NaN
        return
    (grad,) = torch.autograd.grad(out.sum(), activity)
    assert torch.isfinite(grad).all()
    assert torch.equal(grad, torch.zeros_like(grad))  # the fallback is a constant


def test_centroid_gradient_stays_finite_next_to_a_zero_sum_sample():
    # a batch with one live and one dead sample: the dead one must not poison the live gradient
    decoder = tf.CentroidDecoder(5, 0.0, 4.0)
    activity = torch.tensor([[0.0, 1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0]], requires_grad=True)
    out = decoder(activity)
    (grad,) = torch.autograd.grad(out[0], activity)
    # d/da_j of sum x a / sum a = (x_j - mean) / sum a, with mean 1.5 and sum 2
    assert torch.allclose(grad[0], (torch.arange(5.0) - 1.5) / 2)
    assert torch.equal(grad[1], torch.zeros(5))


# -- validation ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(shape=11, low=1.0, high=1.0),
        dict(shape=11, low=2.0, high=1.0),
        dict(shape=(5, 5), low=(0.0, 1.0), high=(1.0, 1.0)),
        dict(shape=11, low=(0.0, 0.0), high=(1.0, 1.0)),
        dict(shape=11, low=0.0, high=1.0, mode="gaussian"),
        dict(shape=11, low=0.0, high=1.0, centres="edges"),
        dict(shape=11, low=0.0, high=1.0, mode="soft", width=0.0),
        dict(shape=11, low=0.0, high=1.0, mode="soft", width=-1.0),
        dict(shape=11, low=0.0, high=1.0, weights=[[1.0], [2.0]]),  # two rows for a 1D field
        dict(shape=(5, 5), low=(0.0, 0.0), high=(1.0, 1.0), weights=[1.0, 2.0]),
        dict(shape=0, low=0.0, high=1.0),
    ],
)
def test_coder_rejects_bad_construction(kwargs):
    with pytest.raises(ValueError):
        tf.VectorCoder(**kwargs)


@pytest.mark.parametrize("shape", [2.5, (2, 3, 4), "11"])
def test_coder_rejects_a_bad_shape_type(shape):
    with pytest.raises(TypeError):
        tf.VectorCoder(shape, 0.0, 1.0)


def test_coder_2d_with_scalar_range_is_rejected():
    # a 2D field needs a pair each for low and high; a scalar is not iterable
    with pytest.raises((TypeError, ValueError)):
        tf.VectorCoder((5, 5), 0.0, 1.0)


@pytest.mark.parametrize("cls", [tf.ArgmaxDecoder, tf.CentroidDecoder])
def test_decoders_reject_a_bad_range_or_centres(cls):
    with pytest.raises(ValueError):
        cls(11, 1.0, 0.0)
    with pytest.raises(ValueError):
        cls(11, 0.0, 1.0, centres="middle")


@pytest.mark.parametrize(
    "shape, low, high, fallback", [(11, 0.0, 1.0, [0.1, 0.2]), ((5, 5), (0, 0), (1, 1), [1, 2, 3])]
)
def test_decoder_rejects_a_fallback_of_the_wrong_length(shape, low, high, fallback):
    # regression: `expand` used to raise a bare RuntimeError here
    with pytest.raises(ValueError):
        tf.CentroidDecoder(shape, low, high, fallback=fallback)


def test_coder_rejects_bad_inputs():
    coder1 = tf.VectorCoder(11, 0.0, 1.0)
    coder2 = tf.VectorCoder((5, 5), (0.0, 0.0), (1.0, 1.0))
    with pytest.raises(ValueError):
        coder1(torch.zeros(4, 2))  # 1D without weights takes (B,) or (B, 1)
    with pytest.raises(ValueError):
        coder2(torch.zeros(4))
    with pytest.raises(ValueError):
        coder2(torch.zeros(4, 3))
    with pytest.raises(TypeError):
        coder1(torch.zeros(4, dtype=F64))
    with pytest.raises(TypeError):
        coder1(torch.zeros(4, dtype=torch.int64))
    with pytest.raises(TypeError):
        coder1([0.1, 0.2])
    assert coder1(torch.tensor([[0.5]])).shape == (1, 11)


@pytest.mark.parametrize(
    "decoder",
    [tf.ArgmaxDecoder(11, 0.0, 1.0), tf.CentroidDecoder(11, 0.0, 1.0), tf.ValueMapDecoder(torch.zeros(11))],
    ids=["argmax", "centroid", "valuemap"],
)
def test_decoders_reject_bad_activity(decoder):
    with pytest.raises(ValueError):
        decoder(torch.zeros(2, 12))
    with pytest.raises(ValueError):
        decoder(torch.zeros(11))  # no batch dimension
    with pytest.raises(TypeError):
        decoder(torch.zeros(2, 11, dtype=F64))
    with pytest.raises(TypeError):
        decoder(torch.zeros(2, 11).tolist())


def test_value_map_rejects_a_3d_map():
    with pytest.raises(ValueError):
        tf.ValueMapDecoder(torch.zeros(2, 3, 4))


def test_to_float64_converts_coder_and_decoders():
    coder = tf.VectorCoder((5, 6), (0.0, 0.0), (1.0, 1.0), weights=[[1.0, 0.0], [0.0, 1.0]]).to(F64)
    decoder = tf.CentroidDecoder((5, 6), (0.0, 0.0), (1.0, 1.0)).to(F64)
    assert all(b.dtype == F64 for b in list(coder.buffers()) + list(decoder.buffers()))
    out = decoder(coder(torch.tensor([[0.5, 0.4]], dtype=F64)))
    assert out.dtype == F64
    assert torch.allclose(out, torch.tensor([[0.5, 0.4]], dtype=F64))


def test_float64_weights_follow_the_grid_dtype():
    import numpy as np

    coder = tf.VectorCoder(21, -1.0, 1.0, weights=np.array([0.0, 1.0, 0.0, 0.5]))
    code = coder(torch.tensor([[0.0, 0.5, 0.0, 0.4]]))
    assert code.dtype == torch.float32 and code[0, 17] == 1.0  # 0.5 + 0.2 = 0.7 -> cell 17
