"""The explorer's menu of architectures: a few made here, and the JSON presets of a folder.

* ``one field``: a field of 100 cells with a stimulus, lateral interactions and noise: a
  peak forms over the stimulus and holds;
* ``two layers``: an excitatory field ``u`` and an inhibitory field ``v`` that ``u`` drives
  and that feeds back on ``u``: two stimuli compete and one peak wins;
* ``2D field``: a 50 x 50 field with two stimuli, local excitation and global inhibition.

``menu(folder)`` adds every ``*.json`` file of ``folder`` (cosivina's presets, or a user's own),
by file name; a file is read when it is chosen.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch

from .. import dft

F64 = torch.float64


def one_field(n: int = 100) -> dft.Architecture:
    """A one-layer field of ``n`` cells: a stimulus, the field, its lateral interactions, noise."""
    return dft.Architecture([
        dft.GaussStimulus1D("stimulus", size=[1, n], sigma=5.0, amplitude=7.0, position=n / 2, dtype=F64),
        dft.NeuralField("field u", size=[1, n], tau=20.0, h=-5.0, beta=4.0, dtype=F64),
        dft.LateralInteractions1D("u -> u", size=[1, n], sigmaExc=5.0, amplitudeExc=15.0, sigmaInh=12.5,
                                  amplitudeInh=10.0, amplitudeGlobal=-0.1, dtype=F64),
        dft.NormalNoise("noise", size=[1, n], amplitude=1.0, dtype=F64),
    ], {"field u": [("stimulus", ""), ("u -> u", "output"), ("noise", "")], "u -> u": [("field u", "output")]})


def two_layers(n: int = 100) -> dft.Architecture:
    """An excitatory field ``u`` and an inhibitory field ``v`` over ``n`` cells, two stimuli on ``u``."""
    return dft.Architecture([
        dft.GaussStimulus1D("stimulus A", size=[1, n], sigma=5.0, amplitude=6.0, position=0.3 * n, dtype=F64),
        dft.GaussStimulus1D("stimulus B", size=[1, n], sigma=5.0, amplitude=5.5, position=0.7 * n, dtype=F64),
        dft.NeuralField("field u", size=[1, n], tau=20.0, h=-5.0, beta=4.0, dtype=F64),
        dft.NeuralField("field v", size=[1, n], tau=5.0, h=-5.0, beta=4.0, dtype=F64),
        dft.GaussKernel1D("u -> u", size=[1, n], sigma=5.0, amplitude=20.0, dtype=F64),
        dft.GaussKernel1D("u -> v", size=[1, n], sigma=5.0, amplitude=20.0, dtype=F64),
        dft.GaussKernel1D("v -> u", size=[1, n], sigma=30.0, amplitude=-30.0, dtype=F64),
        dft.NormalNoise("noise u", size=[1, n], amplitude=1.0, dtype=F64),
    ], {"field u": [("stimulus A", ""), ("stimulus B", ""), ("u -> u", "output"), ("v -> u", "output"),
                    ("noise u", "")],
        "field v": [("u -> v", "output")],
        "u -> u": [("field u", "output")], "u -> v": [("field u", "output")], "v -> u": [("field v", "output")]})


def field_2d(n: int = 50) -> dft.Architecture:
    """An ``n`` x ``n`` field with two stimuli, a Gaussian excitation and global inhibition."""
    return dft.Architecture([
        dft.GaussStimulus2D("stimulus A", size=[n, n], sigmaY=3.0, sigmaX=3.0, amplitude=6.0, positionY=0.3 * n,
                            positionX=0.35 * n, dtype=F64),
        dft.GaussStimulus2D("stimulus B", size=[n, n], sigmaY=3.0, sigmaX=3.0, amplitude=5.0, positionY=0.7 * n,
                            positionX=0.6 * n, dtype=F64),
        dft.NeuralField("field u", size=[n, n], tau=20.0, h=-5.0, beta=4.0, dtype=F64),
        dft.GaussKernel2D("u -> u", size=[n, n], sigmaY=3.0, sigmaX=3.0, amplitude=25.0, dtype=F64),
        dft.SumDimension("sum u", size=[1, 1], sumDimensions=[1, 2], amplitude=-0.05, dtype=F64),
    ], {"field u": [("stimulus A", ""), ("stimulus B", ""), ("u -> u", "output"), ("sum u", "output")],
        "u -> u": [("field u", "output")], "sum u": [("field u", "output")]})


BUILT: dict[str, Callable[[], dft.Architecture]] = {"one field": one_field, "two layers": two_layers,
                                                    "2D field": field_2d}


def menu(folder: str | Path | None = None) -> dict[str, Callable[[], dft.Architecture]]:
    """The architectures made here, then each ``*.json`` of ``folder`` by its file name.

    Raises:
        ValueError: ``folder`` is not a folder.
    """
    found = dict(BUILT)
    if folder is not None:
        folder = Path(folder)
        if not folder.is_dir():
            raise ValueError(f"`--presets` must be a folder of JSON presets, got {str(folder)!r}")
        for path in sorted(folder.glob("*.json")):
            found[path.stem] = lambda path=path: dft.load(path, dtype=F64)
    return found
