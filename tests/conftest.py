"""Shared fixtures and test modules."""

import os
import signal

import pytest
import torch

import torchfield as tf

# the suite's many small shapes run the branch-free simulator eagerly: compiling each would cost
# a minute (tests/test_chunked.py compiles one on purpose); commands the tests start inherit it
os.environ.setdefault("TORCHFIELD_COMPILE", "0")

# under pytest-xdist each worker takes a share of the cores, so that workers do not oversubscribe them
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _WORKERS > 1:
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // _WORKERS))

# a suite started in the background of a non-interactive shell (`cmd &`, nohup) inherits SIGINT
# ignored, and Python then installs no KeyboardInterrupt handler, in itself or in the commands the
# Ctrl-C tests start; restore the usual handler so those tests test the commands, not the launcher
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture
def float64():
    """Build modules in float64 from the start, so parameters carry no float32 rounding."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(previous)


class LinearFeedback(torch.nn.Module):
    """A controller ``F = -gains . state``: any module with ``initial_state``/``act`` works as one."""

    def __init__(self):
        super().__init__()
        self.gains = torch.nn.Parameter(torch.tensor([-1.0, -30.0, -2.0, -5.0]))

    def initial_state(self, n):
        return None

    def act(self, state, observation):
        return tf.ControllerStep(-(observation @ self.gains), None, observation, observation)
