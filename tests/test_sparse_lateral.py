"""The lateral sum over active cells (``conv="sparse"``) against the dense matrix it stands for."""

import pytest
import torch

import torchfield as tf
from torchfield.convolution import SPARSE_MIN_ROWS, Lateral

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


def test_gradients_through_a_sparse_field_equal_the_matrix_field(float64):
    """With autograd recording, the sparse field runs the matrix path, so gradients reach state and kernel."""
    fields = [tf.NeuralField((9, 8), tf.MexicanHat(2.0, 1.0, 1.0, 3.0, radius=7), conv=c, rest=-0.3,
                             activation=tf.Sigmoid(beta=4.0)).double() for c in ("sparse", "matrix")]
    u = torch.randn(SPARSE_MIN_ROWS + 4, 9, 8, dtype=torch.float64)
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
