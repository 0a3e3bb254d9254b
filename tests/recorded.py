"""The chapter-3 and chapter-4 figures recorded from the reference implementation, and their check.

``recorded_figures.json`` names the reference implementation's commit (``reference_commit``) and
holds two sets, each with the exact configuration that produced it:

* ``short``: walks of a few seconds for every walker controller (from v0 and from a batch of
  other starts) and short cart-pole runs, all in float64, checked to ``SHORT_RTOL``;
* ``full``: the ``compare`` figures, the 100 s walks from v0 = (0.02, -0.39) (float64, RK4 at
  dt 0.01) and the cart-pole's 10 s runs from pi/6, pi/3 and pi (float32, as the command runs
  them), checked to ``FULL_RTOL``.

Every figure is computed through the calls the experiment commands make
(:func:`train.walker.experiments.evaluate`, :func:`train.walker.controllers.walker`'s
``rollout``, :func:`train.cartpole.experiments.simulate` and ``evaluate``). Floats agree when
``|now - recorded| <= rtol * |recorded|``; counts, flags and missing values (``None``) must be equal.
A set's ``by_cpu`` entry holds the figures that a CPU with other vector instructions gives at the
reference commit itself, where they differ (:func:`expected`).

    python -m tests.recorded                 # the short runs, about 15 s of CPU
    python -m tests.recorded --full          # the full comparisons, about 2 minutes of CPU
    python -m tests.recorded --full --json out/recorded.json

``python -m train.recorded`` runs the same check from a source checkout. The short set is also
``tests/test_recorded_results.py``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch

from torchfield import no_validation
from train.cartpole import experiments as cartpole_experiments
from train.runs.cli import CommandLine, option
from train.runs.report import write_json
from train.walker import experiments as walker_experiments
from train.walker.controllers import walker as make_walker

RECORDED = Path(__file__).with_name("recorded_figures.json")
# A different summation order (another thread count) moves the short float64 runs by about 1e-14
# relative; a changed model moves them by far more than 1e-9.
SHORT_RTOL = 1e-9
FULL_RTOL = 1e-6  # the full runs include the cart-pole in float32, as ``compare`` runs it
DTYPES = {"float32": torch.float32, "float64": torch.float64}


def load(path: str | Path = RECORDED) -> dict:
    """The recorded configurations and figures (``{"short": ..., "full": ...}``)."""
    return json.loads(Path(path).read_text())


@contextlib.contextmanager
def default_dtype(name: str):
    """Build and run in dtype ``name`` (``float32`` or ``float64``); the caller's default is restored after."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(DTYPES[name])
    try:
        yield
    finally:
        torch.set_default_dtype(previous)


def _finite_or_none(x: float) -> float | None:
    return None if math.isnan(x) else x


def walker_figures(config: dict) -> dict:
    """Walks of every controller in ``config["controllers"]`` from ``config["v0"]`` (as ``compare``
    walks them), walks that end in a Newton search for the gait (``config["gait"]``), and one
    batched rollout of each controller from ``config["batch"]["starts"]``; the last two if present.

    Per walk: ``walked``, ``steps``, ``fall_time``, ``integral_tau2``, ``final_poincare``,
    ``k_phi`` (with ``keep_gains``: the gain at t = 0 and just after each heel strike) and, for
    the controllers in ``config["fixed_point"]``, the ``fixed_point`` the walk converged on and
    ``steps_to_converge``. Per gait walk: ``steps``, ``integral_tau2`` and the gait's
    ``fixed_point``, ``step_time``, ``spectral_radius`` and ``converged``. Per batch sample:
    ``effort``, ``strikes``, ``fallen``, ``fall_time``.
    """

    def walk(name, v0, t_end, fixed_point):  # as ``python -m train.walker compare`` walks
        summary, _ = walker_experiments.evaluate(name, tuple(v0), t_end=t_end, dt=config["dt"],
                                                 record_hip=name == "smnf", fixed_point=fixed_point,
                                                 multipliers=False)
        return summary

    out = {}
    with default_dtype(config["dtype"]):
        for name in config["controllers"]:
            fixed_point = name in config["fixed_point"]
            summary = walk(name, config["v0"], config["t_end"], fixed_point)
            walked = {k: summary[k] for k in ("walked", "steps", "fall_time", "integral_tau2", "final_poincare")}
            if config["keep_gains"]:
                walked["k_phi"] = summary["k_phi"]
            if fixed_point:
                walked["fixed_point"] = summary["fixed_point"]
                walked["steps_to_converge"] = summary["steps_to_converge"]
            out[name] = walked
        gait = config.get("gait")
        for name in gait["controllers"] if gait else ():
            summary = walk(name, gait["v0"], gait["t_end"], True)
            found = summary["gait"] or {}
            out[name]["gait"] = {"steps": summary["steps"], "integral_tau2": summary["integral_tau2"],
                                 **{k: found.get(k) for k in ("fixed_point", "step_time", "spectral_radius",
                                                              "converged")}}
        batch = config.get("batch")
        for name in config["controllers"] if batch else ():
            starts = torch.tensor(batch["starts"], dtype=DTYPES[config["dtype"]])
            with torch.no_grad(), no_validation():
                record = make_walker(name).rollout(starts, batch["t_end"], dt=config["dt"])
            out[name]["batch"] = {
                "effort": [float(e) for e in record.effort],
                "strikes": [int(n) for n in record.strikes],
                "fallen": [bool(f) for f in record.fallen],
                "fall_time": [_finite_or_none(float(t)) for t in record.fall_time],
            }
    return out


