"""Demo: 1D and 2D Amari fields forming a bump under a stimulus and holding it after it is removed.

    python -m train.demo --out out

Writes ``field_1d.png`` (u(x, t) with Amari's predicted width), ``field_2d.png`` (snapshots)
and ``demo.json`` (measured and predicted bump widths).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch

import torchfield as tf

# A lateral-inhibition kernel whose lattice pinning band is under one cell (see tests/test_amari.py).
A_EXC, S_EXC, A_INH, S_INH, REST = 4.0, 1.5, 3.0, 4.0, -0.2


def amari_width(spacing: float = 1e-3) -> float:
    """The stable root of W(a) + h = 0, by bisection on a fine trapezoid integral."""
    w = lambda d: A_EXC * math.exp(-0.5 * (d / S_EXC) ** 2) - A_INH * math.exp(-0.5 * (d / S_INH) ** 2)  # noqa: E731
    total, a, previous = 0.0, 0.0, REST
    while True:
        total += 0.5 * (w(a) + w(a + spacing)) * spacing
        a += spacing
        if previous > 0 >= total + REST and w(a) < 0:
            return a
        previous = total + REST


def run_1d(out: Path, steps_on: int, steps_off: int, dt: float) -> dict:
    spacing, n = 0.1, 201
    x = (torch.arange(n) - n // 2) * spacing
    field = tf.NeuralField(n, tf.MexicanHat(A_EXC, S_EXC, A_INH, S_INH, radius=100), rest=REST, spacing=spacing)
    stim = torch.where((x + 3.0).abs() < 0.6, 1.0, 0.0)[None]
    with torch.no_grad():
        on = field(stim.expand(steps_on, 1, n), dt=dt)
        off = field(torch.zeros(steps_off, 1, n), on[-1], dt=dt)
    u = torch.cat([on, off])[:, 0]
    width = float((u[-1] > 0).sum()) * spacing
    predicted = amari_width()

    import matplotlib.pyplot as plt

    t = (torch.arange(1, u.shape[0] + 1) * dt).numpy()
    x, u = x.numpy(), u.numpy()
    fig, (ax, side) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [3, 1]})
    vmax = abs(u).max()
    mesh = ax.pcolormesh(t, x, u.T, cmap="RdBu_r", shading="auto", vmin=-vmax, vmax=vmax)
    ax.contour(t, x, u.T, levels=[0.0], colors="k", linewidths=0.8)
    ax.axvline(steps_on * dt, color="0.3", ls="--", lw=1)
    ax.text(steps_on * dt, x[-1] * 0.92, "  stimulus off", color="0.3", va="top")
    ax.set(xlabel="time t", ylabel="position x", title="1D field u(x, t): the bump outlives its stimulus")
    fig.colorbar(mesh, ax=ax, label="u")
    side.plot(u[-1], x, color="C3", label="u(x, end)")
    side.axvline(0, color="k", lw=0.8)
    centre = float(x[u[-1] > 0].mean())
    for edge in (centre - predicted / 2, centre + predicted / 2):
        side.axhline(edge, color="C0", ls=":", lw=1.2)
    side.set(xlabel="u", title=f"width {width:.2f} vs Amari {predicted:.2f}")
    side.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "field_1d.png", dpi=130)
    plt.close(fig)
    return {"width": width, "amari_width": predicted, "spacing": spacing, "centre": centre}


def run_2d(out: Path, steps_on: int, steps_off: int, dt: float) -> dict:
    spacing, n = 0.25, 64
    c = (torch.arange(n) - n / 2 + 0.5) * spacing
    yy, xx = torch.meshgrid(c, c, indexing="ij")
    field = tf.NeuralField((n, n), tf.MexicanHat(A_EXC, S_EXC, A_INH, S_INH, radius=31), rest=REST, spacing=spacing)
    stim = (((xx + 3) ** 2 + (yy - 2) ** 2) < 1.0).float()[None]
    with torch.no_grad():
        on = field(stim.expand(steps_on, 1, n, n), dt=dt)
        off = field(torch.zeros(steps_off, 1, n, n), on[-1], dt=dt)
    u = torch.cat([on, off])[:, 0]
    active = u[-1] > 0
    metrics = {"active_cells": int(active.sum()), "centre": [float(xx[active].mean()), float(yy[active].mean())],
               "stationary_change": float((u[-1] - u[-11]).abs().max())}

    import matplotlib.pyplot as plt

    c, u = c.numpy(), u.numpy()
    frames = [0, steps_on // 4, steps_on - 1, steps_on + steps_off // 4, u.shape[0] - 1]
    fig, axes = plt.subplots(1, len(frames), figsize=(3.0 * len(frames), 3.2))
    vmax = float(abs(u).max())
    for ax, k in zip(axes, frames):
        im = ax.imshow(u[k], origin="lower", cmap="RdBu_r", vmin=-vmax, vmax=vmax,
                       extent=(c[0], c[-1], c[0], c[-1]))
        ax.contour(c, c, u[k], levels=[0.0], colors="k", linewidths=0.7)
        ax.set_title(f"t = {(k + 1) * dt:.2f}" + (" (stim on)" if k < steps_on else " (off)"), fontsize=9)
        ax.set_xticks([]), ax.set_yticks([])
    fig.colorbar(im, ax=axes, shrink=0.8, label="u")
    fig.suptitle("2D field: a localised bump forms and is held")
    fig.savefig(out / "field_2d.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return metrics


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out"), help="folder for figures and JSON (default: out)")
    parser.add_argument("--dt", type=float, default=0.05, help="integration step (default 0.05)")
    parser.add_argument("--steps-on", type=int, default=60, help="steps with the stimulus on (default 60)")
    parser.add_argument("--steps-off", type=int, default=240, help="steps after it is removed (default 240)")
    args = parser.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    args.out.mkdir(parents=True, exist_ok=True)
    metrics = {"1d": run_1d(args.out, args.steps_on, args.steps_off, args.dt),
               "2d": run_2d(args.out, args.steps_on, args.steps_off, args.dt)}
    (args.out / "demo.json").write_text(json.dumps(metrics, indent=2))
    print(json.dumps(metrics, indent=2))
    print(f"figures written to {args.out}/field_1d.png and {args.out}/field_2d.png")
    return metrics


if __name__ == "__main__":
    main()
