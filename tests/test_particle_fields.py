"""Optional per-particle fields (solver/fields.py): the registry, Particles carrying them through
sorting, copies, joins and validation, split/merge by their merge rules, checkpoints, the scene side
(emitter keys, the surface_tension table, USD emitter attributes) and bakes whose checkpoints, --resim,
kill-and-resume and USD export follow the field.

Real files throughout: npz checkpoints, usda stages written and read back with pxr, VDB files."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from solver import fields as fieldreg
from solver.surface import resample
from solver.errors import InputError
from solver.fields import FieldSpec
from solver.state import Particles
from test_pipeline_bake import contents, tiny_scene

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
pytestmark = pytest.mark.usefixtures("one_thread")


def _particles(n=50, dim=3, seed=0):
    rng = np.random.default_rng(seed)
    p = Particles.create(rng.uniform(0.2, 0.8, (n, dim)), 1000.0, vol0=rng.uniform(0.5, 1.5, n) * 1e-6)
    p.v[:] = rng.normal(size=(n, dim))
    return p, rng


# ------------------------------------------------------------------------------------------- registry


def test_registry_has_the_builtins_and_names_unknown_fields():
    t = fieldreg.spec("temperature")
    assert (t.unit, t.dtype, t.default, t.merge) == ("K", np.float64, 293.15, "mass_average")
    assert fieldreg.spec("concentration").default == 0.0
    ph = fieldreg.spec("phase")
    assert (ph.dtype, ph.default, ph.merge) == (np.int32, 0, "parent")
    st = fieldreg.spec("surface_tension")
    assert st.unit == "N/m" and st.default is None
    with pytest.raises(InputError, match=r"unknown particle field 'temprature'; known fields: concentration, melt, "
                                         r"phase, surface_tension, temperature"):
        fieldreg.spec("temprature")


def test_register_is_idempotent_and_refuses_conflicts_and_bad_specs():
    reg = fieldreg.FieldRegistry()
    s = FieldSpec("salinity", "kg/kg", np.float64, 0.035, "mass_average")
    assert reg.register(s) is s and reg.register(FieldSpec("salinity", "kg/kg", np.float64, 0.035,
                                                           "mass_average")) is not None
    with pytest.raises(InputError, match="already registered"):
        reg.register(FieldSpec("salinity", "kg/kg", np.float64, 0.0, "mass_average"))
    with pytest.raises(InputError, match="reserved"):
        FieldSpec("mass", "kg", np.float64, 0.0, "mass_average")
    with pytest.raises(InputError, match="reserved"):
        FieldSpec("next_id", "1", np.int32, 0, "parent")
    with pytest.raises(InputError, match="must be float64"):
        FieldSpec("label", "-", np.int32, 0, "mass_average")
    with pytest.raises(InputError, match="merge must be one of"):
        FieldSpec("heat", "J", np.float64, 0.0, "sum")
    with pytest.raises(InputError, match="float64 or int32"):
        FieldSpec("heat", "J", np.float32, 0.0, "mass_average")
    with pytest.raises(InputError, match="default must be finite"):
        FieldSpec("heat", "J", np.float64, float("nan"), "mass_average")
    assert reg.names() == ("salinity",) and "temperature" not in reg


# ------------------------------------------------------------------------------------------ Particles


def test_fields_follow_permute_copy_concatenate_and_arrays():
    p, rng = _particles()
    T = rng.uniform(280.0, 360.0, p.n)
    p.set_field("temperature", T)
    p.set_field("phase", rng.integers(0, 3, p.n))
    assert p.field("temperature") is not T and np.array_equal(p.field("temperature"), T)
    assert p.field("phase").dtype == np.int32 and p.field("concentration") is None
    order = rng.permutation(p.n)
    ids, ph = p.ids.copy(), p.field("phase").copy()
    p.permute(order)
    assert np.array_equal(p.ids, ids[order]) and np.array_equal(p.field("temperature"), T[order])
    assert np.array_equal(p.field("phase"), ph[order])
    q = p.copy()
    q.fields["temperature"][0] = 1.0
    assert p.field("temperature")[0] == T[order][0]            # a deep copy
    other, _ = _particles(7, seed=1)
    other.set_field("concentration", 0.25)
    j = p.concatenate(other)
    assert j.n == p.n + 7 and sorted(j.fields) == ["concentration", "phase", "temperature"]
    assert np.array_equal(j.field("temperature"), np.r_[T[order], np.full(7, 293.15)])   # default on `other`
    assert np.array_equal(j.field("phase"), np.r_[ph[order], np.zeros(7, np.int32)])
    assert np.array_equal(j.field("concentration"), np.r_[np.zeros(p.n), np.full(7, 0.25)])
    assert j.field("phase").dtype == np.int32
    # checkpoints: core arrays first, then the fields under their own names, sorted
    assert list(j.arrays()) == ["x", "v", "C", "J", "mass", "vol0", "material", "ids", "concentration", "phase",
                                "temperature"]
    back = Particles.from_arrays(j.arrays())
    assert all(np.array_equal(back.arrays()[k], a) for k, a in j.arrays().items())
    j.validate()


def test_a_field_without_default_cannot_be_filled_in():
    p, _ = _particles(5)
    p.set_field("surface_tension", 0.07)
    other, _ = _particles(3, seed=1)
    with pytest.raises(InputError, match="field 'surface_tension' .* has no default and 3 particle"):
        p.concatenate(other)
    empty = Particles.create(np.zeros((0, 3)), 1000.0, vol0=1.0)
    assert np.array_equal(empty.concatenate(p).field("surface_tension"), np.full(5, 0.07))


def test_bad_field_values_are_refused():
    p, _ = _particles(6)
    with pytest.raises(InputError, match=r"particle field 'temperature' has shape \(5,\), expected \(6,\)"):
        p.set_field("temperature", np.ones(5))
    with pytest.raises(InputError, match="'temperature' is not finite at row 2"):
        p.set_field("temperature", [1, 1, np.nan, 1, 1, 1])
    with pytest.raises(InputError, match="integer label"):
        p.set_field("phase", np.full(6, 0.5))
    with pytest.raises(InputError, match="unknown particle field 'heat'"):
        p.set_field("heat", 1.0)
    with pytest.raises(InputError, match="unknown particle field 'heat'"):
        p.field("heat")
    p.fields["heat"] = np.zeros(6)
    with pytest.raises(InputError, match="unknown particle field 'heat'"):
        p.validate()
    p.fields = {"temperature": np.ones(4)}
    with pytest.raises(InputError, match=r"'temperature' has shape \(4,\), expected \(6,\)"):
        p.validate()
    p.fields = {"temperature": np.ones(6, np.float32)}
    with pytest.raises(InputError, match="dtype float32, expected float64"):
        p.validate()
    p.fields = {"temperature": np.r_[np.ones(5), np.inf]}
    with pytest.raises(InputError, match=f"'temperature' is not finite for 1 particle.*first id {int(p.ids[5])}"):
        p.validate()


# ---------------------------------------------------------------------------------------- split/merge


@pytest.mark.parametrize("dim", [2, 3])
def test_split_copies_fields_and_merge_conserves_mass_weighted_values_and_keeps_labels(dim):
    p, rng = _particles(120, dim, seed=dim)
    dx = 0.05
    p.set_field("temperature", rng.uniform(280.0, 360.0, p.n))
    p.set_field("concentration", rng.uniform(0.0, 1.0, p.n))
    p.set_field("phase", rng.integers(0, 4, p.n))
    parent = rng.integers(0, 40, 300)
    s = p.x[parent] + rng.normal(size=(300, dim)) * 0.4 * dx
    warm = rng.normal(size=(p.n, dim))
    q, smap, ex = resample.split(p, s, parent, dx, extra={"warm": warm})
    idx = np.r_[np.arange(p.n), parent, parent]
    for k in p.fields:                                  # every child holds its parent's value
        assert np.array_equal(q.field(k), p.field(k)[idx]) and q.field(k).dtype == p.field(k).dtype
    assert np.array_equal(ex["warm"], warm[idx])        # `extra` still works next to the fields
    # untouched children merge back to the parent's value bit for bit
    r = resample.merge(q, smap)
    for k in p.fields:
        assert np.array_equal(r.field(k), p.field(k)), k
    # children that changed (as heat transfer would change them): Σ m T is conserved to round-off,
    # each parent gets its children's mass-weighted average, labels stay the parent's
    q.fields["temperature"] = q.field("temperature") + rng.normal(size=q.n) * 5.0
    q.fields["phase"] = rng.integers(0, 4, q.n).astype(np.int32)
    before = (q.mass * q.field("temperature")).sum()
    r, exm = resample.merge(q, smap, extra={"warm": np.repeat(warm[:1], q.n, axis=0)})
    after = (r.mass * r.field("temperature")).sum()
    assert abs(after - before) <= 1e-14 * before
    w = np.bincount(idx, weights=q.mass * q.field("temperature"), minlength=p.n) / np.bincount(
        idx, weights=q.mass, minlength=p.n)
    np.testing.assert_allclose(r.field("temperature"), w, rtol=1e-14, atol=0)
    assert np.array_equal(r.field("phase"), q.field("phase")[:p.n])
    assert r.field("phase").dtype == np.int32
    np.testing.assert_allclose(exm["warm"], np.repeat(warm[:1], p.n, axis=0), rtol=1e-14)
    # the same inputs give the same bits
    r2 = resample.merge(q, smap)
    assert all(np.array_equal(r2.field(k), r.field(k)) for k in r.fields)


def test_massless_split_and_merge_carry_fields():
    p, rng = _particles(30)
    p.set_field("temperature", rng.uniform(280.0, 360.0, p.n))
    parent = rng.integers(0, 30, 40)
    q, smap = resample.split(p, p.x[parent] + 0.001, parent, 0.05, mode=resample.MASSLESS)
    assert np.array_equal(q.field("temperature"), p.field("temperature")[np.r_[np.arange(30), parent]])
    assert np.array_equal(resample.merge(q, smap).field("temperature"), p.field("temperature"))


# ---------------------------------------------------------------------------------------- checkpoints


def test_checkpoint_round_trip_keeps_fields_and_a_state_without_fields_keeps_its_entries(tmp_path):
    from pipeline import simulate
    from pipeline.cache import load_npz_verified, npz_bytes, sha256_bytes

    p, rng = _particles(40)
    plain = npz_bytes(simulate.state_arrays(p, 1003, 0.1, 40))
    p0, *_ = simulate.particles_from(load_npz_verified(_write(tmp_path / "a.npz", plain), sha256_bytes(plain),
                                                       "x", ""))
    assert p0.fields == {}
    with np.load(tmp_path / "a.npz") as z:
        assert sorted(z.files) == sorted(["x", "v", "C", "J", "mass", "vol0", "material", "ids", "frame", "time",
                                          "next_id"])
    p.set_field("temperature", rng.uniform(280.0, 360.0, p.n))
    p.set_field("phase", rng.integers(0, 3, p.n))
    data = npz_bytes(simulate.state_arrays(p, 1003, 0.1, 40))
    path = _write(tmp_path / "b.npz", data)
    q, frame, t, next_id = simulate.particles_from(load_npz_verified(path, sha256_bytes(data), "x", ""))
    assert (frame, t, next_id) == (1003, 0.1, 40)
    assert sorted(q.fields) == ["phase", "temperature"]
    assert all(np.array_equal(q.field(k), p.field(k)) and q.field(k).dtype == p.field(k).dtype for k in p.fields)
    assert npz_bytes(simulate.state_arrays(q, 1003, 0.1, 40)) == data       # saving again: the same bytes


def test_a_checkpoint_with_an_unknown_field_is_a_cache_error(tmp_path):
    from pipeline import simulate
    from pipeline.errors import CacheError

    p, _ = _particles(4)
    a = simulate.state_arrays(p, 1001, 0.0, 4)
    a["enthalpy"] = np.zeros(4)
    with pytest.raises(CacheError, match="state.1001.npz: unknown particle field 'enthalpy'; known fields"):
        simulate.particles_from(a, "state.1001.npz")


def _write(path, data):
    with open(path, "wb") as f:
        f.write(data)
    return str(path)


# ------------------------------------------------------------------------------------------ scene side


def test_surface_tension_table_is_the_flat_keys(tmp_path):
    from pipeline.scene import load_scene

    flat = tmp_path / "flat.toml"
    flat.write_text('[[material]]\nname = "w"\nsurface_tension = 0.07\nsurface_tension_gradient = [0, 0, -0.5]\n'
                    'surface_tension_rate = 0.01\n[[emitter]]\nbox = [0, 0, 0, 1, 1, 1]\n')
    table = tmp_path / "table.toml"
    table.write_text('[[material]]\nname = "w"\nsurface_tension = { value = 0.07, gradient = [0, 0, -0.5], '
                     'rate = 0.01 }\n[[emitter]]\nbox = [0, 0, 0, 1, 1, 1]\n')
    a, b = load_scene(str(flat)), load_scene(str(table))
    assert a.material == b.material and a.section("material") == b.section("material")
    assert b.material[0].surface_tension_gradient == (0.0, 0.0, -0.5)
    only = tmp_path / "only.toml"
    only.write_text('[[material]]\nname = "w"\nsurface_tension = { value = 0.5 }\n[[emitter]]\nbox = [0, 0, 0, 1, 1, 1]\n')
    m = load_scene(str(only)).material[0]
    assert (m.surface_tension, m.surface_tension_gradient, m.surface_tension_rate) == (0.5, (), 0.0)


@pytest.mark.parametrize("text, message", [
    ("surface_tension = { value = 0.07, grad = [0, 0, 1] }",
     r"bad.toml: unknown key 'material\[0\].surface_tension.grad' \(known keys in \[material\[0\].surface_tension\]: "
     r".*gradient, rate, .*; write e.g. surface_tension = \{ value = 0.07"),
    ("surface_tension = { value = -0.1 }",
     r"bad.toml: material\[0\].surface_tension.value must be a finite number >= 0 N/m"),
    ("surface_tension = { gradient = [0, 0, 1] }", r"bad.toml: material\[0\].surface_tension: the table needs 'value'"),
    ("surface_tension = { value = 0.07 }\nsurface_tension_rate = 0.1",
     r"bad.toml: material\[0\]: 'surface_tension_rate' and the table form of 'surface_tension' both set the law"),
    ('surface_tension = { value = "high" }', r"surface_tension.value: expected a number \[N/m\], got string"),
])
def test_bad_surface_tension_tables_name_the_file_key_and_fix(tmp_path, text, message):
    from pipeline.errors import SceneError
    from pipeline.scene import load_scene

    path = tmp_path / "bad.toml"
    path.write_text(f'[[material]]\nname = "w"\n{text}\n[[emitter]]\nbox = [0, 0, 0, 1, 1, 1]\n')
    with pytest.raises(SceneError, match=message):
        load_scene(str(path))


@pytest.mark.parametrize("entry, message", [
    ("[[emitter]]\nbox = [0, 0, 0, 1, 1, 1]\ntemperature = -3.0", r"emitter\[0\].temperature must be a finite number > 0 K"),
    ("[[emitter]]\nbox = [0, 0, 0, 1, 1, 1]\nsurface_tension = -0.01",
     r"emitter\[0\].surface_tension must be a finite number >= 0 N/m"),
    ("[[emitter]]\nbox = [0, 0, 0, 1, 1, 1]\nconcentration = \"salty\"", r"emitter\[0\].concentration: expected a number"),
    ("[[emitter]]\nbox = [0, 0, 0, 1, 1, 1]\n[[collider]]\nbox = [0, 0, 0, 1, 1, 1]\nconcentration = 0.1",
     r"collider\[0\].concentration is for emitters"),   # (a collider's temperature is a heat key)
])
def test_bad_emitter_field_values_are_scene_errors(tmp_path, entry, message):
    from pipeline.errors import SceneError
    from pipeline.scene import load_scene

    path = tmp_path / "bad.toml"
    path.write_text(entry + "\n")
    with pytest.raises(SceneError, match=r"bad.toml: " + message):
        load_scene(str(path))


def test_emitter_fields_exist_only_when_an_emitter_sets_them(tmp_path):
    from pipeline import emit
    from pipeline.obj_import import box_mesh
    from pipeline.scene import load_scene

    path = tmp_path / "s.toml"
    path.write_text('[[material]]\nname = "water"\n[[material]]\nname = "metal"\nsurface_tension = 0.7\n'
                    '[[emitter]]\nbox = [0, 0, 0, 1, 1, 1]\n')
    scene = load_scene(str(path))

    def mesh(name, **attrs):
        return box_mesh(name, str(path), "emitter", (0, 0, 0, 1, 1, 1), dict({"material": "water"}, **attrs))

    plain = [mesh("a", temperature=None), mesh("b", temperature=None, material="metal")]
    assert emit.scene_field_names(plain) == () and emit.emitter_fields(scene, plain, plain[0]) == {}
    assert emit.make_particles(np.zeros((3, 3)), 0.01, 1000.0, 0, (0, 0, 0), 0).fields == {}
    ms = [mesh("hot", temperature=350.0), mesh("metal", material="metal"), mesh("weak", surface_tension=0.02)]
    assert emit.emitter_fields(scene, ms, ms[0]) == {"temperature": 350.0, "surface_tension": 0.0}
    assert emit.emitter_fields(scene, ms, ms[1]) == {"temperature": 293.15, "surface_tension": 0.7}
    assert emit.emitter_fields(scene, ms, ms[2]) == {"temperature": 293.15, "surface_tension": 0.02}
    p = emit.make_particles(np.zeros((4, 3)), 0.01, 1000.0, 0, (0, 0, 0), 0, fields=emit.emitter_fields(scene, ms, ms[1]))
    assert np.array_equal(p.field("surface_tension"), np.full(4, 0.7)) and p.field("temperature").dtype == np.float64


EMITTER_USDA = """#usda 1.0
(
    metersPerUnit = 1
    upAxis = "Z"
)
def Mesh "hot" {{
    bool marangoni:emitter = true
    {attrs}
    int[] faceVertexCounts = [3, 3, 3, 3]
    int[] faceVertexIndices = [0, 2, 1, 0, 1, 3, 0, 3, 2, 1, 2, 3]
    point3f[] points = [(0.1, 0.1, 0.1), (0.3, 0.1, 0.1), (0.1, 0.3, 0.1), (0.1, 0.1, 0.3)]
}}
"""


def test_usd_emitter_attributes_become_field_values(tmp_path):
    from pipeline.errors import AssetError
    from pipeline.usd_import import import_usd

    path = tmp_path / "e.usda"
    path.write_text(EMITTER_USDA.format(attrs="float marangoni:surfaceTension = 0.03\n"
                                              "    double marangoni:temperature = 330"))
    (m,) = import_usd(str(path), [1001])
    assert m.attrs["surface_tension"] == pytest.approx(0.03) and m.attrs["temperature"] == 330.0
    assert m.attrs["concentration"] is None
    # a scene-file entry that leaves a field unset keeps the prim's; one that sets it wins
    (m,) = import_usd(str(path), [1001], roots=("/hot",), role="emitter",
                      overrides={"temperature": None, "surface_tension": 0.05})
    assert m.attrs["temperature"] == 330.0 and m.attrs["surface_tension"] == 0.05
    path.write_text(EMITTER_USDA.format(attrs=""))
    (m,) = import_usd(str(path), [1001])
    assert m.attrs["temperature"] is None and m.attrs["surface_tension"] is None
    path.write_text(EMITTER_USDA.format(attrs="float marangoni:surfaceTension = -1"))
    with pytest.raises(AssetError, match=r"e.usda: prim '/hot': marangoni:surfaceTension must be a finite number "
                                         r">= 0 N/m, got -1.0; fix the attribute"):
        import_usd(str(path), [1001])


# ------------------------------------------------------------------------------------------------ bakes

INFLOW = 'temperature = 350.0\nmode = "inflow"\nvelocity = [0.0, 0.0, -0.5]\nstart_frame = 1001\nend_frame = 1002'


def _scene(folder, frames="1001-1004", dt_max=0.01, emitter=INFLOW, name="hot.toml"):
    """test_pipeline_bake's tiny scene (``tiny.usda`` out) with ``emitter`` lines added to its emitter."""
    p = tiny_scene(folder, frames=frames, dt_max=dt_max, name=name)
    box = "box = [0.1, 0.1, 0.1, 0.22, 0.22, 0.3]"
    with open(p) as f:
        text = f.read()
    with open(p, "w") as f:
        f.write(text.replace(box, box + "\n" + emitter))
    return p


