"""Training for torchfield controllers: batched problems (``problem``), search algorithms (``haea``,
``simple_ea``, ``cmaes``), backprop through the rollout (``bptt``) and one run manager for all of
them (``runner``); :func:`fit` is all of it in one call. The thesis's experiments are
``train.cartpole`` (chapter 3) and ``train.walker`` (chapter 4)."""

import sys

if sys.argv[:1] == ["-m"]:  # a command starting (`python -m train...`): allocator tuned, Ctrl-C one line
    from .starting import starting

    starting()

from .fit import FitResult, fit  # noqa: E402

__all__ = ["FitResult", "fit"]
