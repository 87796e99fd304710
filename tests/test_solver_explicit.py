"""Explicit APIC MPM: conservation, hydrostatics, collider non-penetration, determinism, bad input."""
import numpy as np
import pytest

from conftest import block, lattice
from solver import Collider, GridSpec, InputError, Material, Model, Particles, StepFailure
from solver.integrators.explicit import Workspace, advance, stable_dt, step
from solver.terms.materials import liquid_pressure
from test_solver_transfer import angular_momentum_particles


def _ball(dim, centre, radius, spacing):
    pts = lattice(np.asarray(centre) - radius, np.asarray(centre) + radius, spacing)
    return pts[np.linalg.norm(pts - centre, axis=1) < radius]


def test_free_spinning_blob_conserves_mass_and_both_momenta(dim):
    dx = 0.05
    grid = GridSpec((0.0,) * dim, dx, (40,) * dim)
    c = np.full(dim, 1.0)
    x = _ball(dim, c, 0.3, dx / 2)
    p = Particles.create(x, 1000.0, vol0=(dx / 2) ** dim)
    omega = np.zeros((dim, dim))
    omega[0, 1], omega[1, 0] = -2.0, 2.0                  # rotation about z
    p.v[:] = (x - c) @ omega.T + np.r_[0.3, -0.2, 0.1][:dim]
    p.C[:] = omega
    p.J[:] = 1.0 + 0.02 * np.sin(7 * x[:, 0])             # some pressure to push things around
    model = Model(grid, materials=(Material(bulk=2e4),), gravity=(0.0,) * dim, walls=None)
    m0 = p.mass.sum()
    P0 = (p.mass[:, None] * p.v).sum(0)
    L0 = np.asarray(angular_momentum_particles(p, dx))
    ws = Workspace(model, p.n)
    dt = 0.5 * stable_dt(model, np.abs(p.v).max() * 2)
    for k in range(100):
        step(model, p, dt, k * dt, ws)
    P1 = (p.mass[:, None] * p.v).sum(0)
    L1 = np.asarray(angular_momentum_particles(p, dx))
    pscale = (p.mass * np.linalg.norm(p.v, axis=1)).sum()
    lscale = (p.mass * np.linalg.norm(p.x, axis=1) * np.linalg.norm(p.v, axis=1)).sum()
    assert p.mass.sum() == m0
    assert np.all(np.abs(P1 - P0) <= 1e-11 * pscale)
    assert np.all(np.abs(L1 - L0) <= 1e-11 * lscale)
    assert np.abs(p.J - 1).max() > 1e-3                 # it did deform: the test is not trivial


@pytest.mark.parametrize("dim,dx,width", [(2, 1 / 32, 0.5), (3, 1 / 20, 0.45)], ids=["2d", "3d"])
def test_hydrostatic_column_comes_to_rest_with_rho_g_h(dim, dx, width):
    H = 0.25
    rho, lam, eta = 1000.0, 1e5, 200.0
    grid = GridSpec.box((0.0,) * dim, (width,) * (dim - 1) + (0.5,), dx)
    lo = (2 * dx,) * dim
    hi = (width - 2 * dx,) * (dim - 1) + (2 * dx + H,)
    p = block(dim, lo, hi, dx, density=rho)
    model = Model(grid, materials=(Material(density=rho, bulk=lam, viscosity=eta),), walls="separate",
                  sound_cfl=0.6)
    t = 0.0
    for k in range(60):
        advance(model, p, t, t + 0.05)
        t += 0.05
    g = 9.81
    assert np.abs(p.v).max() < 0.01 * np.sqrt(g * H)     # at rest
    pr = liquid_pressure(p.J, p.material, model.material_table())
    z = p.x[:, -1]
    depth_mid = H / 2
    mid = np.abs(z - (2 * dx + depth_mid)) < dx
    # the free surface sits lower by the compression: height = H * mean(J)
    expected = rho * g * (H * p.J.mean() - depth_mid)
    assert abs(pr[mid].mean() / expected - 1.0) < 0.05


def _tilted_plane_sdf(dim, normal, point, lo, hi, h):
    axes = [np.arange(lo[a], hi[a] + h / 2, h) for a in range(dim)]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    return (X - point) @ normal


