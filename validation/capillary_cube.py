"""The capillary cube of tools/bench_surface.py: a liquid cube rounding to a ball in zero gravity, its
scene, its error measure and one timed run (shared by the benchmark and tests/test_bench_surface.py).
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

import numba

from solver import GridSpec, Material, Model, Particles
from solver.state import StepStats
from solver.integrators.driver import advance
from solver.surface.surface_step import SurfaceStage
from solver.surface.surface_particles import sample_surface
from solver.surface.surface_step import capillary_dt

RHO = 1000.0
K = 1.0
DX = 1.0 / 64
MARGIN = 1.2          # acoustic and viscous explicit limits = MARGIN × the explicit capillary step
SETTLE = 2.0          # simulated time in e-folding times of the l = 4 amplitude (area excess ~ e^-2SETTLE)
EQUAL_SLACK = 0.05    # implicit reaches "equal error" at e <= (1 + EQUAL_SLACK) e_explicit


@dataclasses.dataclass
class Scene:
    model: Model
    p: Particles
    R: float          # equivalent sphere radius [m] (from the particle volume)
    T: float          # simulated time [s]
    dt_cap: float
    info: dict


def scene(R_cells: float, capillary_cfl: float = 0.5, settle: float = SETTLE) -> Scene:
    dx = DX
    dt_cap = capillary_dt(RHO, dx, K)
    dt_exp = capillary_cfl * dt_cap
    sound_cfl = Model.__dataclass_fields__["sound_cfl"].default
    c = sound_cfl * dx / (math.sqrt(3.0) * MARGIN * dt_exp)     # acoustic limit = MARGIN × dt_exp
    lam = RHO * c * c
    eta = RHO * dx * dx / (12.0 * MARGIN * dt_exp)                # viscous limit = MARGIN × dt_exp
    side = (4.0 * math.pi / 3.0) ** (1.0 / 3.0) * R_cells          # cube side [cells]
    npa = max(2, int(round(2.0 * side)))                           # particles per side
    n = int(round(2.9 * R_cells)) + 10
    grid = GridSpec((0.0,) * 3, dx, (n,) * 3)
    ctr = np.full(3, 0.5 * (n - 1) * dx)
    g = ctr[0] + (np.arange(npa) - 0.5 * (npa - 1)) * 0.5 * dx
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    p = Particles.create(x, RHO, vol0=(0.5 * dx) ** 3)
    R = (3.0 * float(p.vol0.sum()) / (4.0 * math.pi)) ** (1.0 / 3.0)
    # dt_max far above every bound (the default 0.01 s would cap the explicit step below 0.5 dt_cap here)
    model = Model(grid, materials=(Material(density=RHO, bulk=lam, viscosity=eta),), gravity=(0.0,) * 3,
                  walls=None, dt_max=100.0 * dt_cap)
    om4 = math.sqrt(72.0 * K / (RHO * R ** 3))
    zeta4 = 27.0 * eta / (RHO * R * R * om4)
    T = settle / (zeta4 * om4)
    info = {"lambda": lam, "eta": eta, "c": c, "omega4": om4, "zeta4": zeta4, "n_grid": n,
            "particles": p.n, "R_cells": R / dx, "laplace_compression": 2.0 * K / (R * lam)}
    return Scene(model, p, R, T, dt_cap, info)


def isoperimetric_excess(x: np.ndarray, dx: float) -> tuple[float, float]:
    """(e = A / (36 π V²)^(1/3) − 1, V [m³]) of the level-set surface of particles x (N, 3)."""
    S = sample_surface(x, dx, anchor=np.zeros(3), per_cell=False)
    A = float(S.dA.sum())
    V = float(np.sum(np.sum(S.s * S.n, axis=1) * S.dA)) / 3.0
    return A / (36.0 * math.pi * V * V) ** (1.0 / 3.0) - 1.0, V


def sphere_floor(sc: Scene) -> float:
    """e of a static lattice ball of the drop's volume, sampled the same way (the error floor)."""
    dx = DX
    n = sc.model.grid.shape[0]
    ctr = np.full(3, 0.5 * (n - 1) * dx)
    h = 0.5 * dx
    m = int(math.ceil(sc.R / h)) + 1
    g = ctr[0] + (np.arange(-m, m) + 0.5) * h
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    x = x[np.linalg.norm(x - ctr, axis=1) < sc.R]
    return isoperimetric_excess(x, dx)[0]


def second_moment_error(p: Particles, V: float) -> float:
    c = (p.mass[:, None] * p.x).sum(0) / p.mass.sum()
    I = float((p.mass * ((p.x - c) ** 2).sum(1)).sum() / p.mass.sum())
    RV = (3.0 * V / (4.0 * math.pi)) ** (1.0 / 3.0)
    return I / (0.6 * RV * RV) - 1.0


def run(sc: Scene, integrator: str, threads: int, capillary_cfl: float = 0.5, mult: float | None = None,
        surface_fix: str = "auto", newton_tol: float | None = None, cfl: float | None = None) -> dict:
    numba.set_num_threads(threads)
    model = sc.model
    if integrator == "implicit":
        kw = {"dt_max": mult * sc.dt_cap}
        if newton_tol is not None:
            kw["newton_tol"] = newton_tol
        if cfl is not None:
            kw["cfl"] = cfl
        model = dataclasses.replace(model, **kw)
    p = sc.p.copy()
    stats = StepStats()
    c0, w0 = time.process_time(), time.perf_counter()
    err = None
    try:
        advance(model, p, 0.0, sc.T, stats=stats, integrator=integrator,
                stages=[SurfaceStage(K, surface_fix=surface_fix, capillary_cfl=capillary_cfl)])
    except Exception as exc:   # a failed run is a row of the table, not the end of the benchmark
        err = f"{type(exc).__name__}: {str(exc)[:120]}"
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    row = {"integrator": integrator, "threads": threads, "steps": stats.steps, "retries": stats.retries,
           "wall": wall, "cpu": cpu, "mult": mult, "capillary_cfl": capillary_cfl, "surface_fix": surface_fix,
           "newton_tol": model.newton_tol if integrator == "implicit" else None, "failed": err,
           "cfl": model.cfl,
           "dt_max_used": stats.dt_max_used}
    if integrator == "implicit":
        nw = [e.get("newton", 0) for e in stats.events if e.get("event") == "surface_step"]
        row["newton"] = float(np.mean(nw)) if nw else float("nan")
    if err is None:
        row["e"], V = isoperimetric_excess(p.x, DX)
        row["I_err"] = second_moment_error(p, V)
        row["J_mean"] = float(np.average(p.J, weights=p.vol0))
    else:
        row["e"] = row["I_err"] = row["J_mean"] = float("nan")
    return row


def label(r: dict) -> str:
    if r["integrator"] == "explicit":
        return f"explicit, dt = {r['capillary_cfl']:g} dt_cap"
    return (f"implicit, dt_max = {r['mult']:g} dt_cap, {r['surface_fix']}, newton_tol {r['newton_tol']:g}, "
            f"cfl {r['cfl']:g}")


