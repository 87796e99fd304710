"""Surface tension as a stage of the step driver: surface particles and the conservative split before
the integrator's solve, the merge after it (Chen et al. 2021, Alg. 1).

:class:`SurfaceStage` around either integrator (:func:`solver.integrators.driver.step`):

1. surface particles from the particle level set (:func:`solver.surface.surface_particles.sample_surface`);
   k_r from the parent particle (its ``surface_tension`` field when it has one, else its material's
   law, :mod:`solver.surface.surface_law`), without the facets on a wall or collider (:func:`drop_contact`);
   where a support's contact angle θ is not 90°, the wetted interface's surface particles on it
   (:func:`wetting_facets`, k_w = −k cos θ) for the wetting term (:class:`solver.terms.Wetting`);
2. conservative split (:func:`solver.surface.resample.split`; or Hyde 2020's massless surface particles);
3. the integrator's step on the split state with the terms this stage hands it: explicit, the grid
   force f_σ,i = −Σ_r k_r dA_r (I − n_r n_rᵀ) ∇N_i(s_r) (:class:`solver.terms.SurfaceTension`);
   implicit, Ψ_σ and the pressure geometric term Ψ_p in the incremental potential;
4. merge the children back into their parents (:func:`solver.surface.resample.merge`); the driver then does
   the collider / wall projections.

Explicit steps also respect the capillary limit dt < sqrt(ρ dx³ / (2π k_max)) (Brackbill et al. 1992),
see :func:`capillary_dt` (the stage reports it as its step bound).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from solver.grid import boundary
from solver import terms as _terms
from solver.terms.energy_wall import TENT
from solver.errors import InputError, StepFailure
from solver.integrators.explicit import Workspace
from solver.integrators.implicit import solve_dt
from solver.surface.resample import CONSERVATIVE, merge, split
from solver.state import Model, Particles
from solver.surface.surface_law import SurfaceTensionLaw
from solver.surface.surface_particles import (SurfaceParticles, evaluate_k, nearest_particle, particle_level_set,
                                              sample_surface, surface_of_level_set)
from solver.surface.wetting import (collider_contact_line, collider_facets, multilinear, wall_contact_line,
                                    wall_facets)


@dataclass(frozen=True)
class SurfaceOptions:
    """How surface particles are made (lengths in units of dx; see :func:`sample_surface`).

    method : "smooth" or "union" level set; radius, h, support : in dx (support None = 4 radius);
    per_cell : one surface particle per level-set cell rather than per facet; None = automatic, on in
    3D (marching cubes makes ~2x, marching tetrahedra ~6x more triangles than cut cells; same area to
    0.03 % on a ball of R = 10 dx, ``tests/test_surface_particles.py``), off in 2D (segments ≈ cells);
    cell_normals : unless per_cell is True, one surface particle per facet at its own centroid with
    its cell's merged normal (:func:`solver.surface.surface_particles.cell_normals`), the wetted interface's facets merged per cell as
    with per_cell. A free 3D drop's energy then falls across steps, where with per_cell it rises (the
    merged particles' positions do the work, not their normals), and the 60° drop on a flat collider
    holds; but the 60° drop on the box floor leaves twice the fringe particles at its contact line,
    and it costs 1.27–1.37× (docs/validation/contact.md, "One surface particle per facet with its cell's
    normal"). Off by default;
    resampling : "conservative" (Chen et al. 2021) or "massless" (Hyde et al. 2020).
    """

    method: str = "smooth"
    radius: float = 0.5
    h: float = 0.5
    support: float | None = None
    per_cell: bool | None = None
    cell_normals: bool = False
    resampling: str = CONSERVATIVE


def capillary_dt(density: float, dx: float, k_max: float) -> float:
    """Explicit capillary time-step limit sqrt(ρ dx³ / (2π k)) [s] (inf when k_max <= 0)."""
    if k_max <= 0:
        return math.inf
    return math.sqrt(density * dx ** 3 / (2.0 * math.pi * k_max))


HYSTERESIS_EXPLICIT = (
    "contact angle hysteresis (contact_angle_advancing != contact_angle_receding) needs the implicit "
    "integrator: a pinned contact line is the minimiser of the step's incremental potential at a kink "
    "of the wetting energy, which an explicit force cannot hold; set [scene] integrator = \"implicit\" "
    "(solver: integrator=\"implicit\") or make the advancing and receding angles equal")


def make_surface(model: Model, p: Particles, k, t: float, opts: SurfaceOptions):
    """Surface particles of ``p`` for the model's grid with the options ``opts`` (k evaluated at t: a
    number, a callable k(s, t), or a :class:`solver.surface.surface_law.SurfaceTensionLaw` per parent
    material), without those on liquid–solid contact (:func:`drop_contact`): the free surface of
    :func:`make_surfaces`."""
    return make_surfaces(model, p, k, t, opts)[0]


def make_surfaces(model: Model, p: Particles, k, t: float, opts: SurfaceOptions):
    """(free surface, wetted interface) of ``p``: the surface particles of the liquid–gas surface
    (:func:`make_surface`) and those of the liquid–solid interface on the supports whose contact angle
    is not 90° (:func:`wetting_facets`, k_r = k_w = −k cos θ; empty without one), both
    :class:`SurfaceParticles`."""
    g = model.grid
    dx = g.dx
    radius, h = opts.radius * dx, opts.h * dx
    support = 4.0 * radius if opts.support is None else opts.support * dx
    per_cell = (g.dim == 3) if opts.per_cell is None else bool(opts.per_cell)
    cell_normal = bool(opts.cell_normals) and opts.per_cell is not True
    per_cell = per_cell and not cell_normal
    law = isinstance(k, SurfaceTensionLaw)
    ghosts = contact_ghosts(model, p.x, ghost_reach(opts, dx), t)
    phi = origin = None
    if ghosts.shape[0] == 0:
        surf = sample_surface(p.x, dx, k=0.0 if law else k, t=t, radius=radius, h=h, method=opts.method,
                              support=support, anchor=np.asarray(g.origin), per_cell=per_cell,
                              cell_normal=cell_normal)
    else:
        surf, phi, origin = _surface_with_ghosts(p.x, ghosts, dx, 0.0 if law else k, t, radius, h, opts.method,
                                                 support, np.asarray(g.origin), per_cell, cell_normal)
    surf.k = _coefficient(p, k, t, surf.s, surf.parent, surf.k)
    free = drop_contact(model, p, surf, t, h)
    if phi is None:
        return free, _empty(g.dim)
    free = _band_along_support(model, free, t)
    return free, wetting_facets(model, p, k, t, phi, origin, h, max(radius, h), per_cell or cell_normal)


def _empty(d):
    return SurfaceParticles(s=np.zeros((0, d)), n=np.zeros((0, d)), dA=np.zeros(0), parent=np.zeros(0, np.int64),
                            k=np.zeros(0))


def _coefficient(p: Particles, k, t: float, s, parent, base):
    """k_r [N/m] of surface particles at s (R, d) with parents (R,): the material law's (a
    :class:`SurfaceTensionLaw`) or ``base`` (k evaluated at s), replaced by the parent's
    ``surface_tension`` field when the particles carry one (the law's variation added on top)."""
    law = isinstance(k, SurfaceTensionLaw)
    out = k(s, t, p.material[parent]) if law else base
    own = getattr(p, "fields", {}).get("surface_tension")
    if own is not None:
        # a per-particle coefficient (e.g. an emitter's override) replaces the material's constant; a
        # law's variation over position and time still applies on top of it
        b = np.asarray(own, np.float64)[parent]
        if law:
            b = b + (out - np.asarray(k.k, np.float64)[p.material[parent]])
        if b.size and b.min() < 0.0:
            i = int(np.argmin(b))
            raise InputError(f"the per-particle surface tension gives k = {b[i]:.4g} N/m < 0 at "
                             f"{s[i].tolist()} m, t = {t:.4g} s; reduce the law's gradient or rate")
        out = np.ascontiguousarray(b)
    return out


LINE_LEVELS = np.asarray([0.0, 0.5, 1.0])
"""Heights above the support [cells] at which the hysteresis term samples the contact line's speed
(equal weights): at the support alone, the liquid half a cell to a cell above it, whose particles
place the level set's crossing, still rolled outwards (2D drop R = 6 cells, θ_r = 40°, θ_a = 100°,
from 90°: the footprint grew 0.4 cells in 0.4 s, against 0.07 with the three heights;
docs/validation/contact.md)."""


def wetting_facets(model: Model, p: Particles, k, t: float, phi, origin, h: float, cell: float,
                   per_cell: bool) -> SurfaceParticles:
    """The wetted liquid–solid interface as surface particles (:mod:`solver.surface.wetting`): on each
    box wall face (:data:`HELD`) and collider whose contact angle θ is not 90° (or varies over it,
    ``Collider.contact_angle_grid``, read at each facet), the facets of the
    support where the ghosted level set φ (nx, ...) [m] at ``origin + i h`` is inside the liquid, with
    the support's normal and k_r = k_w = −k_parent cos θ [N/m] (Young; negative for θ < 90°). Parents
    are the nearest real particles (``cell`` [m] the search cell); facets whose balance particle would
    leave the liquid's side of a support are dropped (none in the validation scenes). Where a support has
    contact angle hysteresis (θ_a != θ_r) the facets also carry ``k_adv``, ``k_rec`` (−k cos θ_a, −k cos θ_r;
    those of the other supports both −k cos θ) and its contact line is added as ``cl_*``
    (:func:`solver.surface.wetting.wall_contact_line`, :func:`solver.surface.wetting.collider_contact_line`,
    each point repeated at :data:`LINE_LEVELS` above the support with ½ k (cos θ_r − cos θ_a) and its
    share of the line's length; :class:`solver.terms.WettingHysteresis`). Facets whose parent lies on a
    collider's other side (the far face of a thin collider) are dropped."""
    g = model.grid
    d = g.dim
    parts = []
    lines = []      # the contact line of the supports with hysteresis: (s, m, n, ell, θ_a, θ_r)
    if model.walls in HELD:
        lo, hi = g.walls_bounds()
        for a in range(d):
            for side, plane, out in ((0, lo[a], -1.0), (1, hi[a], 1.0)):
                f = 2 * a + side
                th = model.contact_angle[f]
                ta, tr = model.theta_advancing[f], model.theta_receding[f]
                if th != 90.0 or ta != tr:
                    parts.append(wall_facets(phi, origin, h, a, float(plane), out, lo, hi) + (th, ta, tr, False))
                    if ta != tr:
                        lines.append(wall_contact_line(phi, origin, h, a, float(plane), out, lo, hi) + (ta, tr))
    nodes = None
    for c in model.colliders:
        if c.boundary not in HELD or not c.wets:
            continue
        if nodes is None:
            ax = [origin[a] + h * np.arange(phi.shape[a]) for a in range(d)]
            nodes = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, d)
        psi = _sdf_sample(c, nodes, t)[0]
        psi = np.where(np.isfinite(psi), psi, 4.0 * h).reshape(phi.shape)   # outside its grid: no support
        fs, fn, fa = collider_facets(phi, origin, h, psi, per_cell)
        if model.walls in HELD and fs.shape[0]:
            # beyond a box wall the level set is the ghosts' mirror image (as wall_facets keeps only the
            # part of its plane inside the other walls): a drop on a collider against a wall had wetted
            # facets up to 0.8 dx beyond the wall's plane, past the grid's interior, and the step failed
            # ("left the simulation domain"; the settle scene's stray particle at a side wall, session 21)
            lo, hi = g.walls_bounds()
            inside = ((fs >= lo) & (fs <= hi)).all(axis=1)
            fs, fn, fa = fs[inside], fn[inside], fa[inside]
        if c.contact_angle_grid is not None and fs.shape[0]:
            # θ over the collider's surface: multilinear on its SDF samples at the facet centroids
            val, _, ok = multilinear(c.contact_angle_grid, c.origin, c.spacing, fs, shift=c.offset(t))
            th = np.where(ok, val, c.contact_angle)
        else:
            th = c.contact_angle
        parts.append((fs, fn, fa, th, c.theta_advancing, c.theta_receding, True))
        if c.hysteresis:
            lines.append(collider_contact_line(phi, origin, h, psi) + (c.theta_advancing, c.theta_receding))
    parts = [q for q in parts if q[0].shape[0]]
    if not parts:
        return _empty(d)
    s = np.ascontiguousarray(np.concatenate([q[0] for q in parts]))
    n = np.ascontiguousarray(np.concatenate([q[1] for q in parts]))
    dA = np.ascontiguousarray(np.concatenate([q[2] for q in parts]))

    def cosines(j):
        return np.concatenate([np.cos(np.radians(np.broadcast_to(np.asarray(q[j], np.float64), q[0].shape[:1])))
                               for q in parts])

    cos = cosines(3)
    on_collider = np.concatenate([np.full(q[0].shape[0], q[6]) for q in parts])
    parent = nearest_particle(p.x, s, cell)
    law = isinstance(k, SurfaceTensionLaw)
    kk = _coefficient(p, k, t, s, parent, evaluate_k(0.0 if law else k, s, t))
    keep = _balance_inside(model, p, s, parent, t, CONTACT_BAND * h)
    # a wetting facet (θ < 90°) wets in proportion to the resolved liquid around it (WET_FILL, read over
    # the particles within WET_SHARE_REACH): not under a lone particle, and smoothly in the particles'
    # positions, also where the facet's nearest particle changes
    wetting = cos > 0.0
    scale = np.ones(s.shape[0])
    if wetting.any():
        scale[wetting] = wetting_share(g, p, s[wetting], parent[wetting])
        keep &= scale > 0.0
    # a facet wets the support's face that its liquid lies on: on a collider thinner than the ghosts'
    # reach (2 cells: a shell's default slab) the mirrored liquid reached through it, and its far face
    # got wetted facets (normal n points into the support, so the parent must lie against it)
    keep &= ~on_collider | (((p.x[parent] - s) * n).sum(axis=1) < 0.0)
    out = SurfaceParticles(s=np.ascontiguousarray(s[keep]), n=np.ascontiguousarray(n[keep]),
                           dA=np.ascontiguousarray(dA[keep]), parent=np.ascontiguousarray(parent[keep]),
                           k=np.ascontiguousarray(-(kk * scale * cos)[keep]))
    if any(q[4] != q[5] for q in parts):
        # hysteresis (solver.terms.WettingHysteresis): k_w at the advancing and the receding angle on
        # the facets, and the contact line with ½ k (cos θ_r − cos θ_a) at its points
        out.k_adv = np.ascontiguousarray(-(kk * scale * cosines(4))[keep])
        out.k_rec = np.ascontiguousarray(-(kk * scale * cosines(5))[keep])
        lines = [q for q in lines if q[0].shape[0]]
        if lines:
            cs = np.ascontiguousarray(np.concatenate([q[0] for q in lines]))
            cpar = nearest_particle(p.x, cs, cell)
            ck = _coefficient(p, k, t, cs, cpar, evaluate_k(0.0 if law else k, cs, t))
            dc = np.concatenate([np.full(q[0].shape[0], math.cos(math.radians(q[5])) - math.cos(math.radians(q[4])))
                                 for q in lines])
            cm = np.concatenate([q[1] for q in lines])
            cn = np.concatenate([q[2] for q in lines])
            cl = np.concatenate([q[3] for q in lines])
            ch = 0.5 * ck * dc
            # the line's speed sampled at LINE_LEVELS above the support, equal weights
            lev = LINE_LEVELS * g.dx
            out.cl_s = np.ascontiguousarray(np.concatenate([cs - z * cn for z in lev]))
            out.cl_m = np.ascontiguousarray(np.tile(cm, (lev.size, 1)))
            out.cl_n = np.ascontiguousarray(np.tile(cn, (lev.size, 1)))
            out.cl_len = np.ascontiguousarray(np.tile(cl / lev.size, lev.size))
            out.cl_half = np.ascontiguousarray(np.tile(ch, lev.size))
    return out


