r"""Hip-torque laws for the simplest walker: Wisse's swing-leg PD over a gain law.

A gain law says what swing-leg gain ``k >= 0`` acts at each instant. Every law has the same
four parts, in the manner of a hybrid system's discrete and continuous state:

* ``context(v)``: what the law holds over a step, from the Poincare point ``v`` at which the
  step starts (``(B, 2) -> (B, C)``); re-read at each heel strike when ``rereads`` is true;
* ``initial_state(v, c)``: the law's own continuous state ``z`` ``(B, S)`` at the start;
* ``rate(z, c)``: ``dz/dt`` between heel strikes (``z`` passes through impacts unchanged);
* ``gain(z, c)``: the gain ``(B,)`` now.

Stateless laws (a constant gain, a per-strike policy) have ``state_size = 0``; their gain is
their context, constant over a step.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable

import torch
from torch import nn


def safe_sqrt(k: torch.Tensor) -> torch.Tensor:
    """``sqrt(k)`` for gains ``k >= 0``, with a zero (not infinite) derivative at ``k = 0``, so that a
    gain of exactly zero (the passive walker, a map node that needs no gain) keeps gradients finite."""
    positive = k > 0
    return torch.where(positive, torch.sqrt(torch.where(positive, k, torch.ones_like(k))), torch.zeros_like(k))


class GainLaw(nn.Module):
    """The protocol every gain law follows (see the module docstring). Shapes: ``v`` ``(B, 2)``,
    context ``(B, C)``, state ``z`` ``(B, state_size)``, gains ``(B,)``."""

    state_size: int = 0
    rereads: bool = True
    groups: int = 1  # > 1: the law holds one parameter set per block of rows, and sees whole blocks only

    def context(self, v: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def initial_state(self, v: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        return v.new_zeros(v.shape[0], 0)

    def rate(self, z: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        return z.new_zeros(z.shape[0], 0)

    def gain(self, z: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        return context[:, 0]


class ConstantGain(GainLaw):
    """A fixed gain ``k``: a number, or a ``(B,)`` tensor with one gain per walker (keep its graph
    to differentiate with respect to it). Never re-read."""

    rereads = False

    def __init__(self, k: float | torch.Tensor) -> None:
        super().__init__()
        k = k if isinstance(k, torch.Tensor) else torch.tensor(float(k))
        if not torch.is_floating_point(k) or k.ndim > 1:
            raise ValueError(f"`k_phi` must be a float or a (B,) float tensor, got {k!r}")
        if bool((k.detach() < 0).any()) or not bool(torch.isfinite(k.detach()).all()):
            raise ValueError(f"`k_phi` must be finite and >= 0, got {k.detach().tolist()}")
        self.register_buffer("k", k, persistent=False)  # a buffer, so that a compiled chunk takes its values

    def context(self, v: torch.Tensor) -> torch.Tensor:
        k = self.k.to(v.dtype)
        return (k.expand(v.shape[0]) if k.ndim == 0 else k)[:, None]

    def extra_repr(self) -> str:
        return f"k={self.k.tolist() if self.k.ndim == 0 else 'per-sample'}"


class StrikePolicy(GainLaw):
    """A gain chosen at each heel strike by ``policy(v) -> (B,)`` from the new Poincare point
    (the OSM controller reads its gain map this way) and held over the step; negative
    gains are clamped to zero."""

    def __init__(self, policy: Callable[[torch.Tensor], torch.Tensor]) -> None:
        super().__init__()
        self.policy = policy

    def context(self, v: torch.Tensor) -> torch.Tensor:
        k = self.policy(v)
        if k.shape != v.shape[:1]:
            raise ValueError(f"the `k_phi` policy must return shape ({v.shape[0]},), got {tuple(k.shape)}")
        return k.clamp(min=0.0)[:, None]


class GainSchedule(GainLaw):
    r"""A swing-leg gain with its own state ``z``, integrated with the walker.

    Between heel strikes ``dz/dt = rate(z, c)`` and the gain is ``k = gain(z, c)`` at every
    instant (negative values are clamped to zero); ``c = context(v)`` is recomputed from the
    Poincare point at the start and after each heel strike. A neural-field gain (the SMNF of
    thesis section 4.5) is one: ``z`` is the field, ``c`` its input.

    Subclasses set ``state_size`` and implement all four methods.
    """

    def initial_state(self, v: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def rate(self, z: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def gain(self, z: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError


def as_gain_law(k_phi: float | torch.Tensor | Callable[[torch.Tensor], torch.Tensor] | GainLaw) -> GainLaw:
    """A gain law from what a user passes: a law as is, a callable as a :class:`StrikePolicy`,
    a number or tensor as a :class:`ConstantGain`."""
    if isinstance(k_phi, GainLaw):
        return k_phi
    if callable(k_phi) and not isinstance(k_phi, torch.Tensor):
        return StrikePolicy(k_phi)
    if isinstance(k_phi, (bool, str)) or not isinstance(k_phi, (numbers.Real, torch.Tensor)):
        raise TypeError(f"`k_phi` must be a number, a (B,) tensor, a callable of v or a GainLaw; got {k_phi!r}")
    return ConstantGain(k_phi)


class SwingLegPD(nn.Module):
    r"""Wisse's swing-leg law (eq. 4-4, signs made physical): ``T = k (phi_ref - phi) - sqrt(k) phi_dot``.

    In Garcia's coordinates the leading leg at heel strike has ``phi = 2 theta < 0``, so
    "0.3 rad ahead of the stance leg" is ``phi_ref = -0.3``.

    Args:
        k_phi: the gain law (:class:`ConstantGain`, :class:`StrikePolicy`, a :class:`GainSchedule`),
            or a number / ``(B,)`` tensor (a constant gain) or a callable of the Poincare point
            (a per-strike policy); see :func:`as_gain_law`.
        phi_ref: the reference inter-leg angle.
    """

    def __init__(self, k_phi: float | torch.Tensor | Callable[[torch.Tensor], torch.Tensor] | GainLaw,
                 phi_ref: float = -0.3) -> None:
        super().__init__()
        if not isinstance(phi_ref, (int, float)) or isinstance(phi_ref, bool) or not math.isfinite(phi_ref):
            raise ValueError(f"`phi_ref` must be a finite angle in radians, got {phi_ref!r}; pass e.g. phi_ref=-0.3")
        self.phi_ref = float(phi_ref)
        self.law = as_gain_law(k_phi)

    @property
    def state_size(self) -> int:
        """Extra state the law integrates with the walker."""
        return self.law.state_size

    def context(self, v: torch.Tensor) -> torch.Tensor:
        return self.law.context(v)

    def current_gain(self, z: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """The gain now, ``(B,)``, from the law's state ``z`` and context."""
        return self.law.gain(z, context).clamp(min=0.0)

    def gain(self, v: torch.Tensor) -> torch.Tensor:
        """The gain at the start of the step that begins at Poincare point ``v`` ``(B, 2)``; ``(B,)``."""
        c = self.law.context(v)
        return self.current_gain(self.law.initial_state(v, c), c)

    def torque(self, state: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """``T`` at ``state`` ``(B, 4)`` with gains ``k`` ``(B,)``."""
        return self.torque_from(state[:, 1], state[:, 3], k, safe_sqrt(k))

    def torque_from(self, phi: torch.Tensor, phi_dot: torch.Tensor, k: torch.Tensor,
                    sqrt_k: torch.Tensor) -> torch.Tensor:
        return torch.addcmul(k * (self.phi_ref - phi), sqrt_k, phi_dot, value=-1.0)

    def extra_repr(self) -> str:
        return f"phi_ref={self.phi_ref}"
