"""A run folder (``--out``): checked before any work, locked while a run writes to it, never silently reused.

A run holds ``out/.lock`` for its whole life: an exclusive ``flock`` on that file, taken with
``filelock`` (the kernel drops it when the process dies, however it dies), and, inside it, the
holder's pid and host for the error message. A lock left behind by a dead process is simply taken over. A folder that
already holds a run (``checkpoint.pt`` or ``log.jsonl``) is refused unless the new run resumes
it or overwrites it.

Example::

    with RunFolder("out/train", resume=False, overwrite=False):
        ...  # write log.jsonl and checkpoint.pt
"""

from __future__ import annotations

import json
import os
import re
import socket
from pathlib import Path

LOCK = ".lock"
LOCK_ATTEMPTS = 3  # tries at a lock whose file vanished under us (its holder was releasing it)
RUN_FILES = ("checkpoint.pt", "log.jsonl")
# what --overwrite removes: the runner's files and the results the training commands write beside them,
# so a replaced run's parameters or summary never sit next to the new run's log
DISCARDED = ("checkpoint.pt", "log.jsonl", "learning_curve.png", "result.json", "evolved.pt", "bptt.pt", "rnn.pt",
             "rnn_positioning.pt", "smnf_tuned.json")
_HELD: set = set()  # the locks this process holds: a dropped RunFolder keeps its folder until release or exit
_TMP = re.compile(r"^\..+\.(\d+)\.[0-9a-f]+\.tmp$")  # what save_checkpoint and the runner write first


def make_folder(path: Path, what: str, fix: str = "pick another --out") -> Path:
    """``path`` as a folder, made if missing; ``ValueError`` naming ``what`` where it is a file or
    cannot be made (a read-only or missing parent)."""
    if path.exists() and not path.is_dir():
        raise ValueError(f"{what} {path} is a file, not a folder; pick a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"cannot create {what} {path} ({err.strerror or err}); {fix}") from None
    return path


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists on this host."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # it exists, under another user
    return True


class RunFolder:
    """The lock on one run folder, and the checks made before a run starts in it.

    Args:
        out: the folder; created if missing.
        resume: the run continues the one in ``out``.
        overwrite: the run replaces the one in ``out`` (its checkpoint, log and curve are removed).
        clear: with ``overwrite``, remove the old run's files once the lock is taken (``False``:
            only check that the folder may be used).

    Raises:
        ValueError: ``out`` is a file or cannot be written, another live process runs in it, or
            it already holds a run and neither ``resume`` nor ``overwrite`` is set.
    """

    def __init__(self, out: str | Path, *, resume: bool = False, overwrite: bool = False, clear: bool = True) -> None:
        if resume and overwrite:
            raise ValueError("pass either resume (continue the run in --out) or overwrite (replace it), not both")
        self.out, self.resume, self.overwrite = Path(out), bool(resume), bool(overwrite)
        self.clears = bool(clear)
        self._held = None  # the filelock.FileLock while this run holds the folder

    def __enter__(self) -> RunFolder:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def acquire(self) -> RunFolder:
        """Check the folder, take its lock, and refuse (or clear, with ``overwrite``) a run already there."""
        out = make_folder(self.out, "the run folder")
        self._lock()
        try:
            existing = [name for name in RUN_FILES if (out / name).exists()]
            if existing and not (self.resume or self.overwrite):
                raise ValueError(f"{out} already holds a run ({', '.join(existing)}); pass --resume to continue it, "
                                 "--overwrite to replace it, or pick another --out")
            if self.resume and not (out / "checkpoint.pt").is_file():  # refused now, not after costly setup
                raise ValueError(f"no checkpoint at {out / 'checkpoint.pt'}; start without --resume to begin a new run")
            if self.overwrite and self.clears:
                for name in DISCARDED:
                    (out / name).unlink(missing_ok=True)
            self._remove_stale_temporaries()
        except BaseException:
            self.release()
            raise
        return self

    def release(self) -> None:
        """Drop the lock (and its file); safe to call twice."""
        if self._held is None:
            return
        try:
            (self.out / LOCK).unlink(missing_ok=True)  # while still holding it: a peer that opened it retries
        finally:
            self._held.release()
            _HELD.discard(self._held)
            self._held = None

    def _lock(self) -> None:
        """Take ``out/.lock`` (``filelock``: an exclusive ``flock`` the kernel drops with the process)
        and write the holder's pid and host into it, for the message a second run gets."""
        from filelock import FileLock, Timeout

        path = self.out / LOCK
        lock = FileLock(path, timeout=0, fallback_to_soft=False)  # a folder without flock is refused
        for attempt in range(LOCK_ATTEMPTS):
            try:
                lock.acquire()
                break
            except Timeout:
                # a holder releasing removes the file while it still holds it: a peer that opened
                # it just before finds it unlinked, and takes the next one instead
                if path.exists() or attempt == LOCK_ATTEMPTS - 1:
                    holder = _read_holder(path)
                    pid, host = holder.get("pid", "?"), holder.get("host", "?")
                    raise ValueError(f"{self.out} is in use by process {pid} on {host}; wait for it or pick "
                                     "another --out") from None
            except OSError as err:
                raise ValueError(f"cannot lock the run folder {self.out} ({err.strerror or err}); "
                                 "pick another --out") from None
        try:  # the lock is ours; whatever pid the file names is dead (or it would still hold the lock)
            fd = os.open(path, os.O_WRONLY)
            try:
                os.ftruncate(fd, 0)
                os.pwrite(fd, (json.dumps({"pid": os.getpid(), "host": socket.gethostname()}) + "\n").encode(), 0)
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as err:
            lock.release()
            raise ValueError(f"cannot write to the run folder {self.out} ({err.strerror or err}); "
                             "pick another --out") from None
        self._held = lock
        _HELD.add(lock)

    def _remove_stale_temporaries(self) -> None:
        for path in self.out.iterdir():
            match = _TMP.match(path.name)
            if match and not pid_alive(int(match.group(1))):
                path.unlink(missing_ok=True)


def _read_holder(path: Path) -> dict:
    try:
        holder = json.loads(path.read_text() or "{}")
    except (ValueError, OSError):
        return {}
    return holder if isinstance(holder, dict) else {}


def check_run_folder(out: str | Path, *, resume: bool = False, overwrite: bool = False) -> None:
    """Make the checks of :class:`RunFolder` now, before costly setup, and change nothing: with
    ``overwrite`` the old run stays until the run itself takes the lock and replaces it."""
    with RunFolder(out, resume=resume, overwrite=overwrite, clear=False):
        pass