WET_FILL = (0.10, 0.14)
"""A wetted facet of a wetting support (θ < 90°, k_w < 0) wets in proportion to the liquid resolved
around it: each particle's share is clip((f − f₀) / (f₁ − f₀), 0, 1) with (f₀, f₁) = ``WET_FILL`` and f
the fraction of the 3^d grid cells around the particle that the liquid fills (:func:`_liquid_fill`; a
uniform liquid reads 1), and the facet's k_w is scaled by the mean share of the particles near it
(:func:`wetting_share`; its parent's share until session 23); facets whose share is 0 are dropped
(f₀ = f₁: a threshold). A lone particle fills
1/36 (2D) or 1/216 (3D); the parents of the wetted facets of exact lattice caps fill at least 0.188
(3D 60°, radius 10 cells) and 0.142 (2D 30°, radius 30 cells: its 4-particle tip), so they wet in
full (``tools/bench_wet_fill.py``).

A lone particle on the support (or a sparse cluster) is below the resolution of a contact angle: its
ghosted level set is nearly symmetric about the support, so its own contour meets it at about 90°
and the free surface pulls its edge along the support by about k cos 90° = 0, while its wetted patch
pushes the edge outwards by |k_w| = k cos θ, on grid nodes that only that particle feeds. Such
particles, pushed onto the plane ahead of a spreading contact line, ran out along the support (2D
sessile drop at 30°, radius 30 cells: a particle 2 cells ahead of the bottom row accelerated from
0.05 to 0.6 m/s in 5 ms and the drop broke up by 0.2 s; 3D at 60°, radius 10 cells: 0.78 m/s at 0.35
s; the user's 83 mm³ water drop on a 60° floor shed lone particles after 0.45 s). Non-wetting
supports (k_w > 0) keep every facet: there the unbalanced edge force points into the liquid and holds
a lone particle instead of driving it.

Until session 16 the rule was a threshold (f ≥ 0.12) on a fill binned by the parent's cell. Both
jumped: as the wedge's tip particle crossed a cell face its fill crossed 0.12, its wetting switched
off and on, and the tip cycled with a period of 4 steps at 20–50 mm/s (2D 30°, radius 30 cells), the
drop settling 10° high (40.6° / 39.9°) in one 1.2 s advance and anywhere from 32.7° to 36.9° in 0.3 s
segments. With the ramp on the continuous fill the tip rests (under 1 mm/s) and the one advance reads
32.4° / 33.1° (docs/validation/contact.md, session 16)."""


