"""A command's first second: Ctrl-C before its own handling is in place stops it with one line."""

from __future__ import annotations

import signal
import sys
import threading

STARTING = "interrupted: stopped (Ctrl-C) while starting; nothing was run"
INTERRUPTED = 130  # the shell's status for a process stopped by SIGINT (128 + 2)


def _stop(signum: int, frame: object) -> None:
    print(STARTING, file=sys.stderr)
    raise SystemExit(INTERRUPTED)


def quiet_until_ready() -> None:
    """Until :func:`ready`, SIGINT prints :data:`STARTING` and exits with status 130, instead of a
    traceback from inside whatever module was being imported. Only in the main thread, where
    Python can install signal handlers."""
    main = threading.current_thread() is threading.main_thread()
    if main and signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # an ignored one stays ignored
        signal.signal(signal.SIGINT, _stop)


def ready() -> None:
    """Hand SIGINT back to Python's default (``KeyboardInterrupt``), which a command catches itself."""
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is _stop:
        signal.signal(signal.SIGINT, signal.default_int_handler)
