"""Contact angle hysteresis (issue 11): advancing and receding angles θ_a ≥ θ_r on the supports, the
wetting energy as a dissipation potential of the wetted-area rate (``solver.terms.WettingHysteresis``,
``solver.terms.energy_contact``, "Hysteresis"); ``docs/validation/contact.md`` has the measurements."""
import math

import numpy as np
import pytest

from solver import Collider, GridSpec, Material, Model, Particles
from solver.errors import InputError
from solver.integrators import driver
from solver.integrators.implicit import ImplicitWorkspace, Problem, solve
from solver import terms as T
from solver.surface.surface_step import SurfaceStage, capillary_dt
from validation.caps import DX, K, cap_scene, centroid, footprint, ramp_scene

pytestmark = pytest.mark.usefixtures("one_thread")


def _problem(theta, adv, rec, dim=2, R=8, seed=0, **kw):
    model, p, floor = cap_scene(theta, 90.0, R=R, dim=dim, contact_angle_advancing=adv,
                                contact_angle_receding=rec, **kw)
    stage = SurfaceStage(K)
    stage.begin(model, p, 0.0, 1.0)
    dt = 2e-3
    ws = ImplicitWorkspace(model, p.n)
    q, terms, ctx = stage.before(model, p, dt, 0.0, ws, "implicit")
    prob = Problem(model, q, dt, 0.0, ws, T.material_terms(model) + terms)
    rng = np.random.default_rng(seed)
    v = prob.vstar + 0.05 * rng.normal(size=prob.vstar.shape)
    return prob, v, rng, terms, ctx[2]


# ------------------------------------------------------------------------------------------------
# the term


def test_equal_angles_keep_todays_wetting_term_bit_for_bit():
    """contact_angle_advancing = contact_angle_receding = contact_angle: the plain Wetting term (no
    contact line), and the same bits after an implicit advance as the model without the keys."""
    import dataclasses
    model, p, floor = cap_scene(60.0, 90.0, R=6)
    same = dataclasses.replace(model, contact_angle_advancing=60.0, contact_angle_receding=60.0)
    assert not same.hysteresis
    prob, v, rng, terms, wet = _problem(60.0, 60.0, 60.0, R=6)
    assert [t.name for t in terms].count("wetting") == 1 and wet.k_adv is None and wet.cl_s is None
    q = p.copy()
    driver.advance(model, p, 0.0, 0.02, integrator="implicit", stages=[SurfaceStage(K)])
    driver.advance(same, q, 0.0, 0.02, integrator="implicit", stages=[SurfaceStage(K)])
    assert np.array_equal(p.x, q.x) and np.array_equal(p.v, q.v)


@pytest.mark.parametrize("dim", [2, 3])
def test_hysteresis_gradient_and_hessian_product_match_finite_differences(dim):
    """Ψ_h's gradient against central differences of its value; inside the blend (|x| <= ε at every
    contact point: v̂ − v* scaled down) its Hessian product against central differences of the
    gradient; beyond it the Newton blocks are the Huber majorizer's, ½Δ ℓ / |x| u uᵀ (PSD)."""
    prob, v, rng, terms, wet = _problem(90.0, 120.0, 60.0, dim=dim, R=8 if dim == 2 else 4)
    (term,) = [t for t in terms if t.name == "wetting_hysteresis"]
    assert term.cs.shape[0] > 0 and np.isclose(term.eps, prob.model.hysteresis_creep * prob.dt)
    for scale, inside in ((1.0, False), (1e-4, True)):
        vv = prob.vstar + scale * (v - prob.vstar)
        g = np.zeros_like(vv)
        term.add_gradient(prob, vv, g, hessian=True)
        x = prob.dt * np.einsum("rii->r", term._cL)
        out = np.abs(x) > term.eps
        assert (not out.any()) if inside else out.mean() > 0.8
        for _ in range(2):
            dv = rng.normal(size=vv.shape)
            h = 1e-6 * scale
            fd = (term.value(prob, vv + h * dv) - term.value(prob, vv - h * dv)) / (2 * h)
            assert abs(fd - float((g * dv).sum())) <= 1e-7 * np.abs(g).sum() * np.abs(dv).max()
            hv = np.zeros_like(vv)
            term.add_hessp(prob, dv, hv)
            assert float((hv * dv).sum()) >= 0.0
            if inside:
                g1, g2 = np.zeros_like(vv), np.zeros_like(vv)
                term.add_gradient(prob, vv + h * dv, g1)
                term.add_gradient(prob, vv - h * dv, g2)
                term.add_gradient(prob, vv, np.zeros_like(vv), hessian=True)
                np.testing.assert_allclose(hv, (g1 - g2) / (2 * h), rtol=0, atol=1e-6 * np.abs(hv).max())
        if not inside:    # the majorizer's blocks beyond the blend, the exact ones inside
            c = term.cl * term.chalf / np.maximum(np.abs(x), term.eps) * (dim - 1)   # tr u uᵀ = d − 1
            assert np.allclose(np.einsum("rii->r", term.H), c, rtol=1e-12)


