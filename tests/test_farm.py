"""``marangoni farm``: wedges on a Dask LocalCluster, bit-identity with serial bakes, worker death,
failed variants, an unreachable scheduler, bad wedge input, the farm lock.

One LocalCluster of two worker processes is shared by the module (starting Dask and loading the
solver's Numba kernels from the on-disk cache in each worker costs several seconds); the farm runs
against it through ``--scheduler``. Scenes are the tiny 11^3-grid block of test_pipeline_bake.
"""
from __future__ import annotations

import json
import os
import signal
import threading
import time

import pytest

from pipeline import cli, farm
from pipeline.scene import load_scene, parse_scene
from pipeline.stages import BakeOptions, bake
from test_pipeline_bake import contents, snapshot, tiny_scene

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster():
    """(scheduler address, client) of a LocalCluster of two single-threaded worker processes."""
    from distributed import Client, LocalCluster

    lc = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      env={"NUMBA_NUM_THREADS": "1"}, silence_logs=40)
    client = Client(lc, set_as_default=False)
    yield lc.scheduler_address, client
    client.close()
    lc.close()


def farm_json(root):
    with open(os.path.join(root, "farm.json")) as f:
        return json.load(f)


def serial_bake(folder, scene_text_extra, **kw):
    """Cache of a plain serial bake of the tiny scene with ``scene_text_extra`` appended (the variant
    written by hand, as a user would)."""
    p = tiny_scene(str(folder), **kw)
    with open(p, "a") as f:
        f.write(scene_text_extra)
    cache = str(folder / "cache")
    bake(load_scene(p), BakeOptions(cache=cache, threads=1))
    return cache


# ------------------------------------------------------------------------------ planning (no cluster)


def test_wedges_form_the_cartesian_product_with_readable_names(tmp_path):
    scene = tiny_scene(str(tmp_path))
    vs = farm.plan([scene], ["emit.seed=0,1", "material.water.surface_tension=0.02,0.072"], str(tmp_path / "f"))
    assert [v.name for v in vs] == ["tiny__emit.seed-0__material.water.surface_tension-0.02",
                                    "tiny__emit.seed-0__material.water.surface_tension-0.072",
                                    "tiny__emit.seed-1__material.water.surface_tension-0.02",
                                    "tiny__emit.seed-1__material.water.surface_tension-0.072"]
    assert vs[3].overrides == {"emit.seed": 1, "material.water.surface_tension": 0.072}
    assert all(v.cache == os.path.join(str(tmp_path / "f"), v.name) for v in vs)
    farm.load_variants(vs)
    s = vs[3].scene
    assert s.emit.seed == 1 and s.material[0].surface_tension == 0.072
    # the variant is the scene a user would write by hand (same stage keys, same bake)
    hand = tiny_scene(str(tmp_path / "hand"))
    with open(hand, "a") as f:
        f.write("\n[emit]\nseed = 1\n\n[[material]]\nname = \"water\"\nsurface_tension = 0.072\n")
    ref = load_scene(hand)
    import dataclasses

    assert dataclasses.replace(s, source="x") == dataclasses.replace(ref, source="x")
    # indexed entries, arrays and booleans
    vs = farm.plan([scene], ["emitter[0].velocity=[0,0,-1],[0,0,0]", "surface.velocity=false"], str(tmp_path / "g"))
    farm.load_variants(vs)
    assert [v.scene.emitter[0].velocity for v in vs] == [(0.0, 0.0, -1.0), (0.0, 0.0, 0.0)]
    assert vs[0].name == "tiny__emitter0.velocity-0_0_-1__surface.velocity-false"
    assert not vs[0].scene.surface.velocity
    # no wedge: the scene itself, unchanged
    (v,) = farm.plan([scene], [], str(tmp_path / "h"))
    assert v.name == "tiny" and v.scene == load_scene(scene)


def test_variant_scene_file_round_trips(tmp_path):
    for arg in ("default", "drop", tiny_scene(str(tmp_path))):
        s = load_scene(arg)
        data = farm.scene_data(s)
        text = farm.toml_text(data)
        import tomllib

        assert parse_scene(tomllib.loads(text), file=s.source) == s


