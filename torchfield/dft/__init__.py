"""Dynamic field theory architectures: cosivina's elements, files and step, batched and differentiable.

    arch = dft.load("presetOneLayerField_selection.json", dtype=torch.float64)
    out = arch.run(500, record=["field u"])       # {"field u": (500, 1, 100), "run": ...}
    arch.save("copy.json")                         # cosivina reads it back
"""

from .architecture import Architecture, Run
from .arithmetic import (
                         ExpandDimension2D,
                         PointwiseProduct,
                         ScaleInput,
                         SumAllDimensions,
                         SumDimension,
                         SumInputs,
                         Transpose,
)
from .element import Element
from .fields import MemoryTrace, NeuralField
from .files import ELEMENTS, load, save, to_dict
from .kernels import (
                         GaussKernel1D,
                         GaussKernel2D,
                         KernelFFT,
                         LateralInteractions1D,
                         LateralInteractions2D,
                         MexicanHatKernel1D,
)
from .stimuli import BoostStimulus, GaussStimulus1D, GaussStimulus2D, NormalNoise

Architecture.save = save  # arch.save(path)

__all__ = [
    "Architecture", "Run", "Element", "ELEMENTS", "load", "save", "to_dict",
    "NeuralField", "MemoryTrace", "GaussStimulus1D", "GaussStimulus2D", "BoostStimulus", "NormalNoise",
    "GaussKernel1D", "GaussKernel2D", "MexicanHatKernel1D", "LateralInteractions1D", "LateralInteractions2D",
    "KernelFFT", "SumInputs", "ScaleInput", "PointwiseProduct", "SumDimension", "SumAllDimensions", "Transpose",
    "ExpandDimension2D",
]
