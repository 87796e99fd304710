"""Implicit backward-Euler step: Newton descent, conservation, agreement with explicit, stiff liquid,
retries and bad input."""
import math

import numpy as np
import pytest

from conftest import block, lattice
from solver import GridSpec, InputError, Material, Model, Particles, StepFailure, StepStats
from solver.integrators import explicit, implicit
from solver.terms.materials import solid_material
from test_solver_transfer import angular_momentum_particles


pytestmark = pytest.mark.usefixtures("one_thread")


def _ball(dim, centre, radius, spacing):
    pts = lattice(np.asarray(centre) - radius, np.asarray(centre) + radius, spacing)
    return pts[np.linalg.norm(pts - centre, axis=1) < radius]


def _spinning_blob(dim, dx=0.05, n_cells=24, solid=False, omega=2.0):
    grid = GridSpec((0.0,) * dim, dx, (n_cells,) * dim)
    c = np.full(dim, n_cells * dx / 2)
    x = _ball(dim, c, 0.2 if dim == 2 else 0.15, dx / 2)
    p = Particles.create(x, 1000.0, vol0=(dx / 2) ** dim, with_F=solid)
    w = np.zeros((dim, dim))
    w[0, 1], w[1, 0] = -omega, omega
    p.v[:] = (x - c) @ w.T + np.r_[0.3, -0.2, 0.1][:dim]
    p.C[:] = w
    p.J[:] = 1.0 + 0.02 * np.sin(7 * x[:, 0])
    mats = (solid_material(young=2e4, poisson=0.3),) if solid else (Material(bulk=2e4, viscosity=0.5),)
    return grid, p, mats


def total_energy(model, p):
    """Kinetic (with APIC's affine part, D = dx²/4) + gravitational + elastic ψ(J) energy [J] (liquids)."""
    dx = model.grid.dx
    ke = 0.5 * float((p.mass * ((p.v ** 2).sum(1) + dx * dx / 4 * (p.C ** 2).sum((1, 2)))).sum())
    pe = -float((p.mass * (p.x @ np.asarray(model.gravity))).sum())
    tab = model.material_table()
    el = 0.5 * float((p.vol0 * tab[p.material, 1] * (p.J - 1.0) ** 2).sum())
    return ke + pe + el


def test_energy_decreases_at_every_accepted_newton_iterate(dim):
    # a fast-spinning, compressed elastic blob at a large step: strongly nonlinear, several Newton steps
    grid, p, mats = _spinning_blob(dim, solid=True, omega=6.0)
    p.F[:] = np.eye(dim) * 0.9
    model = Model(grid, materials=mats, gravity=(0.0,) * dim, walls=None, newton_tol=1e-7)
    ws = implicit.ImplicitWorkspace(model, p.n)
    prob = implicit.Problem(model, p, 0.02, 0.0, ws)
    trace = []
    v, rep = implicit.solve(prob, trace)
    assert rep["newton"] >= 2
    assert len(trace) == rep["newton"] + 1
    assert np.all(np.diff(trace) < 0), trace
    assert rep["residual"] <= rep["tol"]


@pytest.mark.parametrize("solid", [False, True], ids=["liquid", "solid"])
@pytest.mark.parametrize("tol", [1e-5, 1e-10])
def test_linear_momentum_is_conserved_to_the_solver_tolerance(dim, solid, tol):
    grid, p, mats = _spinning_blob(dim, solid=solid)
    model = Model(grid, materials=mats, gravity=(0.0,) * dim, walls=None, newton_tol=tol)
    ws = implicit.ImplicitWorkspace(model, p.n)
    P0 = (p.mass[:, None] * p.v).sum(0)
    dt = 0.01
    bound = 0.0
    for k in range(5):
        rep = {}
        implicit.step(model, p, dt, k * dt, ws, rep)
        # |Σ_i r_i| <= Σm * RMS residual (Cauchy-Schwarz), the only source of momentum error
        bound += p.mass.sum() * rep["momentum_residual"]
    dP = np.abs((p.mass[:, None] * p.v).sum(0) - P0).max()
    scale = (p.mass * np.linalg.norm(p.v, axis=1)).sum()
    assert dP <= bound + 1e-13 * scale
    assert dP <= max(1e-9, 30 * tol) * scale


