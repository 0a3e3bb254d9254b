"""The canonical one-layer regimes of dynamic field theory, measured: ``python -m train.regimes``.

A ring of 100 cells, ``tau = 20``, resting level ``h = -5``, sigmoid output of steepness 4,
Euler steps of 1 (the DFT tools' conventions), a Gaussian stimulus of width 5 cells whose
peak is the amplitude ``A``. A peak is there when ``max u > 0``.

* **No interaction**: the steady state is ``h + A s(x)``, so a peak forms exactly at ``A = -h``.
* **Detection** with a normalized Mexican-hat interaction: lateral excitation pulls the
  threshold below ``-h``.
* **Reverse detection**: started from a peak, the field keeps it down to a lower ``A``; the
  difference is the hysteresis width.
* **Working memory**: with strong excitation the peak outlives its stimulus.
* **Selection**: with global inhibition, two stimuli give one peak, at the stronger.

Thresholds are found by bisection, each step one batched run to a steady state (``tol``).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch

from torchfield import NeuralField, Sigmoid
from torchfield.kernels import ArrayKernel, MexicanHat
from torchfield.schedule import Stimulus, run

CELLS, TAU, REST, BETA, DT, WIDTH = 100, 20.0, -5.0, 4.0, 1.0, 5.0
SETTINGS = {"none": (0.0, 0.0, 0.0), "detection": (6.0, 2.0, 0.0), "memory": (15.0, 5.0, 0.0),
            "selection": (6.0, 2.0, 0.5)}  # (a_exc, a_inh, global inhibition)


def one_layer(a_exc: float, a_inh: float, global_inhibition: float = 0.0) -> NeuralField:
    """The ring with a normalized Mexican hat (widths 4 and 10 cells) and global inhibition."""
    kernel = (MexicanHat(a_exc, 4.0, a_inh, 10.0, radius=CELLS // 2, normalized=True) if a_exc or a_inh
              else ArrayKernel([0.0]))
    return NeuralField(CELLS, kernel, tau=TAU, rest=REST, activation=Sigmoid(beta=BETA), boundary="periodic",
                       global_inhibition=global_inhibition, dt=DT, dtype=torch.float64).requires_grad_(False)


def bump(centre: float) -> torch.Tensor:
    x = torch.arange(CELLS, dtype=torch.float64)
    return torch.exp(-0.5 * ((x - centre) / WIDTH) ** 2)


def steady(field: NeuralField, stimuli: torch.Tensor, u0: torch.Tensor | None = None,
           t_end: float = 3000.0) -> torch.Tensor:
    """The steady states ``(B, CELLS)`` under constant ``stimuli`` ``(B, CELLS)``."""
    u = field.initial_state(stimuli.shape[0]) if u0 is None else u0.expand(stimuli.shape[0], -1)
    with torch.no_grad():
        return run(field, u, Stimulus(stimuli, [(0.0, math.inf)]), t_end=t_end, method="euler", tol=1e-7).final


def threshold(field: NeuralField, low: float, high: float, *, start: torch.Tensor | None = None,
              rounds: int = 4, points: int = 11) -> float:
    """The smallest amplitude in ``[low, high]`` with a peak at steady state, from rest or
    from ``start``: nested batched bisection (``points`` amplitudes a round)."""
    for _ in range(rounds):
        amps = torch.linspace(low, high, points, dtype=torch.float64)
        peak = steady(field, amps[:, None] * bump(50.0)[None], start).amax(dim=1) > 0
        if not bool(peak.any()):
            return math.inf
        first = int(peak.to(torch.int64).argmax())
        if first == 0:
            return float(amps[0])
        low, high = float(amps[first - 1]), float(amps[first])
    return high


def persistence(field: NeuralField, amplitude: float, t_on: float = 500.0, t_after: float = 2000.0) -> float:
    """How long (time units) a peak lasts after its stimulus is switched off, at most ``t_after``."""
    stimulus = Stimulus(amplitude * bump(50.0)[None], [(0.0, t_on)])
    with torch.no_grad():
        history = run(field, field.initial_state(1), stimulus, t_end=t_on + t_after, every=1, method="euler")
    after = history.times > t_on
    alive = history.states[after].amax(dim=-1)[:, 0] > 0
    return float(t_after if bool(alive.all()) else history.times[after][int((~alive).to(torch.int64).argmax())] - t_on)


def selection(field: NeuralField, strong: float = 5.5, weak: float = 5.0) -> dict:
    """Two stimuli, at cells 30 (``strong``) and 70 (``weak``): the peaks at steady state."""
    u = steady(field, (strong * bump(30.0) + weak * bump(70.0))[None])[0]
    above = u > 0
    edges = int((above != torch.roll(above, 1)).sum())  # each peak on the ring has two edges
    return {"peaks": edges // 2, "winner": int(u.argmax()), "u": u}


def measure() -> dict:
    """Every regime's number, and the profiles for the figure."""
    none, det, mem, sel = (one_layer(*SETTINGS[k]) for k in ("none", "detection", "memory", "selection"))
    peak_state = steady(det, 8.0 * bump(50.0)[None])
    detect = threshold(det, 0.0, 8.0)
    reverse = threshold(det, 0.0, 8.0, start=peak_state)
    chosen = selection(sel)
    return {
        "no_interaction_threshold": threshold(none, 0.0, 8.0), "minus_h": -REST,
        "detection_threshold": detect, "reverse_threshold": reverse, "hysteresis_width": detect - reverse,
        "memory_persistence": persistence(mem, 6.0), "memory_persistence_without_interaction": persistence(det, 6.0),
        "selection_peaks": chosen["peaks"], "selection_winner": chosen["winner"],
        "profiles": {"detection": steady(det, 6.0 * bump(50.0)[None])[0], "selection": chosen["u"]},
    }


def figure(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    for ax, (name, u) in zip(axes, result["profiles"].items()):
        ax.plot(u.numpy(), lw=1.6)
        ax.axhline(0, color="k", lw=0.6)
        ax.set(title=name, xlabel="cell", ylabel="u (steady)")
    axes[0].set_title(f"detection (threshold {result['detection_threshold']:.3f}, "
                      f"reverse {result['reverse_threshold']:.3f})")
    axes[1].set_title(f"selection: {result['selection_peaks']} peak, at cell {result['selection_winner']}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m train.regimes", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/regimes"), help="folder for regimes.json and the figure")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    result = measure()
    figure(result, args.out / "regimes.png")
    numbers = {k: v for k, v in result.items() if k != "profiles"}
    (args.out / "regimes.json").write_text(json.dumps(numbers, indent=2))
    print(json.dumps(numbers, indent=2))
    return numbers


if __name__ == "__main__":
    main()
