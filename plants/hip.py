"""Hip-torque laws for the simplest walker: Wisse's swing-leg PD and gains with dynamics of their own."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn


def safe_sqrt(k: torch.Tensor) -> torch.Tensor:
    """``sqrt(k)`` for gains ``k >= 0``, with a zero (not infinite) derivative at ``k = 0``, so that a
    gain of exactly zero (the passive walker, a map node that needs no gain) keeps gradients finite."""
    positive = k > 0
    return torch.where(positive, torch.sqrt(torch.where(positive, k, torch.ones_like(k))), torch.zeros_like(k))


class GainSchedule(nn.Module):
    r"""A swing-leg gain with its own state ``z``, integrated with the walker.

    Between heel strikes ``dz/dt = rate(z, c)`` and the gain is ``k = gain(z, c)`` at every
    instant; ``c = context(v)`` is recomputed from the Poincare point ``v`` at the start and
    after each heel strike and held in between. ``z`` passes through impacts unchanged. A
    neural-field gain (the SMNF of thesis section 4.5) is one: ``z`` is the field, ``c`` its input.

    Subclasses set ``state_size`` and implement the four methods below. Shapes: ``v`` ``(B, 2)``,
    ``c`` ``(B, C)``, ``z`` ``(B, state_size)``, gains ``(B,)``.
    """

    state_size: int = 0

    def context(self, v: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def initial_state(self, v: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def rate(self, z: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def gain(self, z: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError


class SwingLegPD(nn.Module):
    r"""Wisse's swing-leg law (eq. 4-4, signs made physical): ``T = k (phi_ref - phi) - sqrt(k) phi_dot``.

    In Garcia's coordinates the leading leg at heel strike has ``phi = 2 theta < 0``, so
    "0.3 rad ahead of the stance leg" is ``phi_ref = -0.3``.

    Args:
        k_phi: the gain ``k >= 0``:

            * a number, or a ``(B,)`` tensor (one gain per walker; keep its graph to
              differentiate with respect to it);
            * a callable of the last Poincare point ``v = (theta+, theta_dot+)``,
              ``(B, 2) -> (B,)``, evaluated once per step (the OSM controller);
            * a :class:`GainSchedule`, whose gain changes continuously (the SMNF controller).
        phi_ref: the reference inter-leg angle.

    Gains below zero from a policy or schedule are clamped to zero.
    """

    def __init__(
        self,
        k_phi: float | torch.Tensor | Callable[[torch.Tensor], torch.Tensor] | GainSchedule,
        phi_ref: float = -0.3,
    ):
        super().__init__()
        self.phi_ref = float(phi_ref)
        self.schedule = k_phi if isinstance(k_phi, GainSchedule) else None
        if self.schedule is None and callable(k_phi) and not isinstance(k_phi, torch.Tensor):
            self.policy = k_phi
            self.k_phi = None
        elif self.schedule is not None:
            self.policy = None
            self.k_phi = None
        else:
            k = k_phi if isinstance(k_phi, torch.Tensor) else torch.tensor(float(k_phi))
            if not torch.is_floating_point(k) or k.ndim > 1:
                raise ValueError(f"`k_phi` must be a float or a (B,) float tensor, got {k!r}")
            if bool((k.detach() < 0).any()) or not bool(torch.isfinite(k.detach()).all()):
                raise ValueError(f"`k_phi` must be finite and >= 0, got {k.detach().tolist()}")
            self.policy = None
            self.k_phi = k

    # -- what the walker asks of a hip law -----------------------------------------------
    @property
    def state_size(self) -> int:
        """Extra state the law integrates with the walker (0 unless it has a :class:`GainSchedule`)."""
        return 0 if self.schedule is None else self.schedule.state_size

    @property
    def rereads(self) -> bool:
        """Whether the law's context is recomputed at each heel strike."""
        return self.policy is not None or self.schedule is not None

    def context(self, v: torch.Tensor) -> torch.Tensor:
        """What the law holds over the step that starts at ``v`` ``(B, 2)``: the gain ``(B,)``
        itself, or a schedule's context ``(B, C)``."""
        if self.schedule is not None:
            return self.schedule.context(v)
        return self.gain(v)

    def initial_state(self, v: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        if self.schedule is None:
            return v.new_zeros(v.shape[0], 0)
        return self.schedule.initial_state(v, context)

    def rate(self, z: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        return self.schedule.rate(z, context)

    def current_gain(self, z: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """The gain now, ``(B,)``, from the law's state ``z`` and context."""
        if self.schedule is None:
            return context
        return self.schedule.gain(z, context).clamp(min=0.0)

    def gain(self, v: torch.Tensor) -> torch.Tensor:
        """The gain for the step that starts at Poincare point ``v`` ``(B, 2)``; ``(B,)``.

        For a :class:`GainSchedule` this is its gain at the state it would start from."""
        if self.schedule is not None:
            c = self.schedule.context(v)
            return self.current_gain(self.schedule.initial_state(v, c), c)
        if self.policy is not None:
            k = self.policy(v)
            if k.shape != v.shape[:1]:
                raise ValueError(f"the `k_phi` policy must return shape ({v.shape[0]},), got {tuple(k.shape)}")
            return k.clamp(min=0.0)
        k = self.k_phi.to(v.dtype)
        return k.expand(v.shape[0]) if k.ndim == 0 else k

    def torque(self, state: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """``T`` at ``state`` ``(B, 4)`` with gains ``k`` ``(B,)``."""
        return self.torque_from(state[:, 1], state[:, 3], k, safe_sqrt(k))

    def torque_from(self, phi, phi_dot, k, sqrt_k):
        return torch.addcmul(k * (self.phi_ref - phi), sqrt_k, phi_dot, value=-1.0)

    def extra_repr(self) -> str:
        if self.schedule is not None:
            k = "schedule"
        elif self.policy is not None:
            k = "callable"
        else:
            k = self.k_phi.tolist() if self.k_phi.ndim == 0 else "per-sample"
        return f"k_phi={k}, phi_ref={self.phi_ref}"