def _one_step_drift(dim, dt, solid):
    grid, p, mats = _spinning_blob(dim, solid=solid)
    if solid:
        p.F[:] = np.eye(dim) + 0.05 * np.sin(5 * p.x[:, :1, None])
    model = Model(grid, materials=mats, gravity=(0.0,) * dim, walls=None,
                  newton_tol=1e-8 if solid else 1e-11)
    L0 = np.atleast_1d(angular_momentum_particles(p, grid.dx))
    implicit.step(model, p, dt)
    L1 = np.atleast_1d(angular_momentum_particles(p, grid.dx))
    return np.linalg.norm(L1 - L0) / np.linalg.norm(L0)


def test_liquid_forces_are_torque_free_so_angular_momentum_is_conserved_to_round_off(dim):
    """The linearised-J pressure and the viscous stress act in the start-of-step configuration and are
    isotropic / symmetric: Σ_i x_i × f_i = ε : Σ_p S_p = 0, so APIC keeps L exactly."""
    for dt in (8e-3, 2e-3):
        assert _one_step_drift(dim, dt, solid=False) < 1e-11


def test_solid_angular_momentum_drift_per_step_shrinks_with_dt(dim):
    """One step of a spinning, pre-strained elastic blob at dt, dt/2, dt/4: the drift |ΔL|/|L| per step
    falls as dt^q. The stress dt V⁰ P(F̂) F_pᵀ is symmetric only up to O(dt), so q ≈ 2 (first order
    over a fixed time span). Measured: fitted q = 1.83 (2D), 1.71 (3D); finest pair 1.95, 1.92."""
    dts = [8e-3, 4e-3, 2e-3, 1e-3]
    drifts = [_one_step_drift(dim, dt, solid=True) for dt in dts]
    q = np.polyfit(np.log(dts), np.log(drifts), 1)[0]
    q_last = np.log(drifts[-2] / drifts[-1]) / np.log(2.0)
    print(f"{dim}D solid angular momentum drift per step {drifts}, fitted order {q:.2f}, "
          f"finest pair {q_last:.2f}")
    assert all(a > b for a, b in zip(drifts, drifts[1:]))
    assert q > 1.5 and q_last > 1.8


def _dam(dim=2, res=32, lam=2e4, a=0.2):
    dx = 1.0 / res
    grid = GridSpec.box((0.0,) * dim, (0.6,) * (dim - 1) + (0.55,), dx)
    wall = grid.wall_cells * dx
    hi = (wall + a,) * (dim - 1) + (wall + 1.5 * a,)
    return grid, block(dim, (wall,) * dim, hi, dx)


def test_small_dt_implicit_agrees_with_explicit_on_a_dam_break():
    """Same dam break, same small steps (sound CFL 0.14 and 0.07): backward and symplectic Euler differ by
    O(dt). Measured RMS position difference at t = 0.12 s (front moved 2.9 dx): 0.057 dx (dt = 1 ms), 0.025 dx (0.5 ms)."""
    grid, p0 = _dam()
    model = Model(grid, materials=(Material(bulk=2e4),), walls="separate", newton_tol=1e-6)
    rms = []
    for dt in (1e-3, 5e-4):
        pe, pi = p0.copy(), p0.copy()
        wse, wsi = explicit.Workspace(model, p0.n), implicit.ImplicitWorkspace(model, p0.n)
        for k in range(int(round(0.12 / dt))):
            explicit.step(model, pe, dt, k * dt, wse)
            implicit.step(model, pi, dt, k * dt, wsi)
        rms.append(np.sqrt((((pe.x - pi.x) ** 2).sum(1)).mean()) / grid.dx)
    travel = np.abs(pe.x - p0.x).max() / grid.dx
    print(f"max travel {travel:.2f} dx, RMS explicit/implicit difference {rms} dx")
    assert travel > 2.5
    assert rms[1] < 0.05
    assert rms[0] / rms[1] > 1.6                          # first order in dt


