"""Transitional: :func:`advance` with a given surface tension k, the driver with a surface stage."""
from __future__ import annotations

from .driver import advance as _drive
from .state import Model, Particles, StepStats
from .surface_step import SurfaceOptions, SurfaceStage


def advance(model: Model, particles: Particles, t0: float, t1: float, nthreads: int | None = None,
            stats: StepStats | None = None, *, k, integrator: str = "implicit",
            opts: SurfaceOptions = SurfaceOptions(), capillary_cfl: float = 0.5,
            surface_fix: str = "auto") -> StepStats:
    return _drive(model, particles, t0, t1, nthreads, stats, integrator=integrator,
                  stages=[SurfaceStage(k, opts, surface_fix, capillary_cfl=capillary_cfl)])
