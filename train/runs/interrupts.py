"""Ctrl-C held back while a run writes its files, then delivered."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator


@contextlib.contextmanager
def deferred_interrupt() -> Iterator[None]:
    """Hold SIGINT back inside the block; if one came, raise ``KeyboardInterrupt`` once the block is done.

    For the last writes of a run (its checkpoint, parameters and summary): a second Ctrl-C
    while they are written waits for them instead of leaving some unwritten. Outside the main
    thread, where Python cannot install signal handlers, the block runs unprotected.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler if previous is None else previous)
    if held:
        raise KeyboardInterrupt
