"""The lateral sum over active cells (``conv="sparse"``) against the dense matrix it stands for."""

import pytest
import torch

import torchfield as tf
from torchfield.convolution import SPARSE_MIN_ROWS, SPARSE_MIN_ROWS_RECORDED, ActiveSum, Lateral

CASES = [((21,), "zero", 10), ((40,), "periodic", 12), ((17, 17), "zero", 16), ((12, 10), "periodic", 4)]


def _operators(shape, boundary, radius):
    weight = tf.MexicanHat(10.0, 1.0, 10.0, 5.0, radius=radius).double().weight(len(shape))
    return Lateral(weight, shape, boundary, "sparse"), Lateral(weight, shape, boundary, "matrix")


def _firing(batch, shape, density, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand((batch, *shape), generator=g, dtype=torch.float64) < density).double()


@pytest.mark.parametrize("shape, boundary, radius", CASES)
@pytest.mark.parametrize("density", [0.0, 0.04, 0.3, 1.0])
def test_sparse_equals_matrix_on_firing_patterns(shape, boundary, radius, density):
    sparse, dense = _operators(shape, boundary, radius)
    a = _firing(2 * SPARSE_MIN_ROWS, shape, density)
    add = torch.randn(shape, dtype=torch.float64)
    torch.testing.assert_close(sparse(a), dense(a), rtol=0, atol=1e-13)
    torch.testing.assert_close(sparse(a, add=add), dense(a, add=add), rtol=0, atol=1e-13)


def test_sparse_takes_any_values_and_batch_dims():
    sparse, dense = _operators((17, 17), "zero", 16)
    a = torch.randn(3, 20, 17, 17, dtype=torch.float64) * _firing(60, (17, 17), 0.1).reshape(3, 20, 17, 17)
    out = sparse(a)
    assert out.shape == a.shape
    torch.testing.assert_close(out, dense(a), rtol=0, atol=1e-13)


def test_sparse_keeps_nan_where_the_matrix_does():
    sparse, dense = _operators((21,), "zero", 10)
    a = _firing(SPARSE_MIN_ROWS, (21,), 0.2)
    a[3, 5] = float("nan")
    out, ref = sparse(a), dense(a)
    assert torch.equal(out.isnan(), ref.isnan()) and out[3].isnan().all()


@pytest.mark.parametrize("rows", [SPARSE_MIN_ROWS + 4, 2 * SPARSE_MIN_ROWS_RECORDED])
@pytest.mark.parametrize("firing", [None, 4.0])
def test_gradients_through_a_sparse_field_equal_the_matrix_field(float64, rows, firing):
    """Below SPARSE_MIN_ROWS_RECORDED the sparse field runs the matrix path under autograd, from
    it the active-cell sum with its own backward: the same gradients to state and kernel."""
    activation = tf.Heaviside(beta=3.0) if firing is None else tf.Sigmoid(beta=firing)
    fields = [tf.NeuralField((9, 8), tf.MexicanHat(2.0, 1.0, 1.0, 3.0, radius=7), conv=c, rest=-0.3,
                             activation=activation).double() for c in ("sparse", "matrix")]
    u = torch.randn(rows, 9, 8, dtype=torch.float64) - 0.8  # about a fifth of the cells above threshold
    grads = []
    for field in fields:
        x = u.clone().requires_grad_(True)
        loss = field.step(x, dt=0.05).square().sum()
        grads.append(torch.autograd.grad(loss, [x, *field.parameters()], allow_unused=True))
    for a, b in zip(*grads):
        if a is None:
            assert b is None
        else:
            torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def _active(rows, cells, density, seed):
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(rows, cells, generator=g, dtype=torch.float64) < density
    return torch.randn(rows, cells, generator=g, dtype=torch.float64) * mask


