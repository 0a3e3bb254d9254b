r"""Tuning the SMNF (beyond the thesis): CMA-ES over its time constant, resting level and kernels.

The cost of a setting is

.. math::
    J = \int_0^{t_{end}} T^2\,dt \;(\text{from } v_0) \;+\; 1000 \cdot (\text{check points lost}),

where the check points are the Poincare points of a grid over the map's region from which the
hand-set SMNF walks ``t_check`` seconds: a setting may not walk from fewer of them. Each
parameter is searched as ``log |value|`` (the resting level stays negative, the rest positive).
A generation's candidates run one after another (their kernels differ); each candidate's
check points run as one batch.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, fields
from pathlib import Path

import torch

from torchfield import no_validation

from ..checkpoint import load_checkpoint, save_checkpoint
from ..cmaes import CMAES
from .controllers import walker as make_walker
from .kmap import NODES, STEP
from .smnf import SMNFSettings

TUNED = tuple(f.name for f in fields(SMNFSettings) if f.name != "readout_beta")
LOST_PENALTY = 1000.0
V0 = (0.02, -0.39)


def encode(settings: SMNFSettings) -> torch.Tensor:
    return torch.tensor([math.log(abs(getattr(settings, n))) for n in TUNED], dtype=torch.float64)


def decode(x: torch.Tensor) -> SMNFSettings:
    values = {n: math.exp(float(v)) for n, v in zip(TUNED, x)}
    values["rest"] = -values["rest"]
    return SMNFSettings(**values)


def check_points(every: int = 2) -> torch.Tensor:
    """Every ``every``-th node of the map grid, ``(K, 2)``."""
    steps = torch.arange(0, NODES, every, dtype=torch.float64) * STEP
    return torch.cartesian_prod(steps, -steps)


def walks_from(settings: SMNFSettings, kmap: torch.Tensor, v: torch.Tensor, *, t_end: float, dt: float):
    """``(walked (K,), effort (K,))`` of the SMNF with ``settings`` from each of ``v``."""
    walker = make_walker("smnf", kmap, settings)
    with torch.no_grad(), no_validation():
        record = walker.rollout(v, t_end=t_end, dt=dt)
    return ~record.fallen, record.effort


def cost(settings: SMNFSettings, kmap: torch.Tensor, required: torch.Tensor, points: torch.Tensor, *,
         t_end: float, t_check: float, dt: float) -> dict:
    walked0, effort = walks_from(settings, kmap, torch.tensor([V0], dtype=torch.float64), t_end=t_end, dt=dt)
    walked, _ = walks_from(settings, kmap, points, t_end=t_check, dt=dt)
    lost = int((required & ~walked).sum())
    value = float(effort[0]) if bool(walked0[0]) else math.inf
    return {"cost": value + LOST_PENALTY * lost, "effort": float(effort[0]), "walked": bool(walked0[0]),
            "lost": lost, "check_walked": int(walked.sum())}


def tune(kmap: torch.Tensor, *, generations: int = 12, population: int = 8, sigma: float = 0.4, seed: int = 0,
         t_end: float = 100.0, t_check: float = 30.0, dt: float = 0.02, every: int = 2,
         out: Path = Path("out/walker/tune"), resume: bool = False, progress: bool = True) -> dict:
    """CMA-ES from the hand-set settings; writes ``out/log.jsonl`` and ``out/checkpoint.pt`` (atomic,
    resumable, holding the best setting so far) each generation, and ``out/smnf_tuned.json`` at
    the end. Returns that file's content."""
    from tqdm.auto import tqdm

    # what a resumed run must share with the original (it may ask for more generations)
    config = {"population": population, "sigma": sigma, "seed": seed, "t_end": t_end, "t_check": t_check, "dt": dt,
              "every": every, "kmap": hashlib.sha256(kmap.double().numpy().tobytes()).hexdigest()[:16]}
    base = SMNFSettings()
    points = check_points(every)
    required, _ = walks_from(base, kmap, points, t_end=t_check, dt=dt)
    es = CMAES(encode(base), sigma, popsize=population, seed=seed + 1)
    out.mkdir(parents=True, exist_ok=True)
    ckpt, log_path = out / "checkpoint.pt", out / "log.jsonl"
    log: list[dict] = []
    hand = cost(base, kmap, required, points, t_end=t_end, t_check=t_check, dt=dt)
    best = {**hand, "settings": asdict(base)}  # the tuned setting is never worse than the hand-set one
    if resume:
        payload = load_checkpoint(ckpt, config=config)
        es.load_state_dict(payload["cmaes"])
        log = json.loads(payload["log"])
        best = json.loads(payload["best"])
    log_path.write_text("".join(json.dumps(e) + "\n" for e in log))  # drop entries past the checkpoint
    bar = tqdm(total=generations, initial=es.generation, desc="tune smnf", disable=not progress)
    while es.generation < generations:
        start = time.perf_counter()
        xs = es.ask()
        results = [cost(decode(x), kmap, required, points, t_end=t_end, t_check=t_check, dt=dt) for x in xs]
        costs = torch.tensor([r["cost"] for r in results], dtype=torch.float64)
        es.tell(-costs)
        i = int(torch.argmin(costs))
        if float(costs[i]) < best["cost"]:
            best = {**results[i], "settings": asdict(decode(xs[i]))}
        entry = {"generation": es.generation, "best_cost": best["cost"], "generation_best": float(costs[i]),
                 "mean_cost": float(costs[torch.isfinite(costs)].mean()) if bool(torch.isfinite(costs).any())
                 else None, "seconds": round(time.perf_counter() - start, 2)}
        log.append(entry)
        with log_path.open("a") as fh:
            fh.write(json.dumps(entry) + "\n")
        save_checkpoint(ckpt, {"config": config, "cmaes": es.state_dict(), "log": json.dumps(log),
                               "best": json.dumps(best)})
        bar.update(1)
        bar.set_postfix(best=f"{best['cost']:.2f}")
    bar.close()
    result = {"settings": best["settings"], "tuned": {k: v for k, v in best.items() if k != "settings"},
              "hand_set": hand, "config": {**config, "generations": generations}, "check_points": int(points.shape[0]),
              "required": int(required.sum())}
    tmp = out / "smnf_tuned.json.tmp"
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    tmp.replace(out / "smnf_tuned.json")
    return result
