"""Heat and concentration: backward-Euler diffusion of the particle fields ``temperature`` [K] and
``concentration`` [1] on the MPM grid, with Robin and Neumann conditions on the free surface by
surface-particle quadrature, heat exchange with box walls and colliders, and volumetric sources.

* :mod:`solver.heat.settings` — :class:`HeatSettings` (``Model.heat``): boundary conditions, sources;
* :mod:`solver.heat.diffusion` — the kernels: P2G of the capacity, the matrix-free operator
  M/dt + K + R, the compiled Jacobi-preconditioned CG, G2P (method and equations there);
* :mod:`solver.heat.heat_stage` — :class:`HeatStage`, the step stage the driver adds when the
  particles carry these fields (:func:`solver.integrators.driver.scene_stages`).

Validation and measured numbers: ``docs/validation/heat.md``.
"""
