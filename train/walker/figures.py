"""Figures of chapter 4 (4-1, 4-3 to 4-6), the gait strip and the basin picture."""

from __future__ import annotations

import math
from pathlib import Path

import torch

from plants import WalkRecord

from ..runs.report import pyplot, save_figure
from .kmap import NODES, STEP
from .smnf import SMNF

COLOURS = {"sf": "tab:red", "osm": "tab:blue", "osm-shift": "tab:gray", "smnf": "tab:green",
           "smnf-tuned": "tab:purple", "osm-wide": "tab:cyan", "smnf-wide": "tab:orange"}
SNAPSHOTS = (0, 1, 2, 5, 10, 15, 20, 50, 100)


def _cumulative_effort(record: WalkRecord) -> torch.Tensor:
    dt = float(record.t[1] - record.t[0])
    torque2 = record.torque[:, 0] ** 2
    return torch.cat([torque2.new_zeros(1), torch.cumsum(0.5 * (torque2[1:] + torque2[:-1]) * dt, 0)])


def kmap_heat_map(kmap: torch.Tensor, path: Path, t_walk: float) -> None:
    """Fig. 4-1: the smallest walking gain over the map's nodes, blank where no gain walks."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.6, 4.6))
    edge = (kmap.shape[0] - 0.5) * STEP
    image = ax.imshow(kmap.numpy(), origin="lower", cmap="viridis", extent=(0.0125, -edge, -0.0125, edge),
                      aspect="auto")
    fig.colorbar(image, ax=ax, label="smallest walking k_phi")
    ax.set(xlabel="theta_dot0 (rad/s)", ylabel="theta0 (rad)",
           title=f"Smallest walking gain (gamma 0.004, {t_walk:g} s)\nblank: no gain walks")
    save_figure(fig, path, dpi=120)


def field_snapshots(record: WalkRecord, smnf: SMNF, path: Path) -> None:
    """Fig. 4-3: the representation layer at the snapshot times, centroid marked with a star."""
    plt = pyplot()
    dt = float(record.t[1] - record.t[0])
    times = [t for t in SNAPSHOTS if t <= float(record.t[-1]) + 1e-9]
    states = [record.hip_states[min(round(t / dt), record.t.numel() - 1), 0] for t in times]
    top = max(float(z.max()) for z in states)
    low = float(smnf.field.rest.detach().min())
    fig, axes = plt.subplots(3, 3, figsize=(9, 8.6), sharex=True, sharey=True)
    for ax, t, z in zip(axes.flat, times, states):
        side = smnf.extent  # the square the field covers, in units of 0.4
        image = ax.imshow(z.reshape(smnf.nodes, smnf.nodes).numpy(), origin="lower", cmap="magma", vmin=low,
                          vmax=top, extent=(0, side, 0, side))
        c = smnf.centroid(z[None])[0]
        ax.plot(-float(c[1]) / 0.4, float(c[0]) / 0.4, "*", color="cyan", ms=12, mec="k")
        ax.set_title(f"t = {t:g} s")
    for ax in axes.flat[len(times):]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("-theta_dot / 0.4")
    for ax in axes[:, 0]:
        ax.set_ylabel("theta / 0.4")
    fig.colorbar(image, ax=axes, shrink=0.8, label="potential u")
    fig.suptitle("Fig. 4-3: SMNF representation layer (star: centroid of the action node's weights)")
    save_figure(fig, path, dpi=110, tight=False)


def gains_and_effort(records: dict[str, WalkRecord], path: Path) -> None:
    """Fig. 4-4: k_phi against t, and the running integral of T^2, for every controller."""
    plt = pyplot()
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 6.4), sharex=True)
    for name, r in records.items():
        t = r.t.numpy()
        a.plot(t, r.gain[:, 0].numpy(), color=COLOURS.get(name), label=name, lw=1.4)
        b.plot(t, _cumulative_effort(r).numpy(), color=COLOURS.get(name), label=name, lw=1.4)
    a.set(ylabel="k_phi", yscale="log", title="Fig. 4-4: swing-leg gain and cumulative control effort")
    b.set(ylabel="integral of T^2 dt", yscale="log", xlabel="t (s)")
    b.set_ylim(bottom=1e-1)
    a.legend(ncol=len(records), fontsize=8)
    a.grid(alpha=0.3)
    b.grid(alpha=0.3)
    save_figure(fig, path, dpi=110)


def poincare_sections(records: dict[str, WalkRecord], kmap: torch.Tensor, path: Path) -> None:
    """Fig. 4-5: the post-impact points of each controller over the gain map."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(records), figsize=(3.6 * len(records), 3.8), sharey=True)
    edge = (NODES - 0.5) * STEP
    for ax, (name, r) in zip(axes, records.items()):
        ax.imshow(kmap.numpy(), origin="lower", cmap="Greys", extent=(0.0125, -edge, -0.0125, edge), aspect="auto",
                  alpha=0.6)
        n = int(r.strikes[0])
        p = torch.cat([r.states[0, 0, [0, 2]][None], r.poincare[0, :n]]).numpy()
        ax.plot(p[:, 1], p[:, 0], "-o", color=COLOURS.get(name), ms=3, lw=0.8)
        ax.plot(p[:1, 1], p[:1, 0], "s", color=COLOURS.get(name), ms=7)
        ax.plot(p[-1:, 1], p[-1:, 0], "*", color="k", ms=10)
        ax.set(title=name, xlabel="theta_dot+ (rad/s)")
    axes[0].set_ylabel("theta+ (rad)")
    fig.suptitle("Fig. 4-5: Poincare sections over the gain map (dark: high gain; square: v0, star: last point)")
    save_figure(fig, path, dpi=110)