def test_a_translation_along_the_wall_costs_the_furmidge_force():
    """Moving the drop by δ along the floor advances one end and recedes the other: Ψ_h rises by
    k (cos θ_r − cos θ_a) δ per unit depth (2D; the linear part only sees ∇v̂), either way."""
    prob, v, rng, terms, wet = _problem(90.0, 120.0, 60.0, R=6)
    (term,) = [t for t in terms if t.name == "wetting_hysteresis"]
    e0 = term.value(prob, np.zeros_like(v))
    d = 1e-3                                   # [m] over the step
    for sgn in (1.0, -1.0):
        u = np.zeros_like(v)
        u[:, 0] = sgn * d / prob.dt
        # |δ|_ε = δ − ε/2 beyond the blend
        want = K * (math.cos(math.radians(60)) - math.cos(math.radians(120))) * (1 - 0.5 * term.eps / d)
        assert (term.value(prob, u) - e0) / d == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize("factor", [1.0, 100.0])
def test_the_implicit_step_energy_never_rises_with_hysteresis(factor):
    """One implicit step (dt = 2 ms, and 100 × the capillary limit) of the cap at 90° on a floor with
    θ_r = 60°, θ_a = 120° (moving: v* random): E at every accepted Newton iterate never rises."""
    dt = 2e-3 if factor == 1.0 else factor * capillary_dt(1000.0, DX, K)
    model, p, floor = cap_scene(90.0, 90.0, R=8, dt_max=dt, contact_angle_advancing=120.0,
                                contact_angle_receding=60.0)
    p.v[:] = 0.02 * np.random.default_rng(1).normal(size=p.v.shape)
    stage = SurfaceStage(K)
    stage.begin(model, p, 0.0, 1.0)
    ws = ImplicitWorkspace(model, p.n)
    q, terms, ctx = stage.before(model, p, dt, 0.0, ws, "implicit")
    assert "wetting_hysteresis" in [t.name for t in terms]
    prob = Problem(model, q, dt, 0.0, ws, T.material_terms(model) + terms)
    trace = []
    solve(prob, trace)
    assert len(trace) >= 2
    assert np.all(np.diff(trace) <= 1e-12 * abs(trace[0]))


# ------------------------------------------------------------------------------------------------
# pinning


def test_a_drop_inside_the_band_keeps_its_footprint():
    """2D, R = 6 cells, from the 90° cap, 0.4 s, zero gravity: with θ_r = 40°, θ_a = 100° (90° inside)
    the footprint stays within 0.25 cells (measured +0.07 cells: 12.11 → 12.18, the angle 90° → 87.5°,
    the creep of the blend; docs/validation/contact.md); without hysteresis at the mean, 70°, the drop
    spreads by more than 1.5 cells (measured +1.99: 12.11 → 14.10, angle 74.9° / 72.6°)."""
    model, p, floor = cap_scene(70.0, 90.0, R=6, contact_angle_advancing=100.0, contact_angle_receding=40.0)
    ref, q, _ = cap_scene(70.0, 90.0, R=6)
    w0 = footprint(model, p, floor)
    driver.advance(model, p, 0.0, 0.4, integrator="implicit", stages=[SurfaceStage(K)])
    driver.advance(ref, q, 0.0, 0.4, integrator="implicit", stages=[SurfaceStage(K)])
    w, wr = footprint(model, p, floor), footprint(ref, q, floor)
    print(f"footprint {w0 / DX:.2f} -> {w / DX:.2f} cells (hysteresis), {wr / DX:.2f} (none)")
    assert abs(w - w0) < 0.25 * DX
    assert wr - w0 > 1.5 * DX


