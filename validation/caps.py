"""Sessile caps on the particle lattice and their measured angles: the scenes of the contact-angle
tests (``tests/test_contact_angle.py`` and the other ``tests/test_contact_*.py``) and of the developer
tools ``tools/contact_mode.py``, ``tools/contact_line_fringe.py``, ``tools/bench_wet_fill.py`` and
``tools/hysteresis_report.py`` (the cap under gravity along its floor, :func:`ramp_scene`).

Units: SI (m, kg, s), k [N/m]; a cap's size in cells of :data:`DX`. A cap of contact angle θ and
radius R has the area R² (θ − sin θ cos θ) in 2D and the volume π R³ (2 − 3 cos θ + cos³ θ) / 3 in 3D
(:func:`cap_volume`); its angle is read from tan(θ/2) = h/a (:func:`contact_angle_from_contact_line`,
:func:`cap_angle`). ``docs/validation/contact.md`` has what these caps measured.
"""
from __future__ import annotations

import math

import numpy as np

from solver import Collider, GridSpec, Material, Model, Particles
from solver.surface.surface_step import SurfaceOptions, _surface_with_ghosts, contact_ghosts, make_surface
from solver.surface.wetting import wall_facets
from validation.drop import lattice

DX = 1.0e-3
"""The caps' cell size [m]."""
K = 1.0
"""The caps' surface tension [N/m]."""


def flat_collider(grid, height, spacing, **kw):
    """A slip collider whose surface is the plane x[-1] = ``height`` [m] (solid below), as an SDF sampled
    at ``spacing`` [m] over the grid's node box; ``kw`` go to :class:`solver.Collider`."""
    dim = grid.dim
    ax = [np.arange(0.0, (grid.shape[a] - 1) * grid.dx + spacing / 2, spacing) for a in range(dim)]
    X = np.stack(np.meshgrid(*ax, indexing="ij"), -1)
    return Collider(X[..., -1] - height, (0.0,) * dim, spacing, boundary="slip", **kw)


def cap_volume(theta, Rc, dim):
    """Area (2D) / volume (3D) of a circular/spherical cap of radius Rc and contact angle θ [rad]."""
    if dim == 2:
        return Rc * Rc * (theta - math.sin(theta) * math.cos(theta))
    return math.pi / 3 * Rc ** 3 * (2 - 3 * math.cos(theta) + math.cos(theta) ** 3)


def cap_scene(theta, theta0, R=10, eta=1.0, dim=2, collider=False, k=K, walls="slip", Rfinal=None, **kw):
    """A liquid cap of contact angle θ0 [deg] on the floor (slip box wall, or a flat slip collider 3
    cells above it with the walls off) whose area/volume is that of the 90° cap of radius R cells
    (or, with ``Rfinal`` [cells], that of the θ cap of radius Rfinal: the settled drop's own radius of
    curvature), on the particle lattice (h = dx/2, lowest layer ¼ dx above the support); the support's
    contact angle is θ [deg]; zero gravity, k = 1 N/m, ρ = 1000, λ = 1e5 Pa."""
    A = cap_volume(math.pi / 2, R, dim) if Rfinal is None else cap_volume(math.radians(theta), Rfinal, dim)
    t0, th = math.radians(theta0), math.radians(theta)
    Rc = (A / cap_volume(t0, 1.0, dim)) ** (1 / dim)
    Rf = (A / cap_volume(th, 1.0, dim)) ** (1 / dim)
    half = max(Rc * (math.sin(t0) if theta0 < 90 else 1), Rf * (math.sin(th) if theta < 90 else 1))
    n = int(math.ceil(2 * half + 16))
    ny = int(math.ceil(max(Rc * (1 - math.cos(t0)), Rf * (1 - math.cos(th))) + 12)) + (3 if collider else 0)
    grid = GridSpec((0.0,) * dim, DX, (n,) * (dim - 1) + (ny,))
    floor = grid.walls_bounds()[0][-1] + (3 * DX if collider else 0.0)
    c = np.array([n * DX / 2] * (dim - 1) + [floor - Rc * DX * math.cos(t0)])
    h = DX / 2
    lo = np.r_[c[:-1] - Rc * DX, floor]
    hi = np.r_[c[:-1] + Rc * DX, floor + Rc * DX * (1 - math.cos(t0))]
    x = lattice(np.floor(lo / h) * h, np.ceil(hi / h) * h, h)
    x = x[np.linalg.norm(x - c, axis=1) < Rc * DX]
    cols = ()
    if collider:
        cols = (flat_collider(grid, floor, DX / 2, name="table", contact_angle=theta),)
    model = Model(grid, materials=(Material(bulk=1e5, viscosity=eta),), gravity=(0.0,) * dim,
                  walls=None if collider else walls, colliders=cols, dt_max=kw.pop("dt_max", 2e-3),
                  contact_angle=90.0 if collider else theta, **kw)
    return model, Particles.create(x, 1000.0, vol0=h ** dim), floor


