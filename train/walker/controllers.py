"""The chapter-4 controllers by name: each is a :class:`plants.SwingLegPD` with its own gain law.

* ``sf``: Wisse's state feedback, constant ``k_phi = 100``.
* ``osm``: optimized sliding mode, the gain map read at each heel strike (safe cell reading).
* ``osm-shift``: the same with the thesis's literal reading, ``M(v + [h/2, -h/2])`` interpolated.
* ``smnf``: the sliding-mode neural field with the hand-set :class:`SMNFSettings`.
* ``smnf-tuned``: the SMNF with the settings tuned by ``python -m train.walker tune``
  (shipped in ``train/walker/params/smnf_tuned.json``).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from plants import SimplestWalker, SwingLegPD

from .gainmap import GainMap, load_map
from .kmap import GAMMA
from .smnf import SMNF, SMNFSettings

NAMES = ("sf", "osm", "osm-shift", "smnf", "smnf-tuned")
COMPARED = ("sf", "osm", "smnf", "smnf-tuned")  # the thesis's comparison; osm-shift is reported beside it
SF_GAIN = 100.0
TUNED = Path(__file__).with_name("params") / "smnf_tuned.json"


def load_tuned(path: str | Path | None = None) -> SMNFSettings:
    """The tuned SMNF's settings (default: the shipped ones)."""
    path = TUNED if path is None else Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no tuned SMNF settings at {path}; run `python -m train.walker tune`")
    return SMNFSettings(**json.loads(path.read_text())["settings"])


def hip(name: str, kmap: torch.Tensor | None = None, settings: SMNFSettings | None = None) -> SwingLegPD:
    """The swing-leg law of controller ``name`` (one of :data:`NAMES`); ``kmap`` defaults to the
    shipped map, ``settings`` overrides an SMNF's."""
    if name not in NAMES:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(NAMES)}")
    if name == "sf":
        return SwingLegPD(SF_GAIN)
    kmap = load_map() if kmap is None else kmap
    if name in ("osm", "osm-shift"):
        return SwingLegPD(GainMap(kmap, reading="safe" if name == "osm" else "shift"))
    if settings is None:
        settings = SMNFSettings() if name == "smnf" else load_tuned()
    return SwingLegPD(SMNF(kmap, settings))


def walker(name: str, kmap: torch.Tensor | None = None, settings: SMNFSettings | None = None) -> SimplestWalker:
    """The walker on the chapter's slope (gamma = 0.004) with controller ``name``."""
    return SimplestWalker(gamma=GAMMA, hip=hip(name, kmap, settings))
