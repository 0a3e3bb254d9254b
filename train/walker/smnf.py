r"""The sliding-mode neural field (SMNF) of thesis section 4.5, built from torchfield modules.

Three layers on the unit square ``[0, 1]^2``, which the Poincare region
``theta in [0, 0.4]``, ``theta_dot in [-0.4, 0]`` is rescaled onto by
``x = (theta / 0.4, -theta_dot / 0.4)`` (so ``x`` runs along the map's axes):

* input (eq. 4-5): the last Poincare point, vector-coded as a narrow Gaussian of unit mass at
  ``x(v_n)``, so that the input connection gives ``f_21(x) = w_21(|x - x(v_n)|)`` (eq. 4-6b) without
  snapping ``v_n`` to a cell; it changes only at heel strikes;
* representation (eq. 4-6a): a 17 x 17 Amari field with cells centred at ``(i + 1/2) / 17``,
  ``tau u' = -u + sum w_22 H(u) dx^2 + h + f_21``, Mexican-hat kernels, Heaviside firing;
* action (eq. 4-7): ``k_phi = sum W(x) u(x) / sum u(x)`` over the cells, with ``W`` the gain
  map. The potentials enter as a soft positive part, ``softplus(beta u) / beta`` (``beta = 10``
  per unit potential): it equals ``u`` above about ``0.3`` and vanishes below rest, so that
  the weights make an average, and it keeps the gain continuous while a heel strike moves the
  bump (with a hard ``[u]_+`` there is an instant with nothing to average, after the old bump
  has faded and before the new one has risen).

The coded input is a narrow Gaussian sampled at the cell centres, so near the square's edges
part of its mass falls outside the grid and the drive is weaker: its peak is about 3.2 to 3.5
inside, 2.9 at the thesis's start ``v0 = (0.02, -0.39)`` and 0.9 at the corners, where no cell
fires and the action node reads the field's faint remainder. Points beyond the map are clipped
to its edge.

``W`` is the map assigned cell for cell, ``W[i, j] = M[i, j]``: the thesis's choice, which puts
each value up to half a cell away from the node it was found at. Unwalkable nodes take their
nearest walkable value. The field starts at ``h + f_21(v_0)``, already holding the first input.

A map of ``n x n`` nodes at the same spacing (the wide map, ``n = 25``, over
``[0, 0.6] x [-0.6, 0]``) gives an ``n x n`` field over ``[0, (n - 1) / 16]^2`` in the same
units, so that cells, kernels and the coded input keep their sizes.

``lift`` raises ``W`` towards the largest walkable value within one node of each cell's node,
``W = (1 - lift) M + lift M_1`` (:func:`~train.walker.gainmap.neighbourhood_max`): with
``lift = 1`` the average over a bump does not fall below what the nodes under it need; at the
hand-set ``lift = 0``, ``W`` is the map. The action node is linear in ``W``, so the gain is the
same blend of the two readouts.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import torch

from plants import GainSchedule
from torchfield import CentroidDecoder, Connection, NeuralField, Sigmoid, ValueMapDecoder, VectorCoder
from torchfield.kernels import MexicanHat
from torchfield.validation import readable

from .gainmap import fill_unwalkable, load_map, neighbourhood_max
from .kmap import NODES, STEP

SPAN = (NODES - 1) * STEP  # 0.4: the shipped map's extent along each axis, the unit of the field's square


@dataclass(frozen=True)
class SMNFSettings:
    """The hand-set SMNF (distances in units of the unit square; one cell is 1/17 = 0.059).

    The input kernel raises a bump of about 6 to 13 cells above threshold (peak drive about 3,
    against a resting level of -1). The lateral kernel is weak (the thesis's "minor role of
    recurrence": excitation one cell wide, broad inhibition, each adding under 0.4 to the
    potential), so the field follows its input within a step and forgets old inputs.
    ``tau = 0.5`` s against steps of about 1 s: shorter makes the gain jump more at heel
    strikes, longer makes it lag (both measured in the README).

    ``firing_beta``: ``None`` fires by the Heaviside step (the thesis's field; its gradient is
    the sigmoid surrogate of steepness 10); a number fires by the smooth rate
    ``1 / (1 + exp(-firing_beta u))``, whose gradient is exact.

    ``lift`` in ``[0, 1]``: how far ``W`` is raised from the map towards its neighbourhood maxima
    (see the module docstring).

    Every setting is a finite number (kept as a float); the time constant, the widths and the
    two betas positive. A bad one raises ``ValueError`` naming it (``tau``, ...; from a file,
    :meth:`from_dict`, ``settings.tau``).
    """

    tau: float = 0.5
    rest: float = -1.0
    in_exc: float = 5.0
    in_exc_width: float = 0.1
    in_inh: float = 1.25
    in_inh_width: float = 0.3
    lat_exc: float = 10.0
    lat_exc_width: float = 0.06
    lat_inh: float = 10.0
    lat_inh_width: float = 0.3
    readout_beta: float = 10.0
    firing_beta: float | None = None
    lift: float = 0.0

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            if not (item.name == "firing_beta" and value is None):  # None: the Heaviside field
                object.__setattr__(self, item.name, _setting(item.name, value, item.name))

    @classmethod
    def from_dict(cls, settings: object) -> SMNFSettings:
        """The settings an object of fields names (a file's ``"settings"``); those left out keep
        their defaults. ``ValueError`` names an unknown field or a bad value."""
        if not isinstance(settings, dict):
            raise ValueError(f'"settings" must be an object of SMNFSettings fields, got {kind(settings)}')
        known = [item.name for item in fields(cls)]
        unknown = sorted(set(settings) - set(known))
        if unknown:
            raise ValueError(f'"settings" has unknown field(s) {", ".join(map(repr, unknown))}; '
                             f"the fields are {', '.join(known)}")
        return cls(**{name: value if name == "firing_beta" and value is None else
                      _setting(name, value, f"settings.{name}") for name, value in settings.items()})

    def to_dict(self) -> dict:
        return asdict(self)


POSITIVE = ("tau", "in_exc_width", "in_inh_width", "lat_exc_width", "lat_inh_width", "readout_beta", "firing_beta")


def _setting(name: str, value: object, label: str) -> float:
    """Setting ``name`` as a float, or ``ValueError`` naming it as ``label``."""
    shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"`{label}` must be a number, got {kind(value)} {shown}")
    try:
        number = float(value)
    except OverflowError:  # an integer beyond any float
        number = math.inf
    if not math.isfinite(number):
        raise ValueError(f"`{label}` must be a finite number, got {shown}")
    if name in POSITIVE and not number > 0:
        raise ValueError(f"`{label}` must be positive, got {shown}")
    if name == "lift" and not 0 <= number <= 1:
        raise ValueError(f"`{label}` must lie in [0, 1], got {shown}")
    return number


def kind(value: object) -> str:
    """What a JSON value is, in words."""
    names = {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}
    return names.get(type(value), "a number" if isinstance(value, (int, float)) else type(value).__name__)


class SMNF(GainSchedule):
    """The SMNF as a :class:`plants.GainSchedule`: state ``z`` is the representation layer, ``(B, n^2)``.

    Args:
        kmap: the ``(n, n)`` gain map (default: the shipped one, ``n = 17``); the state is ``(B, n^2)``.
        settings: time constant, resting level and kernel parameters (:class:`SMNFSettings`).
    """

    def __init__(self, kmap: torch.Tensor | None = None, settings: SMNFSettings | None = None) -> None:
        super().__init__()
        s = SMNFSettings() if settings is None else settings
        self.settings = s
        kmap = load_map() if kmap is None else torch.as_tensor(kmap)
        if kmap.ndim != 2 or kmap.shape[0] != kmap.shape[1] or kmap.shape[0] < 2:
            raise ValueError(f"`kmap` must be a square (n, n) map with n >= 2, got {tuple(kmap.shape)}")
        n = kmap.shape[0]
        self.nodes = n
        extent = (n - 1) / (NODES - 1)  # the map's side in units of the shipped map's span
        pitch = extent / n
        shape = (n, n)
        width = 0.5 * pitch
        # a Gaussian of unit mass: the input layer's "constant at one point", seen through a kernel
        self.coder = VectorCoder(shape, (0.0, 0.0), (extent, extent), mode="soft", width=width, centres="cells",
                                 amplitude=1.0 / (2 * math.pi * width**2))
        self.input = Connection(shape, MexicanHat(s.in_exc, s.in_exc_width, s.in_inh, s.in_inh_width),
                                spacing=pitch)
        firing = None if s.firing_beta is None else Sigmoid(beta=s.firing_beta)
        self.field = NeuralField(shape, MexicanHat(s.lat_exc, s.lat_exc_width, s.lat_inh, s.lat_inh_width),
                                 tau=s.tau, rest=s.rest, spacing=pitch, activation=firing,
                                 conv="sparse" if firing is None else "matrix")
        self.locate = CentroidDecoder(shape, (0.0, 0.0), (extent, extent), centres="cells")
        self.extent = extent
        kmap = kmap.to(torch.get_default_dtype())
        top = float(kmap.nan_to_num(nan=0.0).max())
        self.readout = ValueMapDecoder(fill_unwalkable(kmap), fallback=top)
        self.lifted = ValueMapDecoder(fill_unwalkable(neighbourhood_max(kmap, 1)), fallback=top)
        self.lift = torch.nn.Parameter(torch.tensor(float(s.lift)), requires_grad=False)  # tuned by search only
        self.state_size = n * n

    @staticmethod
    def rescale(v: torch.Tensor) -> torch.Tensor:
        """Poincare points ``(B, 2)`` onto the unit square along the map's axes."""
        return torch.stack([v[:, 0] / SPAN, -v[:, 1] / SPAN], dim=1)

    def context(self, v: torch.Tensor) -> torch.Tensor:
        """The input drive ``f_21`` ``(B, 289)`` for the Poincare points ``v``."""
        return self.input(self.coder(self.rescale(v))).flatten(1)

    def initial_state(self, v: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        return self.field.rest.flatten() + context

    def rate(self, z: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        shape = (-1, self.nodes, self.nodes)
        return self.field.derivative(z.reshape(shape), context.reshape(shape)).flatten(1)

    def gain(self, z: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        w = self.weights(z).reshape(-1, self.nodes, self.nodes)
        if not self.lift.requires_grad and readable(self.lift) and float(self.lift) == 0.0:
            return self.readout(w)  # the map itself (a trace takes the blend, the same map at lift 0)
        # linear in the map: one weighted mean over W = M + lift (M_1 - M); both share the fallback
        return self.readout.average(w, self.readout.values + self.lift * (self.lifted.values - self.readout.values))

    def weights(self, z: torch.Tensor) -> torch.Tensor:
        """The action node's weights: the soft positive part of the potentials, same shape as ``z``."""
        beta = self.settings.readout_beta
        x = beta * z  # softplus (linear above 20, as torch's), written out so that a compiled chunk fuses
        # it; the exponent is clamped so that the branch not taken has a finite gradient
        e = torch.exp(x.clamp(max=20.0))
        return torch.where(x > 20.0, x, torch.log1p(e)) / beta

    def centroid(self, z: torch.Tensor) -> torch.Tensor:
        """The action node's weighted centre of the field in Poincare coordinates, ``(B, 2)``."""
        x = self.locate(self.weights(z).reshape(-1, self.nodes, self.nodes))  # in units of SPAN
        return torch.stack([x[:, 0] * SPAN, -x[:, 1] * SPAN], dim=1)
