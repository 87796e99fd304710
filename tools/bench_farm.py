#!/usr/bin/env python3
"""``marangoni farm`` throughput on this machine (issue 14).

Part 1 — a wedge of N variants (``emit.seed=0..N-1``) of a small dam-break shot: the same N bakes run
one after the other (``marangoni bake`` once per variant, as a user would without the farm) against
one ``marangoni farm --workers W --threads-per-worker 1`` run. Wall times include everything a user
waits for (process start, Dask cluster start, each worker loading the solver's Numba kernels from the
on-disk cache). Every farm variant is checked byte for byte against its serial bake.

Part 2 — one long shot (F frames, post-processing about as costly as the simulation): a serial
``marangoni bake`` (``--jobs 1``), ``marangoni bake --jobs W`` (per-frame surface/export on W processes
after the simulation), the farm with its per-frame fan-out deferred until the simulation ends
(hidden ``--no-overlap``) and the farm as it runs by default (surface/export of each frame as soon
as its checkpoint exists, overlapping the simulation).

Every run starts from an empty cache. The load average is printed before each run: on a shared
machine the ratios measure the free cores as much as the code.

Usage::

    .venv/bin/python tools/bench_farm.py                       # N=4 variants of 12 frames, F=36, W=2
    .venv/bin/python tools/bench_farm.py --variants 6 --frames 12 --long-frames 48 --workers 2
    .venv/bin/python tools/bench_farm.py --quick               # smoke run
"""
from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MARANGONI = [sys.executable, "-m", "pipeline.cli"]

SHOT = """
[scene]
name = "shot"
frames = "1001-{end}"

[domain]
lo = [0, 0, 0]
hi = [0.4, 0.4, 0.4]
dx = {dx}

[[emitter]]
name = "block"
box = [0.04, 0.04, 0.04, 0.16, 0.16, 0.3]

[emit]
seed = {seed}

[surface]
voxel_scale = {voxel_scale}
"""


def write_shot(folder, frames, seed=0, dx=0.02, voxel_scale=0.5, name="shot.toml"):
    os.makedirs(folder, exist_ok=True)
    p = os.path.join(folder, name)
    with open(p, "w") as f:
        f.write(SHOT.format(end=1000 + frames, dx=dx, seed=seed, voxel_scale=voxel_scale))
    return p


def load() -> str:
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


CPU = {}


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)  # every reaped descendant (workers, nannies too)
    return r.ru_utime + r.ru_stime


def run(cmd, label) -> float:
    """Wall time of ``cmd``; its CPU time (all processes it started, user + sys) goes to CPU[label]."""
    print(f"  [{label}] load {load()}: {' '.join(os.path.relpath(c) if c.startswith('/') else c for c in cmd[2:])}",
          flush=True)
    c0 = _children_cpu()
    t = time.perf_counter()
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if r.returncode != 0:
        sys.exit(f"{label} failed (exit {r.returncode}):\n{r.stderr[-4000:]}")
    CPU[label] = _children_cpu() - c0
    print(f"  [{label}] {dt:.1f} s wall, {CPU[label]:.1f} s CPU", flush=True)
    return dt


def files(root):
    out = {}
    for d, _, names in os.walk(root):
        for n in names:
            if n.endswith((".npz", ".vdb", ".usdc", ".usda")) and not n.startswith("."):
                with open(os.path.join(d, n), "rb") as f:
                    out[os.path.relpath(os.path.join(d, n), root)] = f.read()
    return out


def same(a, b) -> bool:
    fa, fb = files(a), files(b)
    return bool(fa) and fa == fb


def overlap_stats(cache):
    """(frames whose surface VDB and USD points were written before the simulation's last checkpoint,
    frames, seconds from the last checkpoint to the last output): the fan-out measured by file times,
    which the machine's load does not distort the way it does wall-clock ratios."""
    sim, post = {}, {}
    for d, _, names in os.walk(cache):
        for n in names:
            parts = n.split(".")
            if len(parts) == 3 and parts[0] in ("state", "surface", "points") and parts[1].isdigit():
                t = os.stat(os.path.join(d, n)).st_mtime
                if parts[0] == "state":
                    sim[int(parts[1])] = t
                else:
                    post[int(parts[1])] = max(post.get(int(parts[1]), 0.0), t)
    end = max(sim.values())
    return sum(t <= end for t in post.values()), len(post), max(post.values()) - end


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", type=int, default=4)
    ap.add_argument("--frames", type=int, default=12, help="frames per wedge variant")
    ap.add_argument("--long-frames", type=int, default=36, help="frames of the long shot")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="2 variants of 3 frames, a 6-frame long shot")
    ap.add_argument("--keep", default=None, help="keep the caches in this folder")
    ap.add_argument("--parts", default="1,2", help="which parts to run (1: wedge, 2: long shot)")
    args = ap.parse_args()
    if args.quick:
        args.variants, args.frames, args.long_frames = 2, 3, 6
    tmp = args.keep or tempfile.mkdtemp(prefix="bench_farm_")
    os.makedirs(tmp, exist_ok=True)
    w = args.workers
    print(f"machine: {os.cpu_count()} CPU(s), {sys.version.split()[0]}; workers {w} x 1 thread; temp {tmp}")

    parts = {int(p) for p in args.parts.split(",")}
    if 1 in parts:
        wedge(args, tmp, w)
    if 2 in parts:
        long_shot(args, tmp, w)
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)