def test_a_drop_outside_the_band_moves_to_the_nearest_limit():
    """2D, R = 6, from the 90° cap with θ_r = 110°, θ_a = 140° (90° below the band): it beads up to the
    receding angle: at 0.4 s within [108°, 115°] (measured 108.5° / 113.8°, h/a / fit, the footprint
    11.51 → 8.78 cells; the same drop with θ = 110° and no hysteresis: 108.8° / 107.4°). It has not
    stopped there: the fit reads 116.4° and 117.4° at 0.6 and 0.8 s (114.2° and 114.9° with a creep of
    1e-4 m/s), the line still receding past θ_r (session 26, docs/validation/contact.md)."""
    from validation.caps import cap_angle
    model, p, floor = cap_scene(125.0, 90.0, R=6, contact_angle_advancing=140.0, contact_angle_receding=110.0)
    w0 = footprint(model, p, floor)
    driver.advance(model, p, 0.0, 0.4, integrator="implicit", stages=[SurfaceStage(K)])
    th_ha, th_fit = cap_angle(model, p, floor)
    print(f"angle h/a {th_ha:.1f}, fit {th_fit:.1f}; footprint {w0 / DX:.2f} -> {footprint(model, p, floor) / DX:.2f}")
    assert 108.0 < th_ha < 115.0 and 108.0 < th_fit < 115.0
    assert footprint(model, p, floor) < w0 - 2 * DX


def test_a_drop_on_a_ramp_stops_below_the_furmidge_tilt_and_slides_above():
    """2D, R = 6 cells (m = 0.056 kg/m), θ_r = 60°, θ_a = 120°, gravity along the floor at a fraction of
    the Furmidge value g_c = k (cos θ_r − cos θ_a)/m = 17.9 m/s²: at 0.5 g_c the centroid creeps at
    < 3 mm/s (measured 1.06 mm/s, the blend's u_ε) over 0.1–0.2 s; at 1.5 g_c it slides, the resistance
    m (g − a) within 15 % of the Furmidge force (measured a = 9.35 m/s²: 0.977 g_c; at 1.1 g_c 0.95 g_c);
    without hysteresis at 0.5 g_c it slides freely (measured a = g)."""
    model, p, g = ramp_scene(0.5, 120.0, 60.0)
    driver.advance(model, p, 0.0, 0.1, integrator="implicit", stages=[SurfaceStage(K)])
    x1, _ = centroid(p)
    driver.advance(model, p, 0.1, 0.2, integrator="implicit", stages=[SurfaceStage(K)])
    x2, u2 = centroid(p)
    print(f"0.5 g_c: mean speed {(x2 - x1) / 0.1:.2e} m/s, u {u2:.2e}")
    assert abs(x2 - x1) / 0.1 < 3e-3
    model, p, g = ramp_scene(1.5, 120.0, 60.0)
    driver.advance(model, p, 0.0, 0.02, integrator="implicit", stages=[SurfaceStage(K)])
    _, ua = centroid(p)
    driver.advance(model, p, 0.02, 0.06, integrator="implicit", stages=[SurfaceStage(K)])
    _, ub = centroid(p)
    print(f"1.5 g_c: acceleration {(ub - ua) / 0.04:.2f} m/s² (g = {g:.2f})")
    gc = g / 1.5
    assert 0.85 < (g - (ub - ua) / 0.04) / gc < 1.15
    model, p, g = ramp_scene(0.5, 90.0, 90.0, band=(120.0, 60.0))
    driver.advance(model, p, 0.0, 0.02, integrator="implicit", stages=[SurfaceStage(K)])
    _, u = centroid(p)
    print(f"no hysteresis, 0.5 g_c: acceleration {u / 0.02:.2f} m/s² (g = {g:.2f})")
    assert u / 0.02 > 0.8 * g


def test_the_explicit_integrator_refuses_hysteresis():
    from solver.surface.surface_step import HYSTERESIS_EXPLICIT
    model, p, floor = cap_scene(90.0, 90.0, R=6, contact_angle_advancing=120.0, contact_angle_receding=60.0)
    with pytest.raises(InputError, match="needs the implicit integrator"):
        driver.advance(model, p, 0.0, 1e-4, integrator="explicit", stages=[SurfaceStage(K)])
    assert "integrator" in HYSTERESIS_EXPLICIT


# ------------------------------------------------------------------------------------------------
# bad input