def test_a_variant_of_a_heat_scene_keeps_its_heat_keys(tmp_path):
    """The farm writes each variant's full scene back as TOML: the heat keys (material keys, a k(T) law,
    [heat] with its tables, [[heat_source]]) survive that round trip."""
    import tomllib

    text = open(tiny_scene(str(tmp_path))).read()
    text += ('\n[[material]]\nname = "water"\nheat_capacity = 4181.0\nconductivity = 0.6\n'
             'surface_tension = { value = 0.07, gradient = [0, 0, -0.05], temperature_coefficient = 1.5e-4, '
             'reference_temperature = 293.15 }\n'
             '\n[heat]\nambient_temperature = 293.15\nsurface_transfer = 20.0\nsource = { water = 1e3 }\n'
             '\n[[heat_source]]\nname = "flame"\nbox = [0.1, 0.1, 0.1, 0.2, 0.2, 0.2]\npower = 5.0\n')
    path = tmp_path / "heat.toml"
    path.write_text(text)
    s = load_scene(str(path))
    assert not s.heat.empty and s.heat.regions and s.heat.materials[0][2] is not None
    back = parse_scene(tomllib.loads(farm.toml_text(farm.scene_data(s))), file=s.source)
    assert back == s


@pytest.mark.parametrize("wedge, needles", [
    ("emit.seeed=0,1", ["--wedge emit.seeed=0,1", "unknown key 'emit.seeed'",
                        "emit.jitter, emit.particles_per_cell, emit.seed"]),
    ("emitt.seed=0,1", ["unknown table 'emitt'", "known tables: scene, domain, solver"]),
    ("material.oil.density=1,2", ["no material 'oil'", "it has: material.water", "material.NAME.KEY"]),
    ("emit.seed=0,x", ["value 'x' is not an integer", "--wedge emit.seed=0,1,2"]),
    ("material.water.density=heavy", ["value 'heavy' is not a number", "material.water.density is a number"]),
    ("surface.enabled=1", ["value '1' is not true or false"]),
    ("emit.seed=", ["empty wedge value list for 'emit.seed'", "--wedge emit.seed=V1,V2"]),
    ("emit.seed=1,,2", ["empty wedge value list"]),
    ("emit.seed", ["expected KEY=V1,V2", "--wedge emit.seed=0,1,2"]),
    ("emit.seed=1,1", ["value(s) 1 given twice"]),
])
def test_bad_wedge_input_is_refused_before_anything_runs(tmp_path, capsys, wedge, needles):
    scene = tiny_scene(str(tmp_path))
    root = tmp_path / "farm"
    assert cli.main(["farm", scene, "--cache", str(root), "--wedge", wedge]) == 2
    err = capsys.readouterr().err
    for n in needles:
        assert n in err, err
    assert "Traceback" not in err
    assert not root.exists()  # nothing created, nothing touched


