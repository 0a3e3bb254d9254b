r"""Do the map controllers walk from every map node from which a constant gain walks?

For each node ``v`` of the 17 x 17 map grid, a constant gain *walks from* ``v`` when one of the
gains tried keeps the walker up for ``t_walk`` seconds: the map's own value at ``v`` (the
smallest gain that walked 30 s), SF's 100, and the bisection's upper bound ``k_max``. Walking
is close to monotone in the gain at a node (a larger gain widens the basin, the assumption the
bisection rests on), so a node where ``k_max`` falls is one no gain of the bisection's range
saves. Each controller is then walked from every such node for the same ``t_walk``; a
controller meets the check when it walks from all of them.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import torch

from plants import SimplestWalker, SwingLegPD
from torchfield import no_validation

from .controllers import NAMES, SF_GAIN, WIDE_NAMES
from .controllers import walker as make_walker
from .gainmap import load_map
from .kmap import GAMMA, NODES, STEP


def map_nodes(every: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Every ``every``-th node of the 17 x 17 map along each axis: ``(points (K, 2), index (K, 2))``,
    the index ``[i, j]`` into the map."""
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f"`every` must be an integer >= 1, got {every!r}")
    idx = torch.arange(0, NODES, every)
    index = torch.cartesian_prod(idx, idx)
    return torch.stack([index[:, 0] * STEP, -index[:, 1] * STEP], dim=1).to(torch.float64), index


def _walks(walker: SimplestWalker, v: torch.Tensor, *, t_walk: float, dt: float) -> torch.Tensor:
    with torch.no_grad(), no_validation():
        return ~walker.rollout(v, t_end=t_walk, dt=dt).fallen


def node_check(controllers: Sequence[str], *, kmap: torch.Tensor | None = None, every: int = 1,
               t_walk: float = 100.0, dt: float = 0.02, k_max: float = 400.0) -> dict:
    """The check of the module docstring for each of ``controllers`` (names of :data:`NAMES`).

    ``kmap`` is the 17 x 17 map whose values are tried as constant gains (default: the shipped
    one); the controllers that read a 17 x 17 map read it too, the wide ones the wide map.

    Returns a JSON-ready dict: ``constant_walks`` (nodes from which some constant gain walks),
    ``by_gain`` (how many each tried gain saves), and per controller ``walks`` (of those nodes,
    how many it walks from), ``falls_at`` (the ``[i, j]`` of the others) and ``meets``.
    """
    unknown = [c for c in controllers if c not in NAMES]
    if unknown or not controllers:
        raise ValueError(f"`controllers` must name one or more of {', '.join(NAMES)}, got {list(controllers)!r}")
    if not t_walk >= dt > 0:
        raise ValueError(f"`t_walk` ({t_walk}) must be at least one step `dt` ({dt}) > 0")
    kmap = load_map() if kmap is None else kmap
    points, index = map_nodes(every)
    values = kmap[index[:, 0], index[:, 1]].to(points.dtype)
    start = time.perf_counter()
    by_gain, saved = {}, torch.zeros(points.shape[0], dtype=torch.bool)
    for label, gains in (("map value", values.nan_to_num(nan=k_max)),
                         (f"{SF_GAIN:g}", torch.full_like(values, SF_GAIN)),
                         (f"{k_max:g}", torch.full_like(values, k_max))):
        ok = _walks(SimplestWalker(gamma=GAMMA, hip=SwingLegPD(gains)), points, t_walk=t_walk, dt=dt)
        by_gain[label] = int(ok.sum())
        saved |= ok
    report = {"t_walk": t_walk, "dt": dt, "every": every, "nodes": int(points.shape[0]),
              "map_walkable": int(torch.isfinite(values).sum()), "constant_walks": int(saved.sum()),
              "by_gain": by_gain, "controllers": {}}
    for name in controllers:
        ok = _walks(make_walker(name, None if name in WIDE_NAMES else kmap), points, t_walk=t_walk, dt=dt)
        falls = saved & ~ok
        report["controllers"][name] = {"walks": int((saved & ok).sum()), "of": int(saved.sum()),
                                       "falls_at": index[falls].tolist(), "meets": not bool(falls.any()),
                                       "walks_elsewhere": int((~saved & ok).sum())}
    report["seconds"] = round(time.perf_counter() - start, 1)
    return report
