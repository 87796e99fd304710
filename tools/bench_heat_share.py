"""CPU share of the heat stage in one frame of a baked scene of assets/scenes, from its checkpoint.

    NUMBA_NUM_THREADS=1 python tools/bench_heat_share.py NAME CACHE FRAME   (e.g. soap /tmp/soap_cache 1012)

Times ``HeatStage.before`` / ``after`` (wrapped here, for this process only) against the whole
``driver.advance`` of frame FRAME -> FRAME + 1 and prints the CG iterations per heat solve; the
figures of docs/benchmarks.md. The frame is advanced once untimed first (from a copy of the
checkpoint: the Numba kernels load from the on-disk cache at their first call), then timed in CPU
time of this process. The scene's colliders are left out (the soap and wine scenes have none).
"""
import glob
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from pipeline import simulate
from pipeline.geometry import SceneDesc
from pipeline.scene import load_scene
from solver.heat.heat_stage import HeatStage
from solver.integrators import driver

name, cache, frame = sys.argv[1], sys.argv[2], int(sys.argv[3])
scene = load_scene(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "assets", "scenes",
                                f"{name}.toml"))
desc = SceneDesc.load(glob.glob(f"{cache}/import/*")[0])
acc = {"before": 0.0, "after": 0.0, "n": 0, "cg": []}
b0, a0 = HeatStage.before, HeatStage.after
def before(self, *a, **k):
    t = time.process_time(); r = b0(self, *a, **k); acc["before"] += time.process_time() - t; return r
def after(self, *a, **k):
    t = time.process_time(); r = a0(self, *a, **k); acc["after"] += time.process_time() - t; acc["n"] += 1
    acc["cg"].append({f: v["cg"] for f, v in self.last.items()}); return r
HeatStage.before, HeatStage.after = before, after
a = dict(np.load(min(glob.glob(f"{cache}/simulate/*/state.{frame:04d}.npz"))))
p, f, t, nid = simulate.particles_from(a)
model = simulate.build_model(scene, desc, ())
driver.advance(model, p.copy(), t, t + 1 / 24, integrator="implicit")      # warm-up, untimed
acc.update(before=0.0, after=0.0, n=0, cg=[])
t0 = time.process_time()
st = driver.advance(model, p, t, t + 1 / 24, integrator="implicit")
tot = time.process_time() - t0
heat = acc["before"] + acc["after"]
cg = {k: np.mean([c[k] for c in acc["cg"]]) for k in acc["cg"][0]}
print(f"{name} frame {frame}->{frame + 1}: {st.steps} steps, {tot:.2f} s CPU, heat stage {heat:.3f} s ({100 * heat / tot:.1f} %), "
      f"{acc['n']} heat solves, CG iterations per solve {cg}")
