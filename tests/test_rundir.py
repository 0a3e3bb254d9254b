"""Run folders: one run at a time (a lock with pid and host), stale locks taken over, old runs never reused silently."""

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from train.runs.checkpoint import load_checkpoint
from train.runs.rundir import LOCK, RunFolder, check_run_folder

ROOT = Path(__file__).resolve().parents[1]


def dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_a_held_folder_is_refused_with_its_holder(tmp_path):
    with RunFolder(tmp_path / "run") as held:
        lock = json.loads((tmp_path / "run" / LOCK).read_text())
        assert lock == {"pid": os.getpid(), "host": socket.gethostname()}
        with pytest.raises(ValueError, match=rf"is in use by process {os.getpid()} on .*; wait for it or pick "
                                             "another --out"):
            RunFolder(tmp_path / "run").acquire()
        held.release()
        held.release()  # twice is harmless
    assert not (tmp_path / "run" / LOCK).exists()
    with RunFolder(tmp_path / "run"):  # free again
        pass


def test_a_stale_lock_is_taken_over(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    pid = dead_pid()
    (run / LOCK).write_text(json.dumps({"pid": pid, "host": socket.gethostname()}))
    (run / f".checkpoint.pt.{pid}.abcd1234.tmp").write_bytes(b"half a checkpoint")
    (run / f".checkpoint.pt.{os.getpid()}.abcd1234.tmp").write_bytes(b"a live writer's")
    with RunFolder(run):
        assert json.loads((run / LOCK).read_text())["pid"] == os.getpid()
        left = sorted(p.name for p in run.iterdir())
    assert left == [f".checkpoint.pt.{os.getpid()}.abcd1234.tmp", LOCK]  # the dead writer's file is gone


def test_an_existing_run_needs_resume_or_overwrite(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "log.jsonl").write_text("{}\n")
    (run / "checkpoint.pt").write_bytes(b"x")
    with pytest.raises(ValueError, match=r"already holds a run \(checkpoint.pt, log.jsonl\); pass --resume"):
        check_run_folder(run)
    assert not (run / LOCK).exists()  # a refused run leaves no lock behind
    with pytest.raises(ValueError, match="no checkpoint at .*; start without --resume"):
        check_run_folder(tmp_path / "empty", resume=True)
    check_run_folder(run, resume=True)
    assert (run / "checkpoint.pt").exists()
    check_run_folder(run, overwrite=True)  # allowed, and nothing is removed until the run takes the lock
    assert sorted(p.name for p in run.iterdir()) == ["checkpoint.pt", "log.jsonl"]
    with RunFolder(run, overwrite=True):
        assert sorted(p.name for p in run.iterdir()) == [LOCK]
    with pytest.raises(ValueError, match="not both"):
        check_run_folder(run, resume=True, overwrite=True)


def test_a_bad_folder_is_refused_before_any_work(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="is a file, not a folder"):
        check_run_folder(tmp_path / "file")
    with pytest.raises(ValueError, match="cannot create the run folder .*pick another --out"):
        check_run_folder(tmp_path / "file" / "below")
    with pytest.raises(ValueError, match="pick another --out"):
        check_run_folder("/proc/torchfield-run")


ARGS = ["--generations", "20", "--population", "4", "--t-end", "0.1", "--no-progress"]


def test_two_processes_on_one_folder_one_is_refused_the_other_intact(tmp_path):
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    first = subprocess.Popen([sys.executable, "-m", "train", *ARGS, "--out", str(out)], cwd=ROOT, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (out / LOCK).exists() or not (out / "log.jsonl").exists():
        assert time.monotonic() < deadline and first.poll() is None
        time.sleep(0.02)
    second = subprocess.run([sys.executable, "-m", "train", *ARGS, "--out", str(out)], cwd=ROOT, env=env,
                            capture_output=True, text=True, timeout=120)
    stdout, stderr = first.communicate(timeout=120)
    assert second.returncode == 2 and "Traceback" not in second.stderr
    assert second.stderr.count("\n") == 1 and second.stderr.startswith("error: ")
    refused_because_busy = f"is in use by process {first.pid}" in second.stderr
    # on a loaded machine the first run may finish before the second starts; the folder then holds a run
    assert refused_because_busy or "already holds a run" in second.stderr, second.stderr
    assert first.returncode == 0, stderr
    log = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    assert [h["generation"] for h in log] == list(range(1, 21))
    assert load_checkpoint(out / "checkpoint.pt")["generation"] == 20
    assert json.loads(stdout)["generations"] == 20 and not (out / LOCK).exists()
