"""Chapter 3 reproduced: neural-field controllers for the cart-pole (work in progress, issue 5)."""

from .controllers import CONTROLLERS, direct, evolvable, handtuned
from .metrics import run_metrics, settle_time

__all__ = ["CONTROLLERS", "direct", "evolvable", "handtuned", "run_metrics", "settle_time"]
