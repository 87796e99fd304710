"""The 2D n = 2 capillary oscillation shared by ``tests/test_surface_step.py``, ``tests/test_midpoint.py``
and ``tools/report_surface_tension.py``.

A disc of radius R = 10 dx (dx = 1/64 m) on a 34² grid, ρ = 1000 kg/m³, λ = 1e4 Pa, inviscid, zero
gravity, no walls, started with the n = 2 potential flow v = A (x, −y), C = diag(A, −A), A = 0.1 /s.
With k [N/m] the moment D(t) = Σ m (x² − y²)/Σ m oscillates at ω₀² = (n³ − n) k/(ρR³) = 6k/(ρR³).
"""
from __future__ import annotations

import numpy as np

from solver import GridSpec, Material, Model, Particles
from validation.drop import lattice

DX = 1.0 / 64
R = 10 * DX           # nominal radius [m]
A = 0.1               # initial strain rate [1/s]


def disc() -> tuple:
    """(model, particles) of the oscillating disc (module docstring)."""
    n = 34
    grid = GridSpec((0.0, 0.0), DX, (n, n))
    c = np.full(2, n * DX / 2)
    x = lattice(c - R, c + R, DX / 2)
    p = Particles.create(x[np.linalg.norm(x - c, axis=1) < R], 1000.0, vol0=(DX / 2) ** 2)
    rel = p.x - c
    p.v[:, 0], p.v[:, 1] = A * rel[:, 0], -A * rel[:, 1]
    p.C[:] = np.diag([A, -A])
    model = Model(grid, materials=(Material(bulk=1e4, viscosity=0.0),), gravity=(0.0, 0.0), walls=None,
                  newton_max_iter=100)
    return model, p


def moment(p: Particles) -> float:
    """D = Σ m (x² − y²)/Σ m about the centre of mass [m²]."""
    r = p.x - (p.mass[:, None] * p.x).sum(0) / p.mass.sum()
    return float((p.mass * (r[:, 0] ** 2 - r[:, 1] ** 2)).sum() / p.mass.sum())
