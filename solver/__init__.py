"""Marangoni solver: implicit, momentum-conserving MPM numerics (NumPy + Numba only).

The solver never imports file-format libraries; the pipeline hands it plain arrays.
"""
from .errors import InputError, SolverError, StepFailure
from .state import Collider, GridSpec, Material, Model, Particles, StepStats

__version__ = "0.1.0"

__all__ = ["Collider", "GridSpec", "InputError", "Material", "Model", "Particles", "SolverError",
           "StepFailure", "StepStats", "__version__"]
