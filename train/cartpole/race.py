"""Evolution against backprop on the cart-pole, at equal wall time, on the same starts.

:func:`race` gives each method the same budget of seconds on one thread and records the best
mean F1 over the starts (10 s runs by default) against the time spent:

* **HAEA** on the ``evolved`` architecture (one-hot coder, Heaviside field, argmax readout),
  each generation evaluated as one compiled stack (the compile time counts);
* **BPTT** on the smooth architecture it can train (a Gaussian-bump coder, the Heaviside field
  with its surrogate gradient or a sigmoid firing of steepness ``firing``, a centroid readout),
  with a curriculum over the horizon: the budget is split over rollouts of growing length
  (``horizons``), each with truncated backprop (``truncate`` steps), on F1 or, with ``energy``,
  on F1 less the pole's energy error (:func:`~train.cartpole.problem.f1_with_swing_energy`).
  Each stage ends at its best point on its own objective, where the next one starts; there the
  F1 over the full ``t_end`` is measured (off the clock), and the best so far is what the race
  reports.

With ``same_architecture`` HAEA evolves BPTT's architecture instead, which tells a gap between
the methods from a gap between the architectures.

The clock runs only while a method trains, so both get the same budget however long the
measurement of BPTT's stages takes.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import torch

import torchfield as tf

from ..runs.distributed import on_workers
from ..runs.report import pyplot, save_figure, write_json
from ..runs.rundir import RunFolder
from ..search.bptt import BPTT
from ..search.evolution import Evolution
from ..search.haea import HAEA
from .controllers import evolvable
from .gradients import controller as smooth_controller
from .gradients import soft_coder
from .problem import cartpole_problem, f1_with_swing_energy, start_states
from .problem import f1 as plain_f1

HORIZONS = (1.0, 2.0, 4.0, 10.0)
RACE_FILES = ("race.json", "race.png")


def _f1(problem) -> float:
    """Mean F1 of the module's current parameters over the problem's starts (no gradient)."""
    return float(problem.evaluate(problem.space.get().to(torch.float64)[None]).fitness[0])


def _train_until(trainer, spent: float, until: float, log: list[dict] | None = None) -> float:
    """Step ``trainer`` until ``until`` seconds of training have been spent (``spent`` so far);
    with ``log``, one ``{"seconds", "best"}`` entry per step. Returns the seconds spent."""
    while spent < until:
        begin = time.perf_counter()
        info = trainer.step()
        spent += time.perf_counter() - begin
        if log is not None:
            log.append({"seconds": spent, "best": info["best"]})
    return spent


def gradient_architecture(seed: int, firing: float | None = None, width: float | None = None) -> tf.LayeredController:
    """BPTT's controller: the soft coder (bump ``width``, default one cell), the centroid readout and
    a Heaviside field (surrogate gradient) or, with ``firing``, a sigmoid of that steepness."""
    ctl = smooth_controller("soft", seed=seed, firing=firing)
    if width is not None:
        ctl.coder = soft_coder(width)
    return ctl


def evolution(seconds: float, *, t_end: float, starts: torch.Tensor, population: int, seed: int,
              compiled: bool, controller: tf.LayeredController | None = None) -> list[dict]:
    """HAEA for ``seconds`` of wall time on ``controller`` (default: the ``evolved`` architecture):
    ``[{"seconds", "best"}]``, one entry per generation."""
    controller = evolvable(seed=seed) if controller is None else controller
    problem = cartpole_problem(controller, starts, t_end=t_end, compiled=compiled)
    trainer = Evolution(on_workers(problem), HAEA.around(problem.space, population=population, sigma=0.3, seed=seed))
    log: list[dict] = []
    _train_until(trainer, 0.0, seconds, log)
    return log


def backprop(seconds: float, *, t_end: float, starts: torch.Tensor, horizons: Sequence[float], truncate: int,
             lr: float, width: float | None, seed: int, firing: float | None = None,
             energy: float = 0.0) -> list[dict]:
    """BPTT with a horizon curriculum for ``seconds``: ``[{"seconds", "horizon", "f1", "best", ...}]``,
    one entry per stage, ``f1`` over ``t_end`` at the stage's end, ``best`` the best so far (the
    starting setting included), ``steps`` and ``objective`` the stage's gradient steps and the
    best value of its own objective (mean F1, or with ``energy`` F1 less the energy error) on its
    own horizon."""
    ctl = gradient_architecture(seed, firing, width)
    loss = f1_with_swing_energy(energy) if energy else plain_f1
    judge = cartpole_problem(ctl, starts, t_end=t_end)
    best = _f1(judge)
    log, spent = [{"seconds": 0.0, "horizon": 0.0, "f1": best, "best": best}], 0.0
    for i, horizon in enumerate(horizons):
        problem = cartpole_problem(ctl, starts, t_end=min(horizon, t_end), truncate=truncate, fitness=loss)
        trainer = BPTT(problem, lr=lr, clip=1.0)
        spent = _train_until(trainer, spent, seconds * (i + 1) / len(horizons))
        if trainer.best is not None:  # the stage keeps its best point on its own objective
            trainer.space.set(trainer.best)
        f1 = _f1(judge)
        best = max(best, f1)
        log.append({"seconds": spent, "horizon": horizon, "f1": f1, "best": best, "steps": trainer.generation,
                    "objective": trainer.best_fitness})
    return log


def race(seconds: float, out: Path, *, t_end: float = 10.0, starts: str = "grid", population: int = 32,
         horizons: Sequence[float] = HORIZONS, truncate: int = 40, lr: float = 0.02, width: float | None = None,
         seed: int = 0, compiled: bool = True, firing: float | None = None, energy: float = 0.0,
         same_architecture: bool = False, overwrite: bool = False) -> dict:
    """Both methods for ``seconds`` each; writes ``race.json`` and ``race.png`` to ``out``.

    Returns ``{"seconds", "haea": {"best", "generations", "log"}, "bptt": {"best", "log"}, ...}``.
    """
    x0 = start_states(starts)
    with RunFolder(out, overwrite=overwrite):
        done = [name for name in RACE_FILES if (Path(out) / name).exists()]
        if done and not overwrite:
            raise ValueError(f"{out} already holds a race ({', '.join(done)}); pass --overwrite to replace it, "
                             "or pick another --out")
        for name in RACE_FILES:
            (Path(out) / name).unlink(missing_ok=True)
        evolved = gradient_architecture(seed, firing, width) if same_architecture else None
        haea = evolution(seconds, t_end=t_end, starts=x0, population=population, seed=seed, compiled=compiled,
                         controller=evolved)
        grad = backprop(seconds, t_end=t_end, starts=x0, horizons=horizons, truncate=truncate, lr=lr, width=width,
                        seed=seed, firing=firing, energy=energy)
        result = {"seconds": seconds, "t_end": t_end, "starts": starts, "threads": torch.get_num_threads(),
                  "haea": {"best": haea[-1]["best"], "generations": len(haea), "population": population,
                           "compiled": compiled, "architecture": "bptt's" if same_architecture else "evolved",
                           "log": haea},
                  "bptt": {"best": grad[-1]["best"], "horizons": list(horizons), "truncate": truncate, "lr": lr,
                           "width": width, "firing": "heaviside" if firing is None else firing, "energy": energy,
                           "log": grad}}
        write_json(out / "race.json", result, indent=1)
        race_figure(result, out / "race.png")
    return result


def race_figure(result: dict, path: Path) -> None:
    """Best mean F1 against wall time, one line per method."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4))
    haea, grad = result["haea"]["log"], result["bptt"]["log"]
    ax.step([e["seconds"] for e in haea], [e["best"] for e in haea], where="post",
            label=f"HAEA {result['haea']['population']} per generation"
            + (", BPTT's architecture" if result["haea"].get("architecture") == "bptt's" else ""))
    ax.step([e["seconds"] for e in grad], [e["best"] for e in grad], where="post",
            label="BPTT, horizons " + ", ".join(f"{h:g}" for h in result["bptt"]["horizons"]) + " s"
            + (f", energy weight {result['bptt']['energy']:g}" if result["bptt"].get("energy") else "")
            + (f", sigmoid {result['bptt']['firing']:g}" if result["bptt"].get("firing", "heaviside") != "heaviside"
               else ""))
    ax.plot([e["seconds"] for e in grad[1:]], [e["f1"] for e in grad[1:]], "o", ms=4, color="C1", alpha=0.6,
            label="BPTT at each stage's end")
    ax.set(xlabel="wall time (s)", ylabel=f"best mean F1 over the starts ({result['t_end']:g} s runs)",
           title="Cart-pole: evolution against backprop at equal wall time")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path, dpi=120)
