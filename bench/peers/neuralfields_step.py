"""One Euler step of a 1D Amari field: torchfield's ``NeuralField`` against the ``neuralfields`` package.

Both sides integrate ``tau du/dt = -u + sum_j w(i - j) f(u_j) + h + s`` on ``n`` cells with a
full-width kernel (radius ``n - 1``, so every cell reaches every other), ``f = sigmoid(beta (u - theta))``,
zero boundary, float32, batch ``B``, states ``(B, n)``. The peer takes one step of length 1 in
its own time unit, ``u + (s + h - u + kappa (h - u)^3) / tau``, so it is built with
``tau_peer = tau / dt`` and ``kappa = 0`` (linear potential dynamics); with the same kernel,
resting level and activation its step is then torchfield's Euler step of length ``dt``.

Before timing, :func:`equivalence` checks in float64 that the two coincide (one step, both
boundaries, the output layer, a two-step trajectory) and shows where they part: gradients
through time. :func:`run` then times both with :func:`bench.timing.median_pair`.

    python -m bench.peers.neuralfields_step [--quick] [--threads N] [--out FILE]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import json
import math
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import torch
from torch import nn

if __package__ in (None, ""):  # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from bench.machine import CpuMeter, machine_info  # noqa: E402
from bench.timing import median_pair  # noqa: E402
from torchfield import ArrayKernel, NeuralField, Sigmoid, no_validation  # noqa: E402

NAME = "field step vs neuralfields"
SIZES = (64, 256, 1024)
BATCHES = (1, 256)
TAU, DT, REST = 1.0, 0.1, -0.5  # torchfield's tau and dt; the peer's tau is TAU / DT = 10 (its default)
BETA, THRESHOLD = 2.0, 0.1  # f(u) = sigmoid(BETA (u - THRESHOLD)) on both sides
TOL64 = 1e-10  # float64 agreement asked of the check
TOL32 = 1e-4  # float32 agreement of the timed configurations (sums of up to 2n - 1 terms)


def target_for(batch: int) -> float:
    """Required speedup ``peer / ours``: not slower at batch 1, twice as fast at larger batches."""
    return 1.0 if batch == 1 else 2.0


@contextlib.contextmanager
def default_dtype(dtype: torch.dtype) -> Iterator[None]:
    """Build modules in ``dtype`` from the start (the peer computes ``log(tau)`` at construction)."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        yield
    finally:
        torch.set_default_dtype(previous)


def kernel_values(n: int, radius: int | None = None, seed: int = 0) -> torch.Tensor:
    """A Mexican-hat-like ``w(0..r)`` in cells, ``(r + 1,)``, with a little noise; ``r`` defaults to ``n - 1``."""
    r = n - 1 if radius is None else radius
    g = torch.Generator().manual_seed(seed)
    d = torch.arange(r + 1, dtype=torch.float64)
    width = max(r / 8, 1.0)
    w = 1.5 * torch.exp(-0.5 * (d / width) ** 2) - 0.5 * torch.exp(-0.5 * (d / (3 * width)) ** 2)
    return (w + 0.05 * torch.randn(r + 1, generator=g, dtype=torch.float64)) / math.sqrt(n)


def build_pair(values: torch.Tensor, n: int, *, boundary: str = "zero",
               dtype: torch.dtype = torch.float32) -> tuple[NeuralField, nn.Module]:
    """torchfield's field and a ``neuralfields.NeuralField`` configured to take the same Euler step.

    The kernel ``w(d) = values[|d|]`` has radius ``r = len(values) - 1``; the peer's
    ``MirroredConv1d`` of size ``2r + 1`` stores the half kernel outermost first, ``values``
    flipped, and mirrors it. ``boundary="zero"`` maps to the peer's ``"zeros"`` padding,
    ``"periodic"`` to ``"circular"``. Identity input and output layers make the peer's
    stimulus ``s`` and its output ``f(u_new)``.
    """
    import neuralfields

    r = values.numel() - 1
    with default_dtype(dtype):
        w = values.to(dtype)
        ours = NeuralField(n, ArrayKernel(w), tau=TAU, rest=REST, activation=Sigmoid(BETA, THRESHOLD),
                           boundary=boundary)
        peer = neuralfields.NeuralField(
            input_size=n, hidden_size=n, input_embedding=nn.Identity(), output_embedding=nn.Identity(),
            activation_nonlin=torch.sigmoid, mirrored_conv_weights=True, conv_kernel_size=2 * r + 1,
            conv_padding_mode="zeros" if boundary == "zero" else "circular",
            tau_init=TAU / DT, tau_learnable=False, kappa_init=0.0, kappa_learnable=False,
        )
    with torch.no_grad():
        peer.conv_layer.weight.copy_(w.flip(0).view(1, 1, r + 1))
        peer.resting_level.fill_(REST)
        # the peer's activation is f(a_i (u_i + b_i)): a = beta, b = -theta gives sigmoid(beta (u - theta))
        peer.potentials_to_activations.weight.fill_(BETA)
        peer.potentials_to_activations.bias.fill_(-THRESHOLD)
    return ours, peer