def states_after_strike(records: dict[str, WalkRecord], path: Path, t_max: float = 10.0) -> None:
    """Fig. 4-6: the state just after each heel strike against t, for t in [0, t_max], with the
    continuous stance angle behind it."""
    plt = pyplot()
    fig, axes = plt.subplots(len(records), 1, figsize=(8, 2.2 * len(records)), sharex=True)
    for ax, (name, r) in zip(axes, records.items()):
        keep = r.t <= t_max
        ax.plot(r.t[keep].numpy(), r.states[keep, 0, 0].numpy(), color="0.75", lw=1, label="theta(t)")
        n = int(r.strikes[0])
        ts = r.strike_times[0, :n]
        hit = ts <= t_max
        ts = torch.cat([ts.new_zeros(1), ts[hit]]).numpy()
        p = r.poincare[0, :n][hit]
        v0 = r.states[0, 0, [0, 2]]
        p = torch.cat([v0[None], p]).numpy()
        ax.step(ts, p[:, 0], where="post", color=COLOURS.get(name), label="theta+")
        ax.step(ts, p[:, 1], where="post", color=COLOURS.get(name), ls="--", label="theta_dot+")
        ax.set(ylabel=name)
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=3, fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t (s)")
    fig.suptitle("Fig. 4-6: state after heel strike (steps) and stance angle (grey)")
    save_figure(fig, path, dpi=110)


def gait_strip(record: WalkRecord, path: Path, *, t_max: float = 8.0, frames: int = 24, title: str = "") -> None:
    """Stick figures of the walker on its slope: stance leg from the contact point, swing leg
    at ``theta - phi`` from the slope normal; drawn in the slope's frame."""
    plt = pyplot()
    dt = float(record.t[1] - record.t[0])
    n = int(record.strikes[0])
    strikes = record.strike_times[0, :n]
    foot, feet = 0.0, []  # contact point along the slope at each grid time
    k = 0
    steps = min(round(t_max / dt), record.t.numel() - 1)
    for i in range(steps + 1):
        t = float(record.t[i])
        while k < n and float(strikes[k]) <= t:
            foot += 2 * math.sin(float(record.poincare[0, k, 0]))  # the swing foot lands 2 sin(theta+) ahead
            k += 1
        feet.append(foot)
    fig, ax = plt.subplots(figsize=(11, 2.6))
    cmap = plt.get_cmap("viridis")
    for j, i in enumerate(torch.linspace(0, steps, frames).round().long().tolist()):
        theta, phi = float(record.states[i, 0, 0]), float(record.states[i, 0, 1])
        x0 = feet[i]
        hip = (x0 - math.sin(theta), math.cos(theta))
        swing = theta - phi
        tip = (hip[0] + math.sin(swing), hip[1] - math.cos(swing))
        colour = cmap(j / max(frames - 1, 1))
        ax.plot([x0, hip[0], tip[0]], [0, hip[1], tip[1]], "-", color=colour, lw=1.5)
        ax.plot(*hip, "o", color=colour, ms=4)
    ax.axhline(0, color="k", lw=1)
    ax.set_aspect("equal")
    ax.set(xlabel="distance along the slope", yticks=[],
           title=title or f"gait over the first {t_max:g} s (colour: time)")
    save_figure(fig, path, dpi=110)


