"""The explicit 3D dam-break block of the transfer benchmark.

A 64³-node grid (dx = 1/64 m, box walls 'separate' two cells in), a 32 × 32 × 24-cell block of water at
8 particles per cell (196 608 particles) in one corner, J-based liquid (λ = 2·10⁵ Pa,
ρ = 1000 kg/m³), gravity, fixed dt = the acoustic CFL step (:func:`build_scene`); :func:`summary` is
the state compared between implementations (momentum, centre of mass, mean J).

Used by ``tools/bench_transfers.py`` and ``tools/transfer_proto.py``.
"""
from __future__ import annotations

import numpy as np

from solver import GridSpec, Material, Model, Particles
from solver.integrators import explicit
from solver.grid import transfer


def build_scene(precision: str, cells: int = 64, block=(32, 32, 24)):
    """Model and initial particle arrays of the dam-break block, sorted by block as ``advance`` does."""
    dtype = np.float32 if precision == "f32" else np.float64
    dx = 1.0 / cells
    grid = GridSpec((0.0, 0.0, 0.0), dx, (cells, cells, cells), wall_cells=2)
    model = Model(grid, materials=(Material("water", density=1000.0, bulk=2.0e5),), walls="separate")
    wc = grid.wall_cells
    axes = [(wc + (np.arange(2 * nb) + 0.5) * 0.5) * dx for nb in block]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    p = Particles.create(X, 1000.0, vol0=dx ** 3 / 8.0, dtype=dtype)
    ws = explicit.Workspace(model, p.n, dtype)
    order = transfer.sort_particles(p.x, ws.origin, 1.0 / dx, ws.shape, transfer.BLOCK)[0]
    p.permute(order)
    dt = explicit.stable_dt(model, 0.0)
    return model, p, ws, dt


def summary(x, v, J, mass) -> dict:
    x = np.asarray(x, np.float64)
    v = np.asarray(v, np.float64)
    m = np.asarray(mass, np.float64)
    M = m.sum()
    return {"momentum": (m[:, None] * v).sum(0).tolist(), "com": ((m[:, None] * x).sum(0) / M).tolist(),
            "mean_J": float(np.asarray(J, np.float64).mean()), "mass": float(M),
            "vmax": float(np.sqrt((v * v).sum(1).max()))}
