"""A free water drop in zero gravity, away from every wall, which should stay at rest: a lattice disc
(2D) or ball (3D) of radius R cells (dx = 0.3 mm, 2 particles per cell per axis, ρ = 1000 kg/m³,
σ = 0.072 N/m), and the measures of how far it is from rest (docs/validation/contact.md, "A free
water drop sheds particles"). Used by ``tools/free_drop.py`` and ``tests/test_free_drop.py``.
"""
from __future__ import annotations

import numpy as np

from solver import GridSpec, Material, Model, Particles
from validation.drop import lattice
from validation.sessile import fringe

DX = 3.0e-4           # grid spacing [m]
SIGMA = 0.072         # surface tension [N/m]
RHO = 1000.0          # density [kg/m³]


def free_drop(dim: int = 2, radius: float = 10.0, bulk: float = 2.0e4, eta: float = 1.0e-3,
              dt_max: float = 2.0e-3):
    """(model, particles): the drop of ``radius`` cells at the centre of a grid 12 cells wider than it,
    no walls, zero gravity, bulk modulus ``bulk`` [Pa] (the shipped water's 2e4), viscosity ``eta``
    [Pa s], steps of at most ``dt_max`` [s]."""
    n = int(2 * radius + 12)
    grid = GridSpec((0.0,) * dim, DX, (n,) * dim)
    c = np.full(dim, n * DX / 2)
    sp = DX / 2
    x = lattice(c - radius * DX, c + radius * DX, sp)
    x = x[np.linalg.norm(x - c, axis=1) < radius * DX]
    model = Model(grid, materials=(Material(bulk=bulk, viscosity=eta),), gravity=(0.0,) * dim, walls=None,
                  dt_max=dt_max)
    return model, Particles.create(x, RHO, vol0=sp ** dim)


def rest_measures(model: Model, p: Particles, t: float, bulk: float, opts=None) -> dict:
    """``energy`` E = KE + σ A + ½ λ Σ (J − 1)² V⁰ [J in 3D, J/m in 2D] (A the free surface's area or
    length, :func:`solver.surface.surface_step.make_surface`); ``rms`` and ``max`` speeds [m/s];
    ``fringe``: the particles with fewer than three others within 2 particle spacings."""
    from solver.surface.surface_step import SurfaceOptions, make_surface

    opts = SurfaceOptions() if opts is None else opts
    speed = np.linalg.norm(p.v, axis=1)
    ke = 0.5 * float((p.mass * speed ** 2).sum())
    area = float(make_surface(model, p, SIGMA, t, opts).dA.sum())
    elastic = 0.5 * bulk * float(((p.J - 1.0) ** 2 * p.vol0).sum())
    return {"energy": ke + SIGMA * area + elastic, "ke": ke, "rms": float(np.sqrt((speed ** 2).mean())),
            "max": float(speed.max()), "fringe": int(fringe(p.x, DX / 2).sum())}
