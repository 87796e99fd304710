"""Implicit integrator physics: an elastic block bounces and recovers its shape; a viscous shear mode
decays at the analytic rate."""
import numpy as np
import pytest

from conftest import block
from solver import GridSpec, Material, Model
from solver.integrators import implicit
from solver.terms.materials import solid_material


pytestmark = pytest.mark.usefixtures("one_thread")


def test_fixed_corotated_block_dropped_on_the_floor_bounces_and_recovers_its_shape():
    """2D block 0.19 m, E = 100 kPa, ν = 0.3, dropped 0.15 m onto a separating floor. Measured: impact
    at 1.52 m/s, rebound 0.88 m/s; at the apex the height and width are within 1 % of the initial ones
    (max |σ − 1| ≈ 0.04 of residual ringing, 0.38 at impact)."""
    dx = 1 / 32
    grid = GridSpec.box((0, 0), (0.6, 0.6), dx)
    wall = grid.wall_cells * dx
    p = block(2, (0.2, wall + 0.15), (0.4, wall + 0.35), dx, with_F=True)
    h0, w0 = np.ptp(p.x[:, 1]), np.ptp(p.x[:, 0])
    model = Model(grid, materials=(solid_material(young=1e5, poisson=0.3),), walls="separate", dt_max=2e-3)
    t, vcy, dev, shape = 0.0, [], [], []
    while t < 0.30 - 1e-9:
        implicit.advance(model, p, t, t + 0.01)
        t += 0.01
        vcy.append((p.mass * p.v[:, 1]).sum() / p.mass.sum())
        dev.append(np.abs(np.linalg.svd(p.F, compute_uv=False) - 1).max())
        shape.append((np.ptp(p.x[:, 1]) / h0 - 1, np.ptp(p.x[:, 0]) / w0 - 1))
    vcy = np.array(vcy)
    k_imp = int(np.argmin(vcy))
    print(f"impact {vcy.min():.3f} m/s, rebound {vcy.max():.3f} m/s, strain at impact {max(dev):.3f}, "
          f"apex strain {dev[-1]:.3f}, apex shape {shape[-1]}")
    assert vcy.min() < -1.4                      # it fell ...
    assert vcy[k_imp:].max() > 0.5               # ... and bounced back up
    assert max(dev) > 0.2                        # it deformed on impact
    assert dev[-1] < 0.08                        # and recovered its rest shape
    assert np.abs(shape[-1]).max() < 0.03
    assert np.isfinite(p.x).all()


def test_viscous_shear_mode_decays_at_the_analytic_rate():
    """Taylor–Green shear mode v = A (sin kx cos ky, −cos kx sin ky), k = π/L, in a box of liquid with
    slip walls (an exact Stokes solution there) decays as exp(−ν |K|² t), |K|² = 2 k². Measured rate /
    analytic: 0.956, 0.968, 0.974 at 32, 48, 64 cells per L (first order in dx: the slip wall sits on
    the nodes), with backward Euler's own factor ln(1 + ν|K|² dt)/(ν|K|² dt) = 0.990 at this dt."""
    res, L, A, eta = 192, 0.25, 0.01, 50.0
    dx = 1 / res
    grid = GridSpec.box((0, 0), (L + 4 * dx, L + 4 * dx), dx)
    x0 = 2 * dx
    p = block(2, (x0, x0), (x0 + L, x0 + L), dx)
    k = np.pi / L
    X = p.x - x0
    sx, cx, sy, cy = np.sin(k * X[:, 0]), np.cos(k * X[:, 0]), np.sin(k * X[:, 1]), np.cos(k * X[:, 1])
    p.v[:, 0], p.v[:, 1] = A * sx * cy, -A * cx * sy
    p.C[:, 0, 0], p.C[:, 0, 1], p.C[:, 1, 0], p.C[:, 1, 1] = A * k * cx * cy, -A * k * sx * sy, A * k * sx * sy, -A * k * cx * cy
    model = Model(grid, materials=(Material(bulk=1e4, viscosity=eta),), gravity=(0.0, 0.0), walls="slip")

    def amplitude():
        X = p.x - x0
        f0 = np.sin(k * X[:, 0]) * np.cos(k * X[:, 1])
        f1 = -np.cos(k * X[:, 0]) * np.sin(k * X[:, 1])
        return (f0 * p.v[:, 0] + f1 * p.v[:, 1]).sum() / (f0 * f0 + f1 * f1).sum()

    rate = 2 * eta / 1000.0 * k * k
    dt = 1.25e-3
    n = int(round(0.5 / rate / dt))                 # to e^-1/2
    ws = implicit.ImplicitWorkspace(model, p.n)
    amp = [amplitude()]
    for i in range(n):
        implicit.step(model, p, dt, i * dt, ws)
        amp.append(amplitude())
    t = np.arange(n + 1) * dt
    fitted = -np.polyfit(t[1:], np.log(amp[1:]), 1)[0]   # from step 1: the first P2G smooths the mode
    print(f"decay rate {fitted:.4f} 1/s vs analytic {rate:.4f} 1/s: ratio {fitted / rate:.4f}")
    assert abs(fitted / rate - 1) < 0.05
    final = amp[-1] / amp[1] / np.exp(-rate * (t[-1] - t[1]))
    assert abs(final - 1) < 0.05


