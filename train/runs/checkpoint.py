"""Atomic, self-checking checkpoints: a SHA-256 digest over the content, read with ``weights_only=True``.

A checkpoint file is one header line and the ``torch.save`` bytes of the payload::

    torchfield-checkpoint-2 sha256=<64 hex digits of the SHA-256 of the bytes after this line>\n
    <torch.save bytes>

The digest covers every byte after the header and the header is checked character by
character, so a flipped byte anywhere in the file is refused before anything is unpickled.
"""

from __future__ import annotations

import collections
import hashlib
import io
import pickle
import re
import zipfile
from pathlib import Path

import torch

from .report import write_atomically

FORMAT = "torchfield-train-1"
MAGIC = b"torchfield-checkpoint-2 sha256="
HEADER = len(MAGIC) + 64 + 1  # magic, hex digest, newline


class CheckpointError(ValueError):
    """A checkpoint that is missing, truncated, corrupt, or from a different run configuration."""


# what ``torch.load(..., weights_only=True)`` reads back, by exact type: a subclass (numpy's
# float64 is a float, a defaultdict a dict) is pickled by its own class, which it refuses
_LEAVES = (type(None), bool, int, float, complex, str, bytes, torch.Tensor, torch.nn.Parameter,
           torch.Size, torch.dtype, torch.device)
_CONTAINERS = (dict, collections.OrderedDict, list, tuple, set)
_ANSI = re.compile(r"\x1b\[[0-?]*[ -/]*[@-~]")  # the colour codes torch's unpickler puts in its message


def check_payload(payload: object, name: str = "payload") -> None:
    """Raise ``TypeError`` naming ``payload`` and the key path of the first value a
    ``weights_only`` load would refuse (a module, a function, any other object): a checkpoint
    that saves but can never be loaded back would lose the run."""
    if type(payload) not in (dict, collections.OrderedDict):
        raise TypeError(f"`{name}` must be a dict, got {type(payload).__name__}")
    _walk(payload, name, set())


def _walk(value: object, where: str, seen: set[int]) -> None:
    kind = type(value)
    if kind in _LEAVES:
        return
    if kind not in _CONTAINERS:
        hint = "; save its state_dict() instead" if isinstance(value, torch.nn.Module) else ""
        raise TypeError(
            f"`payload` holds a {kind.__module__}.{kind.__qualname__} at {where}, which "
            "torch.load(weights_only=True) cannot read back; a checkpoint may hold only tensors, numbers, "
            f"strings, None and lists, tuples and dicts of them{hint}")
    if id(value) in seen:
        raise TypeError(f"`payload` refers to itself at {where}; a checkpoint must be a tree of plain values")
    seen.add(id(value))
    if kind in (dict, collections.OrderedDict):
        for key, item in value.items():
            _walk(key, f"{where} (a key)", seen)
            _walk(item, f"{where}[{key!r}]", seen)
    else:
        for i, item in enumerate(value):
            _walk(item, f"{where}[{i}]", seen)
    seen.discard(id(value))


def encode(payload: dict) -> bytes:
    """The bytes of a checkpoint file holding ``payload``: the digest header, then ``torch.save``'s bytes.

    Raises:
        TypeError: ``payload`` holds something a ``weights_only`` load refuses (see :func:`check_payload`).
    """
    check_payload(payload)
    buffer = io.BytesIO()
    torch.save({"format": FORMAT, **payload}, buffer)
    body = buffer.getvalue()
    return MAGIC + hashlib.sha256(body).hexdigest().encode("ascii") + b"\n" + body


def save_checkpoint(path: str | Path, payload: dict) -> None:
    """Write ``payload`` (tensors, numbers, strings, lists, dicts) atomically to ``path``.

    Anything else (a module, a function, a numpy scalar, any other object) raises ``TypeError``
    naming ``payload`` and where it holds it, before anything is written: ``load_checkpoint``
    reads with ``weights_only=True`` and could never read it back.

    The file is written beside ``path`` under a name unique to this process and call, flushed
    to disk, then renamed over ``path`` (and the folder synced), so an interrupted write never
    leaves a half-written checkpoint behind and two writers never share a temporary file.
    """
    write_atomically(path, encode(payload))


