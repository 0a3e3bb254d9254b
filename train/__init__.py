"""Training for torchfield controllers, in rooms: ``train.search`` (the population searches
and backprop through time), ``train.problems`` (problems, parameter spaces, rollouts,
fitness, the Gymnasium and EvoTorch adapters) and ``train.runs`` (the run loop, folders,
checkpoints, reports, signals, TensorBoard, Ray, the commands' parser); :func:`fit` is all of
it in one call. The experiments are ``train.cartpole`` (the thesis's chapter 3),
``train.walker`` (chapter 4) and ``train.pendulum`` (Gymnasium's Pendulum)."""

import sys

if sys.argv[:1] == ["-m"]:  # a command starting (`python -m train...`): allocator tuned, Ctrl-C one line
    from .runs.starting import starting

    starting()

from .fit import FitResult, fit  # noqa: E402

__all__ = ["FitResult", "fit"]
