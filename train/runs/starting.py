"""A command's first second: the C allocator tuned before anything is allocated, Ctrl-C before the
command's own handling stops it with one line, and the imported heap set aside from garbage
collection once the command is ready."""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading

STARTING = "interrupted: stopped (Ctrl-C) while starting; nothing was run"
INTERRUPTED = 130  # the shell's status for a process stopped by SIGINT (128 + 2)
TUNABLES = "GLIBC_TUNABLES"
TCACHE_COUNT = 256  # freed blocks of each small size that glibc keeps per thread (its default: 7)
_STARTED = threading.Event()  # set where this process started as a command


def _stop(signum: int, frame: object) -> None:
    print(STARTING, file=sys.stderr)
    raise SystemExit(INTERRUPTED)


def malloc_tunables(environ: dict[str, str]) -> str | None:
    """The ``GLIBC_TUNABLES`` that a command runs under, or ``None`` where ``environ`` already
    names glibc's thread-cache count (a user's own setting, or this process's re-execution).

    A compiled step of a small batch makes and frees a few hundred tensor headers and small
    buffers; with glibc's default of 7 cached blocks a size, most of them go through the
    allocator's bins, about a sixth of a single walker's step. ``TCACHE_COUNT`` of them keeps
    nearly all in the thread cache. Other tunables in ``environ`` are kept.
    """
    given = environ.get(TUNABLES, "")
    if "glibc.malloc.tcache_count" in given:
        return None
    return ":".join(filter(None, (given, f"glibc.malloc.tcache_count={TCACHE_COUNT}")))


def _glibc() -> bool:
    try:
        return bool(os.confstr("CS_GNU_LIBC_VERSION"))
    except (AttributeError, ValueError, OSError):  # no confstr (Windows), no such name (macOS, musl)
        return False


def tuned_malloc() -> None:
    """Re-execute this process once under :func:`malloc_tunables`, where the C library is glibc
    (its tunables are read only when a process starts; torch's CPU launcher likewise starts
    scripts under a chosen allocator). The same command line, interpreter options included;
    a process that cannot be re-executed goes on as it is. Setting ``GLIBC_TUNABLES`` to
    ``glibc.malloc.tcache_count=7`` keeps glibc's default."""
    tunables = malloc_tunables(dict(os.environ))
    if tunables is None or not _glibc() or not sys.executable or not getattr(sys, "orig_argv", None):
        return
    os.environ[TUNABLES] = tunables
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        os.execv(sys.executable, [sys.executable, *sys.orig_argv[1:]])
    except OSError:
        return


def quiet_until_ready() -> None:
    """Until :func:`ready`, SIGINT prints :data:`STARTING` and exits with status 130, instead of a
    traceback from inside whatever module was being imported. Only in the main thread, where
    Python can install signal handlers."""
    main = threading.current_thread() is threading.main_thread()
    if main and signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # an ignored one stays ignored
        signal.signal(signal.SIGINT, _stop)


def starting() -> None:
    """What a command does first (``python -m train...``): :func:`tuned_malloc`, then
    :func:`quiet_until_ready`."""
    tuned_malloc()
    _STARTED.set()
    quiet_until_ready()


def ready() -> None:
    """Hand SIGINT back to Python's default (``KeyboardInterrupt``), which a command catches itself.
    In a process started as a command, move every object made so far (the imported modules)
    to the collector's permanent generation: a full collection then scans only the run's own
    objects (about 0.1 s of a one-second walk otherwise, once the imports are torch's)."""
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is _stop:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if _STARTED.is_set():
        gc.freeze()
