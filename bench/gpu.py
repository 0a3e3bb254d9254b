"""The GPU check: CUDA results against the CPU's, then timings at batch 4096 and 65536.

    python -m bench.gpu [--json bench/results/gpu.json]     # on a machine with CUDA
    python -m bench.gpu --device cpu --quick                 # the same code on the CPU, small sizes

Checks, in float32 with a tolerance of 1e-5 (relative to each result's scale): a field step
(21, 256 and 17 x 17 cells), walker strides, an SMNF walk, and a cart-pole generation's fitness.
Timings, eager and where it runs with ``torch.compile(mode="reduce-overhead")`` (CUDA graphs):
the field step, walker strides, the SMNF closed-loop step, and a cart-pole generation. Every
module is built on the CPU and moved with ``.to(device)``. Without a GPU the script says it is
untested and exits 0.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import torch

import torchfield as tf
from torchfield import no_validation
from train.runs.cli import _Parser, writable_file

TOL = 1e-5


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _time(fn: Callable[[], object], device: torch.device, repeats: int = 5) -> float:
    """Best seconds per call after two warm-up calls."""
    fn()
    fn()
    best = math.inf
    for _ in range(repeats):
        _sync(device)
        start = time.perf_counter()
        fn()
        _sync(device)
        best = min(best, time.perf_counter() - start)
    return best


def _close(a: torch.Tensor, b: torch.Tensor) -> float:
    """``max |a - b| / max(1, max |b|)`` with NaN placed alike (else inf)."""
    a, b = a.detach().cpu().double(), b.detach().cpu().double()
    if not torch.equal(torch.isnan(a), torch.isnan(b)):
        return math.inf
    a, b = a.nan_to_num(), b.nan_to_num()
    return float((a - b).abs().max() / max(1.0, float(b.abs().max())))


def _field(shape: tuple[int, ...]) -> tf.NeuralField:
    return tf.NeuralField(shape, tf.MexicanHat(2.0, 0.1 * shape[0], 1.0, 0.3 * shape[0]), tau=0.1, rest=-0.5)


def field_cases(batches: tuple[int, ...], device: torch.device, compile_too: bool = True) -> list[dict]:
    rows = []
    for shape in ((21,), (256,), (17, 17)):
        field = _field(shape)
        on = _field(shape).to(device)
        for batch in batches:
            g = torch.Generator().manual_seed(0)
            u = torch.randn(batch, *shape, generator=g) - 0.3
            s = torch.randn(batch, *shape, generator=g)
            args = (u.to(device), s.to(device))

            def step(u_: torch.Tensor, s_: torch.Tensor, field_: tf.NeuralField = on) -> torch.Tensor:
                return field_.step(u_, s_, dt=0.01)

            with torch.no_grad(), no_validation():
                err = _close(step(*args), field.step(u, s, dt=0.01))
                eager = _time(lambda args=args, step=step: step(*args), device)
                row = {"case": f"field step {'x'.join(map(str, shape))}, batch {batch}", "error_vs_cpu": err,
                       "agree": err <= TOL, "eager_us": eager * 1e6}
                if compile_too:
                    row.update(_compiled(step, args, device, eager))
            rows.append(row)
    return rows


def _compiled(fn: Callable, args: tuple, device: torch.device, eager: float) -> dict:
    """``reduce-overhead`` timing of ``fn(*args)`` where it compiles (CUDA graphs on a GPU)."""
    try:
        compiled = torch.compile(fn, mode="reduce-overhead")
        seconds = _time(lambda: compiled(*args), device)
    except Exception as err:  # a backend that cannot compile this: report, do not stop the check
        return {"compiled": f"failed: {type(err).__name__}: {str(err)[:120]}"}
    return {"compiled_us": seconds * 1e6, "compiled_speedup": eager / seconds}


def walker_cases(batches: tuple[int, ...], device: torch.device) -> list[dict]:
    from plants import SimplestWalker

    cpu = SimplestWalker(gamma=0.009)
    on = SimplestWalker(gamma=0.009).to(device)
    rows = []
    for batch in batches:
        g = torch.Generator().manual_seed(0)
        v = torch.tensor([[0.2003109, -0.19983247]]) + 1e-3 * torch.randn(batch, 2, generator=g)
        with torch.no_grad(), no_validation():
            ref = cpu.stride(v, dt=0.1)[0]
            v_on = v.to(device)
            err = _close(on.stride(v_on, dt=0.1)[0], ref)
            seconds = _time(lambda v_on=v_on: on.stride(v_on, dt=0.1), device)
        rows.append({"case": f"walker strides rk4 dt 0.1, batch {batch}", "error_vs_cpu": err, "agree": err <= TOL,
                     "strides_per_s": batch / seconds})
    return rows


def smnf_cases(batches: tuple[int, ...], device: torch.device, t_end: float) -> list[dict]:
    from train.walker.controllers import walker

    rows = []
    cpu, on = walker("smnf"), walker("smnf").to(device)
    for batch in batches:
        v = torch.tensor([[0.02, -0.39]]).repeat(batch, 1) + torch.linspace(0.0, 0.01, batch)[:, None]
        with torch.no_grad(), no_validation():
            ref = cpu.rollout(v, t_end, dt=0.01).effort
            v_on = v.to(device)
            err = _close(on.rollout(v_on, t_end, dt=0.01).effort, ref)
            seconds = _time(lambda v_on=v_on: on.rollout(v_on, t_end, dt=0.01), device, repeats=2)
        rows.append({"case": f"SMNF closed loop, batch {batch}", "error_vs_cpu": err, "agree": err <= TOL,
                     "ms_per_step": seconds / round(t_end / 0.01) * 1e3})
    return rows


def cartpole_cases(batches: tuple[int, ...], device: torch.device, t_end: float) -> list[dict]:
    from train.cartpole.controllers import evolvable
    from train.cartpole.problem import cartpole_problem, start_states

    rows = []
    for population in batches:
        problems = {}
        for where in ("cpu", device):
            controller = evolvable(seed=0).to(where)
            problems[str(where)] = cartpole_problem(controller, start_states("grid").to(where), t_end=t_end)
        cpu = problems["cpu"]
        g = torch.Generator().manual_seed(1)
        pop = cpu.space.get() + 0.3 * torch.randn(population, cpu.dim, generator=g)
        on, pop_on = problems[str(device)], pop.to(device)
        ref = cpu.evaluate(pop).fitness
        err = _close(on.evaluate(pop_on).fitness, ref)
        seconds = _time(lambda on=on, pop_on=pop_on: on.evaluate(pop_on), device, repeats=2)
        rows.append({"case": f"cart-pole generation, {population} x 21 starts, {t_end:g} s", "error_vs_cpu": err,
                     "agree": err <= TOL, "seconds": seconds})
    return rows


def _device(text: str) -> torch.device:
    """argparse type: a torch device (one this machine lacks is reported as untested, not refused)."""
    try:
        device = torch.device(text)
    except RuntimeError:
        raise argparse.ArgumentTypeError(f"must be a torch device such as cuda, cuda:1 or cpu, got {text!r}") from None
    if device.type not in ("cpu", "cuda", "mps"):
        raise argparse.ArgumentTypeError(f"must be a cpu, cuda or mps device, got {text!r}")
    return device


def main(argv: list[str] | None = None) -> dict:
    parser = _Parser(prog="python -m bench.gpu", description=__doc__.splitlines()[0])
    parser.add_argument("--device", type=_device, default="cuda", help="the device to check against the CPU")
    parser.add_argument("--quick", action="store_true", help="small batches (a dry run of the script)")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    parser.add_argument("--no-compile", action="store_true", help="skip the torch.compile timings")
    args = parser.parse_args(argv)
    if args.json is not None:  # before any work: where the rows go must take them
        try:
            writable_file(args.json)
        except (ValueError, OSError) as error:
            parser.error(str(error))
    device = args.device
    if device.type == "cuda" and not torch.cuda.is_available():
        result = {"untested": "no GPU available (torch.cuda.is_available() is False)"}
        print(json.dumps(result))
        return result
    torch.set_default_dtype(torch.float32)
    big = (64,) if args.quick else (4096, 65536)
    rows = field_cases(big, device, not args.no_compile) + walker_cases(big, device)
    rows += smnf_cases((8,) if args.quick else (4096,), device, 0.05 if args.quick else 1.0)
    rows += cartpole_cases((8,) if args.quick else (4096,), device, 0.25 if args.quick else 10.0)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    result = {"device": name, "torch": torch.__version__, "all_agree": all(r["agree"] for r in rows), "rows": rows}
    for row in rows:
        print(json.dumps(row))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