def _checkpoints(cache):
    """frame -> {name: array} of every checkpoint of the bake."""
    doc = json.load(open(os.path.join(cache, "bake.json")))
    d = os.path.join(cache, "simulate", doc["keys"]["simulate"][:12])
    out = {}
    for n in sorted(os.listdir(d)):
        if n.startswith("state.") and n.endswith(".npz"):
            with np.load(os.path.join(d, n)) as z:
                out[int(n.split(".")[1])] = {k: z[k] for k in z.files}
    return out


def test_default_scene_bakes_without_fields(tmp_path):
    from pipeline import cli

    scene = _scene(str(tmp_path), frames="1001-1002", emitter="")
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", scene, "--cache", cache, "-q", "--threads", "1"]) == 0
    for a in _checkpoints(cache).values():
        assert sorted(a) == sorted(["x", "v", "C", "J", "mass", "vol0", "material", "ids", "frame", "time", "next_id"])
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(os.path.join(cache, "tiny.usda"))
    pts = UsdGeom.Points(stage.GetPrimAtPath("/fluid/particles"))
    assert sorted(pv.GetPrimvarName() for pv in UsdGeom.PrimvarsAPI(pts).GetAuthoredPrimvars()) == ["J", "material"]


def test_inflow_temperature_is_checkpointed_resimulated_bit_identically_and_exported(tmp_path):
    """An inflow emitter with temperature = 350 K: every checkpoint carries the field (350 K for every
    particle, the field is not changed by any physics yet), --resim rewrites bit-identical files, the
    USD points have a float 'temperature' primvar with those values, the VDB a 'temperature' grid."""
    from pxr import Usd, UsdGeom

    from pipeline import cli, vdb

    scene = _scene(str(tmp_path))
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", scene, "--cache", cache, "-q", "--threads", "1"]) == 0
    cps = _checkpoints(cache)
    assert sorted(cps) == [1001, 1002, 1003, 1004]
    for f, a in cps.items():
        assert a["temperature"].dtype == np.float64 and a["temperature"].shape == a["ids"].shape
        assert np.all(a["temperature"] == 350.0), f
    assert len(cps[1002]["ids"]) > len(cps[1001]["ids"]) > 0
    ref = contents(cache)
    assert cli.main(["bake", scene, "--cache", cache, "--frames", "1002-1004", "--resim", "-q", "--threads", "1"]) == 0
    assert contents(cache) == ref
    stage = Usd.Stage.Open(os.path.join(cache, "tiny.usda"))
    pts = UsdGeom.Points(stage.GetPrimAtPath("/fluid/particles"))
    pv = UsdGeom.PrimvarsAPI(pts).GetPrimvar("temperature")
    assert pv and pv.GetTypeName() == "float[]" and pv.GetInterpolation() == "vertex"
    for f in (1001, 1004):
        vals = np.asarray(pv.Get(f))
        assert len(vals) == len(pts.GetIdsAttr().Get(f)) == len(cps[f]["ids"])
        assert np.all(vals == np.float32(350.0))
    doc = json.load(open(os.path.join(cache, "bake.json")))
    grids, _ = vdb.read(os.path.join(cache, "surface", doc["keys"]["surface"][:12], "surface.1003.vdb"))
    assert set(grids) == {"surface", "vel", "temperature"}
    g = grids["temperature"]
    lo, hi = (np.asarray(c) for c in vdb.active_bbox(g))
    dense = vdb.to_dense(g, lo, tuple((hi - lo + 1).tolist()))
    near = dense[dense != 0]              # band voxels with particles within the kernel radius
    assert near.size > 100
    np.testing.assert_allclose(near, 350.0, rtol=1e-6)   # the average of a constant field is that constant