def test_stiff_liquid_dam_break_at_the_advection_step_is_stable_and_dissipative(dim):
    # c = sqrt(λ/ρ) = 150 m/s, 50x the ~3 m/s surge speed: the sound-speed CFL step is 50x shorter
    grid, p = _dam(dim=dim, res=32 if dim == 2 else 16, lam=2.25e7)
    mat = Material(bulk=2.25e7)
    model = Model(grid, materials=(mat,), walls="separate", cfl=0.5, sound_cfl=0.5)
    ws = implicit.ImplicitWorkspace(model, p.n)
    E = [total_energy(model, p)]
    t, vmax, dts = 0.0, 0.0, []
    while t < 0.25:
        dt = min(implicit.stable_dt(model, vmax), 0.25 - t + 1e-12)
        vmax = implicit.step(model, p, dt, t, ws)
        t += dt
        dts.append(dt)
        E.append(total_energy(model, p))
    assert np.isfinite(p.x).all() and vmax < 5.0
    sound_dt = model.sound_cfl * grid.dx / mat.sound_speed
    ratio = np.median(dts) / sound_dt
    print(f"{len(dts)} steps, median dt / sound-CFL dt = {ratio:.1f}, vmax {vmax:.2f} m/s")
    assert ratio > (20 if dim == 2 else 10)
    dE = np.diff(E)
    assert dE.max() <= 1e-9 * abs(E[0]), f"energy rose by {dE.max():.3g} J (E0 {E[0]:.4g} J)"
    assert E[-1] < E[0]
    assert np.abs(p.J - 1).max() < 0.01              # stays nearly incompressible


def test_advance_lands_on_the_frame_and_reports_each_step():
    grid, p = _dam()
    model = Model(grid, materials=(Material(bulk=1e5),))
    stats = implicit.advance(model, p, 1.0, 1.0 + 1 / 24)
    reps = [e for e in stats.events if e["event"] == "implicit_step"]
    assert len(reps) == stats.steps >= 1
    assert abs(sum(e["dt"] for e in reps) - 1 / 24) < 1e-12
    for e in reps:
        assert e["residual"] <= e["tol"] and e["newton"] >= 0 and e["cg"] >= 0


def test_failed_solve_is_retried_with_half_the_step_and_logged():
    grid, p = _dam()
    # a one-iteration CG cap makes Newton miss its cap at large dt; small steps converge
    model = Model(grid, materials=(Material(bulk=2e6),), cg_max_iter=3, newton_max_iter=3, dt_max=4e-3)
    stats = implicit.advance(model, p, 0.0, 0.02)
    assert stats.retries >= 1
    ev = [e for e in stats.events if e["event"] == "retry"]
    assert ev and "Newton did not converge" in ev[0]["reason"]
    assert stats.dt_max_used <= ev[0]["dt"] / 2 * (1 + 1e-12)
    assert np.isfinite(p.x).all()


def test_solve_failure_leaves_the_state_unchanged():
    grid, p = _dam()
    model = Model(grid, materials=(Material(bulk=2e7),), cg_max_iter=1, newton_max_iter=1)
    before = p.copy()
    with pytest.raises(implicit.SolveFailure):
        implicit.step(model, p, 0.01)
    for k, a in before.arrays().items():
        np.testing.assert_array_equal(a, p.arrays()[k])


def test_same_input_gives_same_bits_on_any_thread_count():
    import numba
    grid, base = _dam()
    model = Model(grid, materials=(Material(bulk=1e5, viscosity=1.0),))
    runs = []
    for threads in (2, 1):
        p = base.copy()
        implicit.advance(model, p, 0.0, 0.03, nthreads=min(threads, numba.config.NUMBA_NUM_THREADS))
        runs.append(p)
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    for k, a in runs[0].arrays().items():
        np.testing.assert_array_equal(a, runs[1].arrays()[k], err_msg=k)


# --- bad input -------------------------------------------------------------------------------------

def test_bad_material_parameters_are_named():
    with pytest.raises(InputError, match=r"bulk must be positive"):
        Material(bulk=-1.0)
    with pytest.raises(InputError, match=r"viscosity must be non-negative"):
        Material(viscosity=-2.0)
    with pytest.raises(InputError, match=r"Poisson ratio \(poisson\) must be below 0.5"):
        solid_material(poisson=0.5)
    with pytest.raises(InputError, match=r"Poisson ratio \(poisson\)"):
        solid_material(poisson=0.7)
    with pytest.raises(InputError, match=r"Young's modulus"):
        solid_material(young=-1.0)
    with pytest.raises(InputError, match=r"newton_tol"):
        Model(GridSpec.box((0, 0), (1, 1), 0.1), newton_tol=0.0)


