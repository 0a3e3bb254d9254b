"""Do two checkouts of the library give the same command outputs? About twenty short runs, byte for byte.

Each command of :data:`COMMANDS` runs once in each tree, in a fresh process with one thread
and compiling off, writing into a folder of its own. What it prints (stdout, stderr, exit
status) and every file it writes are compared by digest, after three normalisations that
remove what differs from run to run in the same tree: wall-clock figures (JSON keys naming
seconds, tqdm's clock), the run folder's path, and the global RNG state inside a checkpoint
of a command that never seeds it. Everything else must match exactly.

    git worktree add ../base <older commit>
    python -m bench.same_outputs --base ../base --out out/same_outputs
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
QUIET = "--no-progress"
# name -> arguments after `python`; OUT is the command's own folder, PENDULUM the tree's module for it
COMMANDS = {
    "train-haea": f"-m train --generations 2 --population 4 --t-end 0.5 --out OUT/r {QUIET}",
    "train-ea": f"-m train --method ea --generations 2 --population 4 --t-end 0.5 --out OUT/r {QUIET}",
    "train-cmaes": f"-m train --method cmaes --generations 2 --population 4 --t-end 0.5 --out OUT/r {QUIET}",
    "train-bptt": f"-m train --method bptt --generations 2 --t-end 0.5 --out OUT/r {QUIET}",
    "train-evaluate-only": f"-m train --generations 0 --t-end 0.5 --out OUT/r {QUIET}",
    "train-resume": [f"-m train --generations 1 --population 4 --t-end 0.5 --out OUT/r {QUIET}",
                     f"-m train --generations 3 --population 4 --t-end 0.5 --out OUT/r --resume {QUIET}"],
    "train-bad-population": f"-m train --population 1 --generations 1 {QUIET}",
    "cartpole-evaluate": "-m train.cartpole evaluate --controller handtuned --t-end 2 --json OUT/e.json",
    "cartpole-evaluate-evolved": "-m train.cartpole evaluate --controller evolved --theta0 1.0 --t-end 2 "
                                 "--json OUT/e.json",
    "cartpole-goal": "-m train.cartpole goal --controller handtuned --t-end 2 --json OUT/g.json",
    "cartpole-evolve": f"-m train.cartpole evolve --generations 2 --population 4 --t-end 0.5 --out OUT/ev {QUIET}",
    "cartpole-evolve-rnn": f"-m train.cartpole evolve --controller rnn --generations 1 --population 4 --t-end 0.5 "
                           f"--out OUT/ev {QUIET}",
    "cartpole-bptt": f"-m train.cartpole bptt --iterations 2 --t-end 0.5 --out OUT/bp {QUIET}",
    "cartpole-gradients": "-m train.cartpole gradients --t-end 0.5 1.0 --json OUT/gr.json",
    "walker-evaluate-smnf": "-m train.walker evaluate --controller smnf --t-end 5 --json OUT/we.json",
    "walker-evaluate-osm": "-m train.walker evaluate --controller osm --t-end 5 --json OUT/we.json",
    "walker-stability": "-m train.walker stability --controller sf --json OUT/ws.json",
    "walker-tune": "-m train.walker tune --generations 1 --population 4 --t-end 3 --t-check 1 --out OUT/wt",
    "walker-tune-bptt": "-m train.walker tune --method bptt --generations 1 --t-end 2 --t-check 1 --out OUT/wt",
    "walker-gradients": "-m train.walker gradients --t-end 1 --out OUT/wg",
    "walker-bad-start": "-m train.walker evaluate --controller smnf --theta0 nan",
    "pendulum": f"-m PENDULUM --generations 1 --population 4 --episodes 1 --eval-episodes 1 --max-steps 20 --grid 4 "
                f"--out OUT/p {QUIET}",
}
TIMES = re.compile(r'"(\w*seconds\w*|wall\w*|elapsed)": [0-9.eE+-]+')
CLOCK = re.compile(r"\[\d\d:\d\d<[^\]]*\]|\d+\.\d+ ?s\b")
TEXT = (".json", ".jsonl", ".txt", ".md", ".csv")


def _normal(text: str, folder: Path) -> str:
    return CLOCK.sub("T", TIMES.sub(r'"\1": T', text.replace(str(folder), "OUT")))


def _canonical(value: Any) -> Any:
    import torch

    if isinstance(value, torch.Tensor):
        data = value.detach().cpu().contiguous().numpy().tobytes()
        return f"{value.dtype}{tuple(value.shape)}:{hashlib.sha256(data).hexdigest()}"
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    return repr(value)


def _digest(path: Path, folder: Path) -> str:
    data = path.read_bytes()
    if path.suffix in TEXT:
        data = _normal(data.decode(errors="replace"), folder).encode()
    elif path.name == "checkpoint.pt":  # its content, less torch's RNG state (unseeded commands draw it at start)
        from train.runs.checkpoint import load_checkpoint

        content = load_checkpoint(path)
        content.pop("rng", None)
        data = json.dumps(_canonical(content), sort_keys=True).encode()
    return hashlib.sha256(data).hexdigest()[:16]


def outputs(tree: Path, name: str, work: Path) -> dict:
    """What command ``name`` prints and writes when run in ``tree`` (its folder under ``work``)."""
    folder = work / name
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    pendulum = "train.pendulum" if (tree / "train" / "pendulum").is_dir() else "train.gym_pendulum"
    env = {**os.environ, "TORCHFIELD_COMPILE": "0", "OMP_NUM_THREADS": "1", "PYTHONHASHSEED": "0",
           "PYTHONPATH": str(tree)}
    steps = COMMANDS[name] if isinstance(COMMANDS[name], list) else [COMMANDS[name]]
    printed, code = "", 0
    for step in steps:
        argv = [sys.executable, *step.replace("OUT", str(folder)).replace("PENDULUM", pendulum).split()]
        done = subprocess.run(argv, cwd=tree, env=env, capture_output=True, text=True, check=False)
        printed += done.stdout + "\n--stderr--\n" + done.stderr
        code = code or done.returncode
    files = {str(p.relative_to(folder)): _digest(p, folder) for p in sorted(folder.rglob("*")) if p.is_file()}
    return {"code": code, "printed": _normal(printed, folder), "files": files}


def compare(base: Path, names: list[str], work: Path) -> dict:
    rows = []
    for name in names:
        old, new = outputs(base, name, work / "base"), outputs(ROOT, name, work / "this")
        differs = [k for k in ("code", "printed") if old[k] != new[k]]
        names_ = sorted(set(old["files"]) | set(new["files"]))
        differs += [f for f in names_ if old["files"].get(f) != new["files"].get(f)]
        rows.append({"command": name, "same": not differs, "differs": differs, "files": len(new["files"]),
                     "exit": new["code"]})
        print(f"{name:28s} {'same' if not differs else 'DIFFERS: ' + ', '.join(differs)}", flush=True)
    return {"base": str(base), "same": sum(r["same"] for r in rows), "of": len(rows), "rows": rows}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.same_outputs", description=__doc__.splitlines()[0])
    parser.add_argument("--base", type=Path, default=ROOT.parent / "base", help="the other checkout")
    parser.add_argument("--out", type=Path, default=Path("out/same_outputs"), help="the commands' folders and "
                        "same_outputs.json")
    parser.add_argument("--only", nargs="*", choices=sorted(COMMANDS), help="these commands only")
    args = parser.parse_args(argv)
    if not (args.base / "train").is_dir():
        parser.exit(2, f"error: no checkout at {args.base}: `git worktree add {args.base} <commit>`\n")
    result = compare(args.base.resolve(), args.only or list(COMMANDS), args.out.resolve())
    (args.out / "same_outputs.json").write_text(json.dumps(result, indent=1) + "\n")
    print(f"{result['same']} of {result['of']} commands give the same outputs")
    return 0 if result["same"] == result["of"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