def test_kill_and_resume_gives_the_same_checkpoints_with_the_field(tmp_path):
    """SIGKILL a bake of an inflow emitter with a temperature after a few frames; resuming it gives
    checkpoints (temperature included) and outputs bit-identical to an uninterrupted bake."""
    from pipeline import cli

    scene = _scene(str(tmp_path), frames="1001-1008", dt_max=5e-4,
                   emitter=INFLOW.replace("end_frame = 1002", "end_frame = 1006"))
    cache = str(tmp_path / "cache")
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "bake", scene, "--cache", cache, "--threads", "1"],
                            cwd=REPO, stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            env=dict(os.environ, PYTHONPATH=REPO))
    deadline, done = time.time() + 120, []
    while time.time() < deadline and proc.poll() is None:
        for d, _, names in os.walk(os.path.join(cache, "simulate")):
            if "manifest.json" in names:
                try:
                    done = json.load(open(os.path.join(d, "manifest.json")))["frames"]
                except ValueError:
                    pass
        if len(done) >= 3:
            break
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    if len(done) < 3 or len(done) >= 8:  # pragma: no cover - machine too slow or too fast to catch it
        pytest.skip(f"could not kill the bake mid-way ({len(done)} frames done)")
    assert cli.main(["bake", scene, "--cache", cache, "-q", "--threads", "1"]) == 0
    ref_cache = str(tmp_path / "ref")
    assert cli.main(["bake", scene, "--cache", ref_cache, "-q", "--threads", "1"]) == 0
    got, ref = _checkpoints(cache), _checkpoints(ref_cache)
    assert sorted(got) == sorted(ref) == list(range(1001, 1009))
    for f in ref:
        assert sorted(got[f]) == sorted(ref[f]) and "temperature" in ref[f]
        assert all(np.array_equal(got[f][k], ref[f][k]) for k in ref[f]), f
    assert contents(cache) == contents(ref_cache)


