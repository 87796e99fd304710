"""Melting and solidification: a per-particle melt fraction ``melt`` f ∈ [0, 1] with latent heat, and
the switch of a particle between its material's solid row (fixed corotated) and liquid row (J-based).

* :mod:`solver.phase.settings` — :class:`PhaseChange` (one melting material: its solid and liquid
  rows of ``Model.materials``, T_m [K], L [J/kg]) and :class:`PhaseSettings` (``Model.phase``);
* :mod:`solver.phase.melting` — the compiled kernels: the latent-buffer (enthalpy) update after each
  heat diffusion and the phase switch (material row, F reset);
* :mod:`solver.phase.phase_stage` — :class:`PhaseStage`, the step stage the driver adds after the heat
  stage (:func:`solver.integrators.driver.scene_stages`).

Validation and measured numbers: ``docs/validation/melting.md``.
"""