def test_active_sum_passes_gradcheck_in_float64():
    weight = tf.MexicanHat(3.0, 1.5, 1.0, 4.0, radius=6).double().weight(1)
    matrix = Lateral(weight, (13,), "zero", "matrix")._matrix().clone().requires_grad_(True)
    a = _active(5, 13, 0.3, seed=1).requires_grad_(True)
    a.data[2] = 0.0  # a sample with nothing active
    assert torch.autograd.gradcheck(ActiveSum.apply, (a, matrix))
    assert torch.autograd.gradgradcheck(ActiveSum.apply, (a, matrix))  # create_graph: the dense form


@pytest.mark.parametrize("density", [0.0, 0.035, 0.5])
def test_active_sum_value_and_gradients_equal_the_dense_product(density):
    weight = tf.MexicanHat(10.0, 1.0, 10.0, 5.0, radius=16).double().weight(2)
    matrix = Lateral(weight, (17, 17), "zero", "matrix")._matrix()
    a = _active(2 * SPARSE_MIN_ROWS_RECORDED, 289, density, seed=2)
    upstream = torch.randn(a.shape, dtype=torch.float64)
    results = []
    for product in (ActiveSum.apply, torch.matmul):
        x, m = a.clone().requires_grad_(True), matrix.clone().requires_grad_(True)
        out = product(x, m)
        results.append((out, *torch.autograd.grad(out, (x, m), upstream)))
    assert type(results[0][0].grad_fn).__name__ == "ActiveSumBackward"
    for s, d in zip(*results):
        torch.testing.assert_close(s, d, rtol=0, atol=1e-11)


def test_active_sum_forward_mode_equals_the_dense_products():
    import torch.autograd.forward_ad as fwAD

    a, matrix = _active(SPARSE_MIN_ROWS_RECORDED, 21, 0.2, seed=5), torch.randn(21, 21, dtype=torch.float64)
    ta, tm = torch.randn_like(a), torch.randn_like(matrix)
    with fwAD.dual_level():
        tangent = fwAD.unpack_dual(ActiveSum.apply(fwAD.make_dual(a, ta), fwAD.make_dual(matrix, tm))).tangent
    torch.testing.assert_close(tangent, ta @ matrix + a @ tm, rtol=0, atol=1e-12)


def test_active_sum_computes_only_the_gradients_asked_for():
    matrix = torch.randn(21, 21, dtype=torch.float64, requires_grad=True)
    a = _active(SPARSE_MIN_ROWS_RECORDED, 21, 0.2, seed=3)  # the firing's output: no gradient of its own
    (grad,) = torch.autograd.grad(ActiveSum.apply(a, matrix).sum(), matrix)
    torch.testing.assert_close(grad, a.mT @ torch.ones_like(a), rtol=0, atol=1e-12)


def test_a_nan_cell_reaches_the_same_gradients_as_the_dense_product():
    matrix = torch.randn(21, 21, dtype=torch.float64)
    a = _active(SPARSE_MIN_ROWS_RECORDED, 21, 0.2, seed=4)
    a[7, 3] = float("nan")
    grads = []
    for product in (ActiveSum.apply, torch.matmul):
        x, m = a.clone().requires_grad_(True), matrix.clone().requires_grad_(True)
        grads.append(torch.autograd.grad(product(x, m)[:, :10].sum(), (x, m)))
    for s, d in zip(*grads):
        assert torch.equal(s.isnan(), d.isnan())
        torch.testing.assert_close(s.nan_to_num(), d.nan_to_num(), rtol=0, atol=1e-12)


def test_sparse_field_under_vmap_and_small_batches():
    field = tf.NeuralField(21, tf.WizardHat(2.0, 2.0, 0.2, radius=10), conv="sparse", rest=-0.5).double()
    reference = tf.NeuralField(21, tf.WizardHat(2.0, 2.0, 0.2, radius=10), conv="matrix", rest=-0.5).double()
    u = torch.randn(SPARSE_MIN_ROWS * 2, 21, dtype=torch.float64)
    with torch.no_grad():
        torch.testing.assert_close(field.step(u, dt=0.1), reference.step(u, dt=0.1), rtol=0, atol=1e-13)
        one = torch.func.vmap(lambda x: field.derivative(x[None])[0])(u)  # a traced call: the matrix path
        torch.testing.assert_close(one, reference.derivative(u), rtol=0, atol=1e-13)
        small = u[:3]  # below the batch where compressed rows pay
        torch.testing.assert_close(field.derivative(small), reference.derivative(small), rtol=0, atol=1e-13)


