"""Marangoni solver: implicit, momentum-conserving MPM numerics (NumPy + Numba only).

The solver never imports file-format libraries; the pipeline hands it plain arrays.
"""
import os as _os

import numba as _numba

# Numba's TBB layer slows down steadily over a run on these machines: tools/bench_threading.py measured
# 0.23 -> 5.4 ms per step within 2 s of a small 2D scene, while OpenMP stayed at 0.09 -> 0.08 ms
# (workqueue 0.61 ms). Prefer OpenMP unless the user chose a layer.
if "NUMBA_THREADING_LAYER" not in _os.environ and "NUMBA_THREADING_LAYER_PRIORITY" not in _os.environ:
    _numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]
# OpenMP threads that spin at the end of each of a step's parallel regions starve their partner when
# another job holds a core: tools/bench_transfers.py measured a 2-thread step at 71-118 ms spinning and
# 10-18 ms passive on a loaded 2-core machine, and 0-9 % slower (7-9 % less CPU) on free cores.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from .errors import InputError, SolverError, StepFailure
from .state import Collider, GridSpec, Material, Model, Particles, StepStats

__version__ = "0.1.0"

__all__ = ["Collider", "GridSpec", "InputError", "Material", "Model", "Particles", "SolverError",
           "StepFailure", "StepStats", "__version__"]
