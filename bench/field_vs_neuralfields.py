"""One Euler step of a 1D Amari field: torchfield's ``NeuralField`` against ``neuralfields``.

Both sides integrate ``tau du/dt = -u + sum_j w(i - j) f(u_j) + h + s`` on ``n`` cells with a
full-width kernel (radius ``n - 1``), ``f = sigmoid(beta (u - theta))``, zero boundary, states
``(B, n)``. The peer always steps by 1 in its own time unit, ``u + (s + h - u + kappa (h - u)^3)
/ tau``, so it is built with ``tau_peer = tau / dt`` and ``kappa = 0``: its step is then
torchfield's Euler step of length ``dt``. :func:`equivalence` checks this in float64 before
anything is timed, and shows where the two part: gradients through time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from torchfield import ArrayKernel, NeuralField, Sigmoid, no_validation

from .timing import medians

NAME = "field step vs neuralfields"
SIZES = (64, 256, 1024)
BATCHES = (1, 256)
TAU, DT, REST = 1.0, 0.1, -0.5  # the peer's tau is TAU / DT = 10 (its default)
BETA, THRESHOLD = 2.0, 0.1
TOL64 = 1e-10  # float64 agreement asked of the check
TOL32 = 1e-4  # float32 agreement of the timed configurations (sums of up to 2n - 1 terms)


def kernel_values(n: int, radius: int | None = None, seed: int = 0) -> torch.Tensor:
    """A noisy Mexican hat ``w(0..r)`` in cells, ``(r + 1,)`` float64; ``r`` defaults to ``n - 1``."""
    r = n - 1 if radius is None else radius
    d = torch.arange(r + 1, dtype=torch.float64)
    width = max(r / 8, 1.0)
    w = 1.5 * torch.exp(-0.5 * (d / width) ** 2) - 0.5 * torch.exp(-0.5 * (d / (3 * width)) ** 2)
    noise = torch.randn(r + 1, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return (w + 0.05 * noise) / math.sqrt(n)


def build_pair(values: torch.Tensor, n: int, *, boundary: str = "zero",
               dtype: torch.dtype = torch.float32) -> tuple[NeuralField, nn.Module]:
    """torchfield's field and a ``neuralfields.NeuralField`` set up to take the same Euler step.

    The peer's ``MirroredConv1d`` of size ``2r + 1`` stores the half kernel outermost first,
    ``values`` flipped; ``boundary="zero"`` is its ``"zeros"`` padding, ``"periodic"`` its
    ``"circular"``. Identity input and output layers make its input the stimulus and its
    output ``f(u_new)``.
    """
    import neuralfields

    r = values.numel() - 1
    previous = torch.get_default_dtype()
    torch.set_default_dtype(dtype)  # the peer computes log(tau) at construction
    try:
        w = values.to(dtype)
        ours = NeuralField(n, ArrayKernel(w), tau=TAU, rest=REST, activation=Sigmoid(BETA, THRESHOLD),
                           boundary=boundary)
        peer = neuralfields.NeuralField(
            input_size=n, hidden_size=n, input_embedding=nn.Identity(), output_embedding=nn.Identity(),
            activation_nonlin=torch.sigmoid, mirrored_conv_weights=True, conv_kernel_size=2 * r + 1,
            conv_padding_mode="zeros" if boundary == "zero" else "circular",
            tau_init=TAU / DT, tau_learnable=False, kappa_init=0.0, kappa_learnable=False)
    finally:
        torch.set_default_dtype(previous)
    with torch.no_grad():
        peer.conv_layer.weight.copy_(w.flip(0).view(1, 1, r + 1))
        peer.resting_level.fill_(REST)
        # the peer's activation is f(a (u + b)): a = beta, b = -theta gives sigmoid(beta (u - theta))
        peer.potentials_to_activations.weight.fill_(BETA)
        peer.potentials_to_activations.bias.fill_(-THRESHOLD)
    return ours, peer


def states(n: int, batch: int, dtype: torch.dtype, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """A state ``u`` around the resting level and a stimulus ``s``, both ``(batch, n)``."""
    g = torch.Generator().manual_seed(seed)
    u = REST + 0.5 * torch.randn(batch, n, generator=g, dtype=torch.float64)
    s = 0.5 * torch.randn(batch, n, generator=g, dtype=torch.float64)
    return u.to(dtype), s.to(dtype)


def step_diff(ours: NeuralField, peer: nn.Module, u: torch.Tensor, s: torch.Tensor) -> float:
    """Max difference of ``u_new`` and of ``f(u_new)`` between the two after one step from ``(u, s)``."""
    with torch.no_grad():
        a = ours.step(u, s, dt=DT, method="euler")
        out, b = peer.forward_one_step(s, u)
        return max(float((a - b).abs().max()), float((ours.activation(a) - out).abs().max()))


def equivalence(sizes: Sequence[int] = SIZES, batch: int = 4, small: int = 16) -> dict:
    """The two models in float64: one step for each of ``sizes`` (zero boundary) and on a ring of
    ``small`` cells, a two-step trajectory, and the gradients of ``sum(u_2)``."""
    f64 = torch.float64
    one_step = max(step_diff(*build_pair(kernel_values(n), n, dtype=f64), *states(n, batch, f64)) for n in sizes)
    ring = build_pair(kernel_values(small, (small - 1) // 2), small, boundary="periodic", dtype=f64)
    periodic = step_diff(*ring, *states(small, batch, f64))

    ours, peer = build_pair(kernel_values(small), small, dtype=f64)
    u0, s0 = states(small, batch, f64)
    stimuli = torch.stack([s0, states(small, batch, f64, seed=2)[1]])  # (T, B, n); the peer takes (B, T, n)
    u0.requires_grad_(True)
    traj = ours(stimuli, u0, dt=DT, method="euler")
    _, peer_traj = peer(stimuli.transpose(0, 1), u0)
    two_steps = float((traj.transpose(0, 1) - peer_traj).detach().abs().max())
    _, g_w_bptt = torch.autograd.grad(traj[-1].sum(), (u0, ours.kernel.values))
    g_u0_peer, g_w_peer = torch.autograd.grad(peer_traj[:, -1].sum(), (u0, peer.conv_layer.weight),
                                              allow_unused=True)
    g_w_peer = g_w_peer.reshape(-1).flip(0)
    u1 = ours.step(u0, stimuli[0], dt=DT, method="euler").detach()  # the peer detaches its state each step
    (g_w_last,) = torch.autograd.grad(ours.step(u1, stimuli[1], dt=DT, method="euler").sum(), ours.kernel.values)
    worst = max(one_step, periodic, two_steps)
    return {"one_step": one_step, "one_step_periodic": periodic, "two_steps": two_steps,
            "peer_grad_u0_exists": g_u0_peer is not None,
            "peer_grad_w_vs_ours_last_step": float((g_w_peer - g_w_last).abs().max()),
            "peer_grad_w_vs_ours_bptt": float((g_w_peer - g_w_bptt).abs().max()),
            "passed": worst <= TOL64}


def run(quick: bool = False, sizes: Sequence[int] = SIZES, batches: Sequence[int] = BATCHES) -> dict:
    """Check equivalence, then time one float32 Euler step per ``(n, batch)`` on both sides:
    torchfield under ``no_grad`` and ``no_validation``, the peer under ``no_grad``."""
    check = equivalence(sizes)
    repeats, target = (3, 0.01) if quick else (7, 0.05)
    rows = []
    for n in sizes:
        ours, peer = build_pair(kernel_values(n), n)
        for batch in batches:
            u, s = states(n, batch, torch.float32)
            with torch.no_grad(), no_validation():
                t_ours, t_peer = medians([lambda f=ours, u=u, s=s: f.step(u, s, dt=DT, method="euler"),
                                          lambda f=peer, u=u, s=s: f.forward_one_step(s, u)],
                                         repeats=repeats, target=target)
                need = 1.0 if batch == 1 else 2.0
                rows.append({"case": f"n={n} batch={batch}", "ours_us": t_ours * 1e6, "peer_us": t_peer * 1e6,
                             "speedup": t_peer / t_ours, "target": f">= {need:g}x", "met": t_peer / t_ours >= need,
                             "ours_conv": ours.prepare()[0].choose(batch),
                             "max_abs_diff_float32": step_diff(ours, peer, u, s)})
    check["float32_within_tol"] = all(r["max_abs_diff_float32"] <= TOL32 for r in rows)
    notes = [
        "the peer is built with tau = tau / dt (it always steps by 1), kappa = 0 (its cubic term, still "
        "evaluated and timed), its mirrored half kernel = the reversed ArrayKernel at size 2n - 1, zero "
        "padding, identity input and output layers; its step also computes f(u_new) and a clamp, both timed",
        "ours_conv is the lateral algorithm torchfield's conv='auto' picked; the peer runs one Conv1d of 2n - 1 taps",
        "the peer detaches its state at every step: no gradient reaches u_0, and its kernel gradient is "
        "torchfield's last-step-only one (check: peer_grad_w_vs_ours_last_step), not backprop through time",
        "the peer has no 2D fields, no RK4 or free dt, no cell spacing; it has conv channels pooled by an LP "
        "norm, reflect padding and built-in linear input and output layers",
    ]
    return {"name": NAME, "check": check, "rows": rows, "notes": notes}