def test_bad_farm_arguments(tmp_path, capsys):
    scene = tiny_scene(str(tmp_path))
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert cli.main(["farm", scene, "--cache", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err
    assert f"--cache {blocker / 'sub'}: cannot create the farm folder" in err and "choose a folder you can write" in err
    assert cli.main(["farm", scene, "--cache", str(tmp_path / "f"), "--wedge", "emit.seed=0",
                     "--wedge", "emit.seed=1"]) == 2
    assert "key 'emit.seed' is wedged twice" in capsys.readouterr().err
    assert cli.main(["farm", scene, "--cache", str(tmp_path / "f"), "--frames", "1001-1100"]) == 2
    assert "--frames 1001-1100 is outside the scene's frame range" in capsys.readouterr().err
    assert cli.main(["farm", str(tmp_path / "nope.toml"), "--cache", str(tmp_path / "f")]) == 2
    assert "nope.toml: scene file not found" in capsys.readouterr().err
    assert cli.main(["farm", scene, "--cache", str(tmp_path / "f"), "--workers", "0"]) == 2
    assert "--workers must be >= 1" in capsys.readouterr().err


def test_a_second_farm_on_the_same_folder_is_refused(tmp_path, capsys):
    scene = tiny_scene(str(tmp_path))
    root = tmp_path / "farm"
    root.mkdir()
    (root / "farm.json").write_text("{}")
    with farm.FarmLock(str(root)):
        assert cli.main(["farm", scene, "--cache", str(root), "--wedge", "emit.seed=0,1"]) == 5
    err = capsys.readouterr().err
    assert "another 'marangoni farm' is using this farm folder (pid" in err
    assert "wait for it to finish, or give another --cache" in err
    assert (root / "farm.json").read_text() == "{}"  # the running farm's record is untouched


def test_unreachable_scheduler_exits_2(tmp_path, capsys):
    scene = tiny_scene(str(tmp_path))
    rc = cli.main(["farm", scene, "--cache", str(tmp_path / "farm"), "--scheduler", "tcp://127.0.0.1:9",
                   "--connect-timeout", "1"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--scheduler tcp://127.0.0.1:9: cannot reach a Dask scheduler within 1 s" in err
    assert "leave out --scheduler to start a LocalCluster" in err and "Traceback" not in err


# ---------------------------------------------------------------------------------- real farm runs


def test_wedge_of_three_variants_is_bit_identical_to_serial_bakes(cluster, tmp_path, capsys):
    addr, _ = cluster
    scene = tiny_scene(str(tmp_path))
    root = str(tmp_path / "farm")
    assert cli.main(["farm", scene, "--cache", root, "--wedge", "emit.seed=0,1,2", "--scheduler", addr]) == 0
    out, err = capsys.readouterr()
    doc = farm_json(root)
    assert [v["status"] for v in doc["variants"]] == ["done"] * 3
    assert [v["overrides"] for v in doc["variants"]] == [{"emit.seed": s} for s in (0, 1, 2)]
    assert all(v["frames_completed"] == v["frames_total"] == 8 for v in doc["variants"])
    assert all(v["frames"]["surface"] == "1001-1008" for v in doc["variants"])
    got = {}
    for s in (0, 1, 2):
        v = doc["variants"][s]
        assert v["cache"] == os.path.join(root, f"tiny__emit.seed-{s}")
        assert v["name"] in out and "done" in out  # the table
        got[s] = contents(v["cache"])
        ref = contents(serial_bake(tmp_path / f"serial{s}", f"\n[emit]\nseed = {s}\n"))
        assert len(ref) == 30 and got[s].keys() == ref.keys()  # 8 x (checkpoint, VDB, points) + 6 others
        assert [k for k in ref if ref[k] != got[s][k]] == []
    assert got[0] != got[1]  # the override took effect
    assert "3/3 variant(s) done" in err
    # a second farm run recomputes and rewrites nothing
    before = snapshot(root)
    assert cli.main(["farm", scene, "--cache", root, "--wedge", "emit.seed=0,1,2", "--scheduler", addr, "-q"]) == 0
    err = capsys.readouterr().err
    assert "retried" not in err and "WARNING" not in err  # the first run's task events are not this run's
    after = snapshot(root)
    assert {p: s for p, s in after.items() if not p.endswith((".json", ".lock"))} == \
           {p: s for p, s in before.items() if not p.endswith((".json", ".lock"))}


def test_a_failing_variant_is_reported_and_the_others_finish(cluster, tmp_path, capsys):
    addr, _ = cluster
    scene = tiny_scene(str(tmp_path), frames="1001-1004")
    root = str(tmp_path / "farm")
    from pipeline.cache import CacheLock

    with CacheLock(os.path.join(root, "tiny__solver.dt_min-1e-8")):  # a bake is using that variant's folder
        rc = cli.main(["farm", scene, "--cache", root, "--wedge", "solver.dt_min=1e-9,0.005,-1,1e-8",
                       "--scheduler", addr])
    assert rc == farm.EXIT_FAILED
    out, err = capsys.readouterr()
    ok, sim_fail, bad, busy = farm_json(root)["variants"]
    assert busy["status"] == "failed" and busy["exit_code"] == 5
    assert "another bake is using this cache folder" in busy["message"]
    assert ok["status"] == "done" and ok["frames_completed"] == 4
    assert sim_fail["status"] == "failed" and sim_fail["exit_code"] == 3
    assert "simulate frame 1002" in sim_fail["message"] and "dt_min" in sim_fail["message"]
    assert sim_fail["frames"]["surface"] == "1001"  # what was simulated is still surfaced, as in a bake
    assert os.path.exists(os.path.join(sim_fail["cache"], "tiny.usda"))
    assert bad["status"] == "failed" and bad["exit_code"] == 2
    assert "solver.dt_min must be positive" in bad["message"] and "solver.dt_min=-1.0" in bad["message"]
    assert "3 of 4 variant(s) failed" in err and "Traceback" not in err
    assert "exit 3: simulate frame 1002" in out


def test_worker_killed_during_simulation_is_retried_and_bit_identical(cluster, tmp_path, capsys):
    addr, client = cluster
    # ~0.5 s per frame: the worker is killed while the simulation is in flight
    scene = tiny_scene(str(tmp_path), frames="1001-1006", dt_max=4e-5, name="kill.toml")
    root = str(tmp_path / "farm")
    killed = {}

    def killer():
        deadline = time.time() + 120
        while time.time() < deadline and not killed:
            sims = [os.path.join(d, "manifest.json") for d, _, n in os.walk(os.path.join(root, "kill", "simulate"))
                    if "manifest.json" in n]
            try:
                frames = json.load(open(sims[0]))["frames"] if sims else {}
            except ValueError:
                frames = {}
            if len(frames) >= 2:
                for w, keys in client.processing().items():
                    if any(str(k).startswith("simulate-kill") for k in keys):
                        pid = client.run(os.getpid, workers=[w])[w]
                        os.kill(pid, signal.SIGKILL)
                        killed.update(worker=w, pid=pid, frames=len(frames))
                        return
            time.sleep(0.01)

    t = threading.Thread(target=killer, daemon=True)
    t.start()
    assert cli.main(["farm", scene, "--cache", root, "--scheduler", addr]) == 0
    t.join(5)
    err = capsys.readouterr().err
    assert killed and killed["frames"] < 6, "the simulation finished before its worker could be killed"
    assert f"task simulate[kill] retried on worker" in err, err
    assert f"(its worker {killed['worker']}, pid {killed['pid']}, died)" in err
    assert "resuming from the checkpoint of frame 10" in err
    (v,) = farm_json(root)["variants"]
    assert v["status"] == "done" and v["retries"] >= 1 and v["frames_completed"] == 6
    ref = contents(serial_bake(tmp_path / "serial", "", frames="1001-1006", dt_max=4e-5, name="kill.toml"))
    got = contents(v["cache"])
    assert got.keys() == ref.keys() and [k for k in ref if ref[k] != got[k]] == []


@pytest.mark.slow
def test_farm_starts_its_own_local_cluster(tmp_path, capsys):
    scene = tiny_scene(str(tmp_path), frames="1001-1003")
    root = str(tmp_path / "farm")
    assert cli.main(["farm", scene, "default", "--cache", root, "--frames", "1001-1002", "--workers", "2"]) == 0
    err = capsys.readouterr().err
    assert "starting a LocalCluster of 2 worker process(es), 1 solver thread(s) each" in err
    doc = farm_json(root)
    assert [v["name"] for v in doc["variants"]] == ["tiny", "default"]
    assert all(v["status"] == "done" and v["frames_completed"] == 2 for v in doc["variants"])


def test_a_simulation_whose_farm_is_gone_stops(tmp_path):
    """A task left running by a dead farm client (or on a filesystem without shared locks) stops."""
    from pipeline.stages import stage_keys

    scene = load_scene(tiny_scene(str(tmp_path)))
    root = tmp_path / "farm"
    (root / "v").mkdir(parents=True)
    (root / ".farm.lock").write_text("")
    keys = {k: v[0] for k, v in stage_keys(scene).items()}
    res = farm.simulate_task(scene, str(root / "v"), 1008, 1, keys, "v", 20)
    assert res["status"] == "failed" and res["exit_code"] == 5
    assert ".farm.lock is not held as seen from worker host" in res["message"]
    assert "flock" in res["message"] and os.listdir(root / "v") == []  # nothing touched
    with farm.FarmLock(str(root)):
        assert farm.farm_alive(str(root / ".farm.lock"))
    assert not farm.farm_alive(str(root / ".farm.lock"))


def test_a_worker_with_other_code_versions_refuses_to_bake(tmp_path):
    """Stage keys hash the code: a worker that computes other keys than the client bakes nothing."""
    from pipeline.stages import stage_keys

    scene = load_scene(tiny_scene(str(tmp_path)))
    root = tmp_path / "farm"
    (root / "v").mkdir(parents=True)
    keys = {k: v[0] for k, v in stage_keys(scene).items()}
    keys["simulate"] = "0" * 64
    with farm.FarmLock(str(root)):
        res = farm.simulate_task(scene, str(root / "v"), 1008, 1, keys, "v", 20)
    assert res["status"] == "failed" and "computes other stage keys than the farm client for simulate" in res["message"]
    assert os.listdir(root / "v") == []