def save_weights(path: str | Path, state: dict) -> Path:
    """Write a module's ``state_dict`` atomically as a plain ``torch.save`` file (what
    ``module.load_state_dict(torch.load(path, weights_only=True))`` reads back)."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    return write_atomically(path, buffer.getvalue())


def _corrupt(path: Path, why: str) -> CheckpointError:
    return CheckpointError(f"checkpoint {path} is truncated, corrupt or unsafe to load ({why}); "
                           "delete it to start afresh, or restore a good copy")


def decode(data: bytes, path: Path) -> dict:
    """The payload in a checkpoint file's bytes, after its digest is checked (no code runs)."""
    digest = data[len(MAGIC):HEADER - 1]
    if not data.startswith(MAGIC):
        if data.startswith(b"PK"):
            raise CheckpointError(f"{path} is not a torchfield training checkpoint (no {MAGIC[:-8].decode()} "
                                  "header; a plain torch.save file or one from an older version)")
        raise _corrupt(path, "no torchfield checkpoint header")
    if len(data) < HEADER or data[HEADER - 1:HEADER] != b"\n" or not all(c in b"0123456789abcdef" for c in digest):
        raise _corrupt(path, "damaged header")
    body = data[HEADER:]
    if hashlib.sha256(body).hexdigest().encode("ascii") != digest:
        raise _corrupt(path, "its SHA-256 digest does not match its content")
    try:
        payload = torch.load(io.BytesIO(body), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, zipfile.BadZipFile, EOFError, RuntimeError, OSError, ValueError) as err:
        text = _ANSI.sub("", str(err)).strip()
        first = text.splitlines()[0].strip() if text else type(err).__name__
        raise _corrupt(path, first) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a torchfield training checkpoint (format {FORMAT!r})")
    return payload


def load_checkpoint(path: str | Path, *, config: dict | None = None) -> dict:
    """Read a checkpoint safely (digest checked, then ``weights_only=True``: no code runs) and check it fits ``config``.

    Raises:
        CheckpointError: the file is missing, truncated or corrupt (any changed byte), not a
            torchfield checkpoint, or was written by a run whose configuration differs from ``config``.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}; start without --resume to begin a new run")
    try:
        data = path.read_bytes()
    except OSError as err:
        raise CheckpointError(f"checkpoint {path} cannot be read ({err.strerror or err})") from None
    payload = decode(data, path)
    if config is not None and payload.get("config") != config:
        saved = payload.get("config") or {}
        diff = sorted(k for k in set(saved) | set(config) if saved.get(k) != config.get(k))
        raise CheckpointError(
            f"checkpoint {path} was written by a different configuration (differs in: {', '.join(diff)}); "
            "rerun with the original settings or start a new run in another --out folder"
        )
    return payload


_CONTENT = (("config", dict), ("generation", int), ("trainer", dict), ("module", dict), ("rng", torch.Tensor))


def check_content(payload: dict, path: str | Path) -> None:
    """Refuse a training checkpoint whose digest is good but whose content is not a run's: a
    missing or mistyped entry, a negative generation, an RNG state that is not a byte vector,
    or a NaN in the trainer's or the module's tensors (evolution keeps a diverged individual's
    fitness as ``-inf``, never NaN).

    Raises:
        CheckpointError: naming the file and the first fault.
    """
    def bad(why: str) -> CheckpointError:
        return CheckpointError(f"checkpoint {path} has a valid digest but not a training run's content ({why}); "
                               "delete it to start afresh, or restore a good copy")

    for key, kind in _CONTENT:
        if key not in payload:
            raise bad(f"no {key!r}")
        value = payload[key]
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise bad(f"{key!r} is a {type(value).__name__}, not a {kind.__name__}")
    generation = payload["generation"]
    if generation < 0:
        raise bad(f"generation {generation}")
    rng = payload["rng"]
    if rng.dtype != torch.uint8 or rng.ndim != 1:
        raise bad(f"'rng' is a {str(rng.dtype).removeprefix('torch.')} tensor of shape {tuple(rng.shape)}, "
                  "not torch's byte-vector RNG state")
    for key in ("trainer", "module"):
        where = _first_nan(payload[key], key)
        if where is not None:
            raise bad(f"NaN in {where}")


def _first_nan(value: object, where: str) -> str | None:
    if isinstance(value, torch.Tensor):
        return where if value.is_floating_point() and bool(torch.isnan(value).any()) else None
    if isinstance(value, float):
        return where if value != value else None
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, (list, tuple)) else ()
    for key, item in items:
        found = _first_nan(item, f"{where}[{key!r}]")
        if found is not None:
            return found
    return None