def _stages_emit_wires_fields() -> bool:
    """True once pipeline/stages.run_emit and pipeline/assets._entry_attrs (not this branch's files)
    pass the emitter fields on (the change is in issue 10's report)."""
    import inspect

    from pipeline import assets, stages

    return ("emitter_fields" in inspect.getsource(stages.run_emit)
            and "surface_tension" in inspect.getsource(assets._entry_attrs))


@pytest.mark.skipif(not _stages_emit_wires_fields(),
                    reason="pipeline/stages.run_emit / assets._entry_attrs do not pass the emitter fields yet "
                           "(issue 10: the two-line change is in the fields branch's report)")
def test_fill_emitters_fields_reach_checkpoints_and_usd(tmp_path):
    """Fill emitters: 'block' sets temperature = 310 K, 'drop' surface_tension = 0.02 N/m. Every
    particle carries both fields; 'drop' gets the default 293.15 K, 'block' its material's 0 N/m."""
    from pxr import Usd, UsdGeom

    from pipeline import cli

    scene = _scene(str(tmp_path), frames="1001-1003",
                   emitter='temperature = 310.0\n[[emitter]]\nname = "drop"\nbox = [0.26, 0.26, 0.1, 0.3, 0.3, 0.14]\n'
                           'surface_tension = 0.02')
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", scene, "--cache", cache, "-q", "--threads", "1"]) == 0
    cps = _checkpoints(cache)
    first = cps[1001]
    block = first["x"][:, 0] < 0.24
    assert 100 < block.sum() < len(block)
    assert np.array_equal(first["temperature"], np.where(block, 310.0, 293.15))
    assert np.array_equal(first["surface_tension"], np.where(block, 0.0, 0.02))
    T = dict(zip(first["ids"].tolist(), first["temperature"].tolist()))
    for a in cps.values():
        assert np.array_equal(a["temperature"], [T[i] for i in a["ids"].tolist()])
    stage = Usd.Stage.Open(os.path.join(cache, "tiny.usda"))
    pts = UsdGeom.Points(stage.GetPrimAtPath("/fluid/particles"))
    api = UsdGeom.PrimvarsAPI(pts)
    ids = np.asarray(pts.GetIdsAttr().Get(1003))
    order = np.argsort(cps[1003]["ids"])
    assert np.array_equal(ids, cps[1003]["ids"][order])
    for name in ("temperature", "surface_tension"):
        np.testing.assert_array_equal(np.asarray(api.GetPrimvar(name).Get(1003)),
                                      cps[1003][name][order].astype(np.float32))