def cartpole_figures(config: dict) -> dict:
    """Runs of every controller in ``config["controllers"]``: ``simulate`` (the ``compare``
    command's run) from each ``simulate["theta0"]``, and ``evaluate`` (the ``evaluate``
    command's) from each start in ``evaluate``; the metrics named in ``config["metrics"]`` of each."""
    out = {}
    with default_dtype(config["dtype"]):
        for name in config["controllers"]:
            runs = {}
            for theta0 in config["simulate"]["theta0"]:
                metrics = cartpole_experiments.simulate(name, theta0, config["simulate"]["t_end"])["metrics"]
                runs[f"simulate theta0={theta0:.6g}"] = {k: metrics[k] for k in config["metrics"]}
            for start in config.get("evaluate", []):
                metrics = cartpole_experiments.evaluate(name, start["theta0"], start["omega0"], start["x0"],
                                                        start["t_end"])
                label = f"evaluate theta0={start['theta0']:.6g} omega0={start['omega0']:g} x0={start['x0']:g}"
                runs[label] = {k: metrics[k] for k in config["metrics"]}
            out[name] = runs
    return out


@contextlib.contextmanager
def one_thread():
    """Run on one CPU thread; the caller's thread count is restored after.

    The thread count changes how some reductions split, and so float64 results at about 1e-14
    relative; the figures were recorded on one thread. The runs' tensors are too small to gain
    from more.
    """
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def figures(config: dict) -> dict:
    """Every figure of one configuration set (``load()["short"]["config"]`` or ``["full"]["config"]``)."""
    with one_thread():
        return {"walker": walker_figures(config["walker"]), "cartpole": cartpole_figures(config["cartpole"])}


def flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": [1, 2]}}`` -> ``{"a/b[0]": 1, "a/b[1]": 2}``."""
    if isinstance(tree, dict):
        out = {}
        for key, value in tree.items():
            out |= flatten(value, f"{prefix}/{key}" if prefix else str(key))
        return out
    if isinstance(tree, list):
        out = {}
        for i, value in enumerate(tree):
            out |= flatten(value, f"{prefix}[{i}]")
        return out
    return {prefix: tree}


@dataclass
class Row:
    figure: str
    recorded: Any
    now: Any
    relative_difference: float | None  # None where either side is not a float
    ok: bool


def compare_figure(figure: str, recorded: Any, now: Any, rtol: float) -> Row:
    """One figure: floats to ``rtol`` relative, everything else (counts, flags, ``None``) exactly."""
    if isinstance(recorded, float) and isinstance(now, float):
        diff = abs(now - recorded)
        if recorded != 0.0:
            rel = diff / abs(recorded)
        else:
            rel = 0.0 if now == 0.0 else math.inf
        return Row(figure, recorded, now, rel, bool(rel <= rtol))
    same = type(recorded) is type(now) and recorded == now
    return Row(figure, recorded, now, 0.0 if same else None, same)


