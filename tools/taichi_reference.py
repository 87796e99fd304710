"""Taichi (CPU backend) reference of the explicit APIC MPM step, for ``tools/bench_transfers.py`` only.

It implements the same step as :func:`solver.integrators.explicit.step` for a single J-based liquid in a box with
wall-band boundary conditions and no colliders (Jiang et al. 2015 APIC; quadratic B-splines;
D_p = dx²/4 I):

1. P2G:  m_i = Σ_p w_ip m_p,
         (m v)_i = Σ_p w_ip m_p (v_p + C_p (x_i − x_p)) − dt Σ_p V_p⁰ τ_p ∇w_ip,
         τ_p = λ J_p (J_p − 1) I   (ψ(J) = λ/2 (J − 1)²);
2. grid: v_i = (m v)_i / m_i + dt g; nodes with index ≤ wall_cells or ≥ n − 1 − wall_cells on an
   axis get the wall condition (sticky / slip / separate, frictionless) for that axis' wall normal;
3. G2P:  v_p = Σ w v_i,  C_p = 4/dx² Σ w v_i (x_i − x_p)ᵀ,  J_p ← J_p (1 + dt Σ v_i·∇w_ip),
         x_p ← x_p + dt v_p, particles past a wall plane are put back on it with the velocity into
         the wall removed (all of it for sticky walls), and max |v_p|² is reduced for the CFL bound.

The scatter uses Taichi's atomic adds (its idiomatic P2G) instead of our sorted, coloured scatter, so
the summation order (and hence the last bits) differs from ours; the physics is the same.

Taichi is initialised by the caller (``ti.init(arch=ti.cpu, cpu_max_num_threads=N, default_fp=...)``),
once per process; ``tools/bench_transfers.py`` runs each configuration in its own subprocess.
"""

import numpy as np
import taichi as ti

STICKY, SLIP, SEPARATE = 0, 1, 2