WET_SHARE_REACH = 1.5
"""How far [cells] from a wetted facet of a wetting support the particles whose wetting shares it
averages lie (:func:`wetting_share`). Until session 23 a facet took the share of its nearest particle
(its parent), which jumped whenever a neighbour of another fill became the nearest: at the 2D 30° drop's
tip a facet's k_w switched between full and none from one step to the next (+0.87 k dx in one step,
``tools/resample_energy.py``), and on the 60° drops the bottom layer ran out into a foot after a few
seconds. Measured (2D sessile drops, radius 10 cells, 30 at 30°, 1.2 s segments to 6 s; 3D 60°, 0.6 s
segments to 2.4 s; contact line / fit, ``tools/contact_line_fringe.py --angles``):

| | nearest particle (before) | reach 0.75 | 1.0 | **1.5** |
|---|---|---|---|---|
| 2D 60°, largest deviation over 1.2–6 s | 3.82° (contact line 56.2° from 3.6 s) | 1.17° | 0.59° | 0.73° |
| 2D 60°, fastest particle at a segment's end | 8.2 mm/s | 188 mm/s | 22 mm/s | 8.7 mm/s |
| 3D 60°, 0.6 … 2.4 s | 59.57 / 59.68 … 61.65 / 62.57 | | 59.74 / 59.80 … 59.77 / 58.72 (166 mm/s at 1.8 s) | 59.80 / 59.83 … 60.19 / 59.55 (≤ 28 mm/s) |
| 2D 30°, at 1.2 s / mean over 1.2–6 s | 32.39° / 32.2° | 34.94° / 33.1° | 34.89° / 32.7° | 34.61° / 33.6° |

(the reaches 0.75 and 1.0 and the 3D row: a session script's prototype of the same rule).

The reach is 3 particle spacings, so a lone particle's facets average in the drop's particles only with
small weights (its own share is 0: the 60° drops' lone particles stay calm), while 30° pins higher in
the first 1.2 s (its tip's facets average in the tip's thin layer). Non-wetting supports are not
affected (their facets keep every share at 1)."""


def wetting_share(grid, p: Particles, s: np.ndarray, parent: np.ndarray) -> np.ndarray:
    """(R,) the wetting's share of the wetted facets at s (R, d) [m] of a wetting support: the mean of
    the shares :func:`fill_scale` (:func:`_liquid_fill`) of the particles within ρ = ``WET_SHARE_REACH``
    dx of each facet, weighted (1 − (r/ρ)²)², continuous in the particles' positions; a facet with no
    particle within ρ takes its ``parent``'s (R,) share. Deterministic (the pairs sorted by facet,
    then particle)."""
    import itertools

    from scipy.spatial import cKDTree

    reach = WET_SHARE_REACH * grid.dx
    lists = cKDTree(p.x).query_ball_point(s, reach, return_sorted=True)
    cnt = np.fromiter(map(len, lists), np.int64, len(lists))
    i = np.repeat(np.arange(s.shape[0]), cnt)
    j = np.fromiter(itertools.chain.from_iterable(lists), np.int64, int(cnt.sum()))
    used = np.unique(np.concatenate([j, parent]))
    share = np.zeros(p.n)
    share[used] = fill_scale(_liquid_fill(grid, p, used))
    r = np.sqrt(((p.x[j] - s[i]) ** 2).sum(axis=1)) / reach
    w = np.clip(1.0 - r * r, 0.0, None) ** 2
    den = np.bincount(i, w, minlength=s.shape[0])
    num = np.bincount(i, w * share[j], minlength=s.shape[0])
    out = share[parent].copy()
    ok = den > 0.0
    out[ok] = num[ok] / den[ok]
    return out


def fill_scale(fill: np.ndarray) -> np.ndarray:
    """(R,) the wetting's share clip((f − f₀) / (f₁ − f₀), 0, 1) of the fills ``fill`` (R,) (:data:`WET_FILL`)."""
    f0, f1 = WET_FILL
    if f1 <= f0:
        return (fill >= f0).astype(np.float64)
    return np.clip((fill - f0) / (f1 - f0), 0.0, 1.0)


def _liquid_fill(grid, p: Particles, rows: np.ndarray) -> np.ndarray:
    """(R,) the fraction of the 3^d MPM grid cells around each particle ``p.x[rows]`` that the liquid
    fills, continuous in the particles' positions: Σ vol0 J deposited on the cells with cloud-in-cell
    (multilinear) weights, averaged over 3^d cells (a box filter) and read at each particle with the
    same weights, / dx^d (a uniform liquid reads 1). Over the bounding box of those cells only
    (deterministic: NumPy scatter-add and box filter)."""
    if rows.size == 0:
        return np.zeros(0)
    import itertools
    from scipy import ndimage

    d = grid.dim
    u = (p.x - np.asarray(grid.origin, np.float64)) / grid.dx - 0.5      # in cell-centre units
    base = np.floor(u).astype(np.int64)
    frac = u - base
    lo = base[rows].min(axis=0) - 3
    hi = base[rows].max(axis=0) + 5
    inside = ((base >= lo) & (base + 1 < hi)).all(axis=1)
    vol = np.zeros(tuple(int(c) for c in hi - lo))
    v_in = (p.vol0 * p.J)[inside]
    corners = [np.asarray(c) for c in itertools.product((0, 1), repeat=d)]
    for c in corners:
        w = np.prod(np.where(c == 1, frac[inside], 1.0 - frac[inside]), axis=1)
        np.add.at(vol, tuple((base[inside] + c - lo).T), v_in * w)
    fill = ndimage.uniform_filter(vol, size=3, mode="constant") / grid.dx ** d
    out = np.zeros(rows.size)
    for c in corners:
        w = np.prod(np.where(c == 1, frac[rows], 1.0 - frac[rows]), axis=1)
        out += w * fill[tuple((base[rows] + c - lo).T)]
    return out


def _grid_cells(grid, x: np.ndarray) -> np.ndarray:
    """(M, d) int64: the MPM grid cell of each point x (M, d) [m], clipped to the grid's cells."""
    o = np.asarray(grid.origin, np.float64)
    return np.clip(np.floor((x - o) / grid.dx).astype(np.int64), 0, np.asarray(grid.shape) - 2)


def _surface_with_ghosts(x, ghosts, dx, k, t, radius, h, method, support, anchor, per_cell, cell_normal=False):
    """:func:`solver.surface.surface_particles.sample_surface` of the particles x (N, d) with ghost
    particles (G, d) added to the level set only: (facets from the level set of both, each parent the
    nearest real particle; the level set φ; its origin)."""
    if not (0 < h <= dx * (1 + 1e-12)):
        raise InputError(f"level-set spacing h = {h} must be in (0, dx = {dx}]")
    x = np.ascontiguousarray(x, np.float64)
    xs = np.ascontiguousarray(np.concatenate([x, ghosts]))
    phi, origin = particle_level_set(xs, radius, h, anchor=anchor, method=method, support=support)
    return surface_of_level_set(x, phi, origin, h, radius, k, t, per_cell, cell_normal), phi, origin


def _sdf_sample(c, x, t):
    """A collider's SDF φ (M,) [m] and unit gradient (M, d) at the points x (M, d) by the same
    multilinear interpolation as :mod:`solver.grid.boundary`; +inf and 0 outside its grid. Where the
    interpolated gradient vanishes (the flat middle of a collider 2–3 cells thick, whose samples there
    are all equal) φ is kept and the gradient is 0: it was +inf, "outside", so the middle of a thin
    plate read as a pocket of air, with a spurious wetted interface around it that left the domain
    (a water drop above a 0.9 mm plate at dx 0.3 mm, θ = 150°, failed its first step)."""
    phi, grad, ok = multilinear(c.sdf, c.origin, c.spacing, x, shift=c.offset(t))
    gn = np.linalg.norm(grad, axis=1)
    good = ok & (gn > 0.0)
    grad[good] /= gn[good, None]
    grad[~good] = 0.0
    phi[~ok] = np.inf
    return phi, grad


