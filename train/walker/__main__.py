"""Chapter-4 walker experiments (issue 6, in progress): the optimal-gain map by bisection.

    python -m train.walker kmap --t-walk 30 --out out/walker
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from .kmap import NODES, STEP, bisect_gains, disagreement, grid, haea_gains, monotonicity


def heat_map(kmap: torch.Tensor, path: Path, t_walk: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.6, 4.6))
    edge = (NODES - 0.5) * STEP
    image = ax.imshow(kmap.numpy(), origin="lower", cmap="viridis", extent=(0.0125, -edge, -0.0125, edge),
                      aspect="auto")
    fig.colorbar(image, ax=ax, label="smallest walking k_phi")
    ax.set(xlabel="theta_dot0 (rad/s)", ylabel="theta0 (rad)",
           title=f"Smallest walking gain (gamma 0.004, {t_walk:g} s)\nblank: no gain walks")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m train.walker", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    km = sub.add_parser("kmap", help="the 17 x 17 optimal-gain map by batched bisection",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    km.add_argument("--t-walk", type=float, default=30.0, help="seconds a gain must keep the walker up")
    km.add_argument("--dt", type=float, default=0.02, help="RK4 step")
    km.add_argument("--k-max", type=float, default=400.0, help="largest gain searched")
    km.add_argument("--iterations", type=int, default=12, help="bisection steps")
    km.add_argument("--haea-generations", type=int, default=0,
                    help="also search the map with HAEA (population 8 per node, all in one batch) and report "
                         "where it differs from bisection by more than 5%%; 0 skips it")
    km.add_argument("--out", type=Path, default=Path("out/walker"))
    args = parser.parse_args(argv)
    if not args.t_walk > 0 or not args.dt > 0 or args.iterations < 1:
        parser.error("--t-walk and --dt must be positive and --iterations >= 1")
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)  # the walker's events and map in double precision
    try:
        gains, walkable = bisect_gains(grid(), k_max=args.k_max, iterations=args.iterations, t_walk=args.t_walk,
                                       dt=args.dt)
        haea = None
        if args.haea_generations > 0:
            haea, _ = haea_gains(grid(), generations=args.haea_generations, k_max=args.k_max, t_walk=args.t_walk,
                                 dt=args.dt)
    finally:
        torch.set_default_dtype(previous)
    kmap = gains.reshape(NODES, NODES)
    args.out.mkdir(parents=True, exist_ok=True)
    report = {"t_walk": args.t_walk, "dt": args.dt, "k_max": args.k_max, "iterations": args.iterations,
              "walkable_nodes": int(walkable.sum()), "monotonicity": monotonicity(kmap),
              "kmap": [[None if v != v else round(float(v), 4) for v in row] for row in kmap]}
    if haea is not None:
        differ = disagreement(haea, gains).reshape(NODES, NODES)
        report["haea"] = {"generations": args.haea_generations, "nodes_differing_over_5pct": int(differ.sum()),
                          "where": differ.nonzero().tolist(),
                          "kmap": [[None if v != v else round(float(v), 4) for v in row]
                                   for row in haea.reshape(NODES, NODES)]}
    (args.out / "kmap.json").write_text(json.dumps(report, indent=1) + "\n")
    heat_map(kmap, args.out / "fig4-1_kmap.png", args.t_walk)
    summary = {k: v for k, v in report.items() if k not in ("kmap", "haea")}
    if haea is not None:
        summary["haea_nodes_differing"] = report["haea"]["nodes_differing_over_5pct"]
    print(json.dumps(summary))
    return report


if __name__ == "__main__":
    main()
