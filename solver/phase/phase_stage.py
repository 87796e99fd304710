"""Melting and solidification as a stage of the step driver (:func:`solver.integrators.driver.step`).

The stage comes first in the driver's list, so its ``after`` runs last, right after the heat stage's
diffusion of the step (the driver runs ``after`` in reverse order): per step

    heat stage:   T ← backward-Euler diffusion of T (weights m c_p, sources, Robin, walls)
    phase stage:  (T, f) ← the latent-buffer update of the same enthalpy (:func:`melting.latent_update`)
                  material row, J, F ← the phase switch where f reached melt_at / freeze_at
                  (:func:`melting.switch_phase`), ``phase`` label ← 1 solid / 0 liquid

Σ_p m_p (c_p T_p + L f_p) is conserved by the update exactly (:mod:`solver.phase.melting`, (2)); the
heat stage conserves Σ m c_p T when insulated, so the total changes only by what the boundaries and
sources inject. The melt fraction is the registered particle field ``melt`` (float64, split copies,
merge mass-averages: Σ m f, the melted mass, is kept by the surface stage's split and merge).
Solid and liquid share the grid (no coupling code); the liquid rows carry the surface tension, the
solid rows none (``Material`` refuses it), so the surface stage puts k = 0 on solid parents.
"""
from __future__ import annotations

import math

import numpy as np

from solver import fields as fieldreg
from solver.phase import melting
from solver.phase.settings import PhaseSettings
from solver.state import Model, Particles

MELT = fieldreg.spec("melt")
"""The melt fraction field f [1] (registered in :data:`solver.fields.FIELDS`)."""

SOLID_LABEL = 1
LIQUID_LABEL = 0
"""Values of the ``phase`` label field that the stage writes (0 = liquid, as :mod:`solver.fields`)."""


def phase_tables(model: Model, settings: PhaseSettings) -> dict:
    """Per material row (n_mat,) arrays for the kernels: tm T_m [K], lat L [J/kg] (0: no change), cp
    c_p [J/(kg K)], other (int32, the partner row or −1), solid (int32, 1 for a solid row)."""
    n = len(model.materials)
    tm = np.zeros(n)
    lat = np.zeros(n)
    other = np.full(n, -1, np.int32)
    solid = np.array([1 if m.kind == "solid" else 0 for m in model.materials], np.int32)
    cp = np.array([float(m.heat_capacity) for m in model.materials], np.float64)
    for c in settings.changes:
        for r, o in ((c.solid, c.liquid), (c.liquid, c.solid)):
            tm[r] = c.melting_point
            lat[r] = c.latent_heat
            other[r] = o
    return {"tm": tm, "lat": lat, "cp": cp, "other": other, "solid": solid}


def initial_melt(model: Model, material: np.ndarray, settings: PhaseSettings) -> np.ndarray:
    """(N,) melt fraction of particles that start without one: 1 on a change's liquid row, else 0."""
    f = np.zeros(material.shape[0])
    for c in settings.changes:
        f[material == c.liquid] = 1.0
    return f


def enthalpy(model: Model, p: Particles) -> float:
    """Σ_p m_p (c_p T_p + L_p f_p) [J] over the particles of materials with a heat capacity (L = 0 off
    the melting rows, f = 0 without a ``melt`` field): the invariant of the latent-buffer update."""
    cp = np.array([float(m.heat_capacity) for m in model.materials])[p.material]
    e = cp * p.fields["temperature"]
    st = getattr(model, "phase", None)
    f = p.fields.get("melt")
    if st is not None and f is not None:
        e = e + phase_tables(model, st)["lat"][p.material] * f
    return float((p.mass * e).sum())


class PhaseStage:
    """The latent-buffer update and the phase switch as a step stage (module docstring).

    settings : default ``Model.phase``. ``last`` holds the latest step's {"melted", "frozen"} particle
    counts."""

    name = "phase"

    def __init__(self, settings: PhaseSettings | None = None):
        self.settings = settings
        self.tables = None
        self.last: dict = {}

    def _settings(self, model: Model) -> PhaseSettings:
        s = self.settings if self.settings is not None else getattr(model, "phase", None)
        return s if s is not None else PhaseSettings()

    def begin(self, model: Model, p: Particles, t0: float, t1: float) -> None:
        """Once per advance: the kernels' tables; particles without a ``melt`` field get
        :func:`initial_melt`, without a ``phase`` label one (1 on a change's solid row, 0 elsewhere)."""
        st = self._settings(model)
        st.check(model.materials)
        self.tables = phase_tables(model, st)
        if "melt" not in p.fields:
            p.set_field("melt", initial_melt(model, p.material, st))
        if "phase" not in p.fields:
            p.set_field("phase", LIQUID_LABEL)
        self._label(p)

    def _label(self, p: Particles) -> None:
        lab = p.fields.get("phase")
        if lab is not None:
            rows = self.tables["other"][p.material] >= 0
            lab[rows] = np.where(self.tables["solid"][p.material[rows]] == 1, SOLID_LABEL, LIQUID_LABEL)

    def bound(self, model: Model, integrator: str) -> float:
        """No step limit of its own (the update is exact for any step)."""
        return math.inf

    def before(self, model: Model, p: Particles, dt: float, t: float, ws, integrator: str):
        """Nothing before the step: (p, no terms, no context)."""
        return p, [], None

    def after(self, model: Model, q: Particles, ctx, ws) -> Particles:
        """The latent-buffer update of ``q``'s T and f, then the phase switch (in place); returns ``q``."""
        tb = self.tables
        st = self._settings(model)
        f = q.fields["melt"]
        melting.latent_update(q.fields["temperature"], f, q.material, tb["tm"], tb["lat"], tb["cp"])
        flag = np.zeros(q.n, np.int32)
        if q.F is not None:
            melting.switch_phase(f, q.material, q.J, q.F, tb["other"], tb["solid"], float(st.melt_at),
                                 float(st.freeze_at), flag)
        self._label(q)
        self.last = {"melted": int((flag == 1).sum()), "frozen": int((flag == -1).sum())}
        return q

    def report(self) -> dict:
        """{"phase": {"melted", "frozen"}} for the driver's step event when a particle switched, else {}."""
        if not (self.last.get("melted") or self.last.get("frozen")):
            return {}
        return {"phase": dict(self.last)}


def scene_phase_stage(model: Model, p: Particles | None):
    """The phase stage the scene needs, or None: when ``Model.phase`` has a change and the particles
    carry a ``temperature`` field."""
    st = getattr(model, "phase", None)
    if st is None or not st.changes or p is None or "temperature" not in p.fields:
        return None
    return PhaseStage()
