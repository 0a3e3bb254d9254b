"""The chapter-4 controllers by name: each is a :class:`plants.SwingLegPD` with its own gain law.

* ``sf``: Wisse's state feedback, constant ``k_phi = 100``.
* ``osm``: optimized sliding mode, the gain map read at each heel strike (safe cell reading).
* ``osm-shift``: the same with the thesis's literal reading, ``M(v + [h/2, -h/2])`` interpolated.
* ``smnf``: the sliding-mode neural field with the hand-set :class:`SMNFSettings`.
* ``smnf-tuned``: the SMNF with the settings tuned by ``python -m train.walker tune``
  (shipped in ``train/walker/params/smnf_tuned.json``).
* ``osm-wide``: ``osm`` on the wide map (``params/kmap_wide.json``: 25 x 25 nodes over the basin
  grid's region ``[0, 0.6] x [-0.6, 0]``, the same spacing), so that starts beyond the 17 x 17
  map read a gain measured there instead of the map's edge.
* ``smnf-wide``: the SMNF on the wide map, with the settings (its ``lift`` of ``W`` towards the
  neighbourhood maxima among them) in ``params/smnf_wide.json``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path

import torch

from plants import SimplestWalker, SwingLegPD

from .gainmap import WIDE, GainMap, load_map
from .kmap import GAMMA
from .smnf import SMNF, SMNFSettings, kind

NAMES = ("sf", "osm", "osm-shift", "smnf", "smnf-tuned", "osm-wide", "smnf-wide")
COMPARED = ("sf", "osm", "smnf", "smnf-tuned")  # the thesis's comparison; osm-shift is reported beside it
WIDE_NAMES = ("osm-wide", "smnf-wide")  # the controllers that read the wide map
SMNF_NAMES = ("smnf", "smnf-tuned", "smnf-wide")  # the controllers whose settings are SMNFSettings
SF_GAIN = 100.0
TUNED = Path(__file__).with_name("params") / "smnf_tuned.json"
TUNED_WIDE = Path(__file__).with_name("params") / "smnf_wide.json"


def load_tuned(path: str | Path | None = None) -> SMNFSettings:
    """The tuned SMNF's settings (default: the shipped ones).

    The file is a JSON object whose ``"settings"`` object names fields of :class:`SMNFSettings`
    (those left out keep their defaults), each a finite number; the time constant, the widths
    and ``readout_beta`` positive.

    Raises:
        FileNotFoundError: there is no file at ``path``.
        ValueError: the file cannot be read as such settings; the message names the file and
            what is wrong.
    """
    path = TUNED if path is None else Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no tuned SMNF settings at {path}; run `python -m train.walker tune`")

    def bad(what: str) -> ValueError:
        return ValueError(f"tuned SMNF settings {path}: {what}; rerun `python -m train.walker tune` "
                          "or restore the shipped file")

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise bad("not UTF-8 text") from None
    except ValueError as err:  # JSONDecodeError, or an integer too long to convert
        raise bad(f"not JSON ({err})") from None
    if not isinstance(data, dict) or "settings" not in data:
        raise bad(f'must be a JSON object with a "settings" object, got {kind(data)}'
                  + (f" with keys {sorted(data)}" if isinstance(data, dict) else ""))
    try:
        return SMNFSettings.from_dict(data["settings"])
    except ValueError as err:
        raise bad(str(err)) from None


def default_map(name: str) -> torch.Tensor | None:
    """The map controller ``name`` reads by default: the wide map for :data:`WIDE_NAMES`, the
    shipped 17 x 17 map for the others that read one, ``None`` for ``sf``."""
    if name not in NAMES:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(NAMES)}")
    if name == "sf":
        return None
    return load_map(WIDE, nodes=None) if name in WIDE_NAMES else load_map()


def hip(name: str, kmap: torch.Tensor | None = None, settings: SMNFSettings | None = None) -> SwingLegPD:
    """The swing-leg law of controller ``name`` (one of :data:`NAMES`); ``kmap`` defaults to
    :func:`default_map`, ``settings`` overrides an SMNF's."""
    if name not in NAMES:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(NAMES)}")
    if settings is not None and name not in SMNF_NAMES:
        raise ValueError(f"`settings` are an SMNF's; controller {name!r} has none (one of {', '.join(SMNF_NAMES)})")
    if name == "sf":
        return SwingLegPD(SF_GAIN)
    kmap = default_map(name) if kmap is None else kmap
    if name in ("osm", "osm-shift", "osm-wide"):
        return SwingLegPD(GainMap(kmap, reading="shift" if name == "osm-shift" else "safe"))
    if settings is None:
        settings = shipped_settings(name)
    return SwingLegPD(SMNF(kmap, settings))


def shipped_settings(name: str) -> SMNFSettings | None:
    """The settings controller ``name`` walks with by default (``None`` for a controller without any)."""
    if name not in NAMES:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(NAMES)}")
    return {"smnf": SMNFSettings, "smnf-tuned": load_tuned,
            "smnf-wide": lambda: load_tuned(TUNED_WIDE)}.get(name, lambda: None)()


def settings_hash(settings: SMNFSettings | None) -> str | None:
    """A short digest of ``settings`` (``None`` for none), to tell results of different settings apart."""
    if settings is None:
        return None
    return hashlib.sha256(json.dumps(asdict(settings), sort_keys=True).encode()).hexdigest()[:16]


def walker(name: str, kmap: torch.Tensor | None = None, settings: SMNFSettings | None = None) -> SimplestWalker:
    """The walker on the chapter's slope (gamma = 0.004) with controller ``name``."""
    return SimplestWalker(gamma=GAMMA, hip=hip(name, kmap, settings))
