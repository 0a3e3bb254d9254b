"""Run a cosivina architecture file and keep its fields: ``python -m torchfield.dft run PRESET.json``.

    python -m torchfield.dft run presetOneLayerField_selection.json --steps 500 --out out/selection

writes ``fields.npz`` (every recorded field, ``(steps, rows, cols)``, float64), ``run.json``
(what was run and each field's largest activation at the end), ``architecture.json`` (the
architecture as run, which cosivina reads) and one figure per field: a 1D field over time as
an image (time down, cells across), a 2D field at five times.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from ..validation import OneLineParser, at_least
from .files import load, save


def parser() -> argparse.ArgumentParser:
    root = OneLineParser(prog="python -m torchfield.dft", description=__doc__.splitlines()[0],
                   formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sub = root.add_subparsers(dest="command", required=True, metavar="COMMAND")
    run = sub.add_parser("run", help="run a cosivina JSON architecture and write its fields and figures",
                         formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    run.error = root.error  # type: ignore[method-assign]
    run.add_argument("preset", type=Path, help="the cosivina JSON file")
    run.add_argument("--steps", type=at_least(1), default=500, help="steps after init()")
    run.add_argument("--out", type=Path, default=Path("out/dft"), help="the folder the run writes")
    run.add_argument("--record", nargs="+", default=None, metavar="LABEL",
                     help="the elements to keep (default: every field's activation)")
    run.add_argument("--seed", type=at_least(0), default=0, help="seeds the noise")
    run.add_argument("--no-noise", action="store_true", help="every NormalNoise amplitude at 0")
    run.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    run.add_argument("--compile", action="store_true",
                     help="run the steps as one compiled loop: generated C (else torch.compile), its noise from "
                          "a counter keyed by --seed; a second to a minute to compile, then several times faster")
    run.add_argument("--overwrite", action="store_true", help="replace the files of a run already in --out")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    return root


def figure(label: str, values: np.ndarray, path: Path) -> None:
    """A 1D field's activation over time (time down, cells across), or a 2D field at five times."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps, rows, cols = values.shape
    if rows == 1 or cols == 1:
        fig, ax = plt.subplots(figsize=(6, 4))
        image = ax.imshow(values.reshape(steps, -1), aspect="auto", cmap="viridis", origin="upper",
                          extent=(0.5, values.reshape(steps, -1).shape[1] + 0.5, steps, 0))
        ax.set(xlabel="cell", ylabel="step", title=f"{label}: activation")
        fig.colorbar(image, ax=ax)
    else:
        picks = sorted({max(1, round(steps * k / 5)) for k in range(1, 6)})
        fig, axes = plt.subplots(1, len(picks), figsize=(3 * len(picks), 3), squeeze=False)
        low, high = float(values.min()), float(values.max())
        for ax, step in zip(axes[0], picks):
            image = ax.imshow(values[step - 1], cmap="viridis", vmin=low, vmax=high)
            ax.set(title=f"step {step}", xticks=[], yticks=[])
        fig.colorbar(image, ax=list(axes[0]))
        fig.suptitle(f"{label}: activation")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _last(values: np.ndarray) -> dict:
    """A field's shape and its largest activation at the last step (``None`` where not finite)."""
    top = float(values[-1].max())
    finite = math.isfinite(top) and bool(np.isfinite(values[-1]).all())
    return {"shape": list(values.shape[1:]), "max_activation_last": top if finite else None,
            "peak_at_last_step": bool(top > 0) if finite else None}


def _file_name(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in label) or "field"


def run_preset(args: argparse.Namespace) -> dict:
    """The ``run`` command: refuses a folder holding another run before any work."""
    out: Path = args.out
    if str(out) == "":
        raise ValueError("--out must name a folder")
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file; name a folder")
    if out.is_dir() and any(out.iterdir()) and not args.overwrite:
        raise ValueError(f"--out {out} already holds files; pass --overwrite to replace them, or another --out")
    dtype = torch.float32 if args.float32 else torch.float64
    arch = load(args.preset, dtype=dtype)
    record = args.record or arch.fields()
    if not record:
        raise ValueError(f"{args.preset} has no NeuralField; name what to record with --record")
    missing = [label for label in record if label not in arch.index]
    if missing:
        raise ValueError(f"--record {missing}: no such element in {args.preset}; it has {arch.labels}")
    overrides = {f"{e.label}.amplitude": 0.0 for e in arch.elements if type(e).__name__ == "NormalNoise"} \
        if args.no_noise else None
    generator = torch.Generator().manual_seed(args.seed)
    out.mkdir(parents=True, exist_ok=True)
    from tqdm import tqdm

    chunk = max(1, min(100, args.steps))
    traces: dict[str, list[np.ndarray]] = {label: [] for label in record}
    state, start = None, time.perf_counter()
    with torch.no_grad(), tqdm(total=args.steps, unit="step", disable=args.no_progress, file=sys.stderr) as bar:
        done = 0
        while done < args.steps:
            n = min(chunk, args.steps - done)
            result = arch.run(n, record=record, start=state, overrides=overrides if state is None else None,
                              generator=generator, compiled=args.compile)
            state = result["run"]
            for label in record:
                traces[label].append(result[label].numpy())
            done += n
            bar.update(n)
    seconds = time.perf_counter() - start
    fields = {label: np.concatenate(parts) for label, parts in traces.items()}
    np.savez_compressed(out / "fields.npz", **{f"field::{k}": v for k, v in fields.items()})
    save(arch, out / "architecture.json")
    for label, values in fields.items():
        figure(label, values, out / f"{_file_name(label)}.png")
    summary = {"preset": str(args.preset), "steps": args.steps, "dtype": str(dtype).replace("torch.", ""),
               "noise": "off" if args.no_noise else f"seed {args.seed}", "compiled": args.compile,
               "seconds": round(seconds, 3),
               "steps_per_s": round(args.steps / seconds, 1) if seconds > 0 else None,
               "fields": {label: _last(v) for label, v in fields.items()}}
    (out / "run.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary, indent=1))
    return summary


def main(argv: list[str] | None = None) -> dict:
    args = parser().parse_args(argv)
    try:
        return run_preset(args)
    except (ValueError, TypeError, FileNotFoundError, OSError) as error:
        print(f"error: {' '.join(str(error).split())} (in `python -m torchfield.dft {args.command}`)", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