# supports that hold the liquid's normal velocity where it touches them get the ghosts, the band and the
# wetted interface: slip and sticky ones everywhere, separating ones at their wetted contact
# (solver.surface.contact_state.hold_masks, solver.terms.ContactHold; without that hold the ghosts made the
# zero-gravity drop peel off and the implicit solve blow up with gravity: 2D, R = 10, the drop jumped to 2x
# its height, Newton residuals 1e20 m/s, docs/validation/contact.md)
HELD = ("slip", "sticky", "separate")


TOUCH = 0.6
"""A particle touches a support when it lies within this many cells of it (the lowest particle layer
of a resting liquid sits ¼ cell above the plane). :func:`contact_ghosts` mirrors only the particles
near a touching one: a free surface 1–1.5 cells below a wall it does not touch otherwise got a
second, downward sheet of surface particles just under the wall (the smoothed level set bridged the
gap between the liquid and its mirror image: twice the area; found on the soap scene). Colliders too
(session 9), but for one whose angle varies over it: the same rule there made the drop on a 60° | 120°
patterned collider (``tests/test_contact_pattern.py``) lose particles from the domain at t = 0.37 s.
Without it a drop falling within the ghosts' reach of a collider it had not touched yet got the
collider's wetted interface under it (the ghosted level set bridged the gap), and at θ < 90° its
Newton solve crawled to the slow-convergence guard (a 1.4 mm water drop 0.3 mm above a 60° plate,
dt = 4.2 ms: 16 iterations and a retry, against 2 iterations with the rule; the ramps scene's first
step)."""


def _near_contact(grid, x: np.ndarray, touching: np.ndarray, cand: np.ndarray, reach: float) -> np.ndarray:
    """(M,) bool: which candidate particles ``x[cand]`` have a touching particle (``touching`` (N,)
    bool) within about ``reach`` [m]: the grid cells of the touching ones, dilated by ceil(reach/dx)
    cells (a box), hold them."""
    if not cand.any() or not touching.any():
        return np.zeros(int(cand.sum()), bool)
    shape = np.asarray(grid.shape) - 1
    mask = np.zeros(tuple(shape), bool)
    mask[tuple(_grid_cells(grid, x[touching]).T)] = True
    r = int(math.ceil(reach / grid.dx))
    for a in range(mask.ndim):                 # separable box dilation by r cells
        m = mask.copy()
        for k in range(1, r + 1):
            lo_sl = [slice(None)] * mask.ndim
            hi_sl = [slice(None)] * mask.ndim
            lo_sl[a], hi_sl[a] = slice(k, None), slice(None, -k)
            m[tuple(lo_sl)] |= mask[tuple(hi_sl)]
            m[tuple(hi_sl)] |= mask[tuple(lo_sl)]
        mask = m
    return mask[tuple(_grid_cells(grid, x[cand]).T)]


def ghost_reach(opts: SurfaceOptions, dx: float) -> float:
    """How far from a support [m] the particles are mirrored by :func:`contact_ghosts`: the level set's
    kernel support (4 radii, or ``opts.support`` cells) for the smoothed level set, radius + h else."""
    radius, h = opts.radius * dx, opts.h * dx
    support = 4.0 * radius if opts.support is None else opts.support * dx
    return support if opts.method == "smooth" else radius + h


def contact_ghosts(model: Model, x: np.ndarray, reach: float, t: float) -> np.ndarray:
    """Ghost particles (G, d) [m] for the level set at the supports that hold the liquid (:data:`HELD`:
    slip, sticky, and separating ones at their wetted contact): the mirror images of the particles within ``reach`` of a box wall plane across it (then of those images across the other planes, for
    corners), and of the particles within ``reach`` outside a collider across its surface,
    x − 2 φ(x) ∇φ(x) (only where the liquid touches the support within about ``reach``, :data:`TOUCH`;
    a collider whose angle varies over it: all of them, see there); on a box wall or collider whose contact angle θ is not 90° the images are sheared
    along the support by depth · cot θ (:func:`_shear_ghosts`, :func:`_shear_collider_ghosts`), so the
    contour continues at θ. Used only for the
    particle level set (:func:`make_surface`), so that its contour
    runs on through the support and meets it at 90° (Young's neutral contact) instead of closing a
    rounded bottom just above it; the facets on or beyond the support are then dropped
    (:func:`drop_contact`). Without ghosts, particles at their volume-centred positions (the lowest
    layer ¼ dx above the plane) give the bottom contour at +0.05 dx, above the plane: no bottom facet
    was dropped and the liquid–solid interface carried the full k (θ → 180°,
    ``docs/validation/contact.md``). Deterministic: the ghosts are appended in particle order, plane
    by plane."""
    x = np.ascontiguousarray(x, np.float64)
    d = x.shape[1]
    out = []
    if model.walls in HELD:
        lo, hi = model.grid.walls_bounds()
        pts = x
        for a in range(d):
            add = []
            for plane, side, face in ((lo[a], 1.0, 2 * a), (hi[a], -1.0, 2 * a + 1)):
                dist = side * (pts[:, a] - plane)
                cand = dist < reach
                keep = _near_contact(model.grid, pts, dist < TOUCH * model.grid.dx, cand, reach)
                near = pts[cand][keep]
                if near.shape[0]:
                    gph = near.copy()
                    gph[:, a] = 2.0 * plane - gph[:, a]
                    th = model.contact_angle[face]
                    if th != 90.0:
                        _shear_ghosts(gph, near, a, side * (near[:, a] - plane), th, model.grid,
                                      model.theta_advancing[face] != model.theta_receding[face])
                    add.append(gph)
            if add:
                pts = np.concatenate([pts] + add)
        out.append(pts[x.shape[0]:])
    for c in model.colliders:
        if c.boundary not in HELD:
            continue
        phi, n = _sdf_sample(c, x, t)
        near = (phi >= 0.0) & (phi < reach)
        if near.any() and c.contact_angle_grid is None:
            # only near liquid that touches the collider (TOUCH; a patterned collider keeps all of them)
            near[near] = _near_contact(model.grid, x, phi < TOUCH * model.grid.dx, near, reach)
        if near.any():
            g = x[near] - 2.0 * phi[near, None] * n[near]
            if c.wets and c.contact_angle_grid is None:
                # (a collider whose angle varies over it keeps straight ghosts: sheared across its
                # angle's jumps, the drop on a 120° | 60° border blew up, surface particles leaving the domain)
                _shear_collider_ghosts(g, x[near], phi[near], n[near], c.contact_angle, model.grid,
                                       _shear_depths(c.contact_angle, c.hysteresis))
            out.append(g)
    if not out:
        return np.zeros((0, d))
    return np.ascontiguousarray(np.concatenate(out))


def _shear_ghosts(g, near, a, depth, theta, grid, hysteresis=False) -> None:
    """Shift the mirror images ``g`` (M, d) of the particles ``near`` (M, d) across a wall plane
    normal to axis ``a`` (``depth`` (M,) [m], their distance to it) along the plane by depth · cot θ,
    outwards, in place. Mirrored straight, the ghosted level set closes the liquid's contour at 90°
    through the support whatever the wall's angle, and the smoothed contour near the contact line
    bends towards 90° over the kernel's reach: a pull towards 90° on the settled angle (2D, R = 6 cells,
    from the 90° cap, 0.4 s: 60° gave 66.2° / 64.2°, 120° gave 119.4° / 112.3°, h/a / fit). Sheared, the
    ghosts continue the free surface at θ through the plane (docs/validation/contact.md). For θ > 90°
    the shift is :func:`_shear_depths` depth · cot θ (the full continuation). Outwards:
    :func:`_outwards` over the plane's cells."""
    axes = [b for b in range(g.shape[1]) if b != a]
    u = _outwards(near[:, axes], np.asarray(grid.origin, np.float64)[axes], np.asarray(grid.shape)[axes], grid.dx)
    g[:, axes] += (_shear_depths(theta, hysteresis) * depth / math.tan(math.radians(theta)))[:, None] * u


