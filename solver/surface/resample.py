"""Conservative resampling of surface particles (Chen et al. 2021, Sec. 4.2, Eqs. 11–14), and Hyde et
al. 2020's massless surface particles as the non-conservative baseline.

**Split** (before P2G). For every surface particle r with nearest interior particle p = p(r) (see
:mod:`solver.surface.surface_particles`) make a *balance particle* b_r = 2 x_p − s_r (s_r mirrored through
x_p). Parent p with |Π_p| surface particles is split into 2|Π_p| + 1 children — p itself at x_p, its
surface particles at s_r and their balance particles at b_r — each with

    m_k = m_p / (2|Π_p| + 1),   V⁰_k = V⁰_p / (2|Π_p| + 1),   v_k = v_p,   C_k = C_p,

and every intensive quantity (J, F, temperature, ...) copied. Since Σ_k m_k x_k = m_p x_p and the
APIC D_p = dx²/4 I is the same for every child, mass, linear momentum Σ m v and APIC angular momentum
Σ m (x × v + ε : (C D)ᵀ) are unchanged, and every surface quadrature point now carries mass, so the
grid nodes that receive surface forces have mass (no force is lost on massless nodes).

**Merge** (after G2P, children advected). With x* = Σ_k m_k x_k / m_p the children's centre of mass,

    m_p = Σ m_k,   v_p = Σ m_k v_k / m_p,
    C_p = (1/m_p) Σ m_k [C_k + v_k (x_k − x*)ᵀ D⁻¹],   D⁻¹ = 4/dx² I,

i.e. B_p = C_p D = (1/m_p) Σ m_k [B_k + v_k (x_k − x*)ᵀ], which conserves mass, linear and angular
momentum exactly (for any x*; the centre of mass also keeps Σ m x and makes a uniformly translating
group merge with no spurious affine part). Extensive quantities (mass, V⁰) are summed, intensive ones
(J, F, ...) averaged with mass weights, integer ones (material, ids) taken from the parent.

**Particle fields** (``Particles.fields``, :mod:`solver.fields`) follow without being named here:
split copies every field to the children; merge applies each field's rule, "mass_average" as
a_p = a_ref + Σ m_k (a_k − a_ref) / Σ m_k with a_ref the parent row's own value (the mass-weighted
average, written so that children that all still hold the parent's value give it back bit for bit),
"parent" keeping the parent row's value. NumPy ``bincount`` over the rows in order: deterministic.

**Massless baseline** (Hyde et al. 2020): surface particles are appended with zero mass and volume
and simply dropped after G2P. Mass is trivially conserved, but the surface force lands partly on grid
nodes without mass, where it is discarded: linear and angular momentum are not conserved
(``tests/test_surface_resample.py`` shows the difference).

Layout of a split state (a :class:`solver.state.Particles` of N + 2R particles, or N + R massless):
rows [0, N) the parents (reduced mass), [N, N + R) the surface children in the order of the surface
particles, [N + R, N + 2R) the balance children.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from solver.errors import InputError
from solver.fields import PARENT
from solver.fields import spec as fieldspec
from solver.state import Particles

CONSERVATIVE = "conservative"
MASSLESS = "massless"
MODES = (CONSERVATIVE, MASSLESS)


@dataclass
class SplitMap:
    """How a split state maps back to its parents.

    Attributes
    ----------
    mode : "conservative" or "massless"
    n_parent : N, number of original particles
    parent : (R,) int64 parent index of each surface particle
    dx : MPM grid spacing [m] (D = dx²/4 I)
    """

    mode: str
    n_parent: int
    parent: np.ndarray
    dx: float

    @property
    def n_surface(self) -> int:
        return self.parent.shape[0]

    def children_count(self) -> np.ndarray:
        """(N,) number of children 2|Π_p| + 1 per parent (conservative mode)."""
        return 2 * np.bincount(self.parent, minlength=self.n_parent) + 1


def split(p: Particles, s: np.ndarray, parent: np.ndarray, dx: float, mode: str = CONSERVATIVE,
          extra: dict | None = None):
    """Split particles ``p`` around surface particles s (R, d) [m] with parents (R,) int64.

    Returns (q, smap[, extra_q]): the split :class:`Particles` (layout in the module docstring), the
    :class:`SplitMap` for :func:`merge`, and, when ``extra`` is given (name -> (N, ...) intensive
    per-particle arrays, e.g. the implicit warm start), the same arrays extended to the split state by
    copying. ``p.fields`` are copied to the children the same way (always; no need to pass them).
    In massless mode the surface rows have zero mass and V⁰ and copy the parent's other fields.
    """
    if mode not in MODES:
        raise InputError(f"resampling mode must be one of {MODES}, got {mode!r}")
    s = np.ascontiguousarray(s, p.x.dtype)
    parent = np.ascontiguousarray(parent, np.int64)
    if s.ndim != 2 or s.shape[1] != p.dim or parent.shape != (s.shape[0],):
        raise InputError(f"surface positions {s.shape} / parents {parent.shape} do not match {p.dim}D "
                         "particles")
    if parent.size and (parent.min() < 0 or parent.max() >= p.n):
        raise InputError("surface particle parent index out of range")
    N = p.n
    smap = SplitMap(mode, N, parent, float(dx))
    if mode == MASSLESS:
        idx = np.concatenate([np.arange(N), parent])
        q = _gather(p, idx)
        q.x[N:] = s
        q.mass[N:] = 0.0
        q.vol0[N:] = 0.0
    else:
        idx = np.concatenate([np.arange(N), parent, parent])
        q = _gather(p, idx)
        q.x[N:N + s.shape[0]] = s
        q.x[N + s.shape[0]:] = 2.0 * p.x[parent] - s
        count = smap.children_count().astype(q.mass.dtype)[idx]
        q.mass /= count
        q.vol0 /= count
    if extra is None:
        return q, smap
    return q, smap, {k: np.ascontiguousarray(np.asarray(a)[idx]) for k, a in extra.items()}


def _gather(p: Particles, idx: np.ndarray) -> Particles:
    """Rows ``idx`` of every core array and field of ``p`` (copies)."""
    kw = {k: (None if getattr(p, k) is None else np.ascontiguousarray(getattr(p, k)[idx]))
          for k in Particles.ARRAYS}
    return Particles(**kw, fields={k: np.ascontiguousarray(a[idx]) for k, a in p.fields.items()})


def merge_fields(q: Particles, smap: "SplitMap") -> dict:
    """The fields of the conservative split state ``q`` (N + 2R rows) merged into its N parents by each
    field's rule (module docstring): name -> (N,) array."""
    N = smap.n_parent
    if not q.fields:
        return {}
    par = np.concatenate([np.arange(N, dtype=np.int64), smap.parent, smap.parent])
    m = q.mass
    msum = None
    out = {}
    for name, a in q.fields.items():
        sp = fieldspec(name)
        ref = a[:N]
        if sp.merge == PARENT:
            out[name] = np.ascontiguousarray(ref.copy())
            continue
        if msum is None:
            msum = np.bincount(par, weights=m, minlength=N)
        dev = np.bincount(par, weights=m * (a - ref[par]), minlength=N)
        out[name] = np.ascontiguousarray(ref + dev / msum, np.float64)
    return out