def test_bad_hysteresis_is_refused_by_the_solver():
    g = GridSpec((0.0, 0.0), DX, (20, 20))
    with pytest.raises(InputError, match="contact_angle of face -x_receding = 100° exceeds .*swap them"):
        Model(g, walls="slip", contact_angle=90.0, contact_angle_advancing=80.0, contact_angle_receding=100.0)
    with pytest.raises(InputError, match="lies outside .*set contact_angle of face -x between them"):
        Model(g, walls="slip", contact_angle=90.0, contact_angle_advancing=120.0, contact_angle_receding=100.0)
    with pytest.raises(InputError, match="strictly between 0 and 180"):
        Model(g, walls="slip", contact_angle_advancing=180.0)
    with pytest.raises(InputError, match="sticky support holds the liquid"):
        Model(g, walls="sticky", contact_angle_advancing=120.0, contact_angle_receding=60.0)
    with pytest.raises(InputError, match="one number or 4"):
        Model(g, walls="slip", contact_angle_advancing=(120.0, 120.0))
    m = Model(g, walls="slip", contact_angle_advancing=(90.0, 90.0, 90.0, 120.0), contact_angle_receding=60.0)
    assert m.hysteresis and m.contact_angle_advancing == (90.0, 90.0, 90.0, 120.0)
    assert m.theta_receding == (60.0,) * 4
    assert not Model(g, walls="slip").hysteresis
    # unset limits follow contact_angle through dataclasses.replace
    import dataclasses
    m = dataclasses.replace(Model(g, walls="slip"), contact_angle=60.0)
    assert m.theta_advancing == m.theta_receding == (60.0,) * 4 and not m.hysteresis
    sdf = np.ones((4, 4))
    with pytest.raises(InputError, match="collider 'c'.*sticky"):
        Collider(sdf, (0.0, 0.0), DX, boundary="sticky", name="c", contact_angle_advancing=120.0,
                 contact_angle_receding=60.0)
    with pytest.raises(InputError, match="collider 'c': contact_angle_receding = 100° exceeds"):
        Collider(sdf, (0.0, 0.0), DX, boundary="slip", name="c", contact_angle_advancing=80.0,
                 contact_angle_receding=100.0)
    with pytest.raises(InputError, match="pattern"):
        Collider(sdf, (0.0, 0.0), DX, boundary="slip", name="c", contact_angle_grid=np.full((4, 4), 80.0),
                 contact_angle=80.0, contact_angle_advancing=100.0)


def _toml(tmp_path, domain="", collider="", integrator="implicit"):
    from test_contact_angle import _toml as base
    path = base(tmp_path, domain, collider)
    text = open(path).read()
    with open(path, "w") as f:
        f.write(f'[scene]\nintegrator = "{integrator}"\n' + text)
    return path


def test_scene_hysteresis_parses_and_reaches_the_model(tmp_path):
    import dataclasses
    import types
    from pipeline import simulate
    from pipeline.scene import load_scene, scene_hysteresis

    sc = load_scene(_toml(tmp_path, 'walls = "slip"\ncontact_angle = 80\ncontact_angle_advancing = 100\n'
                                     'contact_angle_receding = { "-z" = 60, default = 80 }'))
    assert sc.domain.contact_angle_advancing == (100.0,) * 6
    assert sc.domain.contact_angle_receding == (80.0,) * 4 + (60.0, 80.0)
    assert scene_hysteresis(sc)
    desc = types.SimpleNamespace(lo=np.zeros(3), hi=np.full(3, 0.02), dx=0.001)
    m = simulate.build_model(sc, desc, ())
    assert m.theta_advancing == (100.0,) * 6 and m.theta_receding[4] == 60.0 and m.hysteresis
    sc = load_scene(_toml(tmp_path, collider='[[collider]]\nbox = [0, 0, 0, 0.02, 0.02, 0.002]\nboundary = "slip"\n'
                                             'contact_angle = 70\ncontact_angle_advancing = 90\n'
                                             'contact_angle_receding = 50'))
    assert (sc.collider[0].contact_angle_advancing, sc.collider[0].contact_angle_receding) == (90.0, 50.0)
    assert not scene_hysteresis(load_scene(_toml(tmp_path, 'walls = "slip"\ncontact_angle = 60')))
    # a farm variant writes the keys back (and leaves them out where unset)
    import tomllib
    from pipeline import farm
    from pipeline.scene import parse_scene
    for scene in (sc, load_scene(_toml(tmp_path, 'walls = "slip"\ncontact_angle = 60'))):
        text = farm.toml_text(farm.scene_data(scene))
        back = parse_scene(tomllib.loads(text), file="variant.toml")
        assert back.domain == scene.domain and back.collider == scene.collider
    assert "contact_angle_advancing" not in text
    sc = load_scene(_toml(tmp_path, 'walls = "slip"\ncontact_angle = 60\n[solver]\nhysteresis_creep = 5e-4'))
    assert simulate.build_model(sc, desc, ()).hysteresis_creep == 5e-4


