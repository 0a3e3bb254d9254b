"""torchfield against an independent numpy implementation of cosivina's one-layer update rule.

The reference follows cosivina's documented conventions, written here from their description:
- a field ``u`` steps by Euler, ``u += dt / tau * (-u + h + inputs)``, its output the logistic
  ``1 / (1 + exp(-beta u))``;
- lateral interactions are a difference of Gaussians, each normalised to sum to 1 over the
  kernel's range before it is scaled by its amplitude; the range is ``ceil(cutoff * sigma)``
  cells of the wider Gaussian, on a ring at most ``floor((n - 1) / 2)`` cells to one side and
  ``ceil((n - 1) / 2)`` to the other (so an even ring's opposite cell is reached once), on a
  finite field at most ``n - 1`` with zeros beyond the edge;
- a global component adds ``amplitude_global * sum(output)`` (negative for inhibition);
- normal noise enters as an input ``amplitude / sqrt(dt) * xi``, so the field's own step
  scales it by ``dt / tau``.
"""

import math

import numpy as np
import pytest
import torch

import torchfield as tf

F64 = torch.float64


def reference_range(n: int, sigma: float, cutoff: float, circular: bool) -> tuple[int, int]:
    """Offsets ``d = i - j`` from ``-right`` to ``left`` that the kernel reaches."""
    r = math.ceil(sigma * cutoff)
    if circular:
        half = (n - 1) / 2
        return min(r, math.floor(half)), min(r, math.ceil(half))
    r = min(r, n - 1)
    return r, r


def reference_kernel(d: np.ndarray, a_exc: float, s_exc: float, a_inh: float, s_inh: float) -> np.ndarray:
    def unit(sigma: float) -> np.ndarray:
        g = np.exp(-(d**2) / (2 * sigma**2))
        return g / g.sum()

    return a_exc * unit(s_exc) - a_inh * unit(s_inh)


def reference_lateral(a: np.ndarray, d: np.ndarray, w: np.ndarray, circular: bool) -> np.ndarray:
    """``c_i = sum_d w(d) a_{i - d}``: wrapped around a ring, zero beyond a finite field's edge."""
    n = a.shape[-1]
    out = np.zeros_like(a)
    for offset, weight in zip(d, w):
        source = np.arange(n) - offset
        if circular:
            out += weight * a[..., source % n]
        else:
            inside = (source >= 0) & (source < n)
            out[..., inside] += weight * a[..., source[inside]]
    return out


def reference_run(u: np.ndarray, steps: int, *, dt: float, tau: float, h: float, beta: float, stimulus: np.ndarray,
                  kernel: tuple[float, float, float, float], cutoff: float, circular: bool, a_global: float,
                  noise: float = 0.0, draws: list[np.ndarray] | None = None) -> np.ndarray:
    n = u.shape[-1]
    left, right = reference_range(n, max(kernel[1], kernel[3]), cutoff, circular)
    d = np.arange(-right, left + 1)
    w = reference_kernel(d, *kernel)
    for k in range(steps):
        out = 1 / (1 + np.exp(-beta * u))
        lateral = reference_lateral(out, d, w, circular) + a_global * out.sum(axis=-1, keepdims=True)
        inputs = stimulus + lateral
        if noise:
            inputs = inputs + noise / math.sqrt(dt) * draws[k]
        u = u + dt / tau * (-u + h + inputs)
    return u


def gaussian_bumps(n: int, centres: list[float], amplitudes: list[float], width: float) -> np.ndarray:
    x = np.arange(n)
    return sum(a * np.exp(-((x - c) ** 2) / (2 * width**2)) for c, a in zip(centres, amplitudes))


def torchfield_field(n: int, *, tau: float, h: float, beta: float, kernel: tuple[float, float, float, float],
                     cutoff: float, circular: bool, a_global: float, noise: float = 0.0) -> tf.NeuralField:
    """The same model built from torchfield's public API: radius ``ceil(cutoff * sigma)`` capped
    at what the grid holds (``radius=None``), global inhibition ``c = -amplitude_global``."""
    r = math.ceil(cutoff * max(kernel[1], kernel[3]))
    widest = n // 2 if circular else n - 1
    hat = tf.MexicanHat(*kernel, radius=None if r >= widest else r, normalized=True, dtype=F64)
    return tf.NeuralField(n, hat, tau=tau, rest=h, activation=tf.Sigmoid(beta, 0.0, dtype=F64),
                          boundary="periodic" if circular else "zero", global_inhibition=-a_global,
                          noise=noise / tau, dtype=F64)


