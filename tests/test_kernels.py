"""Kernels: values against their formulas, cut-off, ArrayKernel, algebra."""

import math

import pytest
import torch

from torchfield.kernels import ArrayKernel, Gaussian, MexicanHat, ScaledKernel, SumKernel, WizardHat


def wizard(d, k, delta, h0):
    return k * math.exp(-(d**2) / delta**2) - h0


@pytest.mark.parametrize("spacing", [1.0, 0.25])
def test_wizard_hat_1d_matches_formula(spacing):
    w = WizardHat(k=2.0, delta=2.0, h0=0.1, radius=5).weight(ndim=1, spacing=spacing)
    assert w.shape == (11,)
    expected = torch.tensor([wizard(abs(i) * spacing, 2.0, 2.0, 0.1) for i in range(-5, 6)])
    torch.testing.assert_close(w, expected)


def test_wizard_hat_2d_is_cut_off_on_a_disk():
    w = WizardHat(k=1.0, delta=1.5, h0=0.2, radius=3).weight(ndim=2)
    assert w.shape == (7, 7)
    for i in range(-3, 4):
        for j in range(-3, 4):
            d = math.hypot(i, j)
            expected = wizard(d, 1.0, 1.5, 0.2) if d <= 3 else 0.0
            assert w[i + 3, j + 3].item() == pytest.approx(expected, abs=1e-6)
    assert w[0, 0] == 0.0 and w[0, 3] != 0.0  # corner (d = 4.24) cut, axis end (d = 3) kept


def test_gaussian_and_mexican_hat_formulas():
    g = Gaussian(amplitude=1.5, sigma=2.0, radius=4).weight(1, spacing=0.5)
    d = torch.arange(-4, 5).abs() * 0.5
    torch.testing.assert_close(g, 1.5 * torch.exp(-0.5 * (d / 2.0) ** 2))
    m = MexicanHat(2.0, 1.0, 0.5, 3.0, radius=4).weight(1)
    d = torch.arange(-4, 5).abs().float()
    torch.testing.assert_close(m, 2.0 * torch.exp(-0.5 * d**2) - 0.5 * torch.exp(-0.5 * (d / 3) ** 2))


def test_array_kernel_symmetric_and_O_radius_parameters():
    values = torch.tensor([1.0, 0.5, -0.2, -0.1])
    k = ArrayKernel(values)
    assert k.radius == 3
    assert sum(p.numel() for p in k.parameters()) == 4  # one per distance, whatever the field size
    w = k.weight(1)
    torch.testing.assert_close(w, torch.tensor([-0.1, -0.2, 0.5, 1.0, 0.5, -0.2, -0.1]))
    torch.testing.assert_close(w, w.flip(0))
    # a wider stencil than the array pads with zeros
    torch.testing.assert_close(k.weight(1, radius=5)[:2], torch.zeros(2))


def test_array_kernel_2d_radial_bins_and_symmetry():
    k = ArrayKernel([3.0, 2.0, 1.0])
    w = k.weight(2)
    assert w.shape == (5, 5)
    for i in range(-2, 3):
        for j in range(-2, 3):
            b = round(math.hypot(i, j))
            expected = [3.0, 2.0, 1.0][b] if b <= 2 else 0.0
            assert w[i + 2, j + 2].item() == expected
    torch.testing.assert_close(w, w.T)
    torch.testing.assert_close(w, w.flip(0))
    torch.testing.assert_close(w, w.flip(1))


def test_array_kernel_gradient_counts_each_cell():
    k = ArrayKernel(torch.zeros(3))
    k.weight(1).sum().backward()
    # d=0 appears once, d=1 and d=2 twice each in the 1D stencil
    torch.testing.assert_close(k.values.grad, torch.tensor([1.0, 2.0, 2.0]))


def test_kernel_algebra():
    a = WizardHat(2.0, 2.0, 0.1, radius=5)
    b = Gaussian(1.0, 1.0, radius=2)
    s = a + b
    assert isinstance(s, SumKernel) and s.radius == 5
    wb = torch.nn.functional.pad(b.weight(1), (3, 3))
    torch.testing.assert_close(s.weight(1), a.weight(1) + wb)
    torch.testing.assert_close((a - b).weight(1), a.weight(1) - wb)
    torch.testing.assert_close((3.0 * a).weight(2), 3.0 * a.weight(2))
    torch.testing.assert_close((a * 3.0).weight(1), 3.0 * a.weight(1))
    torch.testing.assert_close((-a).weight(1), -a.weight(1))
    assert isinstance(2.0 * a, ScaledKernel)
    # the sum's parameters are its parts', and gradients reach both
    assert {id(p) for p in s.parameters()} == {id(p) for p in (*a.parameters(), *b.parameters())}
    s.weight(2, spacing=0.5).sum().backward()
    assert a.k.grad is not None and b.sigma.grad is not None and b.sigma.grad != 0


