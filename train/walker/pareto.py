r"""The effort-basin front: each controller as a point (effort from ``v_0``, share of the basin grid).

A point ``a`` dominates ``b`` when ``E_a <= E_b`` and ``B_a >= B_b``, one of them strictly
(``E``: the integral of ``T^2`` over the walk from ``v_0``, at the comparison's step; ``B``:
the share of :func:`~train.walker.experiments.basin_grid` starts that walk ``t_end``). The
front is the set of points no other point dominates. Named controllers are measured with
their shipped settings; each tuning run of ``tune-front`` adds its ``smnf_wide.json`` as a
point of ``smnf-wide``.

Basins are the costly part (minutes each), so a basin already written to the output folder for
the same controller, settings, grid, length and step is read instead of walked again (a named
controller's files from ``basin`` are read too: both record a digest of the settings).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

from ..runs.report import write_json
from .controllers import NAMES, load_tuned, settings_hash, shipped_settings
from .experiments import basin, evaluate
from .smnf import SMNFSettings

SHOWN = ("sf", "osm", "smnf", "smnf-tuned", "osm-wide", "smnf-wide")


def dominated(points: Sequence[tuple[float, float]]) -> list[bool]:
    """For each ``(effort, basin)`` point, whether another point dominates it (see the module docstring)."""
    out = []
    for i, (e, b) in enumerate(points):
        out.append(any(e2 <= e and b2 >= b and (e2 < e or b2 > b) for j, (e2, b2) in enumerate(points) if j != i))
    return out


def cached_basin(name: str, path: Path, *, settings: SMNFSettings | None, grid: int, t_end: float,
                 dt: float) -> dict:
    """:func:`~train.walker.experiments.basin` of ``name``: read from any ``basin_*.json`` beside
    ``path`` that holds the same controller, settings, grid, length and step, else walked and
    written to ``path``."""
    key = {"controller": name, "grid": grid, "t_end": t_end, "dt": dt}
    digest = settings_hash(settings)
    for old_path in sorted(path.parent.glob("basin_*.json")):
        try:
            old = json.loads(old_path.read_text())
        except (ValueError, OSError):
            continue
        if isinstance(old, dict) and all(old.get(k) == v for k, v in key.items()) \
                and old.get("settings_hash") == digest and "walked" in old:
            return old
    result = basin(name, n=grid, t_end=t_end, dt=dt, settings=settings)
    write_json(path, result, indent=None)
    return result


def front(out: Path, *, runs: Sequence[Path] = (), controllers: Sequence[str] = SHOWN, grid: int = 20,
          t_end: float = 100.0, dt: float = 0.01, dt_basin: float = 0.02) -> dict:
    """Measure every point and write ``out/pareto.json`` and ``out/pareto.png``; returns the JSON's content.

    ``controllers``: names of :data:`~train.walker.controllers.NAMES`; ``runs``: ``tune-front``
    output folders (each holding ``smnf_wide.json``). Basins go to ``out/basin_<label>.json``.
    """
    from .figures import pareto_figure

    unknown = [c for c in controllers if c not in NAMES]
    if unknown:
        raise ValueError(f"`controllers` names unknown controller(s) {unknown}; choose from {', '.join(NAMES)}")
    entries: list[tuple[str, str, SMNFSettings | None]] = [(c, c, None) for c in controllers]
    for run in runs:
        path = Path(run) / "smnf_wide.json"
        if not path.is_file():
            raise ValueError(f"`runs`: {run} holds no smnf_wide.json; pass the --out folder of a finished "
                             "`python -m train.walker tune-front` run")
        entries.append((f"smnf-wide ({Path(run).name})", "smnf-wide", load_tuned(path)))
    if not entries:
        raise ValueError("nothing to measure: pass `controllers` or `runs`")
    points = []
    for label, name, settings in entries:
        settings = shipped_settings(name) if settings is None else settings
        summary, _ = evaluate(name, t_end=t_end, dt=dt, settings=settings)
        safe = label.replace(" ", "_").replace("(", "").replace(")", "")
        b = cached_basin(name, out / f"basin_{safe}.json", settings=settings, grid=grid, t_end=t_end, dt=dt_basin)
        points.append({"label": label, "controller": name, "settings": None if settings is None else asdict(settings),
                       "walked_from_v0": summary["walked"], "effort": summary["integral_tau2"],
                       "largest_jump_per_dt": summary["largest_jump_per_dt"], "basin": b["fraction"],
                       "basin_in_map_region": b["fraction_in_map_region"]})
    flags = dominated([(p["effort"] if p["walked_from_v0"] else float("inf"), p["basin"]) for p in points])
    for p, d in zip(points, flags):
        p["on_front"] = not d and p["walked_from_v0"]
    report = {"t_end": t_end, "dt": dt, "basin_grid": grid, "basin_dt": dt_basin, "points": points}
    write_json(out / "pareto.json", report, indent=1)
    pareto_figure(report, out / "pareto.png")
    return report
