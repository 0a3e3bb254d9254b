"""Batched, differentiable plants: the cart-pole and the simplest walker."""

from .cartpole import CartPole, wrap_angle
from .events import Event, attach_time, hermite_root, locate, newton_root
from .hip import GainSchedule, SwingLegPD
from .plant import Plant
from .stability import FixedPoint, FullFixedPoint, fixed_point, full_fixed_point
from .walker import SimplestWalker, WalkRecord

__all__ = ["CartPole", "wrap_angle", "Event", "attach_time", "hermite_root", "locate", "newton_root", "Plant",
           "FixedPoint", "FullFixedPoint", "fixed_point", "full_fixed_point", "GainSchedule", "SimplestWalker",
           "SwingLegPD", "WalkRecord"]
