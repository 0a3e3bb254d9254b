"""Batched, differentiable plants: the cart-pole and the simplest walker."""

from .cartpole import CartPole, wrap_angle
from .events import Event, attach_time, hermite_root, locate, newton_root
from .hip import ConstantGain, GainLaw, GainSchedule, StrikePolicy, SwingLegPD
from .hybrid import HybridSystem, Trajectory, first_event, simulate
from .plant import Plant
from .population import PopulationLaw, population_walker
from .stability import FixedPoint, FullFixedPoint, fixed_point, full_fixed_point
from .walker import SimplestWalker, Walking, WalkRecord

__all__ = ["CartPole", "wrap_angle", "Event", "attach_time", "hermite_root", "locate", "newton_root", "Plant",
           "ConstantGain", "GainLaw", "StrikePolicy", "HybridSystem", "Trajectory", "first_event", "simulate",
           "Walking", "FixedPoint", "FullFixedPoint", "fixed_point", "full_fixed_point", "GainSchedule",
           "SimplestWalker", "SwingLegPD", "WalkRecord", "PopulationLaw", "population_walker"]
