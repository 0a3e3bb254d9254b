"""Amari (1977): a Heaviside field with lateral inhibition holds a bump of width a, W(a) + h = 0, w(a) < 0.

On a lattice the Heaviside bump is *pinned*: a bump of width a_m is stationary whenever
|W(a_m) + h| <= (w(0) - w(a)) dx / 2, so the simulated width lands within
(w(0) + |w(a)|) / (2 |w(a)|) cells of Amari's root, on the side the bump came from. For the
kernels below that bound is under one cell, and the width is checked from both sides; the
thesis's wizard hat with weak inhibition pins over several cells, and the test checks the
bound and its O(dx) convergence instead.
"""

import math

import pytest
import torch
from scipy.integrate import quad
from scipy.optimize import brentq

import torchfield as tf

LENGTH = 24.0


def simulate_bump(kernel, rest, width0, spacing, steps=1500, dt=0.05):
    n = int(LENGTH / spacing) + 1
    x = (torch.arange(n, dtype=torch.float64) - n // 2) * spacing
    field = tf.NeuralField(n, kernel, rest=rest, spacing=spacing).double()
    u = torch.where(x.abs() < width0 / 2, 1.0, rest).to(torch.float64)[None]
    with torch.no_grad():
        for _ in range(steps):
            u = field.step(u, dt=dt)
    active = (u[0] > 0).nonzero().flatten()
    if active.numel():
        assert (active[-1] - active[0] + 1).item() == active.numel(), "one connected bump"
    with torch.no_grad():
        assert field.derivative(u).abs().max().item() < 1e-6, "a steady state"
    return active.numel() * spacing


def roots(profile, rest):
    """Amari's small (unstable, w > 0) and large (stable, w < 0) roots of W(a) + h = 0."""
    W = lambda a: quad(profile, 0.0, a, epsabs=1e-13)[0]  # noqa: E731
    grid = [0.01 * i for i in range(1, 1100)]
    signs = [(a, W(a) + rest) for a in grid]
    found = [brentq(lambda a: W(a) + rest, a0, a1, xtol=1e-12) for (a0, v0), (a1, v1) in zip(signs, signs[1:])
             if v0 * v1 < 0]
    small, large = found[0], found[1]
    assert profile(small) > 0 > profile(large), "Amari's stability condition"
    return small, large


def mexican(a_e, s_e, a_i, s_i):
    return lambda d: a_e * math.exp(-0.5 * (d / s_e) ** 2) - a_i * math.exp(-0.5 * (d / s_i) ** 2)


@pytest.mark.parametrize("params, rest", [((4.0, 1.5, 3.0, 4.0), -0.2), ((4.0, 1.5, 3.0, 3.0), -0.2),
                                          ((6.0, 1.5, 4.0, 4.0), -0.2)])
def test_bump_width_is_amaris_root_within_one_cell(params, rest, float64):
    spacing = 0.05
    profile = mexican(*params)
    small, a = roots(profile, rest)
    pinning = (profile(0) + abs(profile(a))) / (2 * abs(profile(a)))
    assert pinning < 1.0  # cells; the premise of a one-cell check
    kernel = tf.MexicanHat(*params, radius=int(11.5 / spacing))
    for width0 in (0.5 * (small + a), 1.6 * a):  # grow into it, and shrink into it
        width = simulate_bump(kernel, rest, width0, spacing)
        assert abs(width - a) <= spacing, f"from {width0:.2f}: width {width:.4f}, Amari's root {a:.4f}"


def test_subthreshold_bump_decays(float64):
    params, rest = (4.0, 1.5, 3.0, 4.0), -0.2
    small, _ = roots(mexican(*params), rest)
    kernel = tf.MexicanHat(*params, radius=200)
    assert simulate_bump(kernel, rest, 0.6 * small, 0.05, steps=400) == 0.0


def test_wizard_hat_width_converges_with_the_grid(float64):
    """Thesis kernel (eq. 3-5) with weak far inhibition: pinned over several cells, converging as O(dx)."""
    k, delta, h0, rest = 1.0, 1.0, 0.1, -0.3
    profile = lambda d: k * math.exp(-(d**2) / delta**2) - h0  # noqa: E731
    small, a = roots(profile, rest)
    errors = []
    for spacing in (0.1, 0.05, 0.025):
        kernel = tf.WizardHat(k, delta, h0, radius=int(11.5 / spacing))
        width = simulate_bump(kernel, rest, 0.5 * (small + a), spacing, steps=1200, dt=0.1)
        bound = spacing * (profile(0) + h0) / (2 * h0) + spacing  # pinning band plus a cell of quantisation
        assert a - bound <= width <= a, f"dx={spacing}: width {width:.4f}, root {a:.4f}, band {bound:.4f}"
        errors.append(a - width)
    assert errors[2] < 0.6 * errors[0]  # converging with the grid


def test_bump_in_2d_is_held_after_the_stimulus_is_removed():
    field = tf.NeuralField((32, 32), tf.MexicanHat(3.0, 1.5, 1.0, 4.0, radius=12), rest=-0.5, tau=0.1)
    stim = torch.zeros(1, 32, 32)
    stim[0, 14:19, 9:14] = 2.0
    u = field.initial_state(1)
    with torch.no_grad():
        on = field(stim.expand(20, 1, 32, 32), u, dt=0.01)
        off = field(torch.zeros(200, 1, 32, 32), on[-1], dt=0.01)
    active = off[-1, 0] > 0
    assert 5 < active.sum() < 200
    cy, cx = (active.nonzero().double().mean(0)).tolist()
    assert abs(cy - 16) < 1.5 and abs(cx - 11) < 1.5  # held where it was put
    torch.testing.assert_close(off[-1], off[-50])  # and stationary