def _shear_depths(theta: float, hysteresis: bool = False) -> float:
    """The ghosts' shift along the support in units of depth · cot θ (θ [degrees]): 2 for a
    non-wetting support (θ > 90°), 1 otherwise. Twice is the straight continuation of the free
    surface through the support (a particle at height z on the contact line's wedge, at x_c + z |cot θ|,
    has its image at depth z on the continued contour, x_c − z |cot θ|); for θ > 90° that lies inside
    the liquid's mirror image. For θ < 90° it lies outside it (the ghosts then spread beyond the
    liquid, and the ghosted level set wets the support ahead of the contact line): a foot ran out along
    the floor (2D, 60°, radius 10 cells: a film to 16 cells, 90 mm/s), so there once is kept.
    Measured, 2D sessile drop of radius 10 cells, 1.2 s: 150° (from 135°) settled at 137.5° / 136.9°
    (h/a, fit) with once, 141.7° / 144.6° with twice; 120° (from 105°) 117.8° / 117.4° with once,
    119.5° / 120.7° with twice (docs/validation/contact.md, session 9); a flat 2D collider sheared
    twice gave the wall's numbers (session 9; the 3D settle scene then lost a particle from the domain,
    before the band of non-wetting supports and the wall's traction). Colliders of one angle follow
    the same rule since session 18 (:func:`_shear_collider_ghosts`: with once a flat 2D collider's
    sessile drop of radius 10 cells read 117.3° / 117.5° at 120° and 158.0° / 141.7° at 150°, still
    moving at 29 and 74 mm/s; with twice the wall's 119.9° / 119.9° and 149.1° / 149.4°). A patterned
    collider keeps straight ghosts (:func:`contact_ghosts`). A wall face with contact angle hysteresis keeps once: its
    contour's angle lies anywhere in [θ_r, θ_a], and twice at the mean angle pulled a drop past its
    receding limit (R = 6 cells, band [110°, 140°], from 90°: 133.4° / 137.9° against 113.6° / 112.4°
    with once, ``tests/test_contact_hysteresis.py``)."""
    return 2.0 if theta > 90.0 and not hysteresis else 1.0


def _shear_collider_ghosts(g, near, depth, n, theta, grid, times: float = 1.0) -> None:
    """:func:`_shear_ghosts` for a collider: the images ``g`` (M, d) of the particles ``near`` at
    distance ``depth`` (M,) [m] outside it, mirrored along its unit normal n (M, d), shifted by
    ``times`` · depth · cot θ (θ [degrees]; ``times`` from :func:`_shear_depths`, as a box wall's) along
    its tangent plane, outwards (:func:`_outwards` over the MPM grid's cells, projected onto the
    tangent plane). Exact in direction for a flat collider; on a curved one the tangent plane is the
    particle's own (2D, R = 6 cells, flat 60° collider: 66.3° / 64.3° with straight ghosts)."""
    u = _outwards(near, np.asarray(grid.origin, np.float64), np.asarray(grid.shape), grid.dx, n)
    g += (times * depth / math.tan(math.radians(theta)))[:, None] * u


def _outwards(x, origin, shape, dx: float, normals=None) -> np.ndarray:
    """(M, k): the direction out of the liquid at the points x (M, k) [m] along a support: down their
    density (counts per cell of the k-dimensional cells ``origin + i dx``, ``shape`` of them,
    box-filtered over 3 cells), its gradient projected off ``normals`` (M, k) when given, normalised
    and scaled down where it is weaker than an edge's (inside a footprint). Deterministic (NumPy
    histogram, filter and gradient)."""
    from scipy import ndimage

    idx = np.clip(np.floor((x - origin) / dx).astype(np.int64), 0, shape - 1)
    rho = np.zeros(tuple(int(c) for c in shape))
    np.add.at(rho, tuple(idx.T), 1.0)
    rho = ndimage.uniform_filter(rho, size=3, mode="constant")
    grads = np.gradient(rho, dx) if len(shape) > 1 else [np.gradient(rho, dx)]
    gv = np.stack([gr[tuple(idx.T)] for gr in grads], axis=1)
    if normals is not None:
        gv -= (gv * normals).sum(axis=1)[:, None] * normals
    gn = np.linalg.norm(gv, axis=1)
    ref = max(float(rho.max()), 1e-30) / (3.0 * dx)                 # an edge's gradient scale
    return -gv / np.maximum(gn, 1e-300)[:, None] * np.minimum(1.0, gn / ref)[:, None]


CONTACT_BAND = 1.0   # level-set cells beyond a support in which the contour's continuation is kept

BAND_NORMAL = 0.94
"""A facet in the contact band beyond a non-wetting box wall face (θ > 90°, no hysteresis: the ghosts
continue the free surface straight, :func:`_shear_depths`) is the free surface's continuation unless
its normal lies within 20° of the wall's normal (|n · n_wall| ≥ cos 20°): the straight continuation
of a contour that meets the wall at θ has |n · n_wall| = |cos θ| (0.87 at 150°), and the mirrored
liquid's far side, parallel to the wall, lies at the ghosts' reach (2 cells), beyond the band. With
the neutral limit ½ every band facet of such a wall was dropped (none kept on the lattice caps of
120° and 150°, radius 10 cells), so the free surface ended at the wall without the band that balances
its pull on the wall nodes: the 2D sessile drop settled at 144.5° for 150° (146.5° with the band)
and 121.9° for 120° (119.5°), and the 2D 120° drop under gravity was 5.3 % narrower than
Young–Laplace (+0.4 % with it; ``docs/validation/contact.md``, session 10). Where the ghosts are
sheared once (θ < 90°, hysteresis, a patterned collider) the band keeps ½: on the 30° wall the implicit
step at 100 × the capillary limit then crawled (``tests/test_contact_angle.py``), and a flat 2D collider
sheared once at 150° settled lower and still moving (135.8°, 24 mm/s, against 139.3°; session 10). A
collider of one non-wetting angle without hysteresis is sheared twice and takes this limit too
(:func:`_collider_band_normal`, session 18)."""

BAND_NORMAL_NEUTRAL = 0.5
"""The same limit on the other box wall faces and on colliders (the contact band of the neutral wall)."""


def _band_normal(model: Model, face: int) -> float:
    """The contact band's limit on |n · n_wall| beyond box wall face ``face`` (−x, +x, −y, ...):
    :data:`BAND_NORMAL` where its ghosts are sheared twice (:func:`_shear_depths`), else
    :data:`BAND_NORMAL_NEUTRAL`."""
    hysteresis = model.theta_advancing[face] != model.theta_receding[face]
    return BAND_NORMAL if _shear_depths(model.contact_angle[face], hysteresis) > 1.0 else BAND_NORMAL_NEUTRAL


def _collider_band_normal(c) -> float:
    """The contact band's limit on |n · ∇φ| inside collider ``c``: :data:`BAND_NORMAL` where its ghosts
    are sheared twice (one non-wetting angle over it, no hysteresis; :func:`_shear_depths`), else
    :data:`BAND_NORMAL_NEUTRAL`."""
    twice = c.contact_angle_grid is None and _shear_depths(c.contact_angle, c.hysteresis) > 1.0
    return BAND_NORMAL if twice else BAND_NORMAL_NEUTRAL


def drop_contact(model: Model, p: Particles, surf: SurfaceParticles, t: float,
                 h: float | None = None) -> SurfaceParticles:
    """Remove the surface particles that lie on a wall or inside a collider at time t (or whose
    balance particle 2 x_p − s_r, :func:`solver.surface.resample.split`, would lie beyond a wall or
    inside a collider), except the continuation of the free surface through the support: the facets
    within ``CONTACT_BAND`` level-set cells h (default dx/2) beyond it whose normal lies along it
    (|n · n_support| < ½; < :data:`BAND_NORMAL` on a non-wetting box wall face), on every support
    that holds the liquid where it touches it (:data:`HELD`: slip, sticky, and separating ones, whose
    wetted contact :class:`solver.terms.ContactHold` holds). Facets outside a held collider whose
    parent particle lies across it (the midpoint between them inside it) are dropped too: the far side
    of a collider thinner than the ghosts' reach, closed by the mirrored liquid (a drop on a 2-cell
    plate got a second free surface under it).

    With the ghost particles of :func:`contact_ghosts` the particle level set runs on through a box
    wall or a collider where the liquid touches it, meeting it at 90°. The facets beyond the support
    are the liquid's mirror image: dropping them gives the liquid–solid interface no surface energy,
    i.e. a neutral 90° contact angle (Young: γ_SL − γ_SV = −k cos θ = 0). The first cell of the
    mirrored side is kept: without it the free surface ends at the support and its tension, a
    dipole on the grid nodes around each facet, pulls the wall nodes towards the liquid with nothing
    to balance it (the mirrored half would): measured +3–5° on the settled cap (2D, R = 10 cells),
    89.6° with it (``docs/validation/contact.md``). Its energy is a constant per contact point (its
    length is set by the band), so it leaves the equilibrium angle alone. Other contact angles add
    the wetted interface's energy (:func:`wetting_facets`) and turn the band along the support's
    normal (:func:`_band_along_support`).
    """
    if surf.n_surface == 0 or (model.walls is None and not model.colliders):
        return surf
    band = CONTACT_BAND * (0.5 * model.grid.dx if h is None else float(h))
    keep = _balance_inside(model, p, surf.s, surf.parent, t, band)
    if model.walls is not None:
        lo, hi = model.grid.walls_bounds()
        s = surf.s
        beyond = (s < lo) | (s > hi)
        wb = band if model.walls in HELD else 0.0
        near = ((s >= lo - wb) & (s <= hi + wb)).all(axis=1)
        # the band's continuation facets: per face, a normal off the wall's by more than the face's limit
        lim = np.array([[_band_normal(model, 2 * a + sd) for a in range(model.dim)] for sd in (0, 1)])
        side = ~(((s < lo) & (np.abs(surf.n) >= lim[0])) | ((s > hi) & (np.abs(surf.n) >= lim[1]))).any(axis=1)
        keep &= ~beyond.any(axis=1) | (near & side)
    for c in model.colliders:
        phi, g = _sdf_sample(c, surf.s, t)
        inside = phi < 0.0
        cont = (phi >= -band) & (np.abs((surf.n * g).sum(axis=1)) < _collider_band_normal(c)) & (c.boundary in HELD)
        if cont.any():
            # within the band below the face the liquid is on: its depth from the parent's side (the SDF
            # extrapolated from the parent, φ_p − (x_p − s)·∇φ_p), not from the nearest face; near the far
            # face of a plate thinner than the ghosts' reach φ is small again (a 2-cell plate at 150°
            # kept facets 1.8 cells below its top). Without the slack the 60° mesh ramp of ramps.toml lost
            # band facets (its lowest layer then 3.81 × 3.73 mm against 5.24 × 3.68, lengths that fringe
            # particles set until session 19's measure, validation.sessile.drop_shape)
            i = np.flatnonzero(cont)
            xp = p.x[surf.parent[i]]
            php, gp = _sdf_sample(c, xp, t)
            depth = php - ((xp - surf.s[i]) * gp).sum(axis=1)
            cont[i] = depth >= -(band + 0.5 * model.grid.dx)   # half a cell of slack for a mesh's sampled SDF
        keep &= ~inside | cont
        if c.boundary in HELD:
            # the far side of a collider thinner than the ghosts' reach: the mirrored liquid reaches
            # through it and closes a free surface there, whose parent lies across the collider
            across = ~inside & (_sdf_sample(c, 0.5 * (surf.s + p.x[surf.parent]), t)[0] < 0.0)
            keep &= ~across
    if keep.all():
        return surf
    return dataclasses.replace(surf, s=np.ascontiguousarray(surf.s[keep]), n=np.ascontiguousarray(surf.n[keep]),
                               dA=np.ascontiguousarray(surf.dA[keep]), parent=np.ascontiguousarray(surf.parent[keep]),
                               k=np.ascontiguousarray(surf.k[keep]))