@njit(cache=True)
def merge_kernel(n_parent, parent, x, v, C, mass, vol0, inv_D, intensive, out_x, out_v, out_C, out_m,
                 out_vol0, out_int):
    """Merge a conservative split state back into its N parents (module docstring, merge formulas).

    x, v : (N + 2R, d); C : (N + 2R, d, d); mass, vol0 : (N + 2R,); intensive : (N + 2R, q) columns
    averaged with mass weights; inv_D = 4/dx² [1/m²]. Outputs: out_x, out_v (N, d); out_C (N, d, d);
    out_m, out_vol0 (N,); out_int (N, q). Serial, fixed summation order: deterministic.
    """
    N = n_parent
    R = parent.shape[0]
    d = x.shape[1]
    nq = intensive.shape[1]
    # children of each parent in CSR form: parent itself first, then (surface, balance) pairs by r
    cnt = np.ones(N + 1, np.int64)
    cnt[N] = 0
    for r in range(R):
        cnt[parent[r]] += 2
    ptr = np.zeros(N + 1, np.int64)
    for pp in range(N):
        ptr[pp + 1] = ptr[pp] + cnt[pp]
    kids = np.empty(ptr[N], np.int64)
    fill = ptr[:N].copy()
    for pp in range(N):
        kids[fill[pp]] = pp
        fill[pp] += 1
    for r in range(R):
        pp = parent[r]
        kids[fill[pp]] = N + r
        kids[fill[pp] + 1] = N + R + r
        fill[pp] += 2
    xs = np.empty(d)
    for pp in range(N):
        m = 0.0
        V = 0.0
        for a in range(d):
            xs[a] = 0.0
            out_v[pp, a] = 0.0
        for q in range(nq):
            out_int[pp, q] = 0.0
        for jj in range(ptr[pp], ptr[pp + 1]):
            k = kids[jj]
            mk = mass[k]
            m += mk
            V += vol0[k]
            for a in range(d):
                xs[a] += mk * x[k, a]
                out_v[pp, a] += mk * v[k, a]
            for q in range(nq):
                out_int[pp, q] += mk * intensive[k, q]
        inv_m = 1.0 / m
        for a in range(d):
            xs[a] *= inv_m
            out_x[pp, a] = xs[a]
        for a in range(d):
            for b in range(d):
                acc = 0.0
                for jj in range(ptr[pp], ptr[pp + 1]):
                    k = kids[jj]
                    acc += mass[k] * (C[k, a, b] + v[k, a] * (x[k, b] - xs[b]) * inv_D)
                out_C[pp, a, b] = acc * inv_m
        for a in range(d):
            out_v[pp, a] *= inv_m
        for q in range(nq):
            out_int[pp, q] *= inv_m
        out_m[pp] = m
        out_vol0[pp] = V