def wedge(args, tmp, w):
    print(f"\npart 1: wedge of {args.variants} variants x {args.frames} frames")
    base = write_shot(os.path.join(tmp, "wedge"), args.frames)
    serial = 0.0
    for s in range(args.variants):
        p = write_shot(os.path.join(tmp, f"serial{s}"), args.frames, seed=s)
        serial += run(MARANGONI + ["bake", p, "--cache", os.path.join(tmp, f"serial{s}", "cache"), "-q",
                                   "--threads", "1"], f"serial bake {s}")
    # control: the same bakes, W at a time as plain processes (what the farm's parallelism alone gives,
    # and what running W processes at once costs in CPU on this machine)
    print(f"  [serial bakes, {w} at a time] load {load()}", flush=True)
    c0, t0 = _children_cpu(), time.perf_counter()
    procs = []
    for s in range(args.variants):
        if len(procs) == w:
            procs.pop(0).wait()
        p = write_shot(os.path.join(tmp, f"par{s}"), args.frames, seed=s)
        procs.append(subprocess.Popen(MARANGONI + ["bake", p, "--cache", os.path.join(tmp, f"par{s}", "cache"), "-q",
                                                   "--threads", "1"], cwd=REPO))
    for p in procs:
        p.wait()
    t_par, cpu_par = time.perf_counter() - t0, _children_cpu() - c0
    print(f"  [serial bakes, {w} at a time] {t_par:.1f} s wall, {cpu_par:.1f} s CPU", flush=True)
    fdir = os.path.join(tmp, "farm")
    t_farm = run(MARANGONI + ["farm", base, "--cache", fdir, "--workers", str(w), "--threads-per-worker", "1",
                              "-q", "--wedge", "emit.seed=" + ",".join(map(str, range(args.variants)))], "farm")
    ident = all(same(os.path.join(tmp, f"serial{s}", "cache"), os.path.join(fdir, f"shot__emit.seed-{s}"))
                for s in range(args.variants))
    cpu_serial = sum(CPU[f"serial bake {s}"] for s in range(args.variants))
    print(f"wedge: serial {serial:.1f} s ({cpu_serial:.1f} s CPU), farm {t_farm:.1f} s ({CPU['farm']:.1f} s CPU), "
          f"serial/farm wall {serial / t_farm:.2f}, farm files bit-identical to serial: {ident}")
    print(f"wedge: control, {w} plain bakes at a time: {t_par:.1f} s ({cpu_par:.1f} s CPU), serial/control wall "
          f"{serial / t_par:.2f}")



def long_shot(args, tmp, w):
    print(f"\npart 2: one shot of {args.long_frames} frames")
    shot = write_shot(os.path.join(tmp, "long"), args.long_frames)
    res = {}
    res["bake --jobs 1"] = run(MARANGONI + ["bake", shot, "--cache", os.path.join(tmp, "long", "c1"), "-q",
                                            "--threads", "1"], "bake --jobs 1")
    res[f"bake --jobs {w}"] = run(MARANGONI + ["bake", shot, "--cache", os.path.join(tmp, "long", "cj"), "-q",
                                               "--threads", "1", "--jobs", str(w)], f"bake --jobs {w}")
    common = ["--workers", str(w), "--threads-per-worker", "1", "-q"]
    res["farm, fan-out after the simulation"] = run(
        MARANGONI + ["farm", shot, "--cache", os.path.join(tmp, "long", "fn"), "--no-overlap"] + common,
        "farm --no-overlap")
    res["farm, per-frame fan-out (default)"] = run(
        MARANGONI + ["farm", shot, "--cache", os.path.join(tmp, "long", "fo")] + common, "farm")
    ident = same(os.path.join(tmp, "long", "c1"), os.path.join(tmp, "long", "fo", "shot")) and \
        same(os.path.join(tmp, "long", "c1"), os.path.join(tmp, "long", "fn", "shot"))
    ref = res["bake --jobs 1"]
    for (k, v), label in zip(res.items(), ("bake --jobs 1", f"bake --jobs {w}", "farm --no-overlap", "farm")):
        print(f"long shot: {k:40s} {v:6.1f} s wall ({ref / v:.2f}x the serial bake), {CPU[label]:6.1f} s CPU")
    print(f"long shot: farm files bit-identical to the serial bake: {ident}")
    for label, sub in (("bake --jobs 1", "c1"), (f"bake --jobs {w}", "cj"), ("farm --no-overlap", "fn/shot"),
                       ("farm", "fo/shot")):
        n, total, tail = overlap_stats(os.path.join(tmp, "long", sub))
        print(f"long shot: {label:20s} frames surfaced+exported before the simulation ended: {n}/{total}; "
              f"last output {tail:.1f} s after the last checkpoint")


if __name__ == "__main__":
    main()