def cap_angle(model, p, floor):
    """(θ_ha, θ_fit) [deg]: tan(θ/2) = h/a from the particles (padded by half their spacing), and a
    least-squares circle/sphere through the free-surface facets more than 2 dx above the support."""
    sp = DX / 2
    x = p.x
    cen = (p.mass[:, None] * x).sum(0) / p.mass.sum()
    ht = x[:, -1].max() - floor + sp / 2
    bot = x[:, -1] < max(floor, x[:, -1].min()) + 1.01 * sp
    a = np.linalg.norm(x[bot, :-1] - cen[:-1], axis=1).max() + sp / 2
    surf = make_surface(model, p, K, 0.0, SurfaceOptions())
    s = surf.s[surf.s[:, -1] > floor + 2 * DX]
    sol = np.linalg.lstsq(np.c_[2 * s, np.ones(len(s))], (s * s).sum(1), rcond=None)[0]
    cc = sol[:-1]
    Rc = math.sqrt(sol[-1] + cc @ cc)
    return 2 * math.degrees(math.atan(ht / a)), math.degrees(math.acos(-(cc[-1] - floor) / Rc))


def contact_angle_from_contact_line(model, p, floor):
    """θ [deg] from tan(θ/2) = h/a with a the contact line's radius: half the length (2D) of the floor
    (a box wall plane) where the ghosted particle level set is inside the liquid (the free contour's
    foot on the wall), or in 3D the radius √(A/π) of that footprint's area A
    (:func:`contact_line_radius`), and h the height of the same level set's free surface (its highest
    facet above the floor). The bottom row's extent (:func:`cap_angle`) lies ¼ dx above the wall, where
    a cap of θ > 90° is already wider than its footprint. On lattice caps of exactly θ (radius 10 cells,
    no simulation, the support's angle θ) the bottom row's h/a / this / the fit read 144.1° / 149.0° /
    151.1° at 150°, 118.1° / 119.5° / 120.4° at 120°, 90.0° / 90.0° / 90.0° at 90°, 60.9° / 60.9° /
    59.0° at 60° (2D); in 3D this reads 60.85°, 90.00°, 120.30°, 148.84°. Until session 14 h was the
    particles' top padded by ¼ dx, which matches the level set on a lattice but not on a settled drop,
    whose top particles lie nearer its surface (3D 90°: 92.4° by it against 90.9° by the surface and
    a sphere fit of 90.8° whose foot is the footprint's radius to 0.01 cells)."""
    surf = make_surface(model, p, K, 0.0, SurfaceOptions())
    ht = surf.s[:, -1].max() - floor
    return 2 * math.degrees(math.atan(ht / contact_line_radius(model, p, floor)))


