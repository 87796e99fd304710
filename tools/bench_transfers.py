#!/usr/bin/env python3
"""Throughput of the explicit 3D APIC MPM step: ours (Numba) against a Taichi CPU reference.

Scene (:mod:`validation.block3d`): the explicit 3D dam-break block: a 64³-node grid (dx = 1/64 m, box walls 'separate' two cells
in), a 32 × 32 × 24-cell block of water at 8 particles per cell (196 608 particles) in one corner,
J-based liquid (λ = 2·10⁵ Pa, ρ = 1000 kg/m³), gravity, fixed dt = the acoustic CFL step.

For every (threads, precision) configuration, ours (``solver.integrators.explicit.step``, the production step
with its sort, stress, P2G, grid update, G2P and wall projection) and the Taichi reference of the same
step (``tools/taichi_reference.py``) each run in their own subprocess (Taichi can be initialised
only once per process), alternately, for ``--rounds`` rounds; each worker runs ``--warmup`` steps
(compilation) then ``--repeats`` timed batches of ``--steps`` steps. The figure per configuration is
the best (minimum) batch time over all batches and rounds, as particle-steps per second.

Both implementations start from the same particle arrays and take the same number of steps with the
same dt, so their final total momentum, centre of mass and mean J are compared (the check that the
work is equal); a mismatch beyond tolerance fails the run.

Taichi is a benchmark-only dependency (the ``bench`` extra). When the running interpreter lacks it,
the script creates ``.venv-bench`` (``/usr/bin/python3 -m venv``) with the same numpy and numba
versions as the running interpreter plus taichi, installs this project into it (editable, no other
dependencies), and runs both implementations' workers there.

The machine may be shared: before each worker the driver waits (up to ``--max-wait`` s) for the
CPUs to be mostly idle, and every worker also reports CPU time per step (``time.process_time``),
which other processes' load disturbs much less than wall-clock time (for 1 thread). ``--paired``
runs ours and Taichi in one process per configuration with alternating batches, so both see the
same load, and reports the median of the per-pair ratios as well.

``--variants`` also times the prototype kernels of ``tools/transfer_proto.py`` ("proto", proposed
solver changes not adopted yet: the fully unrolled stencil and the fused G2P epilogue) and, for more than one thread, ours and the prototype with
``OMP_WAIT_POLICY=PASSIVE`` ("+passive": libgomp threads sleep at barriers instead of spinning).

``--compile`` also measures the cold Numba compile of the kernels the default bake touches (fresh
``NUMBA_CACHE_DIR``: first ``advance`` of a small 3D and a small 2D scene, and
``marangoni bake default`` of two frames) against the warm start (same cache, new process);
``--compile-only`` does only that.

Usage::

    .venv/bin/python tools/bench_transfers.py                 # full benchmark (make bench)
    .venv/bin/python tools/bench_transfers.py --variants --profile   # plus prototypes, per kernel
    .venv/bin/python tools/bench_transfers.py --paired        # ours/Taichi in one process
    .venv/bin/python tools/bench_transfers.py --compile-only  # cold/warm Numba start
    .venv/bin/python tools/bench_transfers.py --quick         # smoke run (small, 1 round)

The last line printed is ``throughput_ratio_vs_taichi_f32: X`` (ours / Taichi, float32, 2 threads).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BENCH_VENV = os.environ.get("MARANGONI_BENCH_VENV", os.path.join(ROOT, ".venv-bench"))

# ---------------------------------------------------------------------------------------------
# workers (each in its own process)
# ---------------------------------------------------------------------------------------------

def _ours_profiled_step(model, p, dt, t, ws, acc):
    """``solver.integrators.explicit.step`` body (no colliders) with a timer around every part."""
    import numpy as np
    from solver.grid import boundary, transfer
    from solver.terms import materials

    g = model.grid
    tic = time.perf_counter

    def lap(name, t0):
        t1 = tic()
        acc[name] = acc.get(name, 0.0) + t1 - t0
        return t1

    t0 = tic()
    g.outside(p.x)
    t0 = lap("outside_check", t0)
    order, starts, blocks, color_ptr = transfer.sort_particles(p.x, ws.origin, 1.0 / g.dx, ws.shape,
                                                               transfer.BLOCK)
    t0 = lap("sort_particles", t0)
    materials.liquid_stress(p.J, p.C, p.vol0, p.material, ws.table, ws.stress)
    t0 = lap("liquid_stress", t0)
    ws.G.fill(0.0)
    t0 = lap("grid_zero", t0)
    F = np.zeros((0, 3, 3), p.x.dtype)
    transfer.p2g_3d(p.x, p.v, p.C, p.mass, ws.stress, order, starts, blocks, color_ptr, ws.origin,
                    g.dx, dt, ws.G)
    t0 = lap("p2g_3d", t0)
    boundary.grid_update_3d(ws.G, dt, ws.gravity, g.wall_cells, ws.wall_kind, model.wall_friction,
                            ws.node_phi, ws.node_n, ws.node_id, ws.col_kind, ws.col_mu, ws.col_vel)
    t0 = lap("grid_update_3d", t0)
    transfer.g2p_3d(ws.G, p.x, p.v, p.C, p.J, F, ws.origin, g.dx, dt, ws.speed2)
    t0 = lap("g2p_3d", t0)
    boundary.project_box(p.x, p.v, ws.wall_lo, ws.wall_hi, ws.wall_kind)
    t0 = lap("project_box", t0)
    float(ws.speed2.max())
    lap("speed_max", t0)


def worker_ours(args) -> dict:
    import numba
    from solver.integrators import explicit
    from validation.block3d import build_scene, summary

    numba.set_num_threads(args.threads)
    model, p, ws, dt = build_scene(args.precision, args.cells, args.block)
    t = 0.0
    t_c = time.perf_counter()
    for _ in range(args.warmup):
        explicit.step(model, p, dt, t, ws)
        t += dt
    warm_s = time.perf_counter() - t_c
    batches = []
    cpu = []
    for _ in range(args.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(args.steps):
            explicit.step(model, p, dt, t, ws)
            t += dt
        batches.append((time.perf_counter() - t0) / args.steps)
        cpu.append((time.process_time() - c0) / args.steps)
    out = {"impl": "ours", "n": p.n, "dt": dt, "threads": numba.get_num_threads(),
           "layer": numba.threading_layer(), "dtype": str(p.x.dtype), "warmup_s": warm_s,
           "step_s": batches, "cpu_s": cpu, "summary": summary(p.x, p.v, p.J, p.mass)}
    if args.profile:
        acc = {}
        for _ in range(args.steps):
            _ours_profiled_step(model, p, dt, t, ws, acc)
            t += dt
        out["profile_ms"] = {k: 1e3 * s / args.steps for k, s in acc.items()}
    return out


def worker_proto(args) -> dict:
    """The prototype kernels of ``tools/transfer_proto.py`` (proposed solver changes)."""
    import numba
    import solver  # noqa: F401  (its threading-layer choice must precede the first thread launch)
    from validation.block3d import build_scene, summary

    numba.set_num_threads(args.threads)
    # next to this script: its folder is sys.path[0]
    import transfer_proto as tp

    model, p, ws, dt = build_scene(args.precision, args.cells, args.block)
    st = tp.ProtoStep(model, p, ws)
    t = 0.0
    t_c = time.perf_counter()
    for _ in range(args.warmup):
        st(p, dt, t)
        t += dt
    warm_s = time.perf_counter() - t_c
    batches = []
    cpu = []
    for _ in range(args.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(args.steps):
            st(p, dt, t)
            t += dt
        batches.append((time.perf_counter() - t0) / args.steps)
        cpu.append((time.process_time() - c0) / args.steps)
    out = {"impl": "proto", "n": p.n, "dt": dt, "threads": numba.get_num_threads(),
           "layer": numba.threading_layer(), "dtype": str(p.x.dtype),
           "warmup_s": warm_s, "step_s": batches, "cpu_s": cpu, "summary": summary(p.x, p.v, p.J, p.mass)}
    if args.profile:
        from solver.grid import boundary, transfer

        acc = {"sort_particles": 0.0, "grid_zero": 0.0, "p2g_unrolled(+stress)": 0.0, "grid_update_3d": 0.0,
               "g2p_unrolled(+walls,check,vmax)": 0.0}
        g = model.grid
        tic = time.perf_counter
        for _ in range(args.steps):
            t0 = tic()
            order, starts, blocks, color_ptr = transfer.sort_particles(p.x, ws.origin, 1.0 / g.dx, ws.shape,
                                                                       transfer.BLOCK)
            t1 = tic(); acc["sort_particles"] += t1 - t0
            ws.G.fill(0.0)
            t0 = tic(); acc["grid_zero"] += t0 - t1
            tp.p2g_3d_unrolled(p.x, p.v, p.C, p.mass, p.vol0, p.J, p.material, st.table, order, starts, blocks,
                               color_ptr, ws.origin, g.dx, dt, ws.G)
            t1 = tic(); acc["p2g_unrolled(+stress)"] += t1 - t0
            boundary.grid_update_3d(ws.G, dt, ws.gravity, g.wall_cells, ws.wall_kind, model.wall_friction,
                                    ws.node_phi, ws.node_n, ws.node_id, ws.col_kind, ws.col_mu, ws.col_vel)
            t0 = tic(); acc["grid_update_3d"] += t0 - t1
            tp.g2p_3d_unrolled(ws.G, p.x, p.v, p.C, p.J, ws.origin, g.dx, dt, ws.wall_lo, ws.wall_hi, ws.wall_kind,
                           st.dom_lo, st.dom_hi)
            t1 = tic(); acc["g2p_unrolled(+walls,check,vmax)"] += t1 - t0
            t += dt
        out["profile_ms"] = {k: 1e3 * s / args.steps for k, s in acc.items()}
    return out


def worker_pair(args) -> dict:
    """Ours and Taichi in one process, alternating timed batches (ours first on even repeats), so
    that both see the same load on a shared machine; one Taichi configuration per process."""
    import numba
    import taichi as ti
    from solver.integrators import explicit
    from validation.block3d import build_scene, summary

    numba.set_num_threads(args.threads)
    fp = ti.f32 if args.precision == "f32" else ti.f64
    ti.init(arch=ti.cpu, cpu_max_num_threads=args.threads, default_fp=fp, log_level=ti.WARN)
    # next to this script: its folder is sys.path[0]
    from taichi_reference import TaichiMPM3D

    model, p, ws, dt = build_scene(args.precision, args.cells, args.block)
    g = model.grid
    lo, hi = g.walls_bounds()
    sim = TaichiMPM3D(p.n, g.shape, g.origin, g.dx, model.materials[0].bulk, model.gravity,
                      g.wall_cells, ws.wall_kind, lo, hi, fp=fp)
    sim.load(p.x, p.v, p.C, p.J, p.mass, p.vol0)
    clock = {"ours": 0.0, "taichi": 0.0}

    def run(impl, k):
        for _ in range(k):
            if impl == "ours":
                explicit.step(model, p, dt, clock["ours"], ws)
            else:
                sim.step(dt)
                float(sim.vmax2[None])
            clock[impl] += dt
        if impl == "taichi":
            ti.sync()

    out = {}
    for impl in ("ours", "taichi"):
        t0 = time.perf_counter()
        run(impl, args.warmup)
        out[impl] = {"impl": impl, "n": p.n, "dt": dt, "threads": args.threads, "warmup_s": time.perf_counter() - t0,
                     "step_s": [], "cpu_s": []}
    out["ours"]["layer"] = numba.threading_layer()
    pair_ratio = []
    for r in range(args.repeats):
        for impl in (("ours", "taichi") if r % 2 == 0 else ("taichi", "ours")):
            t0, c0 = time.perf_counter(), time.process_time()
            run(impl, args.steps)
            out[impl]["step_s"].append((time.perf_counter() - t0) / args.steps)
            out[impl]["cpu_s"].append((time.process_time() - c0) / args.steps)
        pair_ratio.append(out["taichi"]["step_s"][-1] / out["ours"]["step_s"][-1])
    out["ours"]["summary"] = summary(p.x, p.v, p.J, p.mass)
    st = sim.state()
    out["taichi"]["summary"] = summary(st["x"], st["v"], st["J"], st["mass"])
    out["ours"]["dtype"], out["taichi"]["dtype"] = str(p.x.dtype), str(st["x"].dtype)
    out["pair_ratio"] = pair_ratio
    return out


def worker_taichi(args) -> dict:
    import taichi as ti

    fp = ti.f32 if args.precision == "f32" else ti.f64
    ti.init(arch=ti.cpu, cpu_max_num_threads=args.threads, default_fp=fp, log_level=ti.WARN)
    # next to this script: its folder is sys.path[0]
    from taichi_reference import TaichiMPM3D
    from validation.block3d import build_scene, summary

    model, p, ws, dt = build_scene(args.precision, args.cells, args.block)
    g = model.grid
    lo, hi = g.walls_bounds()
    sim = TaichiMPM3D(p.n, g.shape, g.origin, g.dx, model.materials[0].bulk, model.gravity,
                      g.wall_cells, ws.wall_kind, lo, hi, fp=fp)
    sim.load(p.x, p.v, p.C, p.J, p.mass, p.vol0)
    t_c = time.perf_counter()
    for _ in range(args.warmup):
        sim.step(dt)
        float(sim.vmax2[None])  # what our step hands back (max speed), forces a sync
    ti.sync()
    warm_s = time.perf_counter() - t_c
    batches = []
    cpu = []
    for _ in range(args.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(args.steps):
            sim.step(dt)
            float(sim.vmax2[None])
        ti.sync()
        batches.append((time.perf_counter() - t0) / args.steps)
        cpu.append((time.process_time() - c0) / args.steps)
    s = sim.state()
    out = {"impl": "taichi", "n": p.n, "dt": dt, "threads": args.threads, "dtype": str(s["x"].dtype),
           "warmup_s": warm_s, "step_s": batches, "cpu_s": cpu, "summary": summary(s["x"], s["v"], s["J"], s["mass"])}
    if args.profile:
        acc = {"p2g(+zero)": 0.0, "grid_update": 0.0, "g2p(+walls,vmax)": 0.0}
        for _ in range(args.steps):
            for name, fn in (("p2g(+zero)", sim.p2g), ("grid_update", sim.grid_update),
                             ("g2p(+walls,vmax)", sim.g2p)):
                ti.sync()
                t0 = time.perf_counter()
                fn(dt)
                ti.sync()
                acc[name] += time.perf_counter() - t0
        out["profile_ms"] = {k: 1e3 * v / args.steps for k, v in acc.items()}
    return out


# ---------------------------------------------------------------------------------------------
# compile-time measurement
# ---------------------------------------------------------------------------------------------

COMPILE_SNIPPET = r"""
import json, sys, time
t0 = time.perf_counter()
import numpy as np
from solver import GridSpec, Material, Model, Particles
from solver.integrators import explicit
t_import = time.perf_counter() - t0