def check(recorded: dict, now: dict, rtol: float) -> list[Row]:
    """Compare every recorded figure with the one computed now (a figure not computed fails)."""
    flat_now = flatten(now)
    missing = object()
    rows = []
    for figure, value in flatten(recorded).items():
        got = flat_now.get(figure, missing)
        rows.append(Row(figure, value, None, None, False) if got is missing
                    else compare_figure(figure, value, got, rtol))
    return rows


def cpu() -> str:
    """The vector instructions torch's CPU kernels use here (``"AVX2"``, ``"AVX512"``, ``"DEFAULT"``)."""
    return torch.backends.cpu.get_cpu_capability()


def merged(base: Any, override: Any) -> Any:
    """``base`` with the leaves of ``override`` put in place (nested dicts merged, anything else replaced)."""
    if not isinstance(base, dict) or not isinstance(override, dict):
        return override
    return {**base, **{k: merged(base[k], v) if k in base else v for k, v in override.items()}}


def expected(data: dict, capability: str) -> dict:
    """One set's figures as this CPU must give them: the recorded ones, with the set's
    ``by_cpu[capability]`` figures in place. A float32 run whose argmax readout flips with the
    rounding of another vector width was rerun at the reference commit on such a CPU, and its
    figures for that CPU are kept there with how they were measured."""
    return merged(data["figures"], data.get("by_cpu", {}).get(capability, {}).get("figures", {}))


def run(kind: str = "short", path: str | Path = RECORDED) -> list[Row]:
    """Compute the ``short`` or ``full`` figures with the current code and check them."""
    data = load(path)[kind]
    return check(expected(data, cpu()), figures(data["config"]), SHORT_RTOL if kind == "short" else FULL_RTOL)


def _cell(value: Any) -> str:
    return repr(value) if isinstance(value, float) else str(value)


def format_table(rows: list[Row]) -> str:
    header = ("figure", "recorded", "now", "rel. diff", "ok")
    cells = [header] + [(r.figure, _cell(r.recorded), _cell(r.now),
                         "-" if r.relative_difference is None else f"{r.relative_difference:.2e}",
                         "ok" if r.ok else "DIFFERS") for r in rows]
    widths = [max(len(c[i]) for c in cells) for i in range(len(header))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(line, widths)).rstrip() for line in cells)


def _report(kind: str, rows: list[Row], seconds: float, reference: str) -> dict:
    def clean(row: Row) -> dict:  # an infinite difference (a float against a recorded 0) is written as null
        d = asdict(row)
        if d["relative_difference"] is not None and not math.isfinite(d["relative_difference"]):
            d["relative_difference"] = None
        return d

    return {"set": kind, "rtol": SHORT_RTOL if kind == "short" else FULL_RTOL, "reference": reference, "cpu": cpu(),
            "seconds": round(seconds, 1), "ok": all(r.ok for r in rows), "rows": [clean(r) for r in rows]}


cli = CommandLine("python -m tests.recorded",
                  "Rerun the chapter-3 and chapter-4 experiments and check them against the figures recorded "
                  "from the reference implementation (the commit recorded_figures.json names); exits 1 if any differs.")
main = cli.main


@cli.command(None, "check the figures",
             option("--full", action="store_true",
                    help=f"the full compare runs (100 s walks, 10 s cart-pole runs; about 2 minutes of CPU), checked "
                         f"to {FULL_RTOL:g} relative; without it the short runs, to {SHORT_RTOL:g}"),
             option("--json", type=Path, default=None, metavar="PATH", help="also write the table here as JSON"),
             option("--figures", type=Path, default=RECORDED, metavar="PATH",
                    help="the recorded figures to check against"))
def _check(args: argparse.Namespace) -> dict:
    kind = "full" if args.full else "short"
    start = time.perf_counter()
    rows = run(kind, args.figures)
    seconds = time.perf_counter() - start
    print(format_table(rows))
    bad = [r for r in rows if not r.ok]
    print(f"{kind}: {len(rows) - len(bad)} of {len(rows)} figures agree with the reference "
          f"(rtol {SHORT_RTOL if kind == 'short' else FULL_RTOL:g}; CPU kernels: {cpu()}) in {seconds:.1f} s")
    report = _report(kind, rows, seconds, load(args.figures)["reference_commit"])
    if args.json is not None:
        write_json(args.json, report)
    return report


if __name__ == "__main__":
    sys.exit(0 if main()["ok"] else 1)