def test_sphere_dropped_on_tilted_plane_never_penetrates(dim):
    dx = 0.04 if dim == 2 else 0.05
    L = 1.2
    grid = GridSpec.box((0.0,) * dim, (L,) * dim, dx)
    up = np.zeros(dim)
    up[-1] = 1.0
    tilt = np.zeros(dim)
    tilt[0] = 1.0
    n = np.cos(0.35) * up + np.sin(0.35) * tilt
    point = 0.35 * up + 0.5 * tilt
    h = dx / 2
    sdf = _tilted_plane_sdf(dim, n, point, np.zeros(dim), np.full(dim, L), h)
    col = Collider(sdf, (0.0,) * dim, h, boundary="separate", friction=0.2, name="tilted plane")
    centre = np.full(dim, 0.55)
    centre[-1] = 0.85
    p = Particles.create(_ball(dim, centre, 0.12, dx / 2), 1000.0, vol0=(dx / 2) ** dim)
    model = Model(grid, materials=(Material(bulk=5e4),), colliders=(col,), walls="separate")
    phi0 = (p.x - point) @ n
    assert phi0.min() > 0.2
    t = 0.0
    closest = np.inf
    for frame in range(12):
        advance(model, p, t, t + 1 / 24)
        t += 1 / 24
        phi = (p.x - point) @ n
        assert phi.min() >= -1e-9, f"penetration {phi.min()} at frame {frame}"
        closest = min(closest, phi.min())
    assert closest < 0.5 * dx                             # it did reach the plane


def test_same_input_gives_same_bits_on_any_thread_count(dim):
    import numba
    dx = 1 / 32 if dim == 2 else 1 / 16
    grid = GridSpec.box((0.0,) * dim, (0.6,) * dim, dx)
    hi = (0.3,) * (dim - 1) + (0.45,)
    base = block(dim, (2 * dx,) * dim, hi, dx)
    model = Model(grid, materials=(Material(bulk=2e4),))
    runs = []
    for threads in (2, 2, 1):
        p = base.copy()
        advance(model, p, 0.0, 0.1, nthreads=min(threads, numba.config.NUMBA_NUM_THREADS))
        runs.append(p)
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    for other in runs[1:]:
        for k, a in runs[0].arrays().items():
            np.testing.assert_array_equal(a, other.arrays()[k], err_msg=k)
    assert not np.array_equal(runs[0].x, base.x)


def test_advance_lands_exactly_on_the_frame_boundary():
    dx = 1 / 32
    grid = GridSpec.box((0.0, 0.0), (0.5, 0.5), dx)
    p = block(2, (2 * dx, 2 * dx), (0.2, 0.3), dx)
    model = Model(grid)
    x0 = p.x.copy()
    stats = advance(model, p, 1.0, 1.0 + 1 / 24)
    assert stats.steps >= 1
    assert stats.dt_max_used <= stable_dt(model, stats.max_speed) * 1.0001 or stats.steps == 1
    assert abs(stats.dt_max_used * stats.steps - 1 / 24) < 1e-9 or stats.dt_min_used < stats.dt_max_used
    assert not np.array_equal(x0, p.x)


# --- bad input -------------------------------------------------------------------------------------

def _small(dim=2):
    dx = 0.05
    grid = GridSpec.box((0.0,) * dim, (1.0,) * dim, dx)
    p = block(dim, (0.3,) * dim, (0.5,) * dim, dx)
    return grid, p


def test_particles_outside_the_domain_are_rejected_with_their_id():
    grid, p = _small()
    p.x[5] = [0.01, 0.5]
    with pytest.raises(InputError, match=r"outside the simulation domain, first id 5"):
        advance(Model(grid), p, 0.0, 0.01)


def test_nan_in_state_is_rejected_naming_the_array():
    grid, p = _small()
    p.v[3, 1] = np.nan
    with pytest.raises(InputError, match=r"particle 'v' is not finite.*first id 3"):
        advance(Model(grid), p, 0.0, 0.01)


def test_unsatisfiable_cfl_bound_raises_step_failure():
    grid, p = _small()
    p.v[:, 0] = 400.0
    with pytest.raises(StepFailure, match=r"CFL bound needs dt = .* < dt_min"):
        advance(Model(grid, dt_min=1e-4, dt_max=1e-2, walls=None), p, 0.0, 0.01)