def _band_along_support(model: Model, surf: SurfaceParticles, t: float) -> SurfaceParticles:
    """The contact band's facets (kept beyond a support by :func:`drop_contact`) of a support whose
    contact angle is not 90°, with their normal projected onto the support's plane (n − (n·n_s) n_s,
    normalised): their tension then acts along the support's normal only, which the support takes.
    The band is the mirrored liquid's first cell; at θ ≠ 90° its contour leaves the support at the
    mirrored angle, and its tension, along it, pushed the nodes beyond the support (free along it on a
    slip wall) outwards for θ < 90° and inwards for θ > 90°, with the opposite pull at the contact
    line: a shear couple that drove the bottom layer ahead of the drop (2D, θ = 60°, R = 10: a foot of
    lone particles and a neck, 0.1 m/s after 0.6 s; ``docs/validation/contact.md``). At 90° the
    band's contour already runs along the normal; it is left as it is (the same bits). On a
    non-wetting support (θ > 90°; a patterned collider's θ read at each facet) the band's coefficient
    becomes k sin θ, the free surface's pull along the normal (:data:`BAND_SIN`), and each band facet
    is replaced by its projection onto the plane normal to the support and to its projected normal:
    area dA |n − (n·n_s) n_s| (:data:`BAND_AREA`), so that the band is a strip across the mirrored
    cell's depth h, whose tension along n_s is its coefficient (the area per unit of contact line is
    h, not h / |n · b|: 0.82 dx at 150°, a pull of 0.84 k where the free surface pulls with k sin θ =
    ½ k)."""
    n = surf.n
    new = None
    sin = np.ones(surf.n_surface) if BAND_SIN else None
    nonwet = np.zeros(surf.n_surface, bool)
    if model.walls in HELD:
        lo, hi = model.grid.walls_bounds()
        for a in range(model.dim):
            for side, sel in ((0, surf.s[:, a] < lo[a]), (1, surf.s[:, a] > hi[a])):
                th = model.contact_angle[2 * a + side]
                if th != 90.0 and sel.any():
                    new = n.copy() if new is None else new
                    new[sel, a] = 0.0
                    nonwet[sel] = th > 90.0
                    if sin is not None and th > 90.0:
                        sin[sel] = math.sin(math.radians(th))
    for c in model.colliders:
        if c.boundary in HELD and c.wets:
            phi, g = _sdf_sample(c, surf.s, t)
            sel = phi < 0.0
            if sel.any():
                new = n.copy() if new is None else new
                new[sel] -= (new[sel] * g[sel]).sum(axis=1)[:, None] * g[sel]
                th = c.contact_angle
                if c.contact_angle_grid is not None:
                    val, _, on = multilinear(c.contact_angle_grid, c.origin, c.spacing, surf.s[sel], shift=c.offset(t))
                    th = np.where(on, val, c.contact_angle)
                th = np.broadcast_to(np.asarray(th, np.float64), (int(sel.sum()),))
                nonwet[sel] = th > 90.0
                if sin is not None:
                    sin[sel] = np.where(th > 90.0, np.sin(np.radians(th)), 1.0)
    if new is None:
        return surf
    ln = np.linalg.norm(new, axis=1)
    ok = ln > 1e-6
    new[ok] /= ln[ok, None]
    new[~ok] = n[~ok]
    k = surf.k if sin is None else np.ascontiguousarray(surf.k * sin)
    dA = surf.dA
    if BAND_AREA and nonwet.any():
        dA = np.ascontiguousarray(np.where(nonwet & ok, surf.dA * ln, surf.dA))
    return dataclasses.replace(surf, n=np.ascontiguousarray(new), k=k, dA=dA)


BAND_AREA = True
"""A non-wetting support's contact band facet is replaced by its projection onto the plane normal to the
support (area dA |n − (n·n_s) n_s|, with the projected normal; :func:`_band_along_support`), so that its
tension along the support's normal is its coefficient k sin θ: the band's facets continue the free
surface across the mirrored cell at about 180° − θ to the support, area h / |n · b| per unit of contact
line (0.82 dx at 150°, 0.60 dx at 120°), and with the normal alone projected they pulled the first free
node row towards the support by 0.84 k / 8 per unit of line at 150°, where the free surface pulls it
away with k sin θ / 8. The projected band has area h per unit of line (0.500 dx at 120° and 150°, 2D and
3D). Measured (docs/validation/contact.md, session 18; sessile drops of radius 10 cells, 1.2 s,
contact line / fit): 3D 150° 147.8° / 148.1° → 150.0° / 150.4°, 3D 120° 120.0° / 120.0° → 120.0° /
120.1°, 2D 150° 149.0° / 149.0° → 148.7° / 149.1°; the static balance's zero
(:mod:`validation.contact_mode`) at 150° 147.7° → 149.1° (3D), 147.9° → 148.8° (2D). Wetting supports
(θ < 90°) keep their band as it is: its facets there leave the support at 77–88°, within 3 % of the
strip. False only to measure what it changes."""

BAND_SIN = True
"""The contact band of a non-wetting support (θ > 90°) carries k sin θ instead of k
(:func:`_band_along_support`): its tension, turned along the support's normal, then balances the free
surface's pull there, k sin θ; with k its top end pulled the first free node row (N = 1/8 at the
support) towards the support by k (1 − sin θ) per contact point, which the bottom layer's pressure
took (0.06 k at 150°: with the wall's traction alone the 2D sessile drop settled at 144.6°, with this
at 149.0°; docs/validation/contact.md, session 14). Wetting supports keep k: there it changed nothing
at radius 10 cells, and with the implicit midpoint rule the 60° drop of radius 6 over-spread (43.5° /
34.2° at 0.4 s). False only to measure what it changes."""

WALL_TRACTION = True
"""Add the wall's normal traction on the liquid next to a held box wall (:class:`solver.terms.WallTraction`,
:mod:`solver.terms.energy_wall`) to every surface-tension step; False only to measure what it changes."""

BAND_LINE = True
"""In 3D, take the contact band's stretch along the contact line out of the surface energy
(:func:`band_line_facets`, :class:`solver.terms.BandLine`); False only to measure what it changes."""


