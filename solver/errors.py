"""Exceptions raised by the solver.

Every error names what is wrong and where (parameter, particle id, collider index) so that a farm log
line is enough to fix the scene.
"""


class SolverError(Exception):
    """Base class of all solver errors."""


class InputError(SolverError, ValueError):
    """Bad model or state given to the solver (shape, range, NaN, particles outside the domain)."""


class StepFailure(SolverError, RuntimeError):
    """A time step could not be taken (CFL unsatisfiable, NaN produced, solver did not converge)."""
