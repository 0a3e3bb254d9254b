"""The chapter-3 figures: traces (fig. 3-5), layer activity over (x, t) (figs. 3-7, 3-8), states
of every controller (fig. 3-9) and a strip of pole snapshots."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from plants.cartpole import wrap_angle as _wrap_tensor

from ..runs.report import pyplot, save_figure


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """:func:`plants.cartpole.wrap_angle` for NumPy arrays."""
    return _wrap_tensor(torch.from_numpy(np.asarray(theta))).numpy()


def traces(runs: dict, path: Path, title: str) -> None:
    """theta, omega and cart velocity against time, one line per controller (fig. 3-5)."""
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    for i, (name, run) in enumerate(runs.items()):
        t, s = run["t"], run["states"]
        for ax, col, label in zip(axes, (1, 3, 2), ("theta (rad)", "omega (rad/s)", "cart v (m/s)")):
            y = wrap_angle(s[:, col]) if col == 1 else s[:, col]
            ax.plot(t, y, color=f"C{i}", lw=1.3, label=name)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
    axes[0].axhspan(-0.05, 0.05, color="0.85", zorder=0, label="settled band")
    axes[0].legend(loc="upper right", fontsize=8, ncol=4)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title)
    save_figure(fig, path, dpi=120)


def activity(t: np.ndarray, cells: np.ndarray, layer: np.ndarray, path: Path, title: str, label: str) -> None:
    """A layer's activity over (cell position, time) (figs. 3-7, 3-8)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.4))
    mesh = ax.pcolormesh(t, cells, layer.T, shading="auto", cmap="magma")
    fig.colorbar(mesh, ax=ax, label=label)
    ax.set(xlabel="time (s)", ylabel="cell (coded value)", title=title)
    save_figure(fig, path, dpi=120)


def states_grid(table: dict, path: Path) -> None:
    """theta and x of every controller from every start (fig. 3-9)."""
    plt = pyplot()
    starts = sorted({run["theta0"] for runs in table.values() for run in runs})
    fig, axes = plt.subplots(2, len(starts), figsize=(4 * len(starts), 5.5), sharex=True, squeeze=False)
    for i, (name, runs) in enumerate(table.items()):
        for run in runs:
            j = starts.index(run["theta0"])
            axes[0, j].plot(run["t"], wrap_angle(run["states"][:, 1]), color=f"C{i}", lw=1.2, label=name)
            axes[1, j].plot(run["t"], run["states"][:, 0], color=f"C{i}", lw=1.2, label=name)
    for j, theta0 in enumerate(starts):
        axes[0, j].set_title(f"theta0 = {theta0:.3f} rad")
        axes[1, j].set_xlabel("time (s)")
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("theta (rad)")
    axes[1, 0].set_ylabel("x (m)")
    axes[0, -1].legend(fontsize=8)
    save_figure(fig, path, dpi=110)


def strip(run: dict, path: Path, frames: int = 12, length: float = 0.5) -> None:
    """Snapshots of cart and pole at evenly spaced times, side by side."""
    plt = pyplot()
    s, t = run["states"], run["t"]
    picks = np.linspace(0, len(t) - 1, frames).astype(int)
    fig, axes = plt.subplots(1, frames, figsize=(1.3 * frames, 2.2))
    for ax, k in zip(axes, picks):
        theta = float(s[k, 1])
        ax.plot([-0.25, 0.25, 0.25, -0.25, -0.25], [-0.1, -0.1, 0.05, 0.05, -0.1], color="0.3")
        ax.plot([0, length * math.sin(theta)], [0.05, 0.05 + length * math.cos(theta)], color="C3", lw=3)
        ax.set(xlim=(-0.7, 0.7), ylim=(-0.65, 0.65), aspect="equal", xticks=[], yticks=[])
        ax.set_title(f"{t[k]:.1f} s", fontsize=8)
    fig.suptitle(f"{run['name']} from theta0 = {run['theta0']:.3f} (cart re-centred in each frame)", fontsize=9)
    save_figure(fig, path, dpi=110)


def on_track(runs: dict, path: Path, track: float) -> None:
    """Pole angle and cart position from each start, one column per start, the track's ends marked:
    ``runs`` maps a controller's name to its :func:`~train.cartpole.experiments.simulate` runs."""
    plt = pyplot()
    starts = len(next(iter(runs.values())))
    fig, axes = plt.subplots(2, starts, figsize=(3.4 * starts, 5), sharex=True, sharey="row", squeeze=False)
    for i, (name, rs) in enumerate(runs.items()):
        for j, run in enumerate(rs):
            t, s = run["t"], run["states"]
            axes[0, j].plot(t, wrap_angle(s[:, 1]), color=f"C{i}", lw=1.2, label=name)
            axes[1, j].plot(t, np.clip(s[:, 0], -3 * track, 3 * track), color=f"C{i}", lw=1.2, label=name)
            axes[0, j].set_title(f"theta0 = {run['theta0']:.2f} rad", fontsize=10)
    for j in range(starts):
        axes[1, j].axhspan(-track, track, color="0.9", zorder=0)
        for sign in (-1, 1):
            axes[1, j].axhline(sign * track, color="k", ls="--", lw=0.8)
        axes[1, j].set_xlabel("time (s)")
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("theta (rad)")
    axes[1, 0].set_ylabel(f"cart x (m), clipped to +-{3 * track:g}")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    fig.suptitle(f"Holding the cart on a +-{track:g} m track (dashed) while the pole comes up")
    save_figure(fig, path, dpi=120)


def robustness_map(counts: dict, theta0: torch.Tensor, omega0: torch.Tensor, plants: int, path: Path,
                   track: float) -> None:
    """For each controller (a column), on how many plants each start succeeds (top row) and
    succeeds with the cart on the track (bottom row): ``counts`` maps a name to ``(2, A, W)``."""
    plt = pyplot()
    names = list(counts)
    fig, axes = plt.subplots(2, len(names), figsize=(max(2.1 * len(names) + 1.2, 7.0), 5.6), sharex=True, sharey=True,
                             squeeze=False)
    edges_t = _edges(theta0.numpy())
    edges_w = _edges(omega0.numpy())
    for j, name in enumerate(names):
        for i, label in enumerate(("pole up", f"and |x| <= {track:g} m")):
            ax = axes[i, j]
            grid = counts[name][i].numpy()
            mesh = ax.pcolormesh(edges_w, edges_t, grid, cmap="viridis", vmin=0, vmax=plants, shading="flat")
            share = 100 * grid.sum() / (plants * grid.size)
            ax.set_title(f"{name}: {share:.0f}%" if i == 0 else f"{label}: {share:.0f}%", fontsize=9)
            if j == 0:
                ax.set_ylabel("theta0 (rad)")
            if i == 1:
                ax.set_xlabel("omega0 (rad/s)")
    fig.suptitle("Success from each start, over the nominal and four +-20% plants", fontsize=11)
    fig.tight_layout(rect=(0, 0, 0.9, 1))
    cax = fig.add_axes((0.915, 0.15, 0.015, 0.7))
    fig.colorbar(mesh, cax=cax, label=f"plants (of {plants}) on which the start succeeds")
    save_figure(fig, path, dpi=110, tight=False)


def _edges(centres: np.ndarray) -> np.ndarray:
    """Cell edges around evenly spaced ``centres`` (for pcolormesh)."""
    step = centres[1] - centres[0] if len(centres) > 1 else 1.0
    return np.concatenate([centres - step / 2, centres[-1:] + step / 2])
