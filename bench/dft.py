"""DFT architectures (``torchfield.dft``): steps per second of the public benchmark's configuration
and of cosivina's presets, stacked against element by element, and a batch of variants against
runs one at a time.

The benchmark configuration: N independent fields of 100 cells (2D: 100 x 100), each with a
Gaussian stimulus, a normalised Gaussian kernel (width 3, amplitude 5), a sigmoid of steepness
100, tau 25, h -5, and a noise element of amplitude 0: an architecture of 4N elements, written
as cosivina JSON and loaded from it. Float64, one thread. Before timing, the stacked step must
equal the element-by-element step (1e-12).
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

import torch

from bench import dft_floor
from torchfield import dft
from torchfield.dft import native

PRESETS = Path(__file__).resolve().parents[2] / "shared" / "reference" / "dft" / "cosivina-presets"
# cosivina_python at batch 1, 400 steps, in the faster mode that runs each preset, measured on
# this machine beside these benchmarks (float64, one thread; not a dependency of the project)
COSIVINA_PYTHON = {"python-port_presetThreeLayerField_changeDetection": 2793.0,  # without numba (numba fails)
                   "presetSceneRepresentation": 307.0}  # with numba (32.3 without)
# a step of cosivina_python, timed in its own process: init, 5 steps, then the best of 3 runs
_COSIVINA_TIMING = """
import sys, time
mode, path, steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
module = __import__("cosivina." + mode, fromlist=["Simulator"])
sim = module.Simulator(file=path)
sim.init()
for _ in range(5):
    sim.step()
best = 0.0
for _ in range(3):
    sim.init()
    start = time.perf_counter()
    for _ in range(steps):
        sim.step()
    best = max(best, steps / (time.perf_counter() - start))