def scene(d):
    dx = 1.0 / 16
    g = GridSpec((0.0,) * d, dx, (16,) * d)
    m = Model(g, materials=(Material(),), walls="separate")
    q = 2 * dx + (np.arange(12) + 0.5) * 0.5 * dx
    X = np.stack(np.meshgrid(*([q] * d), indexing="ij"), -1).reshape(-1, d)
    return m, Particles.create(X, 1000.0, vol0=(0.5 * dx) ** d)

res = {"import_s": t_import}
for d in (3, 2):
    m, p = scene(d)
    t0 = time.perf_counter(); explicit.advance(m, p, 0.0, 0.01); t1 = time.perf_counter()
    explicit.advance(m, p, 0.01, 0.02); t2 = time.perf_counter()
    res[f"first_advance_{d}d_s"] = t1 - t0
    res[f"second_advance_{d}d_s"] = t2 - t1
print("RESULT " + json.dumps(res))
"""


def measure_compile(python: str, threads: int, tries: int = 2) -> dict:
    """Cold (fresh NUMBA_CACHE_DIR) and warm (same cache, new process) start, ``tries`` times each
    (a fresh cache per try); with the production interpreter also ``marangoni bake default`` of the
    first two frames, cold and warm. Returns the per-try results and the minimum of each figure."""
    out = {"threads": threads, "python": python, "tries": []}
    has_pipeline = subprocess.run([python, "-c", "import pipeline.stages, pxr"], cwd=ROOT,
                                  capture_output=True).returncode == 0
    for _ in range(tries):
        cache = tempfile.mkdtemp(prefix="numba-cache-")
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, NUMBA_NUM_THREADS=str(threads), PYTHONPATH=ROOT)
        one = {}
        try:
            for label in ("cold", "warm"):
                t0 = time.perf_counter()
                r = subprocess.run([python, "-c", COMPILE_SNIPPET], env=env, cwd=ROOT, capture_output=True,
                                   text=True, check=True)
                wall = time.perf_counter() - t0
                line = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")][-1]
                res = json.loads(line[7:])
                res["process_wall_s"] = wall
                one[label] = res
            one["cache_files"] = sum(len(f) for _, _, f in os.walk(cache))
            if has_pipeline:
                shutil.rmtree(cache, ignore_errors=True)
                os.makedirs(cache)
                for label in ("bake_cold", "bake_warm"):
                    outdir = tempfile.mkdtemp(prefix="bake-")
                    t0 = time.perf_counter()
                    r = subprocess.run([python, "-m", "pipeline.cli", "bake", "default", "--frames", "1001-1002",
                                        "--cache", outdir, "-q"], env=env, cwd=ROOT, capture_output=True, text=True)
                    shutil.rmtree(outdir, ignore_errors=True)
                    if r.returncode != 0:
                        print(f"[bench] warning: the default bake failed (exit {r.returncode}); not timed:\n"
                              + "\n".join(r.stderr.strip().splitlines()[-3:]), flush=True)
                        break
                    one[label] = {"process_wall_s": time.perf_counter() - t0}
        finally:
            shutil.rmtree(cache, ignore_errors=True)
        out["tries"].append(one)
    best = {}
    for one in out["tries"]:
        for label, res in one.items():
            if isinstance(res, dict):
                for k, v in res.items():
                    best.setdefault(label, {})
                    best[label][k] = min(v, best[label].get(k, v))
    out["best"] = best
    return out


# ---------------------------------------------------------------------------------------------
# environment
# ---------------------------------------------------------------------------------------------

def _has_taichi(python: str) -> bool:
    r = subprocess.run([python, "-c", "import taichi, numba, solver"], capture_output=True,
                       cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT))
    return r.returncode == 0


def bench_python() -> str:
    """An interpreter with taichi, numba and this project; creates .venv-bench when needed."""
    if _has_taichi(sys.executable):
        return sys.executable
    py = os.path.join(BENCH_VENV, "bin", "python")
    if os.path.exists(py) and _has_taichi(py):
        return py
    import numba
    import numpy

    base = "/usr/bin/python3" if os.path.exists("/usr/bin/python3") else sys.executable
    print(f"[bench] taichi is missing from {sys.executable}; creating {BENCH_VENV} with {base}", flush=True)
    cmds = [[base, "-m", "venv", BENCH_VENV],
            [py, "-m", "pip", "install", "-q", f"numpy=={numpy.__version__}", f"numba=={numba.__version__}",
             "taichi>=1.7"],
            [py, "-m", "pip", "install", "-q", "--no-deps", "-e", ROOT]]
    for c in cmds:
        print("[bench] $ " + " ".join(c), flush=True)
        subprocess.run(c, check=True)
    if not _has_taichi(py):
        raise SystemExit(f"[bench] error: {py} still cannot import taichi")
    return py


def _cpu_idle(interval: float = 0.5) -> float:
    """Fraction of all CPUs idle over ``interval`` seconds (from /proc/stat; 1.0 where unavailable)."""
    def read():
        with open("/proc/stat") as f:
            v = [int(t) for t in f.readline().split()[1:]]
        return v[3] + v[4], sum(v[:8])
    try:
        i0, t0 = read()
        time.sleep(interval)
        i1, t1 = read()
        return (i1 - i0) / max(t1 - t0, 1)
    except OSError:
        return 1.0


def wait_quiet(max_wait: float, want: float = 0.8) -> float:
    """Wait up to ``max_wait`` s for a moment with at least ``want`` of the CPUs idle (the machine is
    shared); returns the idle fraction seen last."""
    t_end = time.monotonic() + max_wait
    idle = _cpu_idle()
    while idle < want and time.monotonic() < t_end:
        idle = _cpu_idle()
    return idle


def run_worker(python: str, impl: str, threads: int, precision: str, a) -> dict:
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads), PYTHONPATH=ROOT)
    kind = impl
    if impl.endswith("+passive"):  # libgomp threads sleep at once at barriers instead of spinning
        kind = impl[:-len("+passive")]
        env["OMP_WAIT_POLICY"] = "PASSIVE"
    cmd = [python, os.path.abspath(__file__), "--worker", kind, "--threads", str(threads), "--precision",
           precision, "--steps", str(a.steps), "--repeats", str(a.repeats), "--warmup", str(a.warmup),
           "--cells", str(a.cells), "--block", ",".join(map(str, a.block))]
    if a.profile:
        cmd.append("--profile")
    idle = wait_quiet(a.max_wait) if a.max_wait > 0 else None
    r = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True)
    if r.returncode != 0:
        sys.stderr.write(r.stdout + r.stderr)
        raise SystemExit(f"[bench] worker {impl} threads={threads} {precision} failed (exit {r.returncode})")
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    res = json.loads(line[7:])
    res["idle_before"] = idle
    return res


def compare(a: dict, b: dict, precision: str) -> tuple[bool, dict]:
    """Relative differences of the final state summaries of two runs (same steps, same dt)."""
    import numpy as np

    pa, pb = np.array(a["momentum"]), np.array(b["momentum"])
    scale_p = max(np.linalg.norm(pa), 1e-30)
    d = {"momentum_rel": float(np.linalg.norm(pa - pb) / scale_p),
         "com_abs_m": float(np.linalg.norm(np.array(a["com"]) - np.array(b["com"]))),
         "mean_J_abs": abs(a["mean_J"] - b["mean_J"]),
         "mass_rel": abs(a["mass"] - b["mass"]) / a["mass"]}
    tol = {"momentum_rel": 1e-2 if precision == "f32" else 1e-6, "com_abs_m": 1e-5 if precision == "f32" else 1e-9,
           "mean_J_abs": 1e-4 if precision == "f32" else 1e-9, "mass_rel": 1e-5 if precision == "f32" else 1e-12}
    return all(d[k] <= tol[k] for k in d), d


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", default="1,2", help="comma-separated thread counts (default 1,2)")
    ap.add_argument("--precisions", default="f32,f64")
    ap.add_argument("--steps", type=int, default=10, help="steps per timed batch")
    ap.add_argument("--repeats", type=int, default=3, help="timed batches per worker")
    ap.add_argument("--warmup", type=int, default=3, help="untimed steps first (compilation)")
    ap.add_argument("--rounds", type=int, default=2, help="alternating ours/Taichi rounds per config")
    ap.add_argument("--cells", type=int, default=64, help="grid nodes per axis")
    ap.add_argument("--block", default="32,32,24", help="liquid block in cells (8 particles per cell)")
    ap.add_argument("--profile", action="store_true", help="per-kernel times (extra untimed batch)")
    ap.add_argument("--compile", action="store_true", help="also measure cold/warm Numba compile")
    ap.add_argument("--compile-only", action="store_true", help="only the compile-time measurement")
    ap.add_argument("--quick", action="store_true", help="smoke run: 32³ grid, 1 round, few steps")
    ap.add_argument("--max-wait", type=float, default=15.0,
                    help="seconds to wait before each worker for the (shared) CPUs to be >= 80%% idle")
    ap.add_argument("--json", default=None, help="write all results to this file")
    ap.add_argument("--variants", action="store_true",
                    help="also time the prototype kernels of tools/transfer_proto.py ('proto')")
    ap.add_argument("--paired", action="store_true",
                    help="run ours and Taichi in one process per configuration, alternating batches")
    ap.add_argument("--worker", choices=("ours", "taichi", "proto", "pair"), help=argparse.SUPPRESS)
    ap.add_argument("--precision", default="f32", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    a.block = tuple(int(s) for s in str(a.block).split(","))
    if a.quick:
        a.cells, a.block, a.steps, a.repeats, a.warmup, a.rounds = 32, (16, 16, 12), 3, 2, 2, 1

    if a.worker:
        a.threads = int(a.threads)
        res = {"ours": worker_ours, "taichi": worker_taichi, "proto": worker_proto, "pair": worker_pair}[a.worker](a)
        print("RESULT " + json.dumps(res), flush=True)
        return 0

    threads = [int(s) for s in a.threads.split(",")]
    precisions = a.precisions.split(",")
    if a.compile_only:
        comp = measure_compile(sys.executable, max(threads))
        print(json.dumps(comp["best"], indent=1))
        if a.json:
            with open(a.json, "w") as f:
                json.dump({"compile": comp}, f, indent=1)
        return 0
    py = bench_python()
    vers = subprocess.run([py, "-c", "import numba, numpy, taichi, platform; print(numba.__version__, "
                           "numpy.__version__, '.'.join(map(str, taichi.__version__)), platform.python_version())"],
                          capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1].split()
    print(f"[bench] python {vers[3]} ({py}); numba {vers[0]}, numpy {vers[1]}, taichi {vers[2]}", flush=True)
    print(f"[bench] grid {a.cells}^3, block {a.block} cells x 8 ppc; {a.rounds} rounds x {a.repeats} batches x "
          f"{a.steps} steps (+{a.warmup} warm-up) per worker", flush=True)
    results = {}
    pair_ratios = {}
    for rnd in range(a.rounds):
        for th in threads:
            for prec in precisions:
                impls = ["pair"] if a.paired else ["ours", "taichi"]
                if a.variants:
                    impls += ["proto"] + (["ours+passive", "proto+passive"] if th > 1 else [])
                for impl in impls:
                    r = run_worker(py, impl, th, prec, a)
                    if impl == "pair":
                        pair_ratios.setdefault((th, prec), []).extend(r["pair_ratio"])
                        for sub in ("ours", "taichi"):
                            r[sub]["idle_before"] = r["idle_before"]
                            results.setdefault((sub, th, prec), []).append(r[sub])
                            print(f"[bench] round {rnd + 1} {sub + ' (paired)':13s} threads={th} {prec}: best "
                                  f"{1e3 * min(r[sub]['step_s']):8.2f} ms/step", flush=True)
                        continue
                    key = (impl, th, prec)
                    results.setdefault(key, []).append(r)
                    print(f"[bench] round {rnd + 1} {impl:13s} threads={th} {prec}: best "
                          f"{1e3 * min(r['step_s']):8.2f} ms/step  (warm-up {r['warmup_s']:.1f} s, CPUs idle before "
                          f"{100 * (r['idle_before'] if r['idle_before'] is not None else 1):.0f} %)", flush=True)

    ok_all = True
    rows = []
    for th in threads:
        for prec in precisions:
            o = results[("ours", th, prec)]
            t = results[("taichi", th, prec)]
            n = o[0]["n"]
            to = min(min(r["step_s"]) for r in o)
            tt = min(min(r["step_s"]) for r in t)
            ok, diff = compare(o[-1]["summary"], t[-1]["summary"], prec)
            ok_all &= ok
            cpu_min = {impl: 1e3 * min(min(r["cpu_s"]) for r in results[(impl, th, prec)])
                       for impl in ("ours", "taichi", "proto", "ours+passive", "proto+passive")
                       if (impl, th, prec) in results}
            row = {"threads": th, "precision": prec, "n": n, "cpu_ms": cpu_min, "ours_ms": 1e3 * to,
                   "taichi_ms": 1e3 * tt, "ours_psps": n / to, "taichi_psps": n / tt, "ratio": tt / to, "agree": ok, "diff": diff}
            if (th, prec) in pair_ratios:
                pr_ = sorted(pair_ratios[(th, prec)])
                row["paired_ratio_median"] = pr_[len(pr_) // 2]
                row["paired_ratios"] = pr_
            row["variants"] = {}
            for impl in ("proto", "ours+passive", "proto+passive"):
                if (impl, th, prec) in results:
                    pr = results[(impl, th, prec)]
                    tp_ = min(min(r["step_s"]) for r in pr)
                    okp, diffp = compare(pr[-1]["summary"], o[-1]["summary"], prec)
                    ok_all &= okp
                    row["variants"][impl] = {"ms": 1e3 * tp_, "psps": n / tp_, "vs_ours": to / tp_,
                                             "vs_taichi": tt / tp_, "agree": okp, "diff": diffp}
            rows.append(row)
    print()
    print(f"{'threads':>7} {'prec':>4} {'particles':>9} {'ours ms/step':>12} {'taichi ms/step':>14} "
          f"{'ours Mp-steps/s':>15} {'taichi Mp-steps/s':>17} {'ratio':>6}  agree (|dP|/|P|, |dCOM| m)")
    for r in rows:
        print(f"{r['threads']:>7} {r['precision']:>4} {r['n']:>9} {r['ours_ms']:>12.2f} {r['taichi_ms']:>14.2f} "
              f"{r['ours_psps'] / 1e6:>15.3f} {r['taichi_psps'] / 1e6:>17.3f} {r['ratio']:>6.2f}  "
              f"{'yes' if r['agree'] else 'NO '} ({r['diff']['momentum_rel']:.1e}, {r['diff']['com_abs_m']:.1e})")
    if pair_ratios:
        print("\npaired batches (same process, alternating): median of per-pair ratios taichi/ours: " +
              ", ".join(f"threads={r['threads']} {r['precision']} {r['paired_ratio_median']:.2f}"
                        f" (n={len(r['paired_ratios'])})" for r in rows if "paired_ratio_median" in r))
    if any(r["variants"] for r in rows):
        print(f"\n{'variant':>13} {'threads':>7} {'prec':>4} {'ms/step':>8} {'Mp-steps/s':>10} {'vs ours':>7} "
              f"{'vs taichi':>9}  agrees with ours (|dP|/|P|, |dCOM| m)")
        for r in rows:
            for name, vr in r["variants"].items():
                print(f"{name:>13} {r['threads']:>7} {r['precision']:>4} {vr['ms']:>8.2f} {vr['psps'] / 1e6:>10.3f} "
                      f"{vr['vs_ours']:>7.2f} {vr['vs_taichi']:>9.2f}  {'yes' if vr['agree'] else 'NO '} "
                      f"({vr['diff']['momentum_rel']:.1e}, {vr['diff']['com_abs_m']:.1e})")
    print("\nCPU time per step (process_time, all threads, min over batches; wall-clock above is the figure; "
          "CPU time is less disturbed by other load, and includes spin-waiting with 2 threads):")
    for r in rows:
        print(f"  threads={r['threads']} {r['precision']}: " +
              ", ".join(f"{k} {v:.2f} ms" for k, v in r["cpu_ms"].items()))
    if a.profile:
        print("\nper-kernel ms/step (last round):")
        for key, rs in results.items():
            prof = rs[-1].get("profile_ms", {})
            print(f"  {key[0]:13s} threads={key[1]} {key[2]}: " +
                  ", ".join(f"{k} {v:.2f}" for k, v in prof.items()) + f"  (sum {sum(prof.values()):.2f})")
    comp = None
    if a.compile:
        comp = measure_compile(sys.executable, max(threads))
        print(f"\nNumba compile ({comp['python']}, {comp['threads']} threads; best of {len(comp['tries'])}; "
              "small 3D + 2D scene, first advance each):")
        for lab in ("cold", "warm"):
            c = comp["best"][lab]
            print(f"  {lab}: import {c['import_s']:.2f} s, first advance 3D {c['first_advance_3d_s']:.2f} s, "
                  f"2D {c['first_advance_2d_s']:.2f} s (second advance 3D {c['second_advance_3d_s']:.3f} s, "
                  f"2D {c['second_advance_2d_s']:.3f} s); process wall {c['process_wall_s']:.2f} s")
        for lab in ("bake_cold", "bake_warm"):
            if lab in comp["best"]:
                print(f"  marangoni bake default --frames 1001-1002, {lab[5:]} Numba cache: process wall "
                      f"{comp['best'][lab]['process_wall_s']:.2f} s")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"versions": vers, "rows": rows, "compile": comp,
                       "raw": {"/".join(map(str, k)): v for k, v in results.items()}}, f, indent=1)
    if not ok_all:
        print("[bench] error: ours and the Taichi reference disagree (see 'agree' above): not equal work")
        return 1
    key = [r for r in rows if r["precision"] == "f32" and r["threads"] == 2] or \
          [r for r in rows if r["precision"] == "f32"] or rows
    print(f"throughput_ratio_vs_taichi_f32: {key[-1]['ratio']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
