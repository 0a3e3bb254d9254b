"""The chapter pages' result tables, made from the JSON that the commands write.

A page marks each generated table with two comments::

    <!-- table: cartpole-compare -->
    | controller | ... |
    <!-- end table -->

and ``python -m train.tables`` rewrites what lies between them from the JSON files under
``docs/`` (``--check`` only reports the tables that differ, and exits 1). A table typed by
hand goes stale without a word when a command's figures move; one made here cannot.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .runs.cli import CommandLine, option
from .runs.report import write_atomically

DOCS = Path(__file__).resolve().parent.parent / "docs"
MARK = re.compile(r"(<!-- table: (?P<name>[a-z0-9-]+) -->\n)(?P<body>.*?)(<!-- end table -->)", re.DOTALL)


@dataclass(frozen=True)
class Table:
    """A table ``name`` on ``page`` (relative to the docs folder), rendered by ``render(docs)``."""

    name: str
    page: str
    render: Callable[[Path], str]


def _read(docs: Path, name: str) -> dict:
    path = docs / name
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} is missing: rerun the command that writes it") from None


def _markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join([*lines, *("| " + " | ".join(row) + " |" for row in rows)]) + "\n"


def _angle(theta0: float) -> str:
    for label, value in (("pi/6", math.pi / 6), ("pi/3", math.pi / 3), ("pi", math.pi), ("pi/2", math.pi / 2)):
        if abs(theta0 - value) < 1e-9:
            return label
    return f"{theta0:.4g}"


def cartpole_compare(docs: Path) -> str:
    """Every controller of ``train.cartpole compare`` from each start (``cartpole/compare.json``)."""
    runs = _read(docs, "cartpole/compare.json")
    rows = []
    for name, starts in runs.items():
        for m in starts:
            settle = "never" if m["settle_time"] is None else f"{m['settle_time']:.2f}"
            rows.append([name, _angle(m["theta0"]), f"{m['f1']:.2f}", settle, f"{m['final_abs_theta']:.3f}",
                         f"{m['max_abs_x']:.1f}", f"{m['integral_force2']:.0f}"])
    header = ["controller", "theta0", "F1", "settle time (s)", "final abs theta", "max abs x (m)", "int F^2 dt"]
    return _markdown(header, rows)


def _percent(x: float, digits: int) -> str:
    return f"{100 * x:.{digits}f}%"


def cartpole_robustness(docs: Path) -> str:
    """``train.cartpole robustness``'s success per plant, overall and on the track
    (``cartpole/robustness.json``); the best overall and on-track shares in bold."""
    data = _read(docs, "cartpole/robustness.json")
    plants = ["nominal", "m-20%", "m+20%", "l-20%", "l+20%"]
    success, track = data["success"], data["success_on_track"]
    best = max(s["overall"] for s in success.values())
    best_track = max(s["overall"] for s in track.values())
    rows = []
    for name, s in success.items():
        overall, on_track = _percent(s["overall"], 1), _percent(track[name]["overall"], 1)
        rows.append([name, *(_percent(s[p], 0) for p in plants),
                     f"**{overall}**" if s["overall"] == best else overall,
                     f"**{on_track}**" if track[name]["overall"] == best_track else on_track])
    header = ["controller", "nominal", "m -20%", "m +20%", "l -20%", "l +20%", "overall",
              f"overall, cart within {data['track']:g} m"]
    return _markdown(header, rows)


def _share(x: float) -> str:
    return f"{100 * x:.2f}".rstrip("0").rstrip(".") + "%"


def walker_compare(docs: Path) -> str:
    """``train.walker compare``'s walks from ``v0`` (``walker/compare.json``), with each
    controller's spectral radius from ``stability`` (``walker/stability/NAME.json``, where
    measured) and its basin from ``basin`` (``walker/basin_NAME.json``)."""
    runs = _read(docs, "walker/compare.json")
    ratio = runs["effort_ratio_sf_over"]
    rows, passive = [], None
    names = [k for k, v in runs.items() if isinstance(v, dict) and "walked" in v]
    for name in names:
        w = runs[name]
        walked = w["walked"]
        stability = docs / "walker" / "stability" / f"{name}.json"
        if stability.exists():
            s = _read(docs, f"walker/stability/{name}.json")
            radius = "-" if not walked else f"{s['closed_loop']['spectral_radius']:.3f}"
            passive = s["passive"]["spectral_radius"] if passive is None else passive
        else:
            radius = "not measured"
        if not walked:
            converge = "-"
        elif w["time_to_converge"] is None:
            converge = f"not in {runs['t_end']:g} s (ends {w['final_distance_to_fixed_point']:.1e} away)"
        else:
            converge = f"{w['time_to_converge']:.0f} s"
        basin = docs / "walker" / f"basin_{name}.json"
        if basin.exists():
            b = _read(docs, f"walker/basin_{name}.json")
            share = f"{_share(b['fraction'])} ({100 * b['fraction_in_map_region']:.1f}%)"
        else:
            share = "not measured"
        rows.append([
            f"`{name}`", "yes" if walked else f"**no** (falls at {w['fall_time']:g} s)", str(w["steps"]),
            f"{w['integral_tau2']:.1f}", f"{ratio[name]:.0f}x" if walked and name in ratio else "-",
            f"{w['k_phi'][0]:.1f}, {w['k_phi'][-1]:.2f}", str(w["step_rises"]),
            f"{w['largest_jump_per_dt']:.2f}" if walked else "-", converge, radius, share])
    if passive is not None:
        rows.append(["passive walker", "-", "-", "0", "-", "0", "-", "-", "-", f"{passive:.3f}", "-"])
    header = ["controller", f"walks {runs['t_end']:g} s", "heel strikes", "integral T^2", "SF / this",
              "k_phi: first step, last", "step-to-step rises", "largest jump per dt", "time to converge (1e-3)",
              "spectral radius", "basin (map region)"]
    return _markdown(header, rows)


TABLES: tuple[Table, ...] = (
    Table("cartpole-compare", "cartpole.md", cartpole_compare),
    Table("cartpole-robustness", "cartpole.md", cartpole_robustness),
    Table("walker-compare", "walker.md", walker_compare),
)


def fill(text: str, docs: Path = DOCS, page: str | None = None) -> str:
    """``text`` with every marked table rendered anew from the JSON under ``docs``.

    Raises:
        ValueError: a mark names no table of :data:`TABLES`, or one of ``page``'s tables is unmarked.
    """
    known = {t.name: t for t in TABLES}

    def render(match: re.Match) -> str:
        name = match["name"]
        if name not in known:
            raise ValueError(f"{page or 'the page'} marks a table {name!r}; the tables are {sorted(known)}")
        return match[1] + known[name].render(docs) + match[4]

    out = MARK.sub(render, text)
    if page is not None:
        marked = {m["name"] for m in MARK.finditer(text)}
        missing = [t.name for t in TABLES if t.page == page and t.name not in marked]
        if missing:
            raise ValueError(f"{page} has no mark for its table(s) {missing}: add `<!-- table: NAME -->` and "
                             "`<!-- end table -->` lines where each goes")
    return out


def stale(docs: Path = DOCS) -> list[str]:
    """The pages whose marked tables differ from what their JSON gives."""
    return [page for page in sorted({t.page for t in TABLES})
            if fill((docs / page).read_text(), docs, page) != (docs / page).read_text()]


cli = CommandLine("python -m train.tables",
                  "Rewrite the chapter pages' result tables (docs/cartpole.md, docs/walker.md) from the JSON "
                  "that the commands wrote under docs/.")
main = cli.main


@cli.command(None, "rewrite or check the tables",
             option("--check", action="store_true",
                    help="change nothing; list the pages whose tables differ from their JSON and exit 1"),
             option("--docs", type=Path, default=DOCS, metavar="PATH", help="the docs folder"))
def _tables(args: argparse.Namespace) -> dict:
    pages = stale(args.docs)
    if not args.check:
        for page in pages:
            path = args.docs / page
            write_atomically(path, fill(path.read_text(), args.docs, page))
    verb = "differ" if args.check else "rewritten"
    print(f"{len(pages)} page(s) {verb}: {', '.join(pages) or 'none'}")
    return {"stale" if args.check else "rewritten": pages, "ok": not (args.check and pages)}


if __name__ == "__main__":
    import sys

    sys.exit(0 if main()["ok"] else 1)
