"""Checkpoints refuse any changed byte, and a run killed at random moments resumes bit-identically."""

import json
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from train.runs.checkpoint import CheckpointError, encode, load_checkpoint, save_checkpoint

ROOT = Path(__file__).resolve().parents[1]


def test_every_single_byte_flip_is_refused(tmp_path):
    path = tmp_path / "checkpoint.pt"
    payload = {"config": {"seed": 1}, "generation": 7, "trainer": {"x": torch.randn(40, dtype=torch.float64)},
               "rng": torch.get_rng_state()}
    save_checkpoint(path, payload)
    good = path.read_bytes()
    assert torch.equal(load_checkpoint(path, config={"seed": 1})["trainer"]["x"], payload["trainer"]["x"])
    rng = random.Random(0)
    # every byte of the header, then random bytes over the whole file
    offsets = list(range(100)) + [rng.randrange(len(good)) for _ in range(200)]
    refused = 0
    for i in offsets:
        bad = bytearray(good)
        bad[i] ^= rng.randrange(1, 256)
        copy = tmp_path / f"flip{i}.pt"
        copy.write_bytes(bytes(bad))
        with pytest.raises(CheckpointError) as info:
            load_checkpoint(copy, config={"seed": 1})
        assert "\n" not in str(info.value) and str(copy) in str(info.value)
        refused += 1
        copy.unlink()
    assert refused == len(offsets) == 300


def test_the_file_is_its_digest_header_and_a_weights_only_body(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"generation": 1})
    data = path.read_bytes()
    header, body = data.split(b"\n", 1)
    import hashlib
    import io

    assert header == b"torchfield-checkpoint-2 sha256=" + hashlib.sha256(body).hexdigest().encode()
    assert torch.load(io.BytesIO(body), weights_only=True)["generation"] == 1
    assert encode({"generation": 1}).split(b"\n", 1)[0] == header  # torch.save is deterministic here
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]  # no temporary file left


CHILD = (
    "import sys\n"
    "from train.__main__ import main\n"
    "print('ready', flush=True)\n"
    "main(sys.argv[1:])\n"
)
ARGS = ["--generations", "24", "--population", "4", "--t-end", "0.1", "--seed", "2", "--no-progress"]


def _strip(log: list[dict]) -> list[dict]:
    return [{k: v for k, v in h.items() if k != "seconds"} for h in log]


def test_a_run_killed_at_random_moments_resumes_to_the_same_result(tmp_path):
    from train.__main__ import main

    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    rng = random.Random(1)
    kills, reached = 0, []
    for _ in range(4):
        resume = ["--resume"] if (out / "checkpoint.pt").exists() else []
        if not resume and out.exists():
            shutil.rmtree(out)  # killed before its first checkpoint: nothing to resume
        child = subprocess.Popen([sys.executable, "-c", CHILD, *ARGS, "--out", str(out), *resume], cwd=ROOT,
                                 env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        assert child.stdout.readline().strip() == "ready"
        time.sleep(rng.uniform(0.05, 0.9))
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=60)
        child.stdout.close()
        kills += child.returncode == -signal.SIGKILL
        if (out / "checkpoint.pt").exists():  # whatever is there is a whole checkpoint
            reached.append(load_checkpoint(out / "checkpoint.pt")["generation"])
    assert kills >= 2 and any(0 < g < 24 for g in reached), (kills, reached)
    resume = ["--resume"] if (out / "checkpoint.pt").exists() else []
    if not resume and out.exists():
        shutil.rmtree(out)
    finished = main([*ARGS, "--out", str(out), *resume])
    reference = main([*ARGS, "--out", str(tmp_path / "whole")])
    assert finished == reference
    logs = [[json.loads(x) for x in (d / "log.jsonl").read_text().splitlines()] for d in (out, tmp_path / "whole")]
    assert _strip(logs[0]) == _strip(logs[1]) and len(logs[0]) == 24


@pytest.mark.parametrize("extra, what", [
    (lambda: torch.nn.Linear(2, 2), "Linear"), (lambda: (lambda: 1), "function"), (lambda: object(), "object"),
    (lambda: __import__("numpy").float64(1.0), "numpy.float64"), (lambda: {"deep": [1, slice(1)]}, "slice"),
])
def test_a_payload_that_could_never_be_loaded_is_refused_before_writing(tmp_path, extra, what):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"generation": 1})
    before = path.read_bytes()
    with pytest.raises(TypeError, match="`payload`") as caught:
        save_checkpoint(path, {"generation": 2, "trainer": {"x": extra()}})
    assert what in str(caught.value) and "payload['trainer']['x']" in str(caught.value)
    assert path.read_bytes() == before  # the last good checkpoint is kept
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]
    with pytest.raises(TypeError, match="`payload` must be a dict"):
        encode([1, 2])


def test_every_plain_value_round_trips(tmp_path):
    from collections import OrderedDict

    payload = {"a": {1, 2}, "b": (1, 2j, b"x", None, True, torch.Size([2]), torch.float32, torch.device("cpu")),
               "c": OrderedDict(w=torch.nn.Parameter(torch.ones(2))), "d": [-math.inf, math.nan]}
    save_checkpoint(tmp_path / "c.pt", payload)
    back = load_checkpoint(tmp_path / "c.pt")
    assert back["a"] == {1, 2} and back["b"][5] == torch.Size([2]) and torch.equal(back["c"]["w"], torch.ones(2))


def test_checkpoint_errors_carry_no_terminal_colour_codes(tmp_path):
    import hashlib
    import io
    from fractions import Fraction

    from train.runs.checkpoint import MAGIC

    buffer = io.BytesIO()
    torch.save({"format": "torchfield-train-1", "x": Fraction(1, 2)}, buffer)  # what a weights_only load refuses
    body = buffer.getvalue()
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(MAGIC + hashlib.sha256(body).hexdigest().encode() + b"\n" + body)
    with pytest.raises(CheckpointError) as caught:
        load_checkpoint(path)
    assert "\x1b" not in str(caught.value) and "Weights only load failed" in str(caught.value)