def merge(q: Particles, smap: SplitMap, extra: dict | None = None):
    """Merge the split state ``q`` (after G2P) back into N particles.

    Conservative mode: the merge formulas of the module docstring; J and F (when present) and the
    arrays of ``extra`` (name -> (N + 2R, ...) intensive arrays) are mass-weighted averages; material
    and ids come from the parents; ``q.fields`` merge by their rules (:func:`merge_fields`). Massless
    mode: the surface rows are dropped (fields included). Returns the merged
    :class:`Particles` (and the merged ``extra`` dict when given).
    """
    N = smap.n_parent
    if smap.mode == MASSLESS:
        p = _gather(q, np.arange(N))
        if extra is None:
            return p
        return p, {k: np.ascontiguousarray(np.asarray(a)[:N]) for k, a in extra.items()}
    R = smap.n_surface
    if q.n != N + 2 * R:
        raise InputError(f"split state has {q.n} particles, expected {N + 2 * R}")
    d = q.dim
    cols = [q.J.reshape(-1, 1)]
    if q.F is not None:
        cols.append(q.F.reshape(q.n, -1))
    shapes = {}
    if extra:
        for k, a in extra.items():
            a = np.asarray(a, np.float64)
            shapes[k] = a.shape[1:]
            cols.append(a.reshape(q.n, -1))
    intensive = np.ascontiguousarray(np.concatenate(cols, axis=1), np.float64)
    out_x = np.empty((N, d))
    out_v = np.empty((N, d))
    out_C = np.empty((N, d, d))
    out_m = np.empty(N)
    out_V = np.empty(N)
    out_int = np.empty((N, intensive.shape[1]))
    merge_kernel(N, smap.parent, q.x, q.v, q.C, q.mass, q.vol0, 4.0 / (smap.dx * smap.dx), intensive,
                 out_x, out_v, out_C, out_m, out_V, out_int)
    F = None
    c = 1
    if q.F is not None:
        F = np.ascontiguousarray(out_int[:, 1:1 + d * d].reshape(N, d, d))
        c += d * d
    p = Particles(x=out_x, v=out_v, C=out_C, J=np.ascontiguousarray(out_int[:, 0]), mass=out_m,
                  vol0=out_V, material=q.material[:N].copy(), ids=q.ids[:N].copy(), F=F,
                  fields=merge_fields(q, smap))
    if extra is None:
        return p
    merged = {}
    for k, shp in shapes.items():
        w = int(np.prod(shp)) if shp else 1
        merged[k] = np.ascontiguousarray(out_int[:, c:c + w].reshape((N,) + shp))
        c += w
    return p, merged