@pytest.mark.parametrize("domain,collider,integrator,match", [
    ('walls = "slip"\ncontact_angle_advancing = 80\ncontact_angle_receding = 100', "", "implicit",
     r"domain.contact_angle_receding \(-x\) = 100 exceeds domain.contact_angle_advancing \(-x\) = 80.*swap"),
    ('walls = "slip"\ncontact_angle_advancing = 190', "", "implicit",
     r"domain.contact_angle_advancing \(-x\) must lie strictly between 0 and 180"),
    ('walls = "slip"\ncontact_angle_advancing = 130\ncontact_angle_receding = 100', "", "implicit",
     r"domain.contact_angle \(-x\) = 90 lies outside .*set domain.contact_angle \(-x\) to a value in \[100, 130\]"),
    ('walls = "sticky"\ncontact_angle_advancing = 120\ncontact_angle_receding = 60', "", "implicit",
     "sticky support holds the liquid"),
    ('walls = "slip"\ncontact_angle_advancing = 120\ncontact_angle_receding = 60', "", "explicit",
     r'needs the implicit integrator.*scene.integrator = "implicit"'),
    ("", '[[collider]]\nbox = [0, 0, 0, 0.02, 0.02, 0.002]\nboundary = "slip"\ncontact_angle_advancing = 60\n'
     'contact_angle_receding = 120', "implicit", r"collider\[0\].contact_angle_receding = 120 exceeds"),
])
def test_bad_scene_hysteresis_names_the_file_key_and_fix(tmp_path, domain, collider, integrator, match):
    from pipeline.errors import SceneError
    from pipeline.scene import load_scene

    path = _toml(tmp_path, domain, collider, integrator)
    with pytest.raises(SceneError, match=match) as e:
        load_scene(path)
    assert str(e.value).startswith(path)


def test_usd_hysteresis_is_checked_and_imported(tmp_path):
    """marangoni:contactAngleAdvancing / Receding on a collider prim: receding > advancing, out of
    (0, 180), contactAngle outside them, or on a non-slip collider: an error naming the stage, the prim,
    the attribute and the fix; on a slip collider, imported into its attrs."""
    from pxr import Sdf, UsdGeom, UsdPhysics
    from pipeline.assets import import_scene
    from pipeline.errors import AssetError
    from test_pipeline_import import _scene_with, cube, emitter, make_stage

    path = tmp_path / "wet.usda"
    stage = make_stage(path)
    UsdGeom.Xform.Define(stage, "/World")
    c = cube(stage, "/World/table")
    prim = c.GetPrim()
    UsdPhysics.CollisionAPI.Apply(prim)
    e = cube(stage, "/World/drop", size=0.2)
    emitter(e.GetPrim())
    th = prim.CreateAttribute("marangoni:contactAngle", Sdf.ValueTypeNames.Float)
    adv = prim.CreateAttribute("marangoni:contactAngleAdvancing", Sdf.ValueTypeNames.Float)
    rec = prim.CreateAttribute("marangoni:contactAngleReceding", Sdf.ValueTypeNames.Float)
    bnd = prim.CreateAttribute("marangoni:boundary", Sdf.ValueTypeNames.Token)
    for t, a, r, b, match in ((90.0, 80.0, 100.0, "slip", "contactAngleReceding = 100 exceeds .*swap"),
                              (90.0, 190.0, 60.0, "slip", "contactAngleAdvancing must lie strictly between"),
                              (90.0, 130.0, 100.0, "slip", "contactAngle = 90 lies outside .*set marangoni:contactAngle"),
                              (90.0, 120.0, 60.0, "sticky", "sticky support holds the liquid")):
        th.Set(t)
        adv.Set(a)
        rec.Set(r)
        bnd.Set(b)
        stage.GetRootLayer().Save()
        with pytest.raises(AssetError, match=match) as err:
            import_scene(_scene_with(tmp_path, path))
        assert "wet.usda: prim '/World/table'" in str(err.value)
    adv.Set(120.0)
    rec.Set(60.0)
    bnd.Set("slip")
    stage.GetRootLayer().Save()
    (col,) = import_scene(_scene_with(tmp_path, path)).colliders
    assert (col.attrs["contact_angle_advancing"], col.attrs["contact_angle_receding"]) == (120.0, 60.0)