def basin_picture(result: dict, path: Path) -> None:
    """Where the controller walks on the basin grid, with the map's region outlined."""
    plt = pyplot()
    points = torch.tensor(result["points"])
    ok = torch.tensor(result["walked"])
    fig, ax = plt.subplots(figsize=(5, 4.4))
    ax.scatter(points[ok, 1], points[ok, 0], s=14, c="tab:green", label="walks")
    ax.scatter(points[~ok, 1], points[~ok, 0], s=14, c="tab:red", marker="x", label="falls")
    ax.plot([0, -0.4, -0.4, 0, 0], [0, 0, 0.4, 0.4, 0], "k--", lw=1, label="map region")
    ax.set(xlabel="theta_dot0 (rad/s)", ylabel="theta0 (rad)",
           title=f"{result['controller']}: walks {result['t_end']:g} s from "
                 f"{100 * result['fraction']:.0f}% of the grid")
    ax.legend(fontsize=8, loc="upper left")
    save_figure(fig, path, dpi=110)


def gradient_check_figure(result: dict, path: Path) -> None:
    """Left: the effort gradient's norm against walk length, per firing. Right: autograd against
    central differences, the relative difference per setting for each walk."""
    plt = pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    firings = sorted({r["firing"] for r in result["runs"]})
    for k, firing in enumerate(firings):
        runs = sorted((r for r in result["runs"] if r["firing"] == firing), key=lambda r: r["t_end"])
        left.plot([r["t_end"] for r in runs], [r["norm"] for r in runs], "o-", label=firing)
        for j, run in enumerate(runs):
            diffs = [max(row["relative_difference"], 1e-16) for row in run["rows"]]
            x = [i + 0.8 * (k * len(runs) + j) / (len(firings) * len(runs)) for i in range(len(diffs))]
            right.scatter(x, diffs, s=12, label=f"{firing}, {run['t_end']:g} s")
    left.set(xlabel="walk from v0 (s)", ylabel="|dE/d settings|", yscale="log",
             title="Effort gradient through every heel strike")
    left.legend(fontsize=8)
    names = [row["setting"] for row in result["runs"][0]["rows"]]
    right.set_xticks(range(len(names)), names, rotation=60, fontsize=7)
    right.axhline(1e-3, color="k", lw=0.8, ls="--")
    right.set(yscale="log", ylabel="|autograd - central diff| / |central diff|",
              title="Autograd against central differences")
    right.legend(fontsize=6)
    save_figure(fig, path, dpi=110)


def tuning_curves(runs: dict[str, list[dict]], path: Path, *, hand_set: float | None = None) -> None:
    """Best cost (the effort from v0 while no check point is lost) against wall time, one line per
    tuning run; ``runs`` maps a label to the run's ``log.jsonl`` entries. With ``hand_set`` each
    line starts there at time 0 and never rises above it (a tuning run returns the hand-set
    setting while it has found nothing better)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4))
    for label, log in runs.items():
        seconds, best, t = [], [], 0.0
        for entry in log:
            t += entry["seconds"]
            seconds.append(t / 60)
            best.append(-entry["best"])
        if hand_set is not None:  # every run starts from the hand-set setting, and keeps it while nothing is better
            seconds, best = [0.0, *seconds], [hand_set, *(min(b, hand_set) for b in best)]
        ax.step(seconds, best, where="post", label=label)
    if hand_set is not None:
        ax.axhline(hand_set, color="k", lw=0.8, ls=":", label="hand-set SMNF")
    ax.set(xlabel="wall time (min)", ylabel="best cost: integral T^2 from v0 (+1000 per lost start)",
           title="Tuning the SMNF: best cost against wall time")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path, dpi=120)


def pareto_figure(report: dict, path: Path) -> None:
    """Effort from v0 (log scale) against the share of the basin grid that walks, the front joined."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    points = [p for p in report["points"] if p["walked_from_v0"]]
    for p in points:
        colour = COLOURS.get(p["controller"], "tab:olive") if p["label"] == p["controller"] else "tab:olive"
        ax.plot(p["effort"], 100 * p["basin"], "o" if p["on_front"] else "x", color=colour, ms=7)
        ax.annotate(p["label"], (p["effort"], 100 * p["basin"]), fontsize=7, xytext=(4, 3),
                    textcoords="offset points")
    best = sorted((p for p in points if p["on_front"]), key=lambda p: p["effort"])
    if best:
        ax.plot([p["effort"] for p in best], [100 * p["basin"] for p in best], "k--", lw=0.8, label="front")
    ax.set_xscale("log")
    ax.set(xlabel="integral of T^2 from v0 over %g s" % report["t_end"],
           ylabel=f"walks {report['t_end']:g} s from (% of {report['basin_grid']}^2 starts)",
           title="Effort against basin (o: on the front, x: dominated)")
    ax.legend(fontsize=8, loc="lower right")
    save_figure(fig, path, dpi=110)