@pytest.mark.parametrize("dt", [0.0, -1e-3, float("nan"), float("inf")])
def test_bad_dt_is_named(dt):
    grid, p = _dam()
    with pytest.raises(InputError, match=r"time step dt must be positive and finite"):
        implicit.step(Model(grid), p, dt)


def test_empty_particle_set_is_rejected():
    grid, p = _dam()
    empty = Particles.create(np.zeros((0, 2)), 1000.0, vol0=1e-4)
    with pytest.raises(InputError, match=r"particle set is empty"):
        implicit.advance(Model(grid), empty, 0.0, 0.01)
    with pytest.raises(InputError, match=r"particle set is empty"):
        implicit.step(Model(grid), empty, 0.01)
    with pytest.raises(InputError, match=r"t1 > t0"):
        implicit.advance(Model(grid), p, 0.1, 0.1)


@pytest.mark.slow
def test_stiff_implicit_dam_break_surge_front_matches_martin_moyce():
    """The stiff (c = 150 m/s) dam break of validation/dam_break.py (tools/bench_implicit.py's scene) at
    64 cells/m, implicit at the advection step: surge front within 10 % of Martin & Moyce 1952 for 1 <= T <= 3. Measured: RMS 6.6 %,
    max 8.5 % (explicit at its sound-CFL step on the same scene: 8.1 %, 10.2 %)."""
    from validation.dam_break import run_dam_break
    r = run_dam_break(implicit, 64, 0.34, 1e-2, 1, newton_rtol=0.2)
    print(f"front error RMS {r['rms_err']:.3f}, max {r['max_err']:.3f}, {r['steps']} steps")
    assert r["max_err"] < 0.10


def test_warm_start_saves_iterations_and_changes_the_answer_only_within_tolerance():
    import dataclasses
    grid, p0 = _dam(lam=2e6)
    model = Model(grid, materials=(Material(bulk=2e6),), walls="separate", newton_tol=1e-4)
    out = {}
    for warm in (False, True):
        m = dataclasses.replace(model, warm_start=warm)
        p = p0.copy()
        st = implicit.advance(m, p, 0.0, 0.05)
        out[warm] = (p, sum(e["cg"] for e in st.events if e["event"] == "implicit_step"), st.steps)
    (pc, cg_cold, n_cold), (pw, cg_warm, n_warm) = out[False], out[True]
    print(f"CG iterations cold {cg_cold}, warm {cg_warm} ({n_cold} / {n_warm} steps)")
    assert cg_warm < cg_cold
    assert np.abs(pc.x - pw.x).max() < 0.02 * grid.dx


def test_a_node_a_rounding_error_inside_a_particles_support_is_left_out_of_the_solve():
    """implicit.NODE_MASS_FLOOR: a particle placed so that one of its stencil nodes lies a rounding
    error inside the quadratic B-spline's support (weight ~1e-30) gave that node a mass of ~1e-38 kg
    and a singular Hessian block (a pinned-ramp bake stopped at 0.2 s). The node is left out; the
    step succeeds and conserves the momentum as without the particle's stray weight."""
    dx = 1e-3
    grid = GridSpec((0.0, 0.0), dx, (16, 16))
    p = block(2, (5 * dx, 5 * dx), (9 * dx, 9 * dx), dx)
    # one more particle at 1.5 dx from node (12, 7), to rounding: a weight there of 0 or a rounding error
    x_edge = np.array([[12 * dx - 1.5 * dx + 1e-18, 7 * dx]])
    q = Particles.create(np.concatenate([p.x, x_edge]), 1000.0, vol0=np.r_[p.vol0, p.vol0[:1]])
    q.v[:] = 0.01
    model = Model(grid, materials=(Material(bulk=1e5, viscosity=0.1),), gravity=(0.0, 0.0), walls=None,
                  newton_tol=1e-10)
    ws = implicit.ImplicitWorkspace(model, q.n)
    prob = implicit.Problem(model, q, 1e-3, 0.0, ws)
    G = ws.G.reshape(-1, 3)
    tiny = np.flatnonzero((G[:, 0] > 0.0) & (G[:, 0] < 1e-20 * G[:, 0].max()))
    assert tiny.size > 0 and not np.isin(tiny, prob.act).any()
    P0 = (q.mass[:, None] * q.v).sum(0)
    implicit.step(model, q, 1e-3, 0.0, ws)
    np.testing.assert_allclose((q.mass[:, None] * q.v).sum(0), P0, rtol=1e-9)