def contact_line_radius(model, p, floor):
    """The contact line's radius a [m] on the floor (a box wall plane): half the length (2D) of the
    floor where the ghosted particle level set is inside the liquid, or in 3D √(A/π) of that
    footprint's area A (:func:`contact_angle_from_contact_line`)."""
    dx = model.grid.dx
    h = dx / 2
    x = p.x
    ghosts = contact_ghosts(model, x, 2 * dx, 0.0)
    _, phi, origin = _surface_with_ghosts(x, ghosts, dx, K, 0.0, h, h, "smooth", 2 * dx,
                                          np.asarray(model.grid.origin), False)
    lo, hi = model.grid.walls_bounds()
    _, _, dA = wall_facets(phi, origin, h, x.shape[1] - 1, float(floor), -1.0, lo, hi)
    return 0.5 * dA.sum() if x.shape[1] == 2 else math.sqrt(dA.sum() / math.pi)


SESSILE_R = {30.0: 30.0}
"""The settled cap's radius of curvature [cells] per θ (10 otherwise: issue 11's R ≥ 10 cells is the
drop's own radius; the 30° cap of radius 10 is 1.3 cells thick, of 30 cells 4 cells)."""


def furmidge_g(m, adv, rec, k=K):
    """The 2D Furmidge critical acceleration along the support [m/s²]: m g = k (cos θ_r − cos θ_a) per
    unit depth (m [kg/m] the drop's mass per unit depth)."""
    return k * (math.cos(math.radians(rec)) - math.cos(math.radians(adv))) / m


def ramp_scene(frac, adv, rec, R=6, n=48, band=None, **kw):
    """A 90° cap of R cells on a slip floor at a quarter of a box n cells wide, k = 1 N/m, η = 1 Pa s,
    gravity along the floor only (+x: a tilted support without the normal component), g = ``frac`` ×
    the 2D Furmidge value of the band ``band`` = (θ_a, θ_r) (default (adv, rec)); the floor's contact
    angle (θ_a + θ_r)/2 with hysteresis [θ_r, θ_a] (none when adv == rec). Returns (model, particles, g)."""
    grid = GridSpec((0.0, 0.0), DX, (n, R + 14))
    floor = grid.walls_bounds()[0][-1]
    h = DX / 2
    c = np.array([n * DX / 4, floor])
    x = lattice(np.floor(np.r_[c[0] - R * DX, floor] / h) * h,
                np.ceil(np.r_[c[0] + R * DX, floor + R * DX] / h) * h, h)
    x = x[np.linalg.norm(x - c, axis=1) < R * DX]
    p = Particles.create(x, 1000.0, vol0=h * h)
    ba, br = band if band is not None else (adv, rec)
    g = frac * furmidge_g(float(p.mass.sum()), ba, br)
    hk = {} if adv == rec else dict(contact_angle_advancing=adv, contact_angle_receding=rec)
    model = Model(grid, materials=(Material(bulk=1e5, viscosity=1.0),), gravity=(g, 0.0), walls="slip",
                  dt_max=2e-3, contact_angle=0.5 * (adv + rec), **hk, **kw)
    return model, p, g


def centroid(p):
    """(x̄ [m], ū [m/s]) along the floor."""
    w = p.mass / p.mass.sum()
    return float(w @ p.x[:, 0]), float(w @ p.v[:, 0])


def footprint(model, p, floor):
    """The wetted length of the floor [m]: the sum of the wetted facets on it (the level set's
    footprint, :func:`solver.surface.surface_step.wetting_facets`)."""
    from solver.surface.surface_step import SurfaceOptions, make_surfaces
    wet = make_surfaces(model, p, K, 0.0, SurfaceOptions())[1]
    return float(wet.dA[np.abs(wet.s[:, -1] - floor) < 1e-9].sum())


def set_surface_switches(assignments) -> list:
    """Set module constants of :mod:`solver.surface.surface_step` (its switches and rules that exist
    "only to measure what they change", e.g. ``WET_FILL=(0.05, 0.09)`` or ``BAND_LINE=False``) from
    ``NAME=VALUE`` strings, VALUE a Python literal (a number, True / False or a tuple; no code). For
    the developer tools; returns the assignments made. Raises ValueError naming the bad one."""
    import ast

    from solver.surface import surface_step

    done = []
    for kv in assignments:
        name, _, val = kv.partition("=")
        if not hasattr(surface_step, name):
            raise ValueError(f"solver.surface.surface_step has no {name!r} (in {kv!r})")
        try:
            value = ast.literal_eval(val)
        except (ValueError, SyntaxError):
            raise ValueError(f"{name}: {val!r} is not a Python literal (a number, True/False or a tuple)") from None
        setattr(surface_step, name, value)
        done.append(f"{name}={value!r}")
    return done