def states(n: int, batch: int, dtype: torch.dtype, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """A state ``u`` around the resting level and a stimulus ``s``, both ``(batch, n)``."""
    g = torch.Generator().manual_seed(seed)
    u = REST + 0.5 * torch.randn(batch, n, generator=g, dtype=torch.float64)
    s = 0.5 * torch.randn(batch, n, generator=g, dtype=torch.float64)
    return u.to(dtype), s.to(dtype)


def step_diff(ours: NeuralField, peer: nn.Module, u: torch.Tensor, s: torch.Tensor) -> tuple[float, float]:
    """Max ``|u_new|`` and max ``|f(u_new)|`` differences between the two after one step from ``(u, s)``."""
    with torch.no_grad():
        a = ours.step(u, s, dt=DT, method="euler")
        out, b = peer.forward_one_step(s, u)
        return float((a - b).abs().max()), float((ours.activation(a) - out).abs().max())


def equivalence(sizes: Sequence[int] = SIZES, batch: int = 4, small: int = 16) -> dict:
    """float64 comparison of the two models; shapes ``(batch, n)``.

    * ``one_step_zero``: max ``|u1_ours - u1_peer|`` for each ``n`` (full-width kernel, zero boundary);
    * ``one_step_periodic``: the same on a ring with radius ``(n - 1) // 2`` (peer: circular padding);
    * ``output_layer``: max ``|f(u1)_ours - output_peer|``;
    * ``two_steps``: max difference over a 2-step trajectory: the values agree;
    * ``grad_u0``: ``d sum(u2) / d u0``: torchfield's norm, the peer's (``None``: it detaches the state);
    * ``grad_kernel``: ``d sum(u2) / d w`` of the peer against torchfield's full backprop through
      both steps and against torchfield's gradient of the last step alone (state detached after step 1).
    """
    dtype = torch.float64
    zero, periodic, outputs = {}, {}, {}
    for n in sizes:
        ours, peer = build_pair(kernel_values(n), n, dtype=dtype)
        u, s = states(n, batch, dtype)
        zero[str(n)], outputs[str(n)] = step_diff(ours, peer, u, s)
    n = small
    ours, peer = build_pair(kernel_values(n, (n - 1) // 2), n, boundary="periodic", dtype=dtype)
    u, s = states(n, batch, dtype)
    periodic[str(n)] = step_diff(ours, peer, u, s)[0]

    # two steps with gradients: stimuli (T, B, n) for torchfield, (B, T, n) for the peer
    ours, peer = build_pair(kernel_values(n), n, dtype=dtype)
    u0, s0 = states(n, batch, dtype)
    stimuli = torch.stack([s0, states(n, batch, dtype, seed=2)[1]])
    u0 = u0.requires_grad_(True)
    traj = ours(stimuli, u0, dt=DT, method="euler")  # (2, B, n)
    _, peer_traj = peer(stimuli.transpose(0, 1), u0)  # (B, 2, n)
    two_steps = float((traj.transpose(0, 1) - peer_traj).detach().abs().max())
    g_ours, g_w_full = torch.autograd.grad(traj[-1].sum(), (u0, ours.kernel.values))
    g_peer, g_w_peer = torch.autograd.grad(peer_traj[:, -1].sum(), (u0, peer.conv_layer.weight), allow_unused=True)
    g_w_peer = g_w_peer.reshape(-1).flip(0)  # back to w(0..r)
    u1 = ours.step(u0, stimuli[0], dt=DT, method="euler").detach()
    (g_w_last,) = torch.autograd.grad(ours.step(u1, stimuli[1], dt=DT, method="euler").sum(), ours.kernel.values)

    worst = max([*zero.values(), *periodic.values(), *outputs.values(), two_steps])
    return {
        "dtype": "float64", "batch": batch, "dt": DT, "tau": TAU, "peer_tau": TAU / DT, "rest": REST,
        "activation": f"sigmoid({BETA} (u - {THRESHOLD}))", "kernel_radius": "n - 1 (full width)",
        "one_step_zero": zero, "one_step_periodic": periodic, "output_layer": outputs, "two_steps": two_steps,
        "grad_u0": {"n": n, "ours_norm": float(g_ours.norm()),
                    "peer": None if g_peer is None else float(g_peer.norm())},
        "grad_kernel": {"n": n, "peer_vs_ours_bptt": float((g_w_peer - g_w_full).abs().max()),
                        "peer_vs_ours_last_step_only": float((g_w_peer - g_w_last).abs().max()),
                        "ours_bptt_norm": float(g_w_full.norm())},
        "max_abs_diff": worst, "tolerance": TOL64, "passed": worst <= TOL64,
    }


def profile_step(fn: Callable[[], object], calls: int = 20, top: int = 4) -> dict:
    """torch.profiler over ``calls`` calls of ``fn``: microseconds per call spent inside ATen ops
    (self time), and the ``top`` ops by self CPU time (microseconds per call)."""
    from torch.profiler import ProfilerActivity, profile

    fn()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(calls):
            fn()
    events = [e for e in prof.key_averages() if e.key.startswith("aten::")]
    in_ops = sum(e.self_cpu_time_total for e in events) / calls
    events.sort(key=lambda e: e.self_cpu_time_total, reverse=True)
    return {"ops_us": in_ops, "top": {e.key: e.self_cpu_time_total / calls for e in events[:top]}}


def run(quick: bool = False, sizes: Sequence[int] = SIZES, batches: Sequence[int] = BATCHES,
        threads: int | None = None, profile_misses: bool = True) -> dict:
    """Check equivalence, then time one float32 Euler step per ``(n, batch)`` on both sides.

    ``speedup = peer_us / ours_us``; the target is :func:`target_for`. torchfield runs in
    ``torch.no_grad()`` and ``no_validation()`` (its fast path: no finiteness checks), the
    peer in ``torch.no_grad()``. ``threads`` sets torch's intra-op threads for the run
    (restored after). A missed target is profiled and explained in ``notes``. Each row records
    ``foreign_cores``, the cores other processes kept busy while it was timed: with several
    threads a busy co-tenant stalls parallel regions, so such rows are unreliable.
    """
    import neuralfields

    previous_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        check = equivalence(sizes)
        repeats, target, warmup, calls = (3, 0.01, 1, 5) if quick else (7, 0.05, 2, 20)
        rows, notes, meter = [], list(NOTES), CpuMeter()
        for n in sizes:
            ours, peer = build_pair(kernel_values(n), n, dtype=torch.float32)
            for batch in batches:
                u, s = states(n, batch, torch.float32)
                with torch.no_grad(), no_validation():
                    diff = step_diff(ours, peer, u, s)[0]
                    conv = ours.prepare()[0].choose(batch)

                    def ours_fn(u: torch.Tensor = u, s: torch.Tensor = s, ours: NeuralField = ours) -> torch.Tensor:
                        return ours.step(u, s, dt=DT, method="euler")

                    def peer_fn(u: torch.Tensor = u, s: torch.Tensor = s, peer: nn.Module = peer) -> object:
                        return peer.forward_one_step(s, u)

                    mark = meter.start()
                    t_ours, t_peer = median_pair(ours_fn, peer_fn, repeats=repeats, target=target, warmup=warmup)
                    foreign = meter.foreign_cores(mark)
                    speedup = t_peer / t_ours
                    need = target_for(batch)
                    row = {"case": f"n={n} batch={batch}", "n": n, "batch": batch, "ours_us": t_ours * 1e6,
                           "peer_us": t_peer * 1e6, "speedup": speedup, "target": f">= {need:g}x",
                           "met": speedup >= need, "ours_conv": conv, "max_abs_diff_float32": diff,
                           "threads": torch.get_num_threads(), "foreign_cores": foreign}
                    if not row["met"] and profile_misses:
                        row["profile"] = {"ours": profile_step(ours_fn, calls), "peer": profile_step(peer_fn, calls)}
                        notes.append(miss_note(row))
                rows.append(row)
        stalled = [r["case"] for r in rows if busy_hint(r)]
        if stalled:
            notes.append(f"Rows timed with several threads beside busy processes (OpenMP stalls likely, timings "
                         f"unreliable): {', '.join(stalled)}; rerun with --threads 1 or on an idle machine.")
        if not check["passed"]:
            notes.append(f"equivalence check FAILED: max abs diff {check['max_abs_diff']:.3g} > {TOL64:g}")
        bad32 = [r["case"] for r in rows if not r["max_abs_diff_float32"] <= TOL32]
        if bad32:
            notes.append(f"float32 outputs differ by more than {TOL32:g} in: {', '.join(bad32)}")
        return {
            "name": NAME, "mode": "quick" if quick else "full", "dtype": "float32",
            "timing": {"repeats": repeats, "target_s": target, "sampling": "median_pair, interleaved"},
            "machine": machine_info(neuralfields=importlib.metadata.version("neuralfields")),
            "peer_module": neuralfields.NeuralField.__module__,
            "check": check, "rows": rows, "notes": notes,
        }
    finally:
        torch.set_num_threads(previous_threads)


def miss_note(row: dict) -> str:
    """A line on why a row missed its target, from its profile."""
    ours, peer = row["profile"]["ours"], row["profile"]["peer"]
    top = ", ".join(f"{k} {v:.1f}" for k, v in ours["top"].items())
    overhead = row["ours_us"] - ours["ops_us"]
    return (f"{row['case']}: target {row['target']} missed ({row['speedup']:.2f}x, lateral path {row['ours_conv']!r}). "
            f"Profile of ours: {ours['ops_us']:.1f} us/step in ATen ops (top: {top} us), about {overhead:.1f} us "
            f"of the timed step outside them (Python, dispatch); peer: {peer['ops_us']:.1f} us/step in ops."
            + (busy_hint(row) or ""))


def busy_hint(row: dict) -> str | None:
    """A warning when a row ran several threads beside other busy processes (OpenMP stalls)."""
    if row["threads"] > 1 and row["foreign_cores"] >= 0.5:
        return (f" Timed with {row['threads']} threads while other processes kept {row['foreign_cores']:.1f} "
                "cores busy: a descheduled OpenMP worker stalls every parallel region (milliseconds per op), "
                "so this likely reflects the machine, not the step; rerun with --threads 1 or on an idle machine.")
    return None


NOTES = (
    "Equal work: 1D fields with a full-width kernel (radius n - 1; the peer's conv_kernel_size = 2n - 1), "
    "the same weights, zero boundary, f = sigmoid(beta (u - theta)), one Euler step, float32. "
    "Timed fast paths: torchfield under torch.no_grad() and torchfield.no_validation() (finiteness checks "
    "off), the peer under torch.no_grad(). The lateral algorithm torchfield's conv='auto' picked is in ours_conv.",
    "Time step: the peer always takes a step of 1 in its own time unit, u + (s + h - u + kappa (h - u)^3) / tau; "
    "torchfield's Euler step of dt with time constant tau equals the peer's with tau_peer = tau / dt.",
    "Potential dynamics: the peer's cubic decay kappa is set to 0 (kappa_init=0, stored as log 0 = -inf), "
    "giving linear dynamics; the peer still evaluates kappa * (h - u)^3 each step, and that is timed.",
    "Kernel: the peer's MirroredConv1d stores the half kernel outermost first and mirrors it, so its weight "
    "is w(r..0), i.e. ArrayKernel values flipped. Its default conv_kernel_size = hidden_size is even for "
    "even n (all sizes here): the mirrored kernel is then symmetric about a half cell (w(d) = w(1 - d) under "
    "'same' padding, which pads (k - 1) // 2 cells left and k // 2 right), so it cannot equal an isotropic "
    "kernel, and reaches only about n/2 cells; an odd size 2r + 1 is needed to match.",
    "Algorithms: the peer's lateral sum is a one-channel Conv1d with 2n - 1 taps, B n (2n - 1) multiply-adds "
    "through oneDNN or the im2col fallback; torchfield's conv='auto' uses one GEMM with the dense n x n "
    "matrix (the drive fused in) or an FFT product, whichever its cost model says is cheaper.",
    "Boundary: the peer's default padding is 'circular' (a ring); 'zeros' matches torchfield's zero boundary, "
    "'circular' its periodic one (radius <= (n - 1) // 2, checked); the peer's 'reflect' padding has no "
    "torchfield counterpart.",
    "Activation and layers: the peer applies f(a_i (u_i + b_i)) with a learnable scale a_i and offset b_i "
    "per neuron (set a = beta, b = -theta), a per-neuron resting level (set to h everywhere), and bias-free "
    "nn.Linear input and output layers by default (replaced by nn.Identity, so its input is the stimulus "
    "and its output f(u_new)). Its step also evaluates f(u_new) for the output and clamps u to +-100 "
    "(inactive here); both are timed as part of its step. It has no cell spacing (a plain sum, as "
    "torchfield with spacing=1).",
    "Gradient through time: the peer's forward_one_step detaches any given hidden state, and forward() "
    "passes one to every step, so d u_T / d u_0 does not exist (check.grad_u0.peer is None) and parameter "
    "gradients are truncated to the last step (check.grad_kernel: the peer's equals torchfield's last-step-"
    "only gradient, not its backprop through both steps).",
    "What the peer cannot do: 2D fields (Conv1d only); other integrators (RK4, midpoint) or a free dt "
    "(a fixed unit Euler step); gradient through time (it detaches the state every step); a cell spacing "
    "(continuum scaling of the sum). What it has that torchfield lacks: several conv channels pooled by an "
    "LP norm, reflect padding, and built-in input/output linear layers.",
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer, shorter samples")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    parser.add_argument("--out", default=None, help="also write the JSON to this file")
    args = parser.parse_args()
    text = json.dumps(run(quick=args.quick, threads=args.threads), indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text + "\n")


if __name__ == "__main__":
    main()
