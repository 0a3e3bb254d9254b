"""Chapter 3 reproduced: neural-field controllers for the cart-pole, their metrics, training and figures."""

from .controllers import CONTROLLERS, direct, evolvable, handtuned
from .metrics import run_metrics, settle_time, upright

__all__ = ["CONTROLLERS", "direct", "evolvable", "handtuned", "run_metrics", "settle_time", "upright"]