def add_drop_arguments(ap, dim: int, theta: float) -> None:
    """The developer tools' options for the drop of the contact-angle tests (:func:`drop_from_arguments`):
    ``--dim``, ``--theta``, ``--radius``, ``--eta``, ``--collider``, ``--start``, ``--support``, ``--set``,
    ``--threads`` and ``--relax-j`` on the argparse parser ``ap``, with the tool's defaults ``dim`` and ``theta`` [deg]."""
    ap.add_argument("--dim", type=int, default=dim, choices=(2, 3))
    ap.add_argument("--theta", type=float, default=theta, help="the support's contact angle [deg]")
    ap.add_argument("--radius", type=float, default=None,
                    help="the settled cap's radius [cells] (default the tests': 30 at 30 deg, else 10)")
    ap.add_argument("--eta", type=float, default=1.0, help="the liquid's viscosity [Pa s] (the tests' 1)")
    ap.add_argument("--collider", action="store_true", help="a flat slip collider 3 cells above the box floor")
    ap.add_argument("--start", type=float, default=None,
                    help="the starting cap's angle [deg] (default the tests': theta + 15 up to 90, else theta - 15)")
    ap.add_argument("--support", type=float, default=None,
                    help="the smoothed level set's kernel support [dx] (SurfaceOptions(support=...); default 2)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="set a module constant of solver.surface.surface_step first (repeatable), "
                         "e.g. --set 'WET_FILL=(0.05, 0.09)'")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--relax-j", type=float, default=None, metavar="ALPHA",
                    help="relax the support rows' J towards their moving-least-squares average after every step by ALPHA in "
                         "[0, 1] (Model.j_relax; default the model's, 0: off)")


def drop_radius(a) -> float:
    """The settled cap's radius [cells] of the options of :func:`add_drop_arguments` (``a``): ``--radius``,
    else the tests' (:data:`SESSILE_R`: 30 at 30°, else 10)."""
    return a.radius or SESSILE_R.get(a.theta, 10.0)


def drop_from_arguments(ap, a, **kw):
    """The drop of the options of :func:`add_drop_arguments` (``a``, parsed by ``ap``): checks them (a bad
    one is ``ap.error``), applies ``--set`` (:func:`set_surface_switches`) and makes
    :func:`cap_scene` (θ = ``--theta`` from ``--start``, default θ ± 15° towards 90°; ``kw`` passed on).
    Returns (model, particles, floor [m], the starting angle [deg], the ``--set`` assignments made)."""
    if not (a.eta > 0 and 0 < a.theta < 180):
        ap.error("--eta must be positive and --theta in (0, 180)")
    if a.start is not None and not 0 < a.start < 180:
        ap.error("--start must lie in (0, 180)")
    if a.support is not None and not a.support > 0:
        ap.error("--support must be positive [dx]")
    if a.relax_j is not None and not 0.0 <= a.relax_j <= 1.0:
        ap.error("--relax-j must lie in [0, 1]")
    try:
        switches = set_surface_switches(a.set)
    except ValueError as e:
        ap.error(f"--set: {e}")
    th0 = a.start if a.start is not None else (a.theta + 15.0 if a.theta <= 90 else a.theta - 15.0)
    model, p, floor = cap_scene(a.theta, th0, eta=a.eta, dim=a.dim, Rfinal=drop_radius(a),
                                collider=a.collider, **kw)
    if a.relax_j is not None:
        import dataclasses
        model = dataclasses.replace(model, j_relax=a.relax_j)
        switches = switches + [f"j_relax={a.relax_j:g}"]
    return model, p, floor, th0, switches