def test_sparse_is_offered_but_never_chosen_by_auto():
    with pytest.raises(ValueError, match="conv"):
        tf.NeuralField(21, tf.Gaussian(1.0, 2.0, radius=5), conv="sparser")
    op = Lateral(tf.Gaussian(1.0, 2.0, radius=5).weight(1), (21,), "zero", "auto")
    assert all(op.choose(b) != "sparse" for b in (1, 64, 4096, 10**6))


def test_the_traced_active_cell_sum_equals_the_dense_product_within_and_past_its_capacity(float64):
    from torchfield.convolution import ACTIVE_CAPACITY, Lateral

    torch.manual_seed(0)
    weight = torch.randn(9, 9)
    op = Lateral(weight, (17, 17), "zero", "sparse")
    dense = Lateral(weight, (17, 17), "zero", "matrix")
    compiled = torch.compile(lambda a: op(a), fullgraph=True, dynamic=False)
    few = torch.zeros(5, 17, 17)
    few.view(5, -1)[:, torch.randperm(289)[:12]] = torch.rand(5, 12) + 0.5  # under the capacity
    many = (torch.rand(5, 17, 17) < 0.5).double()  # about 145 active cells: past it
    assert int((few.view(5, -1) != 0).sum(1).max()) <= ACTIVE_CAPACITY < int((many.view(5, -1) != 0).sum(1).max())
    for a in (few, many, torch.zeros(5, 17, 17)):
        torch.testing.assert_close(compiled(a), dense(a), rtol=0, atol=1e-12)


@pytest.mark.parametrize("crowded", [0, 1, 3, 4, 5, 40])
def test_the_traced_active_cell_sum_takes_its_crowded_samples_densely_one_by_one(float64, crowded):
    """A batch of 64 (4 dense slots) in which ``crowded`` samples, scattered through it, have more
    active cells than the capacity: the slots mend them; past 4, the whole batch goes dense."""
    from torchfield.convolution import ACTIVE_CAPACITY, Lateral, crowded_slots

    torch.manual_seed(1)
    weight = torch.randn(9, 9)
    op = Lateral(weight, (17, 17), "zero", "sparse")
    dense = Lateral(weight, (17, 17), "zero", "matrix")
    a = torch.zeros(64, 289)
    for row in range(64):
        a[row, torch.randperm(289)[:ACTIVE_CAPACITY]] = torch.rand(ACTIVE_CAPACITY) + 0.5  # at the capacity
    rows = torch.randperm(64)[:crowded]
    a[rows] += (torch.rand(crowded, 289) < 0.3).double() * torch.rand(crowded, 289)
    assert int(((a != 0).sum(1) > ACTIVE_CAPACITY).sum()) == crowded and crowded_slots(64) == 4
    a = a.reshape(64, 17, 17)
    torch.testing.assert_close(op._active_apply(a), dense(a), rtol=0, atol=1e-12)  # eagerly, cond runs a branch
    compiled = torch.compile(lambda x: op(x), fullgraph=True, dynamic=False)
    torch.testing.assert_close(compiled(a), dense(a), rtol=0, atol=1e-12)


def test_the_short_running_count_equals_the_scan():
    from torchfield.convolution import DIRECT_COUNT, _first_rows, _running_count

    gen = torch.Generator().manual_seed(3)
    for n in (1, 2, 31, DIRECT_COUNT, DIRECT_COUNT + 1, 400):
        for share in (0.0, 0.3, 1.0):
            mask = torch.rand(n, generator=gen) < share
            assert torch.equal(_running_count(mask), torch.cumsum(mask.long(), 0))
            slots = min(n, 4)
            index = _first_rows(mask, slots)
            rows = mask.nonzero().flatten()[:slots].tolist()
            assert index[:len(rows)].tolist() == rows
            assert set(index[len(rows):].tolist()) <= {rows[0] if rows else 0}
