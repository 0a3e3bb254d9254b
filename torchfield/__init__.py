"""torchfield: differentiable Amari neural fields for PyTorch."""

from . import activations, coding, integrators, kernels, validation
from .activations import Heaviside, Identity, Sigmoid, TanhRate
from .coding import ArgmaxDecoder, CentroidDecoder, ValueMapDecoder, VectorCoder
from .connection import Connection
from .controller import Controller, ControllerStep, LayeredController
from .convolution import Lateral, lateral
from .field import NeuralField
from .integrators import RK4, Euler, Integrator, Midpoint, get_integrator, integrate
from .kernels import ArrayKernel, Gaussian, Kernel, MexicanHat, WizardHat
from .schedule import History, Schedule, Stimulus, run
from .trace import MemoryTrace
from .validation import no_validation

__version__ = "0.1.0"

__all__ = [
    "activations", "coding", "integrators", "kernels", "validation",
    "Heaviside", "Identity", "Sigmoid", "TanhRate",
    "ArgmaxDecoder", "CentroidDecoder", "ValueMapDecoder", "VectorCoder",
    "Connection", "Controller", "ControllerStep", "LayeredController", "Lateral", "lateral", "NeuralField",
    "RK4", "Euler", "Integrator", "Midpoint", "get_integrator", "integrate",
    "ArrayKernel", "Gaussian", "Kernel", "MexicanHat", "WizardHat",
    "MemoryTrace", "History", "Schedule", "Stimulus", "run",
    "no_validation",
]