TABLE = """
[[collider]]
name = "table"
box = [0.0, 0.0, 0.0, 0.5, 0.5, 0.15625]
boundary = "slip"
contact_angle = 90
contact_angle_advancing = {adv}
contact_angle_receding = {rec}
"""


def _table_scene(adv, rec):
    """tests/test_pipeline_surface_tension.py's cube drop (implicit, k = 5 N/m, zero gravity, 2 frames)
    resting on a slip table collider with the given advancing / receding angles."""
    from test_pipeline_surface_tension import DROP
    text = DROP.format(k=5.0, integrator="implicit").replace('frames = "1001-1003"', 'frames = "1001-1002"')
    assert 'frames = "1001-1002"' in text
    return text + TABLE.format(adv=adv, rec=rec)


def test_a_hysteresis_collider_bakes_and_bad_input_keeps_the_cache(tmp_path, capsys):
    """The collider's advancing/receding angles through import, voxelize (colliders.json) and simulate
    (a 3D cube on a slip table, 2 frames, implicit); then receding > advancing: exit 2 naming the file,
    key and fix, and no cached file touched."""
    import json
    import os
    from pipeline import cli

    path = tmp_path / "pinned.toml"
    path.write_text(_table_scene(120, 60))
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", str(path), "--cache", cache, "-q", "--threads", "1"]) == 0
    (cj,) = [os.path.join(d, n) for d, _, ns in os.walk(cache) for n in ns if n == "colliders.json"]
    (e,) = json.load(open(cj))["colliders"]
    assert (e["contact_angle_advancing"], e["contact_angle_receding"]) == (120, 60)
    files = {os.path.join(d, n): os.path.getmtime(os.path.join(d, n)) for d, _, ns in os.walk(cache) for n in ns}
    assert any(n.endswith(".npz") for n in files)
    path.write_text(_table_scene(60, 120))
    capsys.readouterr()
    assert cli.main(["bake", str(path), "--cache", cache, "-q"]) == 2
    err = capsys.readouterr().err
    assert "pinned.toml" in err and "collider[0].contact_angle_receding = 120 exceeds" in err and "swap" in err
    assert {os.path.join(d, n): os.path.getmtime(os.path.join(d, n)) for d, _, ns in os.walk(cache) for n in ns
            if not n.startswith("crash")} == files


def test_a_failed_hysteresis_step_names_the_creep_speed_as_the_fix(tmp_path, capsys, monkeypatch):
    """A frame whose steps fail ends the bake with the frame, the stage and what to change; with
    contact angle hysteresis and ``[solver] hysteresis_creep`` below its default (a sharper kink, which
    stalled Newton at 1e-4 m/s, docs/validation/contact.md) the first fix named is a larger creep speed,
    otherwise the usual ones only (the pinned table scene, its step made to fail)."""
    from pipeline import cli, simulate
    from solver.errors import StepFailure

    def failing(name):
        def advance(model, p, t0, t1, threads):
            raise StepFailure(f"the implicit surface-tension step at t = {t0:.6g} s failed 9 times in a row")
        return advance

    monkeypatch.setattr(simulate, "get_advance", failing)
    path = tmp_path / "pinned.toml"
    for creep, named in ((1e-4, True), (1e-3, False)):
        path.write_text(_table_scene(120, 60).replace("[solver]", f"[solver]\nhysteresis_creep = {creep}"))
        assert "[solver]\nhysteresis_creep" in path.read_text()
        capsys.readouterr()
        assert cli.main(["bake", str(path), "--cache", str(tmp_path / f"cache{creep}"), "-q", "--threads", "1"]) == 3
        err = capsys.readouterr().err
        assert "simulate frame 1002" in err and "a smaller [solver] dt_max" in err and "Traceback" not in err
        assert ("a larger [solver] hysteresis_creep (now 0.0001 m/s, default 0.001" in err) == named
    # without hysteresis a small creep speed is no cause
    g = GridSpec((0.0, 0.0), DX, (20, 20))
    assert "hysteresis_creep" not in simulate.step_failure_fixes(Model(g, walls="slip", hysteresis_creep=1e-5))
    assert "hysteresis_creep" in simulate.step_failure_fixes(
        Model(g, walls="slip", contact_angle_advancing=120.0, contact_angle_receding=60.0, hysteresis_creep=1e-5))
