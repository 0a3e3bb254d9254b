"""The optimal-gain map ``k_phi = M(theta0, theta_dot0)`` as a lookup, and the OSM controller's reading of it.

The map lives on the nodes ``theta0 = i h``, ``theta_dot0 = -j h`` (``h = 0.025``), indexed
``[i, j]``; nodes from which no gain walks hold NaN. The shipped map
(``train/walker/params/kmap.json``, 17 x 17 over ``[0, 0.4] x [-0.4, 0]``) is the output of
``python -m train.walker kmap``; the wide map (``params/kmap_wide.json``, 25 x 25 over
``[0, 0.6] x [-0.6, 0]``, the basin grid's region) that of ``kmap --nodes 25``. Both share the
node spacing, so the wide map's first 17 x 17 nodes are the shipped map's.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import nn

from torchfield.validation import readable

from .kmap import NODES, STEP

SHIPPED = Path(__file__).with_name("params") / "kmap.json"
WIDE = Path(__file__).with_name("params") / "kmap_wide.json"
READINGS = ("safe", "shift", "bilinear")


def load_map(path: str | Path | None = None, *, dtype: torch.dtype = torch.float64,
             nodes: int | None = NODES) -> torch.Tensor:
    """The ``(n, n)`` map from a ``kmap.json`` (default: the shipped one), NaN where nothing walks.

    ``nodes``: the ``n`` the file must have (default 17); ``None`` takes any square map of at
    least 2 x 2 nodes (the wide map).
    """
    path = SHIPPED if path is None else Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no gain map at {path}; run `python -m train.walker kmap --out DIR` "
                                "and pass DIR/kmap.json")
    size = "n" if nodes is None else str(nodes)
    expected = (f'expected JSON {{"kmap": {size} rows of {size} numbers (null where nothing walks)}}, '
                "as `python -m train.walker kmap` writes it")
    try:
        data = json.loads(path.read_text())
    except (ValueError, OSError) as err:  # not JSON, not text, unreadable
        raise ValueError(f"{path} is not a gain map ({type(err).__name__}: {err}); {expected}") from None
    rows = data.get("kmap") if isinstance(data, dict) else None
    n = nodes if nodes is not None else (len(rows) if isinstance(rows, list) and len(rows) >= 2 else -1)
    if not isinstance(rows, list) or len(rows) != n or not all(
            isinstance(row, list) and len(row) == n for row in rows):
        shape = (f"{len(rows)} rows" if isinstance(rows, list) else "no \"kmap\" list")
        raise ValueError(f"{path} is not a {size} x {size} gain map (it has {shape}); {expected}")
    if not all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for row in rows for v in row):
        raise ValueError(f"{path} holds a gain that is not a number or null; {expected}")
    kmap = torch.tensor([[float("nan") if v is None else float(v) for v in row] for row in rows], dtype=dtype)
    known = kmap[~torch.isnan(kmap)]
    if not bool(torch.isfinite(known).all()) or bool((known < 0).any()):
        raise ValueError(f"{path} holds an infinite or negative gain (a walking gain is a finite k >= 0, "
                         f"or null); {expected}")
    if known.numel() == 0:
        raise ValueError(f"{path} has no walkable node (every gain is null); {expected}")
    return kmap


def fill_unwalkable(kmap: torch.Tensor) -> torch.Tensor:
    """The map with each NaN node replaced by its nearest walkable node's value (the larger on ties).

    From those nodes nothing walks, so no gain is right there; the nearest walkable value keeps
    an average over a neighbourhood that straddles the boundary from being pulled up or down.
    """
    walkable = torch.isfinite(kmap)
    if not bool(walkable.any()):
        raise ValueError("the gain map has no walkable node")
    i, j = torch.meshgrid(torch.arange(kmap.shape[0]), torch.arange(kmap.shape[1]), indexing="ij")
    nodes = torch.stack([i.flatten(), j.flatten()], dim=1).to(kmap.dtype)
    good = nodes[walkable.flatten()]
    values = kmap.flatten()[walkable.flatten()]
    d = torch.cdist(nodes, good)
    nearest = d <= d.min(dim=1, keepdim=True).values + 1e-9
    fill = torch.where(nearest, values.expand_as(d), torch.full_like(d, -torch.inf)).max(dim=1).values
    return torch.where(walkable.flatten(), kmap.flatten(), fill).reshape(kmap.shape)


def neighbourhood_max(kmap: torch.Tensor, radius: int) -> torch.Tensor:
    """``M'[i, j] = max`` of the walkable values within ``radius`` nodes of ``(i, j)`` (a square of
    side ``2 radius + 1``), NaN where none walks; ``radius = 0`` returns the map.

    A reading that averages ``M'`` over a neighbourhood of ``v`` is then at least as high as the
    largest value any node within ``radius`` of that neighbourhood needs, as the ``"safe"``
    reading of :class:`GainMap` is over one cell.
    """
    if isinstance(radius, bool) or not isinstance(radius, int) or radius < 0:
        raise ValueError(f"`radius` must be an integer >= 0 (nodes), got {radius!r}")
    if radius == 0:
        return kmap.clone()
    padded = kmap.nan_to_num(nan=-torch.inf)[None, None]
    out = torch.nn.functional.max_pool2d(padded, 2 * radius + 1, stride=1, padding=radius)[0, 0]
    return torch.where(torch.isinf(out), torch.full_like(out, float("nan")), out)


class GainMap(nn.Module):
    r"""Read the gain map at Poincare points ``v = (theta+, theta_dot+)``.

    Let ``(p, q) = (theta / h, -theta_dot / h)`` be ``v`` in node units, clamped to the map.

    * ``"safe"`` (default): the largest walkable value at the four nodes of the grid cell that
      holds ``(p, q)``. The gain is then at least what any corner of the cell needs, whichever
      way the map slopes. Unwalkable corners are left out; if all four are, the map's maximum.
    * ``"shift"``: the thesis's reading, bilinear interpolation at ``v + (h/2, -h/2)``, i.e. at
      ``(p + 1/2, q + 1/2)``. It is safe only where the map rises with ``theta0`` and as
      ``theta_dot0`` falls; the shipped map falls with ``theta0``, so there it reads low.
    * ``"bilinear"``: plain bilinear interpolation at ``(p, q)``.

    Interpolation treats unwalkable nodes as their nearest walkable value (:func:`fill_unwalkable`).

    Shape: ``(B, 2) -> (B,)``; piecewise constant (``"safe"``) or piecewise bilinear in ``v``.
    """

    def __init__(self, kmap: torch.Tensor | None = None, *, reading: str = "safe") -> None:
        super().__init__()
        if reading not in READINGS:
            raise ValueError(f"`reading` must be one of {READINGS}, got {reading!r}")
        kmap = load_map() if kmap is None else torch.as_tensor(kmap)
        if kmap.ndim != 2 or min(kmap.shape) < 2:
            raise ValueError(f"`kmap` must be an (n, m) map indexed [theta0, theta_dot0] with n, m >= 2 "
                             f"(the shipped one is ({NODES}, {NODES})), got {tuple(kmap.shape)}")
        self.reading = reading
        self.register_buffer("kmap", kmap.detach().clone())
        self.register_buffer("filled", fill_unwalkable(self.kmap))
        # where all four corners of a cell are unwalkable: the map's largest gain
        self.register_buffer("fallback", self.kmap.nan_to_num(nan=-torch.inf).max())

    def forward(self, v: torch.Tensor) -> torch.Tensor:
        if v.ndim != 2 or v.shape[1] != 2:
            raise ValueError(f"`v` must have shape (B, 2) for (theta+, theta_dot+), got {tuple(v.shape)}")
        v = v.to(self.kmap.dtype)
        if readable(v) and not bool(torch.isfinite(v).all()):  # traced (a compiled chunk), rows are checked there
            raise ValueError("`v` holds NaN or infinite Poincare points; a fallen walker has no gain to read")
        n, m = self.kmap.shape
        p = (v[:, 0] / STEP).clamp(0, n - 1)
        q = (-v[:, 1] / STEP).clamp(0, m - 1)
        if self.reading == "shift":
            return self._bilinear((p + 0.5).clamp(max=n - 1), (q + 0.5).clamp(max=m - 1))
        if self.reading == "bilinear":
            return self._bilinear(p, q)
        best = self._cell_max(p, q)
        return torch.where(torch.isnan(best), self.fallback, best)

    def cell_max(self, v: torch.Tensor) -> torch.Tensor:
        """The ``"safe"`` reading at Poincare points ``v`` ``(B, 2)``, NaN where no corner of the cell walks."""
        n, m = self.kmap.shape
        return self._cell_max((v[:, 0] / STEP).clamp(0, n - 1), (-v[:, 1] / STEP).clamp(0, m - 1))

    def _cell_max(self, p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        i0, j0 = self._cell(p, self.kmap.shape[0]), self._cell(q, self.kmap.shape[1])
        corners = torch.stack([self.kmap[i0 + a, j0 + b] for a in (0, 1) for b in (0, 1)], dim=1)
        best = corners.nan_to_num(nan=-torch.inf).max(dim=1).values
        return torch.where(torch.isinf(best), torch.full_like(best, float("nan")), best)

    @staticmethod
    def _cell(p: torch.Tensor, nodes: int) -> torch.Tensor:
        """Index of the cell's lower node along an axis of ``nodes`` nodes (the top node belongs to
        the last cell)."""
        return p.detach().floor().long().clamp(max=nodes - 2)

    def _bilinear(self, p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        i0, j0 = self._cell(p, self.kmap.shape[0]), self._cell(q, self.kmap.shape[1])
        a, b = p - i0, q - j0
        m = self.filled
        return ((1 - a) * (1 - b) * m[i0, j0] + a * (1 - b) * m[i0 + 1, j0]
                + (1 - a) * b * m[i0, j0 + 1] + a * b * m[i0 + 1, j0 + 1])

    def extra_repr(self) -> str:
        return f"reading={self.reading!r}, walkable_nodes={int(torch.isfinite(self.kmap).sum())}"