CASES = {
    # an even ring whose wide inhibition reaches the opposite cell: counted once, in the
    # normaliser too (exp(-50^2 / (2 30^2)) = 0.25 of the peak there)
    "even ring, whole-ring inhibition": dict(n=100, kernel=(12.0, 4.0, 9.0, 30.0), circular=True, a_global=-0.05),
    "odd ring, whole-ring inhibition": dict(n=101, kernel=(12.0, 4.0, 9.0, 30.0), circular=True, a_global=-0.05),
    "ring, local kernel": dict(n=80, kernel=(15.0, 5.0, 5.0, 8.0), circular=True, a_global=0.0),
    "finite field, kernel inside": dict(n=60, kernel=(10.0, 3.0, 6.0, 6.0), circular=False, a_global=-0.1),
    "finite field, kernel past the edge": dict(n=40, kernel=(10.0, 3.0, 6.0, 12.0), circular=False, a_global=0.0),
}


@pytest.mark.parametrize("case", CASES, ids=list(CASES))
def test_euler_trajectories_match_the_reference_rule(case):
    spec = CASES[case]
    n = spec["n"]
    settings = dict(tau=20.0, h=-5.0, beta=4.0, kernel=spec["kernel"], cutoff=5.0, circular=spec["circular"],
                    a_global=spec["a_global"])
    stimulus = gaussian_bumps(n, [n / 4, 0.7 * n], [7.0, 6.0], 3.0)[None]
    expected = reference_run(np.full((1, n), -5.0), 300, dt=1.0, stimulus=stimulus, **settings)
    field = torchfield_field(n, **settings)
    u = field.initial_state(1)
    s = torch.tensor(stimulus, dtype=F64)
    with torch.no_grad():
        for _ in range(300):
            u = field.step(u, s, dt=1.0, method="euler")
    assert float(u.max()) > 0  # a peak formed: the interactions matter
    np.testing.assert_allclose(u.numpy(), expected, rtol=0, atol=1e-11)


def test_the_even_ring_normaliser_counts_the_opposite_cell_once():
    """Counted twice in the normalising sum, the whole-ring kernel's inhibitory weights would be
    about 1% too weak here (4.8e-4 in the weights), and the trajectories would part by far
    more than the tolerance above."""
    hat = tf.MexicanHat(12.0, 4.0, 9.0, 30.0, normalized=True, dtype=F64)
    once = hat.weight(1, 1.0, 50, ring=(100,)).detach()
    assert float(once[-1]) == 0.0
    d = np.arange(-50, 50)
    np.testing.assert_allclose(once[:-1].numpy(), reference_kernel(d, 12.0, 4.0, 9.0, 30.0), atol=1e-14)
    twice = hat.weight(1, 1.0, 50).detach()
    assert float((twice[:-1] - once[:-1]).abs().max()) > 4e-4


def test_noise_amplitudes_translate_as_sigma_equals_amplitude_over_tau():
    """cosivina's noise ``amplitude`` enters as an input, scaled by ``dt / tau`` with the rest:
    torchfield's ``noise=amplitude / tau`` gives the same trajectory from the same draws."""
    n, dt, steps, amplitude = 50, 0.5, 200, 3.0
    settings = dict(tau=10.0, h=-5.0, beta=4.0, kernel=(10.0, 3.0, 5.0, 8.0), cutoff=5.0, circular=True,
                    a_global=-0.02)
    draws_gen = torch.Generator().manual_seed(7)
    draws = [torch.randn((1, n), generator=draws_gen, dtype=F64).numpy() for _ in range(steps)]
    stimulus = gaussian_bumps(n, [20.0], [6.0], 3.0)[None]
    expected = reference_run(np.full((1, n), -5.0), steps, dt=dt, stimulus=stimulus, noise=amplitude, draws=draws,
                             **settings)
    field = torchfield_field(n, noise=amplitude, **settings)
    u, s = field.initial_state(1), torch.tensor(stimulus, dtype=F64)
    generator = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for _ in range(steps):
            u = field.step(u, s, dt=dt, generator=generator)
    np.testing.assert_allclose(u.numpy(), expected, rtol=0, atol=1e-10)
