"""Benchmarks of torchfield against the tools users would otherwise pick: ``python -m bench``."""

import sys

if sys.argv[:1] == ["-m"]:  # `python -m bench...` starts as the commands do (train.runs.starting)
    from train.runs.starting import starting

    starting()