def wall_traction_points(model: Model, p: Particles, t: float) -> tuple:
    """The points of the wall's traction (:mod:`solver.terms.energy_wall`, :class:`solver.terms.WallTraction`)
    under the liquid particles of ``p`` within the tent's reach (one cell) of a box wall plane or of a
    collider's surface that holds the liquid (:data:`HELD`) without Coulomb friction, near liquid that touches it
    (:func:`_near_contact`, :data:`TOUCH`: as the ghosts, so a separating support pushes only where it
    holds the liquid): (s (B, d) [m] on the support, m (B, d) unit normals into the liquid, tan (B, d)
    unit vectors normal to m, w (B,) = −p A [N in 3D, N/m in 2D]) with p = −λ (J − 1) the particle's
    pressure and A = V ω(z)/h its share of the support's area (z its distance, h = dx/2, ω the tent).
    On a collider the point is x − φ∇φ with m = ∇φ (exact for a flat one). Deterministic: box faces in
    order −x, +x, −y, ..., then colliders, particles in order."""
    from solver.terms.materials import liquid_pressure
    from solver.surface.contact_state import _liquid

    g = model.grid
    d = g.dim
    empty = (np.zeros((0, d)), np.zeros((0, d)), np.zeros((0, d)), np.zeros(0))
    # frictionless supports only: Coulomb friction is derived from the normal velocity the support's
    # constraint removes, and the traction takes part of the reaction off the constrained nodes (on the
    # 20° ramps of ramps.toml, μ 0.25, the drops slid twice as far in 0.1 s with it; with the friction
    # counting the traction's share as well, the 60° drop threw particles, session 21)
    walls = model.walls in HELD and model.wall_friction == 0.0
    cols = [c for c in model.colliders if c.boundary in HELD and c.friction == 0.0]
    if p.n == 0 or (not walls and not cols):
        return empty
    liquid = _liquid(model, p)
    if not liquid.any():
        return empty
    x = np.ascontiguousarray(p.x, np.float64)
    h = 0.5 * g.dx
    reach = TENT * h
    pr = liquid_pressure(p.J, p.material, model.material_table())
    vol = p.vol0 * p.J
    out = []

    def near(dist):
        """The particles within the tent's reach of the support, near liquid touching it, and their ω."""
        om = np.clip(1.0 - dist / reach, 0.0, 1.0)
        cand = liquid & (om > 0.0) & (dist >= 0.0)
        sel = np.flatnonzero(cand)[_near_contact(g, x, liquid & (dist >= 0.0) & (dist < TOUCH * g.dx), cand, reach)]
        return sel, -pr[sel] * vol[sel] * om[sel] / h

    if walls:
        lo, hi = g.walls_bounds()
        for a in range(d):
            for plane, sign in ((lo[a], 1.0), (hi[a], -1.0)):
                sel, w = near(sign * (x[:, a] - plane))
                if sel.size:
                    foot = x[sel].copy()
                    foot[:, a] = plane
                    m = np.zeros((sel.size, d))
                    m[:, a] = sign
                    tan = np.zeros((sel.size, d))
                    tan[:, (a + 1) % d] = 1.0
                    out.append((foot, m, tan, w))
    for c in cols:
        phi, n = _sdf_sample(c, x, t)
        phi = np.where(np.abs(n).sum(axis=1) > 0.0, phi, np.inf)      # no gradient: no surface to push
        sel, w = near(phi)
        if sel.size:
            m = n[sel]
            if d == 2:
                tan = np.stack([-m[:, 1], m[:, 0]], axis=1)
            else:                       # m × e, e the axis least aligned with m
                e = np.zeros((sel.size, 3))
                e[np.arange(sel.size), np.argmin(np.abs(m), axis=1)] = 1.0
                tan = np.cross(m, e)
                tan /= np.linalg.norm(tan, axis=1)[:, None]
            out.append((x[sel] - phi[sel, None] * m, m, tan, w))
    if not out:
        return empty
    return tuple(np.ascontiguousarray(np.concatenate([q[i] for q in out])) for i in range(4))


def band_line_facets(model: Model, surf: SurfaceParticles, t: float = 0.0) -> SurfaceParticles:
    """3D: the points of :class:`solver.terms.BandLine` for the contact band's facets of ``surf`` (the free
    surface of :func:`make_surfaces`; its facets beyond a held box wall plane or inside a held collider
    at time t [s]): per facet r (normal n projected onto the support's plane, b; the support's normal
    n_w, a collider's ∇φ at s_r; t = n_w × b along the contact line) three
    points at s_r with normals n_w, t, b and coefficients −½ k_r, +½ k_r, −½ k_r, whose linear forms
    sum to −k_r dA_r dt tᵀ ∇v̂ t: the band's area energy k dA |cof(F̂) n| keeps its pull across the
    line and its Newton stiffness, and loses its first-order stretch along the line, a line tension of
    k times the band's width (about half a cell) that raised every 3D angle (docs/validation/contact.md;
    on every held collider since session 19: a flat collider's 3D lattice caps then balance where the
    wall's do, 58.8° / 90.05° / 120.2° / 149.0° against 63.2° / 92.9° / 122.4° / 148.6° before,
    :mod:`validation.contact_mode`). Empty in 2D (no line) and without a band."""
    d = model.dim
    if d != 3 or surf.n_surface == 0:
        return _empty(d)
    rows, nws = [], []
    if model.walls in HELD:
        lo, hi = model.grid.walls_bounds()
        for a in range(d):
            for sel, sign in ((surf.s[:, a] < lo[a], 1.0), (surf.s[:, a] > hi[a], -1.0)):
                r = np.flatnonzero(sel)
                if r.size:
                    nw = np.zeros((r.size, d))
                    nw[:, a] = sign
                    rows.append(r)
                    nws.append(nw)
    for c in model.colliders:
        # every held collider, as every box wall face: on a wetting or neutral one the band kept its line
        # tension until session 19 (3D lattice caps on a flat collider balanced at 63.2° for 60° and
        # 92.9° for 90°, 58.8° / 90.05° with it; the settle scene's 90° control base 1.83 mm against
        # Young–Laplace's 1.95, 1.88 with it)
        if c.boundary in HELD:
            phi, g = _sdf_sample(c, surf.s, t)
            r = np.flatnonzero((phi < 0.0) & (np.abs(g).sum(axis=1) > 0.0))   # (no normal: a thin plate's middle)
            if r.size:
                rows.append(r)
                nws.append(np.ascontiguousarray(g[r]))
    if not rows:
        return _empty(d)
    r = np.concatenate(rows)
    nw = np.concatenate(nws)
    order = np.argsort(r, kind="stable")
    r, nw = r[order], nw[order]
    keep = np.r_[True, r[1:] != r[:-1]]         # a facet beyond two planes (a corner): the first
    r, nw = r[keep], nw[keep]
    b = surf.n[r] - (surf.n[r] * nw).sum(axis=1)[:, None] * nw
    lb = np.linalg.norm(b, axis=1)
    ok = lb > 1e-6
    r, nw, b = r[ok], nw[ok], b[ok] / lb[ok, None]
    tl = np.cross(nw, b)
    k, dA, s, par = surf.k[r], surf.dA[r], surf.s[r], surf.parent[r]
    return SurfaceParticles(s=np.ascontiguousarray(np.concatenate([s, s, s])),
                            n=np.ascontiguousarray(np.concatenate([nw, tl, b])),
                            dA=np.ascontiguousarray(np.concatenate([dA, dA, dA])),
                            parent=np.ascontiguousarray(np.concatenate([par, par, par])),
                            k=np.ascontiguousarray(np.concatenate([-0.5 * k, 0.5 * k, -0.5 * k])))


def _balance_inside(model: Model, p: Particles, s, parent, t: float, band: float = 0.0) -> np.ndarray:
    """(R,) bool: the balance particle 2 x_p − s_r of each surface particle at s (R, d) with parent p
    (:func:`solver.surface.resample.split`) lies within the box walls and outside every collider (one
    the collider projection would move was inside), or, at a support that holds the liquid
    (:data:`HELD`), at most ``band`` [m] beyond it, where the contact band's surface children lie too
    (the wall cells' nodes carry the support's condition). Dropping such a facet near a contact line
    removed its tension in one step and kicked the liquid there (2D drop at θ = 60°: the tip particles
    jumped to 8 cm/s, ``docs/validation/contact.md``)."""
    keep = np.ones(s.shape[0], bool)
    bal = (2.0 * p.x[parent] - s).astype(np.float64)
    if model.walls is not None:
        lo, hi = model.grid.walls_bounds()
        wb = band if model.walls in HELD else 0.0
        keep &= ((bal >= lo - wb) & (bal <= hi + wb)).all(axis=1)
    free = [c for c in model.colliders if c.boundary not in HELD or band <= 0.0]
    if free:
        xs = bal.copy()
        vs = np.zeros_like(xs)
        kern = boundary.project_particles_3d if model.dim == 3 else boundary.project_particles_2d
        for c in free:
            vel = np.zeros(model.dim) if c.velocity is None else np.asarray(c.velocity, np.float64)
            kern(c.sdf, np.asarray(c.origin, np.float64), float(c.spacing), c.offset(t), vel, xs, vs)
        keep &= ~(xs != bal).any(axis=1)
    for c in model.colliders:
        if c.boundary in HELD and band > 0.0:
            keep &= _sdf_sample(c, bal, t)[0] >= -band
    return keep


