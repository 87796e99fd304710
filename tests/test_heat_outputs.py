"""Heat fields in the outputs: a 3D drop diffused by the heat stage, its surface VDB (FloatGrids
``temperature`` and ``concentration``) and USD points (primvars) written and read back."""
import numpy as np
import pytest
from pxr import Usd, UsdGeom

from conftest import lattice
from pipeline import surface, usd_export, vdb
from pipeline.scene import SurfaceConfig
from pipeline.stages import particle_scalars
from solver import GridSpec, Material, Model, Particles
from solver.heat.settings import HeatSettings
from solver.integrators import driver

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def warm_drop():
    """A ball of R = 4 dx, T linear in x, c = 0.1 on one half, one heat step with Robin cooling (3D)."""
    dx = 0.01
    grid = GridSpec((0.0, 0.0, 0.0), dx, (16, 16, 16))
    c = np.full(3, 0.08)
    x = lattice(c - 4 * dx, c + 4 * dx, dx / 2)
    x = x[np.linalg.norm(x - c, axis=1) < 4 * dx]
    p = Particles.create(x, 1000.0, vol0=(dx / 2) ** 3)
    p.set_field("temperature", 300.0 + 1000.0 * (x[:, 0] - c[0]))
    p.set_field("concentration", np.where(x[:, 1] > c[1], 0.1, 0.0))
    model = Model(grid, materials=(Material(bulk=1e3, heat_capacity=4000.0, conductivity=0.6, diffusivity=1e-9),),
                  gravity=(0.0, 0.0, 0.0), walls=None, dt_max=1.0,
                  heat=HeatSettings(ambient_temperature=290.0, surface_transfer=100.0))
    E0 = float((4000.0 * p.mass * p.field("temperature")).sum())
    driver.advance(model, p, 0.0, 1.0, integrator="implicit")
    return p, grid, E0


def test_a_3d_heat_step_cools_by_its_surface_flux_and_keeps_the_solute(warm_drop):
    p, grid, E0 = warm_drop
    E1 = float((4000.0 * p.mass * p.field("temperature")).sum())
    m = p.mass.sum()
    assert E1 < E0 and (E0 - E1) < 100.0 * 1.0 * 4 * np.pi * (4 * grid.dx) ** 2 * 15.0   # |q| ≤ h A ΔT_max
    assert float((p.mass * p.field("concentration")).sum()) == pytest.approx(0.1 * m / 2, rel=0.05)


def test_surface_vdb_holds_temperature_and_concentration_grids(warm_drop, tmp_path):
    p, grid, _ = warm_drop
    grids = surface.surface_grids(p.x, p.v, p.vol0, grid.origin, grid.dx, SurfaceConfig(), particle_scalars(p))
    path = str(tmp_path / "surface.1001.vdb")
    vdb.write(path, grids, {"frame": 1001, "dx": grid.dx * 0.5})
    back, _ = vdb.read(path)
    assert {"surface", "vel", "temperature", "concentration"} <= set(back)
    T = back["temperature"]
    assert isinstance(T, vdb.vdb.FloatGrid)
    lo, hi = vdb.active_bbox(T)
    dense = vdb.to_dense(T, lo, tuple((np.asarray(hi) - lo + 1).tolist()))
    vals = dense[dense != 0.0]
    Tp = p.field("temperature")
    assert vals.size > 100 and Tp.min() - 1e-3 <= vals.min() and vals.max() <= Tp.max() + 1e-3
    half = dense.shape[0] // 2                       # hotter at +x, as the particles
    assert dense[half:][dense[half:] != 0].mean() > dense[:half][dense[:half] != 0].mean() + 5.0


def test_usd_points_carry_temperature_and_concentration_primvars(warm_drop, tmp_path):
    p, _, _ = warm_drop
    path = str(tmp_path / "points.1001.usdc")
    usd_export.write_points(path, 1001, 24.0, p.x, p.v, np.cbrt(p.vol0), p.ids,
                            {"J": p.J, "material": p.material, **particle_scalars(p)})
    stage = Usd.Stage.Open(path)
    pts = UsdGeom.Points(stage.GetPrimAtPath(usd_export.POINTS))
    api = UsdGeom.PrimvarsAPI(pts)
    order = np.argsort(p.ids, kind="stable")
    for name in ("temperature", "concentration"):
        got = np.asarray(api.GetPrimvar(name).Get(1001))
        np.testing.assert_array_equal(got, p.field(name)[order].astype(np.float32))
