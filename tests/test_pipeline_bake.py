"""End-to-end bakes of tiny scenes: caching, re-simulation, crash recovery, CLI exit codes, info, preview.

Every bake here is a few hundred particles on an 11^3 grid, so the file runs in well under a minute once
the solver's Numba cache is warm.
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, UsdVol

from pipeline import cli, vdb
from pipeline.cache import is_tmp, sha256_file
from pipeline.scene import load_scene
from pipeline.stages import BakeOptions, bake

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

TINY = """
[scene]
name = "tiny"
frames = "{frames}"

[domain]
lo = [0, 0, 0]
hi = [0.4, 0.4, 0.4]
dx = 0.04

[solver]
dt_max = {dt_max}

[[emitter]]
name = "block"
box = [0.1, 0.1, 0.1, 0.22, 0.22, 0.3]

[surface]
voxel_scale = {voxel_scale}
"""


def tiny_scene(folder, frames="1001-1008", dt_max=0.01, voxel_scale=0.5, name="tiny.toml"):
    os.makedirs(folder, exist_ok=True)
    p = os.path.join(folder, name)
    with open(p, "w") as f:
        f.write(TINY.format(frames=frames, dt_max=dt_max, voxel_scale=voxel_scale))
    return p


def snapshot(root):
    """path -> (inode, mtime_ns, size) of every file under ``root``."""
    out = {}
    for d, _, names in os.walk(root):
        for n in names:
            p = os.path.join(d, n)
            st = os.stat(p)
            out[os.path.relpath(p, root)] = (st.st_ino, st.st_mtime_ns, st.st_size)
    return out


def contents(root, pattern=(".npz", ".vdb", ".usdc", ".usda")):
    out = {}
    for d, _, names in os.walk(root):
        for n in names:
            if n.endswith(pattern) and not is_tmp(n):
                with open(os.path.join(d, n), "rb") as f:
                    out[os.path.relpath(os.path.join(d, n), root)] = f.read()
    return out


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """(scene path, cache) of one uninterrupted bake, used read-only as the reference."""
    d = tmp_path_factory.mktemp("ref")
    scene = tiny_scene(str(d))
    cache = str(d / "cache")
    assert cli.main(["bake", scene, "--cache", cache, "-q"]) == 0
    return scene, cache


def copy_cache(baked, tmp_path):
    scene, cache = baked
    dst = str(tmp_path / "cache")
    shutil.copytree(cache, dst)
    return scene, dst


def test_bake_outputs(baked):
    scene, cache = baked
    doc = json.load(open(os.path.join(cache, "bake.json")))
    sdir = os.path.join(cache, "surface", doc["keys"]["surface"][:12])
    assert sorted(n for n in os.listdir(sdir) if n.endswith(".vdb")) == [f"surface.{f}.vdb" for f in range(1001, 1009)]
    grids, meta = vdb.read(os.path.join(sdir, "surface.1005.vdb"))
    assert set(grids) == {"surface", "vel"} and meta["frame"] == 1005
    assert meta["cache_key"] == doc["keys"]["surface"][:12] and meta["solver_version"]
    stage = Usd.Stage.Open(os.path.join(cache, "tiny.usda"))
    pts = UsdGeom.Points(stage.GetPrimAtPath("/fluid/particles"))
    n = len(pts.GetPointsAttr().Get(1001))
    assert n > 100 and len(pts.GetPointsAttr().Get(1008)) == n
    assert list(pts.GetIdsAttr().Get(1008)) == list(range(n))
    z0 = np.asarray(pts.GetPointsAttr().Get(1001))[:, 2].mean()
    z1 = np.asarray(pts.GetPointsAttr().Get(1008))[:, 2].mean()
    assert z1 < z0  # the column slumps under gravity (-z)
    asset = UsdVol.OpenVDBAsset(stage.GetPrimAtPath("/fluid/surface/surface"))
    for f in (1001, 1004, 1008):
        p = asset.GetFilePathAttr().Get(f)
        assert p.resolvedPath and p.resolvedPath.endswith(f"surface.{f}.vdb") and os.path.exists(p.resolvedPath)


def test_unchanged_rebake_recomputes_and_rewrites_nothing(baked, tmp_path):
    scene, cache = copy_cache(baked, tmp_path)
    before = snapshot(cache)
    summary = bake(load_scene(scene), BakeOptions(cache=cache))
    assert not any(s["ran"] for s in summary.values()), summary
    assert snapshot(cache) == before


def test_surface_change_reruns_only_surface_and_export(baked, tmp_path):
    scene, cache = copy_cache(baked, tmp_path)
    before = snapshot(cache)
    changed = tiny_scene(str(tmp_path), voxel_scale=0.75)
    summary = bake(load_scene(changed), BakeOptions(cache=cache))
    assert [st for st, s in summary.items() if s["ran"]] == ["surface", "export"]
    after = snapshot(cache)
    for path, st in before.items():
        if path.split(os.sep)[0] in ("import", "voxelize", "emit", "simulate"):
            assert after[path] == st, path
    assert summary["surface"]["frames"] == list(range(1001, 1009))


def test_resim_is_bit_identical_and_rewrites_only_its_frames(baked, tmp_path):
    scene, cache = copy_cache(baked, tmp_path)
    ref = contents(cache)
    before = snapshot(cache)
    time.sleep(0.01)
    # on another thread count than the reference bake: the solver is deterministic across threads
    assert cli.main(["bake", scene, "--cache", cache, "--frames", "1004-1006", "--resim", "-q", "--threads", "1"]) == 0
    after = snapshot(cache)
    rewritten = sorted(p for p in after if after[p] != before.get(p) and not p.endswith(".json"))
    frame_files = [p for p in rewritten if p.endswith((".npz", ".vdb", ".usdc"))]
    assert {int(p.rsplit(".", 2)[-2]) for p in frame_files} == {1004, 1005, 1006}, rewritten
    assert len(frame_files) == 9  # checkpoint, surface VDB and USD points for each re-simulated frame
    assert contents(cache) == ref  # every file bit-identical to the uninterrupted bake


def test_sigkill_mid_bake_resumes_from_last_complete_frame(tmp_path):
    scene = tiny_scene(str(tmp_path), frames="1001-1012", dt_max=5e-4, name="kill.toml")
    cache = str(tmp_path / "cache")
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "bake", scene, "--cache", cache],
                            cwd=REPO, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
    sim_manifest = None
    deadline = time.time() + 120
    while time.time() < deadline:
        found = [os.path.join(d, "manifest.json") for d, _, n in os.walk(os.path.join(cache, "simulate"))
                 if "manifest.json" in n]
        if found:
            sim_manifest = found[0]
            try:
                if len(json.load(open(sim_manifest))["frames"]) >= 3:
                    break
            except ValueError:
                pass
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    frames_done = sorted(int(f) for f in json.load(open(sim_manifest))["frames"])
    assert 3 <= len(frames_done) < 12, "the bake finished before it could be killed"
    # no partial file: everything that is not a temporary is listed in a manifest with its checksum
    for d, _, names in os.walk(cache):
        for n in names:
            p = os.path.join(d, n)
            if is_tmp(n) or n in ("manifest.json", ".lock", "bake.json"):  # bake.json: written at the start
                continue
            man = json.load(open(os.path.join(d, "manifest.json")))
            listed = dict(man.get("files", {}))
            for e in man["frames"].values():
                listed.update(e["files"])
            if n in listed:
                assert sha256_file(p) == listed[n], p
            else:  # written atomically after the last manifest update: complete, but not trusted
                assert n.startswith("state.") and int(n.split(".")[1]) == frames_done[-1] + 1, p
    r = subprocess.run([sys.executable, "-m", "pipeline.cli", "bake", scene, "--cache", cache], cwd=REPO,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    if len(os.listdir(os.path.join(cache, "simulate"))) > 1:  # pragma: no cover
        pytest.skip("solver source changed between the killed and the resumed bake (new stage key)")
    assert f"resuming from the checkpoint of frame {frames_done[-1]}" in r.stderr
    assert f"simulate frame {frames_done[-1]}:" not in r.stderr
    assert not [n for _, _, names in os.walk(cache) for n in names if is_tmp(n)]
    ref_cache = str(tmp_path / "ref")  # uninterrupted reference
    assert cli.main(["bake", scene, "--cache", ref_cache, "-q"]) == 0
    keys = [json.load(open(os.path.join(c, "bake.json")))["keys"] for c in (cache, ref_cache)]
    if keys[0] != keys[1]:  # pragma: no cover - only when solver/ or pipeline/ is edited during the test
        pytest.skip("source code changed while the test ran (stage keys differ)")
    ref = contents(ref_cache)
    got = contents(cache)
    assert got.keys() == ref.keys()
    assert [k for k in ref if ref[k] != got[k]] == []


def test_corrupted_checkpoint_is_detected_and_not_loaded(baked, tmp_path, capsys):
    scene, cache = copy_cache(baked, tmp_path)
    doc = json.load(open(os.path.join(cache, "bake.json")))
    ck = os.path.join(cache, "simulate", doc["keys"]["simulate"][:12], "state.1005.npz")
    data = bytearray(open(ck, "rb").read())
    data[-100] ^= 0xFF  # corrupted, same size: only the checksum can tell
    open(ck, "wb").write(bytes(data))
    rc = cli.main(["bake", scene, "--cache", cache, "--frames", "1006-1008", "--resim"])
    assert rc == 4
    err = capsys.readouterr().err
    assert "state.1005.npz: checkpoint of frame 1005 is corrupted or truncated" in err
    assert "it was not loaded. Re-simulate from the frame before it with '--frames 1005-END --resim'" in err
    assert "simulate frame 1006" not in err
    # following the hint recovers, bit-identical to the uninterrupted bake
    assert cli.main(["bake", scene, "--cache", cache, "--frames", "1005-1008", "--resim", "-q"]) == 0
    assert contents(cache) == contents(baked[1])
    capsys.readouterr()
    # truncated: caught by its size before any load, recomputed from the frame before
    open(ck, "wb").write(bytes(data[: len(data) // 2]))
    assert cli.main(["bake", scene, "--cache", cache]) == 0
    err = capsys.readouterr().err
    assert "the checkpoint of frame 1005 is missing or truncated" in err and "resuming from the checkpoint of frame 1004" in err
    assert contents(cache) == contents(baked[1])


def test_cli_exit_codes_for_bad_input(tmp_path, capsys):
    scene = tiny_scene(str(tmp_path))
    assert cli.main(["bake", str(tmp_path / "nope.toml"), "--cache", str(tmp_path / "c")]) == 2
    assert "nope.toml: scene file not found" in capsys.readouterr().err
    assert cli.main(["bake", scene, "--cache", str(tmp_path / "c"), "--frames", "1001-1100"]) == 2
    assert "--frames 1001-1100 is outside the scene's frame range 1001-1008" in capsys.readouterr().err
    assert cli.main(["bake", scene, "--cache", str(tmp_path / "c"), "--frames", "1008-1001"]) == 2
    bad = tmp_path / "bad.toml"
    bad.write_text(open(scene).read().replace("[solver]\n", "[solver]\ndt_mn = 1\n"))
    assert cli.main(["bake", str(bad), "--cache", str(tmp_path / "c")]) == 2
    assert "bad.toml: unknown key 'solver.dt_mn'" in capsys.readouterr().err
    boom = tmp_path / "boom.toml"
    boom.write_text(open(scene).read().replace("[solver]\n", "[solver]\ndt_min = 0.005\n"))
    assert cli.main(["bake", str(boom), "--cache", str(tmp_path / "c2")]) == 3
    err = capsys.readouterr().err
    assert "ERROR" in err and "simulate frame 1002" in err and "dt_min" in err
    # what was simulated before the failure is still surfaced and exported
    assert "simulation failed after frame 1001; writing the surface and USD outputs of frames 1001-1001" in err
    stage = Usd.Stage.Open(str(tmp_path / "c2" / "tiny.usda"))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1001, 1001)


def test_info_reports_stale_stages(baked, tmp_path, capsys):
    scene, cache = copy_cache(baked, tmp_path)
    assert cli.main(["info", cache]) == 0
    out = capsys.readouterr().out
    assert "simulate" in out and "frames 1001-1008" in out and "STALE" not in out
    with open(scene, "a") as f:
        f.write("\n[export]\nname = \"tiny\"\npoints = true\n")
    assert cli.main(["info", cache]) == 0
    out = capsys.readouterr().out
    assert "export" in out and "STALE" in out
    stale = [ln.split()[0] for ln in out.splitlines() if "STALE" in ln]
    assert stale == ["export"]
    with open(scene, "w") as f:
        f.write(TINY.format(frames="1001-1008", dt_max=0.01, voxel_scale=0.5))


def test_preview_writes_pngs(baked, tmp_path):
    scene, cache = copy_cache(baked, tmp_path)
    out = str(tmp_path / "png")
    assert cli.main(["preview", cache, "--frames", "1001-1003", "--out", out, "--size", "320x240", "-q"]) == 0
    assert sorted(os.listdir(out)) == ["contact_sheet.png", "surface.1001.png", "surface.1002.png",
                                       "surface.1003.png"]
    from PIL import Image

    im = np.asarray(Image.open(os.path.join(out, "surface.1002.png")).convert("RGB"))
    assert im.shape == (240, 320, 3)
    blue = (im[..., 2] > 150) & (im[..., 0] < 120)
    assert blue.sum() > 200  # the liquid is in the picture


def test_usd_stage_scene_with_animated_collider(tmp_path):
    path = str(tmp_path / "shot.usda")
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetStartTimeCode(1001)
    stage.SetEndTimeCode(1004)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    tank = UsdGeom.Cube.Define(stage, "/World/unused_cube")  # not a Mesh: ignored
    tank.GetSizeAttr().Set(1.0)

    def box(path, lo, hi):
        m = UsdGeom.Mesh.Define(stage, path)
        pts = [(x, y, z) for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])]
        m.CreatePointsAttr([Gf.Vec3f(*p) for p in pts])
        m.CreateFaceVertexCountsAttr([4] * 6)
        m.CreateFaceVertexIndicesAttr([0, 2, 3, 1, 4, 5, 7, 6, 0, 1, 5, 4, 2, 6, 7, 3, 0, 4, 6, 2, 1, 3, 7, 5])
        return m

    water = box("/World/water", (10, 10, 10), (22, 30, 22))  # cm, Y up: a column 20 cm tall
    water.GetPrim().CreateAttribute("marangoni:emitter", Sdf.ValueTypeNames.Bool).Set(True)
    paddle = box("/World/paddle", (26, 2, 10), (30, 14, 30))
    UsdPhysics.CollisionAPI.Apply(paddle.GetPrim())
    op = paddle.AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0, 0), 1001)
    op.Set(Gf.Vec3d(-6, 0, 0), 1004)
    spinner = box("/World/spinner", (-2, 2, -8), (2, 6, 8))  # rotates about the stage's up (y) axis
    UsdPhysics.CollisionAPI.Apply(spinner.GetPrim())
    spinner.AddTranslateOp().Set(Gf.Vec3d(32, 0, 30))
    rot = spinner.AddRotateYOp()
    rot.Set(0.0, 1001)
    rot.Set(90.0, 1004)
    frame = box("/World/bounds", (0, 0, 0), (40, 40, 40))  # sets the fitted domain; thin-walled not needed
    frame.GetPrim().CreateAttribute("marangoni:emitter", Sdf.ValueTypeNames.Bool).Set(False)
    UsdPhysics.CollisionAPI.Apply(frame.GetPrim())
    UsdPhysics.CollisionAPI(frame.GetPrim()).CreateCollisionEnabledAttr(False)
    stage.GetRootLayer().Save()
    scene = load_scene(path)
    assert str(scene.frames) == "1001-1004" and scene.domain.resolution == 32
    scene = dataclasses.replace(scene, domain=dataclasses.replace(scene.domain, resolution=16))  # keep it tiny
    cache = str(tmp_path / "cache")
    summary = bake(scene, BakeOptions(cache=cache))
    assert summary["simulate"]["frames"] == [1001, 1002, 1003, 1004]
    doc = json.load(open(os.path.join(cache, "bake.json")))
    vox = os.path.join(cache, "voxelize", doc["keys"]["voxelize"][:12])
    cols = json.load(open(os.path.join(vox, "colliders.json")))["colliders"]
    assert [c["name"] for c in cols] == ["/World/paddle", "/World/spinner"]
    assert cols[0]["files"] == ["World_paddle.vdb"] and len(cols[0]["offsets"]) == 4
    np.testing.assert_allclose(cols[0]["offsets"][3], [-0.06, 0, 0], atol=1e-9)
    assert cols[1]["files"] == [f"World_spinner.{f}.vdb" for f in range(1001, 1005)] and cols[1]["offsets"] == []
    g0, g3 = (vdb.read(os.path.join(vox, f"World_spinner.{f}.vdb"))[0]["surface"] for f in (1001, 1004))
    (a0, b0), (a3, b3) = vdb.active_bbox(g0), vdb.active_bbox(g3)
    ext0, ext3 = np.subtract(b0, a0), np.subtract(b3, a3)
    assert ext0[0] < ext0[1] and ext3[0] > ext3[1]  # long side along y (Z-up) first, along x after 90 deg
    g, _ = vdb.read(os.path.join(vox, "World_paddle.vdb"))
    assert g["surface"].gridClass == "level set"
    out = Usd.Stage.Open(os.path.join(cache, "shot.usda"))
    x = np.asarray(UsdGeom.Points(out.GetPrimAtPath("/fluid/particles")).GetPointsAttr().Get(1004))
    assert len(x) > 50 and x[:, 2].max() < 0.3  # Z-up metres in the output


def test_inflow_emitter_adds_particles_over_its_frames_with_stable_ids(tmp_path):
    scene = tiny_scene(str(tmp_path), frames="1001-1005")
    text = open(scene).read().replace('box = [0.1, 0.1, 0.1, 0.22, 0.22, 0.3]',
                                      'box = [0.16, 0.16, 0.22, 0.24, 0.24, 0.3]\nmode = "inflow"\n'
                                      'velocity = [0.0, 0.0, -1.0]\nstart_frame = 1001\nend_frame = 1003')
    open(scene, "w").write(text)
    cache = str(tmp_path / "cache")
    bake(load_scene(scene), BakeOptions(cache=cache, threads=1))
    stage = Usd.Stage.Open(os.path.join(cache, "tiny.usda"))
    pts = UsdGeom.Points(stage.GetPrimAtPath("/fluid/particles"))
    n = [len(pts.GetIdsAttr().Get(f)) for f in range(1001, 1006)]
    assert n[0] > 0 and n[0] < n[1] < n[2] and n[2] == n[3] == n[4], n
    ids = list(pts.GetIdsAttr().Get(1005))
    assert ids == list(range(n[4]))  # unique, contiguous, and the early ones kept their numbers
    v = np.asarray(pts.GetVelocitiesAttr().Get(1001))
    np.testing.assert_allclose(v, np.tile([0, 0, -1.0], (len(v), 1)))


def test_inflow_emitter_starting_after_the_first_frame_bakes_empty_frames(tmp_path):
    scene = tiny_scene(str(tmp_path), frames="1001-1004")
    text = open(scene).read().replace('box = [0.1, 0.1, 0.1, 0.22, 0.22, 0.3]',
                                      'box = [0.16, 0.16, 0.22, 0.24, 0.24, 0.3]\nmode = "inflow"\n'
                                      'velocity = [0.0, 0.0, -1.0]\nstart_frame = 1003\nend_frame = 1004')
    open(scene, "w").write(text)
    cache = str(tmp_path / "cache")
    bake(load_scene(scene), BakeOptions(cache=cache, threads=1))
    stage = Usd.Stage.Open(os.path.join(cache, "tiny.usda"))
    pts = UsdGeom.Points(stage.GetPrimAtPath("/fluid/particles"))
    n = [len(pts.GetIdsAttr().Get(f) or []) for f in range(1001, 1005)]
    assert n[0] == n[1] == 0 and 0 < n[2] < n[3], n


def test_force_reruns_the_stage_and_everything_after(baked, tmp_path):
    scene, cache = copy_cache(baked, tmp_path)
    ref = contents(cache)
    summary = bake(load_scene(scene), BakeOptions(cache=cache, force=("surface",)))
    assert [st for st, s in summary.items() if s["ran"]] == ["surface", "export"]
    assert contents(cache) == ref


def test_corrupted_stage_output_is_recomputed(baked, tmp_path, capsys):
    scene, cache = copy_cache(baked, tmp_path)
    ref = contents(cache)
    doc = json.load(open(os.path.join(cache, "bake.json")))
    p = os.path.join(cache, "emit", doc["keys"]["emit"][:12], "particles.npz")
    open(p, "r+b").write(b"garbage")
    assert cli.main(["bake", scene, "--cache", cache]) == 0
    assert "emit: an output in" in capsys.readouterr().err
    assert contents(cache) == ref


def test_cli_threads_and_cache_arguments(tmp_path, capsys):
    scene = tiny_scene(str(tmp_path))
    assert cli.main(["bake", scene, "--cache", str(tmp_path / "c"), "--threads", "100000"]) == 2
    assert "--threads must be between 1 and" in capsys.readouterr().err
    assert cli.main(["info", str(tmp_path / "empty")]) == 2
    assert "not a Marangoni cache (no bake.json)" in capsys.readouterr().err


def test_emitter_overlapping_a_collider_loses_the_overlap(tmp_path):
    scene = tiny_scene(str(tmp_path), frames="1001-1002")
    with open(scene, "a") as f:
        f.write('\n[[collider]]\nname = "post"\nbox = [0.12, 0.12, 0.0, 0.2, 0.2, 0.34]\nboundary = "slip"\n')
    cache = str(tmp_path / "cache")
    bake(load_scene(scene), BakeOptions(cache=cache))
    stage = Usd.Stage.Open(os.path.join(cache, "tiny.usda"))
    x = np.asarray(UsdGeom.Points(stage.GetPrimAtPath("/fluid/particles")).GetPointsAttr().Get(1001))
    inside = ((x > [0.12, 0.12, 0.0]) & (x < [0.2, 0.2, 0.34])).all(axis=1)
    assert len(x) > 150 and not inside.any()
    x2 = np.asarray(UsdGeom.Points(stage.GetPrimAtPath("/fluid/particles")).GetPointsAttr().Get(1002))
    assert not ((x2 > [0.125, 0.125, 0.0]) & (x2 < [0.195, 0.195, 0.3])).all(axis=1).any()


def test_a_busy_cache_is_refused(tmp_path, capsys):
    from pipeline.cache import CacheLock

    scene = tiny_scene(str(tmp_path))
    with CacheLock(str(tmp_path / "cache")):
        assert cli.main(["bake", scene, "--cache", str(tmp_path / "cache")]) == 5
    assert "another bake is using this cache folder" in capsys.readouterr().err


def test_sigterm_stops_cleanly_with_exit_143(tmp_path):
    # frames to spare: the signal goes out once frame 1002 is checkpointed; with 12 frames a warm bake
    # sometimes finished first and the test skipped (CI, 24 Dec 2026)
    scene = tiny_scene(str(tmp_path), frames="1001-1200", dt_max=5e-4, name="term.toml")
    cache = str(tmp_path / "cache")
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "bake", scene, "--cache", cache],
                            cwd=REPO, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not any(n.startswith("state.1002") for _, _, ns in
                                             os.walk(os.path.join(cache, "simulate")) for n in ns):
        time.sleep(0.005)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    if proc.returncode == 0:  # pragma: no cover - finished before the signal arrived
        pytest.skip("the bake finished before SIGTERM arrived")
    assert proc.returncode == 143, err
    assert "terminated (SIGTERM); completed frames are kept" in err
    assert not [n for _, _, names in os.walk(cache) for n in names if is_tmp(n)]


def test_clean_removes_only_unused_stage_outputs(baked, tmp_path, capsys):
    scene, cache = copy_cache(baked, tmp_path)
    changed = tiny_scene(str(tmp_path), voxel_scale=0.75)
    bake(load_scene(changed), BakeOptions(cache=cache, frames=load_scene(changed).frames))
    assert len(os.listdir(os.path.join(cache, "surface"))) == 2
    assert cli.main(["clean", cache, "-q"]) == 0
    assert len(os.listdir(os.path.join(cache, "surface"))) == 1
    assert len(os.listdir(os.path.join(cache, "simulate"))) == 1
    summary = bake(load_scene(changed), BakeOptions(cache=cache))
    assert not any(s["ran"] for s in summary.values())


def test_extending_the_frame_range_continues_from_the_last_checkpoint(baked, tmp_path):
    scene, cache = copy_cache(baked, tmp_path)
    before = snapshot(cache)
    longer = tiny_scene(str(tmp_path), frames="1001-1010")
    summary = bake(load_scene(longer), BakeOptions(cache=cache))
    assert [st for st, s in summary.items() if s["ran"]] == ["simulate", "surface", "export"]
    assert summary["simulate"]["frames"] == [1009, 1010]
    assert summary["surface"]["frames"] == [1009, 1010]
    after = snapshot(cache)
    assert all(after[p] == st for p, st in before.items() if p.endswith((".npz", ".vdb", ".usdc")))
    stage = Usd.Stage.Open(os.path.join(cache, "tiny.usda"))
    assert stage.GetEndTimeCode() == 1010
    assert len(UsdGeom.Points(stage.GetPrimAtPath("/fluid/particles")).GetPointsAttr().Get(1010)) > 100


def test_parallel_surface_and_export_jobs_match_serial(baked, tmp_path):
    scene, cache = copy_cache(baked, tmp_path)
    ref = contents(cache)
    assert cli.main(["bake", scene, "--cache", cache, "--force", "surface", "--jobs", "2", "-q"]) == 0
    assert contents(cache) == ref
    man = json.load(open(next(os.path.join(d, "manifest.json") for d, _, n in os.walk(os.path.join(cache, "surface"))
                              if "manifest.json" in n)))
    assert sorted(map(int, man["frames"])) == list(range(1001, 1009))


def test_solid_material_scene_checkpoints_the_deformation_gradient(tmp_path):
    scene = tiny_scene(str(tmp_path), frames="1001-1003")
    with open(scene, "a") as f:
        f.write('\n[[material]]\nname = "jelly"\nkind = "solid"\ndensity = 1000.0\nbulk = 1e5\nmu = 3e4\n')
    cache = str(tmp_path / "cache")
    bake(load_scene(scene), BakeOptions(cache=cache))
    doc = json.load(open(os.path.join(cache, "bake.json")))
    with np.load(os.path.join(cache, "simulate", doc["keys"]["simulate"][:12], "state.1003.npz")) as z:
        assert z["F"].shape == (z["x"].shape[0], 3, 3) and not np.allclose(z["F"], np.eye(3))


def test_info_verify_finds_a_corrupted_file(baked, tmp_path, capsys):
    scene, cache = copy_cache(baked, tmp_path)
    assert cli.main(["info", cache, "--verify"]) == 0
    assert "verify: all files match their checksums" in capsys.readouterr().out
    doc = json.load(open(os.path.join(cache, "bake.json")))
    vdbf = os.path.join(cache, "surface", doc["keys"]["surface"][:12], "surface.1003.vdb")
    open(vdbf, "r+b").write(b"\0\0\0\0")
    assert cli.main(["info", cache, "--verify"]) == 4
    out = capsys.readouterr().out
    assert "surface.1003.vdb: checksum mismatch" in out and "1 bad file(s)" in out


def test_truncated_frame_output_is_rewritten(baked, tmp_path):
    scene, cache = copy_cache(baked, tmp_path)
    ref = contents(cache)
    doc = json.load(open(os.path.join(cache, "bake.json")))
    p = os.path.join(cache, "export", doc["keys"]["export"][:12], "points.1004.usdc")
    data = open(p, "rb").read()
    open(p, "wb").write(data[:100])
    summary = bake(load_scene(scene), BakeOptions(cache=cache))
    assert summary["export"]["frames"] == [1004] and not summary["simulate"]["ran"]
    assert contents(cache) == ref