def test_collider_grid_with_wrong_shape_is_rejected():
    with pytest.raises(InputError, match=r"collider 'floor': SDF grid has 2 axes"):
        Collider(np.zeros((4, 4)), (0.0, 0.0, 0.0), 0.1, name="floor")
    with pytest.raises(InputError, match=r"at least 2 samples"):
        Collider(np.zeros((1, 4)), (0.0, 0.0), 0.1, name="floor")
    grid, _ = _small(3)
    with pytest.raises(InputError, match=r"collider 'wall' is 2D but the grid is 3D"):
        Model(grid, colliders=(Collider(np.zeros((4, 4)), (0.0, 0.0), 0.1, name="wall"),))


def test_bad_material_and_time_arguments_are_named():
    with pytest.raises(InputError, match=r"bulk must be positive"):
        Material(bulk=-1.0)
    with pytest.raises(InputError, match=r"viscosity must be non-negative"):
        Material(viscosity=-1.0)
    grid, p = _small()
    with pytest.raises(InputError, match=r"t1 > t0"):
        advance(Model(grid), p, 0.1, 0.1)
    with pytest.raises(InputError, match=r"t1 > t0"):
        advance(Model(grid), p, 0.0, float("nan"))
    # an empty set is an error for both integrators (the pipeline skips frames before an emitter starts)
    with pytest.raises(InputError, match=r"particle set is empty"):
        advance(Model(grid), Particles.create(np.zeros((0, 2)), 1000.0, vol0=1e-4), 0.0, 0.01)


def test_particle_leaving_the_domain_mid_run_stops_with_its_id():
    dx = 0.05
    grid = GridSpec.box((0.0, 0.0), (1.0, 1.0), dx)
    p = block(2, (0.4, 0.4), (0.6, 0.6), dx)
    p.v[:, 0] = 2.0
    with pytest.raises(StepFailure, match=r"particle\(s\) left the simulation domain at t = 0\.1\d* s, first id \d+ at "
                                          r"\[0\.9"):
        advance(Model(grid, walls=None, gravity=(0.0, 0.0)), p, 0.0, 0.5)


def test_explicit_elastic_block_keeps_its_shape_after_landing():
    """A fixed-corotated block dropped on the floor with the explicit integrator: it lands, stays
    finite and stays a block (a liquid of the same bulk modulus would spread)."""
    from solver.terms.materials import solid_material
    dx = 0.05
    grid = GridSpec.box((0.0, 0.0), (1.0, 1.0), dx)
    lo, hi = np.array([0.35, 0.3]), np.array([0.65, 0.6])
    p = block(2, lo, hi, dx, with_F=True)
    mat = solid_material(young=2e5, poisson=0.3)
    model = Model(grid, materials=(mat,), walls="separate")
    width0 = np.ptp(p.x[:, 0])
    t = 0.0
    lowest = np.inf
    for _ in range(12):
        advance(model, p, t, t + 1 / 24)
        t += 1 / 24
        lowest = min(lowest, p.x[:, 1].min())
    assert np.all(np.isfinite(p.x))
    assert lowest < 3 * dx                                  # it fell onto the floor (grid BC within a cell)
    assert abs(np.ptp(p.x[:, 0]) / width0 - 1.0) < 0.1      # and did not spread like a liquid
    assert np.abs(np.linalg.det(p.F) - 1.0).max() < 0.2


def test_substeps_are_equal_and_sum_to_the_frame():
    """A block at rest with dt_max = 1/100 s: a 1/24 s frame takes exactly ceil(100/24) = 5 equal steps."""
    dx = 1 / 32
    grid = GridSpec.box((0.0, 0.0), (0.5, 0.5), dx)
    p = block(2, (2 * dx, 2 * dx), (0.2, 0.3), dx)
    model = Model(grid, dt_max=1e-2, gravity=(0.0, 0.0), materials=(Material(bulk=10.0),))
    stats = advance(model, p, 2.0, 2.0 + 1 / 24)
    assert stats.steps == 5
    assert stats.dt_min_used == stats.dt_max_used == pytest.approx((1 / 24) / 5, rel=1e-14)