def test_fields_keep_their_particles_through_the_surface_tension_step_and_resim(tmp_path):
    """Two emitters at 300 K and 350 K in a surface-tension drop (implicit integrator: sorting, split and
    merge every step): each particle keeps its emitter's temperature frame after frame (checked by id),
    and --resim reproduces the checkpoints bit for bit. Inflow emitters filled once at the first frame
    (start_frame = end_frame) carry their fields through pipeline/simulate.py alone."""
    from pipeline import cli
    from test_pipeline_surface_tension import drop_scene

    path = drop_scene(str(tmp_path))
    one = 'mode = "inflow"\nstart_frame = 1001\nend_frame = 1001\n'
    with open(path) as f:
        text = f.read()
    text = text.replace('[[emitter]]\nname = "cube"\nbox = [0.156, 0.156, 0.156, 0.344, 0.344, 0.344]\n',
                        '[[emitter]]\nname = "cold"\nbox = [0.156, 0.156, 0.156, 0.25, 0.344, 0.344]\n'
                        f'temperature = 300.0\n{one}'
                        '[[emitter]]\nname = "hot"\nbox = [0.25, 0.156, 0.156, 0.344, 0.344, 0.344]\n'
                        f'temperature = 350.0\n{one}')
    assert text.count("temperature") == 2
    with open(path, "w") as f:
        f.write(text)
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", path, "--cache", cache, "-q", "--threads", "1"]) == 0
    cps = _checkpoints(cache)
    first = cps[1001]
    T_of = dict(zip(first["ids"].tolist(), first["temperature"].tolist()))
    assert sorted(set(T_of.values())) == [300.0, 350.0]
    hot_x = first["x"][first["temperature"] == 350.0][:, 0]
    assert hot_x.min() > 0.25 - 0.02          # the hot particles are the +x half's
    for f in (1002, 1003):
        a = cps[f]
        assert np.array_equal(a["temperature"], np.array([T_of[i] for i in a["ids"].tolist()])), f
        assert not np.array_equal(a["x"], first["x"])    # the particles moved (and were re-sorted)
    ref = {f: dict(a) for f, a in cps.items()}
    assert cli.main(["bake", path, "--cache", cache, "--frames", "1002-1003", "--resim", "-q", "--threads", "1"]) == 0
    again = _checkpoints(cache)
    assert all(np.array_equal(again[f][k], ref[f][k]) for f in ref for k in ref[f])