def auto_surface_fix(dim: int, dt: float, dx: float, k_max: float, rho_min: float) -> str:
    """The 3D surface treatment for ``surface_fix="auto"``: "convex" (the convex surrogate energy of
    :mod:`solver.terms.energy_surface`) once k_max dt² > ρ_min dx³, i.e. dt > √(2π) ≈ 2.5 × the capillary
    limit sqrt(ρ dx³/(2π k)), where the area's negative in-plane-shear curvature (≈ k dt² per node)
    outgrows the node mass ρ dx³ and Newton with clamped eigenvalues slows down (measured on a cube of
    8 dx: 7 iterations at 3 ×, 24 at 10 ×, the cap of 100 at 30 ×; convex 4–5); below it "none": the
    exact area with its exact Hessian blocks, whose negative curvature the node masses outweigh, so the
    Newton system stays positive definite and Newton converges faster than with clamped blocks (the
    3D l = 2 drop at R = 8 cells, 2.5 × the capillary limit: 4 Newton / 35 CG iterations a step
    against 7 / 60 clamped, the same trajectory to 2e-5). 2D is convex: "clamp" (exact there)."""
    if dim == 3 and k_max * dt * dt > rho_min * dx ** 3:
        return "convex"
    return "none" if dim == 3 else "clamp"


class SurfaceStage:
    """Surface tension as a pre/post stage of :func:`solver.integrators.driver.step` (module docstring).

    k : the coefficient [N/m] (a number, a callable k(s (R, d), t), or a
    :class:`solver.surface.surface_law.SurfaceTensionLaw` per parent material); opts : how surface particles
    are made; surface_fix : definiteness fix of the implicit 3D surface Hessian ("clamp", "abs",
    "gauss-newton", "convex", or "auto": :func:`auto_surface_fix`); pressure_geometric : add the liquid
    pressure's second-order volume term Ψ_p to an implicit step (False only to measure what it
    changes); capillary_cfl : the explicit step bound as a fraction of :func:`capillary_dt`.
    """

    name = "surface"

    def __init__(self, k, opts: SurfaceOptions = SurfaceOptions(), surface_fix="auto",
                 pressure_geometric: bool = True, capillary_cfl: float = 0.5):
        if not (isinstance(k, SurfaceTensionLaw) or callable(k)):
            try:
                k = float(k)
            except (TypeError, ValueError):
                raise InputError(f"surface tension k must be a number [N/m] or a SurfaceTensionLaw, got {k!r}") from None
            if not (math.isfinite(k) and k > 0.0):
                raise InputError(f"surface tension k must be positive and finite [N/m], got {k!r} (a scene "
                                 "without surface tension needs no surface stage)")
        if surface_fix not in ("auto", "clamp", "abs", "gauss-newton", "convex", False, True, "none"):
            raise InputError(f"surface_fix must be auto, clamp, abs, gauss-newton or convex, got {surface_fix!r}")
        self.k, self.opts, self.surface_fix = k, opts, surface_fix
        self.pressure_geometric, self.capillary_cfl = bool(pressure_geometric), float(capillary_cfl)
        self.k_max = None       # set by :meth:`begin`

    def begin(self, model: Model, p: Particles, t0: float, t1: float) -> None:
        """Once per advance: the largest coefficient over the domain and [t0, t1] (step bounds)."""
        k = self.k
        if isinstance(k, SurfaceTensionLaw):
            km = k.k_max(*model.grid.interior_bounds(), t0, t1)
        elif callable(k):
            km = math.inf
        else:
            km = float(k)
        f = getattr(p, "fields", {}).get("surface_tension")
        if f is not None and f.size:
            km = max(km, float(f.max()))
        if not km > 0.0:
            raise InputError("the surface tension is zero everywhere in the domain over this frame; a scene "
                             "without surface tension needs no surface stage")
        self.k_max = km
        self.rho_min = min(m.density for m in model.materials)

    def bound(self, model: Model, integrator: str) -> float:
        """The explicit capillary limit × ``capillary_cfl`` [s]; inf for the implicit integrator."""
        if integrator != "explicit":
            return math.inf
        if not math.isfinite(self.k_max):
            raise InputError("an explicit advance needs the largest surface tension for its capillary step "
                             "bound; give k as a number or a solver.surface.surface_law.SurfaceTensionLaw, not a callable")
        return self.capillary_cfl * capillary_dt(self.rho_min, model.grid.dx, self.k_max)

    def before(self, model: Model, p: Particles, dt: float, t: float, ws, integrator: str):
        """(split state, terms for the integrator, context for :meth:`after`)."""
        g = model.grid
        if integrator == "explicit" and model.hysteresis:
            raise InputError(HYSTERESIS_EXPLICIT)
        surf, wet = make_surfaces(model, p, self.k, t, self.opts)
        s, parent = surf.s, surf.parent
        if wet.n_surface:   # the wetted interface's surface particles are split like the free surface's
            s = np.ascontiguousarray(np.concatenate([surf.s, wet.s]))
            parent = np.ascontiguousarray(np.concatenate([surf.parent, wet.parent]))
        # warm start: the previous step's correction at the (merged) particles, copied to the children
        warm = getattr(ws, "warm_dv", None)
        if warm is not None and model.warm_start and warm.shape == (p.n, g.dim):
            q, smap, ex = split(p, s, parent, g.dx, self.opts.resampling, extra={"warm": warm})
            ws.warm_dv = ex["warm"]
        else:
            q, smap = split(p, s, parent, g.dx, self.opts.resampling)
            if warm is not None:
                ws.warm_dv = None
        out = g.outside(q.x)
        if out.size:
            lo, hi = g.interior_bounds()
            raise StepFailure(f"{out.size} particle(s) or surface particles left the simulation domain at "
                              f"t = {t:.6g} s, first at {q.x[int(out[0])].tolist()} m (interior {lo.tolist()} .. "
                              f"{hi.tolist()}); enlarge the domain")
        from solver.surface.contact_state import hold_masks

        hold = hold_masks(model, q, t, ghost_reach(self.opts, g.dx))   # the split state: the children too
        held = [] if hold is None else [_terms.ContactHold(*hold)]
        # the wall's traction on the liquid beside it (the pressure strut), the band's line tension out
        if WALL_TRACTION:
            pts = wall_traction_points(model, p, t)
            if pts[0].shape[0]:
                held.append(_terms.WallTraction(pts))
        if BAND_LINE:
            line = band_line_facets(model, surf, t)
            if line.n_surface:
                held.append(_terms.BandLine(line))
        if integrator == "explicit":
            terms = [_terms.SurfaceTension(surf)] + _terms.wetting_terms(wet) + held
        else:
            fix = self.surface_fix
            if fix == "auto":
                km = self.k_max if self.k_max is not None and math.isfinite(self.k_max) else float(
                    np.max(surf.k, initial=0.0))
                rho = self.rho_min if self.k_max is not None else min(m.density for m in model.materials)
                fix = auto_surface_fix(g.dim, solve_dt(integrator, dt), g.dx, km, rho)
            geo = _terms.PressureGeometric(convex=fix == "convex", exact_hessian=fix == "none")
            terms = ([geo] if self.pressure_geometric else []) + [
                _terms.SurfaceTension(surf, fix)] + _terms.wetting_terms(wet, model.hysteresis_creep) + held
        return q, terms, (smap, surf, wet)

    def after(self, model: Model, q: Particles, ctx, ws) -> Particles:
        """The merged state (:func:`solver.surface.resample.merge`), the warm start merged with it."""
        smap = ctx[0]
        warm = getattr(ws, "warm_dv", None)
        if warm is not None and warm.shape[0] == q.n:
            r, ex = merge(q, smap, extra={"warm": warm})
            ws.warm_dv = ex["warm"]
            return r
        return merge(q, smap)


def step(model: Model, p: Particles, dt: float, t: float, k, ws: Workspace | None = None,
         opts: SurfaceOptions = SurfaceOptions()):
    """One explicit step with surface tension k (:class:`SurfaceStage`, :func:`solver.integrators.driver.step`);
    returns (new Particles, info dict: ``surface`` (the :class:`SurfaceParticles`, None when k == 0),
    ``max_speed`` [m/s]). ``p`` is left unchanged; the result's rows are those of ``p``. A constant
    k == 0 runs the plain explicit step with no surface work."""
    from solver.integrators.driver import step as drive_step

    q = p.copy()
    stages = [] if (not callable(k) and float(k) == 0.0) else [SurfaceStage(k, opts)]
    if ws is None:
        ws = Workspace(model, q.n, q.x.dtype)
    q, info = drive_step(model, q, dt, t, ws, "explicit", stages)
    return q, info