def test_sum_of_2d_kernels_pads_the_narrow_part():
    a, b = Gaussian(1.0, 2.0, radius=4), ArrayKernel([1.0, 1.0])
    w = (a + b).weight(2)
    assert w.shape == (9, 9)
    torch.testing.assert_close(w[4, 4], a.weight(2)[4, 4] + 1.0)
    torch.testing.assert_close(w[0, 4], a.weight(2)[0, 4])


def test_kernel_follows_module_dtype():
    k = WizardHat(1.0, 1.0, 0.0, radius=2).to(torch.float64)
    assert k.weight(1).dtype == torch.float64


@pytest.mark.parametrize(
    "make, err",
    [
        (lambda: WizardHat(1.0, -1.0, 0.0, radius=2), ValueError),
        (lambda: WizardHat(1.0, 1.0, 0.0, radius=-1), ValueError),
        (lambda: WizardHat(1.0, 1.0, 0.0, radius=2.5), ValueError),
        (lambda: Gaussian(1.0, 0.0, radius=2), ValueError),
        (lambda: MexicanHat(1.0, 1.0, 1.0, float("nan"), radius=2), ValueError),
        (lambda: WizardHat("big", 1.0, 0.0), TypeError),
        (lambda: ArrayKernel(torch.zeros(2, 2)), ValueError),
        (lambda: ArrayKernel([]), ValueError),
        (lambda: WizardHat(1.0, 1.0, 0.0).weight(1), ValueError),  # radius=None needs a radius
        (lambda: WizardHat(1.0, 1.0, 0.0, radius=1).weight(3), ValueError),
    ],
)
def test_bad_kernel_arguments(make, err):
    with pytest.raises(err):
        make()


@pytest.mark.parametrize("ndim", [1, 2])
@pytest.mark.parametrize("spacing", [1.0, 0.3])
def test_normalized_gaussians_sum_to_their_amplitudes_over_the_cut_off(ndim, spacing):
    g = Gaussian(2.5, 1.7, radius=4, normalized=True).double()
    w = g.weight(ndim, spacing)
    torch.testing.assert_close(w.sum(), torch.tensor(2.5, dtype=torch.float64), rtol=1e-12, atol=1e-12)
    plain = Gaussian(2.5, 1.7, radius=4).double().weight(ndim, spacing)
    torch.testing.assert_close(w, 2.5 * plain / plain.sum(), rtol=1e-12, atol=1e-12)  # the same shape, rescaled
    hat = MexicanHat(3.0, 1.0, 1.2, 3.0, radius=5, normalized=True).double()
    exc = Gaussian(1.0, 1.0, radius=5).double().weight(ndim, spacing)
    inh = Gaussian(1.0, 3.0, radius=5).double().weight(ndim, spacing)
    torch.testing.assert_close(hat.weight(ndim, spacing), 3.0 * exc / exc.sum() - 1.2 * inh / inh.sum(),
                               rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(hat.weight(ndim, spacing).sum(), torch.tensor(1.8, dtype=torch.float64))


def test_normalized_kernels_have_gradients_and_checked_flags():
    g = Gaussian(1.0, 2.0, radius=3, normalized=True).double()
    w = g.weight(1)
    w[0].backward()
    assert g.sigma.grad is not None and g.sigma.grad.abs() > 0  # the shape moves with sigma, the sum does not
    assert "normalized=True" in repr(g)
    for cls, args in ((Gaussian, (1.0, 2.0)), (MexicanHat, (1.0, 1.0, 0.5, 2.0))):
        with pytest.raises(TypeError, match="`normalized`"):
            cls(*args, radius=3, normalized="yes")


@pytest.mark.parametrize("ring", [4, ("a",), (0,), (-4,), (4.0,), (True,), (math.nan,), (4, 4)])
def test_weight_refuses_a_ring_that_is_not_a_grid_shape(ring):
    """``ring=4`` (not a tuple), a text, zero, negative, float or NaN length was ignored or
    raised a bare ``len()`` error; a stencil then counted the opposite cell twice."""
    kernel = Gaussian(sigma=1.0, amplitude=1.0, radius=2)
    with pytest.raises(ValueError, match="`ring` must be the periodic grid's shape"):
        kernel.weight(1, ring=ring)


@pytest.mark.parametrize("ring", [(3,), (2,)])
def test_weight_refuses_a_ring_shorter_than_the_stencil(ring):
    """Radius 2 on a ring of 3 reaches offsets -2 and +1, one cell, twice (as Lateral refuses)."""
    kernel = Gaussian(sigma=1.0, amplitude=1.0, radius=2, normalized=True)
    with pytest.raises(ValueError, match=r"wraps onto itself .*use radius <= 1"):
        kernel.weight(1, ring=ring)
    assert kernel.weight(2, ring=torch.Size([4, 6]))[-1].abs().sum() == 0  # a torch.Size is a shape