print(best)
"""


def cosivina_python(path: Path, steps: int) -> float | None:
    """cosivina_python's steps/s on the preset ``path`` at batch 1, in the faster of its two modes
    (numba, plain numpy) that runs it, measured now in a process of its own where
    ``BENCH_COSIVINA_PYTHON`` names an interpreter that has numpy, scipy and numba and
    ``BENCH_COSIVINA_REPO`` a checkout of cosivina_python (neither is a dependency of the
    project); None where they are not set."""
    python, repo = os.environ.get("BENCH_COSIVINA_PYTHON"), os.environ.get("BENCH_COSIVINA_REPO")
    if not python or not repo:
        return None
    env = {**os.environ, "PYTHONPATH": repo, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    found = []
    for mode in ("numba", "nonumba"):
        done = subprocess.run([python, "-c", _COSIVINA_TIMING, mode, str(path), str(steps)], env=env,
                              capture_output=True, text=True)
        if done.returncode == 0:
            found.append(float(done.stdout.split()[-1]))
    return max(found) if found else None


def benchmark_file(n: int, shape: tuple[int, int], folder: Path) -> Path:
    """The benchmark configuration of ``n`` fields as a cosivina JSON file."""
    two = shape[0] > 1
    elements = []
    for i in range(n):
        if two:
            stimulus = {"label": f"s{i}", "class": "GaussStimulus2D",
                        "param": {"size": list(shape), "sigmaY": 5, "sigmaX": 5, "amplitude": 6,
                                  "positionY": shape[0] / 2, "positionX": shape[1] / 2}}
            kernel = {"class": "GaussKernel2D", "param": {"size": list(shape), "sigmaY": 3, "sigmaX": 3,
                                                          "amplitude": 5, "normalized": 1, "cutoffFactor": 5}}
        else:
            stimulus = {"label": f"s{i}", "class": "GaussStimulus1D",
                        "param": {"size": list(shape), "sigma": 5, "amplitude": 6, "position": shape[1] / 2}}
            kernel = {"class": "GaussKernel1D", "param": {"size": list(shape), "sigma": 3, "amplitude": 5,
                                                          "normalized": 1, "cutoffFactor": 5}}
        elements += [
            {**stimulus, "nInputs": 0, "input": None},
            {"label": f"u{i}", "class": "NeuralField", "param": {"size": list(shape), "tau": 25, "h": -5, "beta": 100},
             "nInputs": 3, "input": [{"label": f"{x}{i}", "component": "output"} for x in "skn"]},
            {"label": f"k{i}", **kernel, "nInputs": 1, "input": {"label": f"u{i}", "component": "output"}},
            {"label": f"n{i}", "class": "NormalNoise", "param": {"size": list(shape), "amplitude": 0},
             "nInputs": 0, "input": None},
        ]
    path = folder / f"benchmark_{n}x{'x'.join(map(str, shape))}.json"
    path.write_text(json.dumps({"simulator": {"deltaT": 1, "tZero": 0, "nElements": len(elements),
                                              "elementLabels": [e["label"] for e in elements], "elements": elements}}))
    return path


def steps_per_second(arch: dft.Architecture, steps: int, *, stacked: bool = True, batch: int | None = None,
                     compiled: bool = False, repeats: int = 3) -> float:
    """Steps per second of the fastest of ``repeats`` runs of ``steps`` after a warm-up of 2
    (recording nothing; a compiled run compiles in its warm-up)."""
    best = float("inf")
    with torch.no_grad():
        warm = arch.run(2, record=[], stacked=stacked, batch=batch, compiled=compiled)
        for _ in range(repeats):
            start = time.perf_counter()
            arch.run(steps, record=[], start=warm["run"], compiled=compiled)
            best = min(best, time.perf_counter() - start)
    return steps / best


def torch_compile_steps_per_second(arch: dft.Architecture, steps: int, batch: int | None = None) -> float:
    """:func:`steps_per_second` of a compiled run looped by ``torch.compile`` (the C loop turned off)."""
    kept = native.ENABLED
    native.ENABLED = False
    try:
        return steps_per_second(arch, steps, batch=batch, compiled=True)
    finally:
        native.ENABLED = kept


def _agree(arch: dft.Architecture, steps: int = 5, compiled: bool = False) -> float:
    """The largest difference between the stacked (or compiled) step and the element-by-element step, noise off."""
    quiet = {f"{e.label}.amplitude": 0.0 for e in arch.elements if isinstance(e, dft.NormalNoise)}
    with torch.no_grad():
        a, b = arch.run(steps, overrides=quiet, compiled=compiled), arch.run(steps, overrides=quiet, stacked=False)
    return max(float((a[k] - b[k]).abs().max()) for k in a if k != "run")


def run(quick: bool = False) -> dict:
    torch.set_num_threads(1)
    rows, worst = [], 0.0
    with tempfile.TemporaryDirectory() as folder:
        for n, shape, steps in ([(100, (1, 100), 200), (10, (100, 100), 5)] if quick else
                                [(100, (1, 100), 3000), (100, (100, 100), 30)]):
            arch = dft.load(benchmark_file(n, shape, Path(folder)), dtype=torch.float64)
            worst = max(worst, _agree(arch), _agree(arch, compiled=True))
            eager = steps_per_second(arch, steps)
            fast = steps_per_second(arch, steps, compiled=True)
            in_c = arch.plan().native
            slow = steps_per_second(arch, max(steps // 20, 2), stacked=False, repeats=1)
            rows.append({"case": f"benchmark N={n} {'x'.join(map(str, shape))} ({len(arch.elements)} elements)",
                         "compiled_steps_per_s": fast, "compiled_in_c": in_c,
                         "torch_compile_steps_per_s": torch_compile_steps_per_second(arch, steps),
                         "stacked_steps_per_s": eager, "one_by_one_steps_per_s": slow,
                         "groups": len(arch.plan().groups)})
    for name, steps in (("python-port_presetThreeLayerField_changeDetection", 400),
                        ("presetSceneRepresentation", 50 if quick else 400)):
        path = PRESETS / f"{name}.json"
        if not path.exists():
            continue
        arch = dft.load(path, dtype=torch.float64)
        worst = max(worst, _agree(arch), _agree(arch, compiled=True))
        peer = None if quick else cosivina_python(path, steps)
        steps = steps // 4 if quick else steps
        fast = steps_per_second(arch, steps, compiled=True)
        in_c = arch.plan().native
        theirs = peer or COSIVINA_PYTHON[name]
        row = {"case": f"{name}, batch 1 ({len(arch.elements)} elements)",
               "compiled_steps_per_s": fast, "compiled_in_c": in_c,
               "torch_compile_steps_per_s": torch_compile_steps_per_second(arch, steps) if in_c else fast,
               "stacked_steps_per_s": steps_per_second(arch, steps),
               "cosivina_python_steps_per_s": theirs, "cosivina_python_measured_now": peer is not None,
               "compiled_vs_cosivina_python": fast / theirs, "groups": len(arch.plan().groups)}
        if any(isinstance(e, dft.KernelFFT) for e in arch.elements):
            row |= dft_floor.columns(dft_floor.two_dimensional(arch), theirs, "cosivina_python")
        rows.append(row)
        if "changeDetection" in name:
            batch = 64 if quick else 1024
            row = {"case": f"{name}, batch {batch} against batch 1"}
            for mode, compiled in (("stacked", False), ("compiled", True)):
                one = steps_per_second(arch, 200, compiled=compiled)
                many = steps_per_second(arch, 10 if quick else 50, batch=batch, compiled=compiled, repeats=1)
                row |= {f"{mode}_steps_per_s": many, f"{mode}_runs_per_s_ratio": many * batch / one,
                        f"{mode}_batch_1_steps_per_s": one}
            row |= dft_floor.columns(dft_floor.batched(arch, batch), row["compiled_batch_1_steps_per_s"] / batch,
                                     "compiled_batch_1")
            rows.append(row)
    return {"name": "DFT architectures: stacked and compiled steps", "rows": rows,
            "check": {"stacked_and_compiled_vs_one_by_one_max_abs": worst, "passed": worst <= 1e-12},
            "notes": ["float64, one thread; steps/s after a warm-up of 2 steps, recording nothing; "
                      "a compiled run compiles in its warm-up",
                      "compiled: the loop over the steps as generated C (torchfield.dft.native; compiled_in_c); "
                      "torch_compile: the same run with the C loop turned off (one torch.compile scan program with "
                      "a C++ wrapper, or one program per step for presets with an FFT kernel)",
                      "cosivina_python: measured in this run where BENCH_COSIVINA_PYTHON and BENCH_COSIVINA_REPO "
                      "are set (cosivina_python_measured_now), else the figures measured on this machine on "
                      "2026-12-24",
                      "floor: the operations a step that applies each element alone cannot avoid, timed alone "
                      "(bench.dft_floor); floor_vs_*: the best ratio such a step could reach (the C loop "
                      "applies some kernels together, torchfield.dft.fusion, and can pass it)"]}