@ti.data_oriented
class TaichiMPM3D:
    """Explicit 3D APIC MPM of one J-based liquid in a box (see the module docstring).

    Parameters: n particles; grid node ``shape`` (3,), ``origin`` (3,) [m], spacing ``dx`` [m];
    ``bulk`` λ [Pa]; ``gravity`` (3,) [m/s²]; ``wall_cells`` and ``wall_kind`` as in
    :class:`solver.state.GridSpec` / :data:`solver.state.BOUNDARY_KINDS`; ``wall_lo``/``wall_hi``
    (3,) [m] the wall planes for the particle projection; ``fp`` the Taichi float type.
    """

    def __init__(self, n, shape, origin, dx, bulk, gravity, wall_cells, wall_kind, wall_lo, wall_hi,
                 fp=ti.f32):
        self.n = int(n)
        self.shape = tuple(int(s) for s in shape)
        self.fp = fp
        self.x = ti.Vector.field(3, fp, self.n)
        self.v = ti.Vector.field(3, fp, self.n)
        self.C = ti.Matrix.field(3, 3, fp, self.n)
        self.J = ti.field(fp, self.n)
        self.mass = ti.field(fp, self.n)
        self.vol0 = ti.field(fp, self.n)
        self.grid_v = ti.Vector.field(3, fp, self.shape)
        self.grid_m = ti.field(fp, self.shape)
        self.vmax2 = ti.field(fp, ())
        self.origin = ti.Vector(list(map(float, origin)), fp)
        self.dx = float(dx)
        self.inv_dx = 1.0 / float(dx)
        self.bulk = float(bulk)
        self.gravity = ti.Vector(list(map(float, gravity)), fp)
        self.wall_cells = int(wall_cells)
        self.wall_kind = int(wall_kind)
        self.wall_lo = ti.Vector(list(map(float, wall_lo)), fp)
        self.wall_hi = ti.Vector(list(map(float, wall_hi)), fp)

    # -- state in / out -------------------------------------------------------------------------
    def load(self, x, v, C, J, mass, vol0):
        np_fp = np.float32 if self.fp == ti.f32 else np.float64
        self.x.from_numpy(np.ascontiguousarray(x, np_fp))
        self.v.from_numpy(np.ascontiguousarray(v, np_fp))
        self.C.from_numpy(np.ascontiguousarray(C, np_fp))
        self.J.from_numpy(np.ascontiguousarray(J, np_fp))
        self.mass.from_numpy(np.ascontiguousarray(mass, np_fp))
        self.vol0.from_numpy(np.ascontiguousarray(vol0, np_fp))

    def state(self) -> dict:
        return {"x": self.x.to_numpy(), "v": self.v.to_numpy(), "C": self.C.to_numpy(),
                "J": self.J.to_numpy(), "mass": self.mass.to_numpy()}

    # -- kernels --------------------------------------------------------------------------------
    @ti.kernel
    def p2g(self, dt: float):
        for I in ti.grouped(self.grid_m):
            self.grid_m[I] = 0.0
            self.grid_v[I] = ti.Vector.zero(self.fp, 3)
        for p in self.x:
            Xp = (self.x[p] - self.origin) * self.inv_dx
            base = ti.cast(ti.floor(Xp - 0.5), ti.i32)
            fx = Xp - base
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2]
            dw = [-(1.5 - fx) * self.inv_dx, -2.0 * (fx - 1.0) * self.inv_dx, (fx - 0.5) * self.inv_dx]
            Jp = self.J[p]
            m = self.mass[p]
            # V_p⁰ τ_p with τ = λ J (J − 1) I, times dt (the force impulse)
            stress = (dt * self.vol0[p] * self.bulk * Jp * (Jp - 1.0)) * ti.Matrix.identity(self.fp, 3)
            affine = m * self.C[p]
            mv = m * self.v[p]
            for i, j, k in ti.static(ti.ndrange(3, 3, 3)):
                offset = ti.Vector([i, j, k])
                dpos = (offset - fx) * self.dx
                weight = w[i][0] * w[j][1] * w[k][2]
                grad = ti.Vector([dw[i][0] * w[j][1] * w[k][2], w[i][0] * dw[j][1] * w[k][2],
                                  w[i][0] * w[j][1] * dw[k][2]])
                self.grid_v[base + offset] += weight * (mv + affine @ dpos) - stress @ grad
                self.grid_m[base + offset] += weight * m

    @ti.kernel
    def grid_update(self, dt: float):
        nx, ny, nz = ti.static(self.shape)
        wc = ti.static(self.wall_cells)
        kind = ti.static(self.wall_kind)
        for i, j, k in self.grid_m:
            m = self.grid_m[i, j, k]
            if m > 0.0:
                vi = self.grid_v[i, j, k] / m + dt * self.gravity
                I = ti.Vector([i, j, k])
                n_top = ti.Vector([nx, ny, nz])
                for a in ti.static(range(3)):
                    lo_band = I[a] <= wc
                    hi_band = I[a] >= n_top[a] - 1 - wc
                    if ti.static(kind == STICKY):
                        if lo_band or hi_band:
                            vi = ti.Vector.zero(self.fp, 3)
                    elif ti.static(kind == SLIP):
                        if lo_band or hi_band:
                            vi[a] = 0.0
                    else:  # separate: only a velocity into the wall is removed
                        if lo_band and vi[a] < 0.0:
                            vi[a] = 0.0
                        elif hi_band and vi[a] > 0.0:
                            vi[a] = 0.0
                self.grid_v[i, j, k] = vi
            else:
                self.grid_v[i, j, k] = ti.Vector.zero(self.fp, 3)

    @ti.kernel
    def g2p(self, dt: float):
        self.vmax2[None] = 0.0
        for p in self.x:
            Xp = (self.x[p] - self.origin) * self.inv_dx
            base = ti.cast(ti.floor(Xp - 0.5), ti.i32)
            fx = Xp - base
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2]
            dw = [-(1.5 - fx) * self.inv_dx, -2.0 * (fx - 1.0) * self.inv_dx, (fx - 0.5) * self.inv_dx]
            new_v = ti.Vector.zero(self.fp, 3)
            new_B = ti.Matrix.zero(self.fp, 3, 3)
            div = ti.cast(0.0, self.fp)
            for i, j, k in ti.static(ti.ndrange(3, 3, 3)):
                offset = ti.Vector([i, j, k])
                dpos = offset - fx  # in cells
                weight = w[i][0] * w[j][1] * w[k][2]
                grad = ti.Vector([dw[i][0] * w[j][1] * w[k][2], w[i][0] * dw[j][1] * w[k][2],
                                  w[i][0] * w[j][1] * dw[k][2]])
                gv = self.grid_v[base + offset]
                new_v += weight * gv
                new_B += weight * gv.outer_product(dpos)
                div += gv.dot(grad)
            self.v[p] = new_v
            self.C[p] = (4.0 * self.inv_dx) * new_B
            self.J[p] *= 1.0 + dt * div
            xp = self.x[p] + dt * new_v
            vp = new_v
            hit = 0
            for a in ti.static(range(3)):
                if xp[a] < self.wall_lo[a]:
                    xp[a] = self.wall_lo[a]
                    if vp[a] < 0.0:
                        vp[a] = 0.0
                    hit = 1
                elif xp[a] > self.wall_hi[a]:
                    xp[a] = self.wall_hi[a]
                    if vp[a] > 0.0:
                        vp[a] = 0.0
                    hit = 1
            if ti.static(self.wall_kind == STICKY):
                if hit:
                    vp = ti.Vector.zero(self.fp, 3)
            self.x[p] = xp
            self.v[p] = vp
            ti.atomic_max(self.vmax2[None], new_v.dot(new_v))

    def step(self, dt: float) -> None:
        """One explicit step of ``dt`` seconds (asynchronous; call ``ti.sync()`` before timing)."""
        self.p2g(dt)
        self.grid_update(dt)
        self.g2p(dt)