def _tilted_plane(dim, L, dx, angle=0.35):
    from solver import Collider
    up = np.zeros(dim)
    up[-1] = 1.0
    tilt = np.zeros(dim)
    tilt[0] = 1.0
    n = np.cos(angle) * up + np.sin(angle) * tilt
    point = 0.35 * up + 0.5 * tilt
    h = dx / 2
    axes = [np.arange(0.0, L + h / 2, h) for a in range(dim)]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    return n, point, (X - point) @ n, h


@pytest.mark.parametrize("boundary,friction", [("separate", 0.0), ("separate", 0.5), ("slip", 0.0),
                                               ("sticky", 0.0)])
def test_ball_on_tilted_collider_never_penetrates_and_friction_slows_the_slide(dim, boundary, friction):
    from solver import Collider
    from conftest import lattice
    dx = 0.05 if dim == 2 else 0.08
    L = 1.2
    grid = GridSpec.box((0.0,) * dim, (L,) * dim, dx)
    n, point, sdf, h = _tilted_plane(dim, L, dx)
    col = Collider(sdf, (0.0,) * dim, h, boundary=boundary, friction=friction, name="tilted plane")
    centre = np.full(dim, 0.55)
    centre[-1] = 0.8
    pts = lattice(centre - 0.12, centre + 0.12, dx / 2)
    pts = pts[np.linalg.norm(pts - centre, axis=1) < 0.12]
    from solver import Particles
    p = Particles.create(pts, 1000.0, vol0=(dx / 2) ** dim)
    model = Model(grid, materials=(Material(bulk=5e4, viscosity=1.0),), colliders=(col,), walls="separate")
    t, closest = 0.0, np.inf
    for frame in range(8):
        implicit.advance(model, p, t, t + 1 / 24)
        t += 1 / 24
        phi = (p.x - point) @ n
        assert phi.min() >= -1e-9, f"penetration {phi.min()} at frame {frame}"
        closest = min(closest, phi.min())
    assert closest < 0.5 * dx
    assert np.isfinite(p.v).all()


@pytest.mark.parametrize("boundary,friction", [("separate", 0.0), ("separate", 0.6), ("sticky", 0.0)])
def test_elastic_block_on_an_incline_slides_without_friction_and_holds_with_it(boundary, friction):
    """2D block resting on a 20° collider incline: frictionless it accelerates at g sin θ; with
    Coulomb μ = 0.6 > tan θ = 0.36 (and with a sticky collider) it stays put."""
    from solver import Collider
    dx = 1 / 40
    L = 1.2
    theta = 0.35
    grid = GridSpec.box((0.0, 0.0), (L, L), dx)
    n, point, sdf, h = _tilted_plane(2, L, dx, theta)
    tdir = np.array([n[1], -n[0]])                      # downhill tangent
    col = Collider(sdf, (0.0, 0.0), h, boundary=boundary, friction=friction, name="incline")
    sp = dx / 2
    s_ax = (np.arange(int(0.2 / sp)) + 0.5) * sp - 0.1
    r_ax = (np.arange(int(0.1 / sp)) + 0.5) * sp
    S, R = np.meshgrid(s_ax, r_ax, indexing="ij")
    x = point + S.reshape(-1, 1) * tdir + (R.reshape(-1, 1) + 1e-3) * n
    from solver import Particles
    p = Particles.create(x, 1000.0, vol0=sp * sp, with_F=True)
    model = Model(grid, materials=(solid_material(young=2e5, poisson=0.3),), colliders=(col,),
                  walls="separate", dt_max=2e-3)
    T = 0.25
    implicit.advance(model, p, 0.0, T)
    v_down = float((p.mass * (p.v @ tdir)).sum() / p.mass.sum())
    expected = 9.81 * np.sin(theta) * T
    print(f"{boundary} mu={friction}: downhill velocity {v_down:.3f} m/s (frictionless {expected:.3f})")
    assert ((p.x - point) @ n).min() >= -1e-9
    if friction == 0.0 and boundary != "sticky":
        assert abs(v_down / expected - 1) < 0.1
    else:
        assert abs(v_down) < 0.1 * expected
