"""What a user sees when a bake fails: a numerical failure inside a step (retried at dt/2, then exit 3
with the frames before it surfaced and exported) and a bug anywhere in a bake (exit 1, one message
naming the stage and frame, the traceback in ``CACHE/logs/``, a cache that ``marangoni info`` reads).
Failures are injected into the real code paths with ``monkeypatch``; the files are real bakes."""
from __future__ import annotations

import glob
import json
import os

import numpy as np
import pytest
from pxr import Usd

from pipeline import cli, simulate, stages
from solver.integrators import explicit, implicit
from solver.state import GridSpec, Material, Model, Particles

SCENE = """
[scene]
name = "fail"
frames = "1001-1004"
integrator = "{integrator}"

[domain]
lo = [0, 0, 0]
hi = [0.4, 0.4, 0.4]
dx = 0.04

[solver]
dt_max = 0.01

[[emitter]]
name = "block"
box = [0.1, 0.1, 0.1, 0.22, 0.22, 0.3]

[surface]
voxel_scale = 0.5
"""


def scene_file(tmp_path, integrator="implicit"):
    path = tmp_path / "fail.toml"
    path.write_text(SCENE.format(integrator=integrator))
    return str(path)


def exported_frames(cache):
    stage = Usd.Stage.Open(os.path.join(cache, "fail.usda"))
    return int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode())


def test_a_singular_block_is_retried_then_stops_with_exit_3_and_keeps_earlier_frames(tmp_path, monkeypatch,
                                                                                      capsys):
    """A singular node block of the Hessian diagonal from t = 0.05 s on (frame 1003 starts at 1/12 s
    and frame 1002 ends at 1/24 s): every step from then fails, is retried at dt/2 up to max_retries,
    and the bake stops in frame 1003 with exit 3; frames 1001-1002 are surfaced and exported."""
    real = implicit.Problem.block_diag
    t_fail = 0.05

    def singular(self):
        D = real(self)
        if self.t >= t_fail:
            D[0] = 0.0
        return D

    monkeypatch.setattr(implicit.Problem, "block_diag", singular)
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", scene_file(tmp_path), "--cache", cache, "--threads", "1"]) == 3
    err = capsys.readouterr().err
    assert "Traceback" not in err
    msg = [ln for ln in err.splitlines() if "ERROR" in ln][-1]
    # the frame, the time, the step size and what failed
    assert "simulate frame 1003" in msg and "failed 9 times in a row" in msg and "at t = 0.0" in msg
    assert "dt = " in msg and "singular or non-finite block" in msg and "grid node" in msg
    retries = [ln for ln in err.splitlines() if "retrying with dt/2" in ln]
    assert len(retries) == 8 and all("singular" in ln for ln in retries)   # the 9th failure stops
    assert exported_frames(cache) == (1001, 1002)
    assert len(glob.glob(os.path.join(cache, "surface", "*", "surface.100[12].vdb"))) == 2
    assert cli.main(["info", cache]) == 0
    out = capsys.readouterr().out
    assert "simulate" in out and "frames 1001-1002" in out


def test_a_nan_produced_inside_a_step_is_retried_from_the_state_before_it():
    """The driver restores the state of a step that produced a NaN and retries it at dt/2: the run
    then equals one whose steps were half as long (same bits; over 8 ms the four 2 ms steps after the
    failure land on t1 before the halved cap grows back, after solver.integrators.stepping.GROW_AFTER
    good steps), and the event names the failure."""
    grid = GridSpec.box((0.0, 0.0), (1.0, 1.0), 0.05)
    g = np.stack(np.meshgrid(np.arange(0.3, 0.6, 0.025), np.arange(0.2, 0.5, 0.025)), -1).reshape(-1, 2)
    model = Model(grid, materials=(Material(bulk=1e4),), dt_max=4e-3)
    real = explicit.core
    calls = {"n": 0}

    def poisoned(m, p, dt, t, ws, terms=()):
        calls["n"] += 1
        real(m, p, dt, t, ws, terms)
        if calls["n"] == 1:
            p.v[3, 0] = np.nan

    a = Particles.create(g.copy(), 1000.0, vol0=0.025 ** 2)
    b = a.copy()
    import solver.integrators.explicit as ex
    ex.core, saved = poisoned, ex.core
    try:
        st = explicit.advance(model, a, 0.0, 0.008)
    finally:
        ex.core = saved
    ev = [e for e in st.events if e["event"] == "retry"]
    assert st.retries == 1 and "non-finite position or velocity of 1 particle(s)" in ev[0]["reason"]
    assert np.isfinite(a.v).all() and st.dt_max_used <= 0.5 * ev[0]["dt"] * (1 + 1e-12)
    ref = explicit.advance(Model(grid, materials=(Material(bulk=1e4),), dt_max=0.5 * ev[0]["dt"]), b, 0.0, 0.008)
    assert ref.steps == st.steps
    np.testing.assert_array_equal(a.x, b.x)


@pytest.mark.parametrize("stage", ["simulate", "surface", "export"])
def test_an_unexpected_exception_gives_exit_1_a_message_a_log_and_a_readable_cache(tmp_path, monkeypatch,
                                                                                     capsys, stage):
    def boom_at_1003(real, frame_of):
        def f(*a, **k):
            if frame_of(*a, **k) == 1003:
                raise KeyError("injected bug")
            return real(*a, **k)
        return f

    if stage == "simulate":   # a bug while preparing frame 1003's model
        state = {"f": 1001}
        real_build = simulate.build_model

        def build(scene, desc, col):
            state["f"] += 1
            if state["f"] == 1003:
                raise KeyError("injected bug")
            return real_build(scene, desc, col)
        monkeypatch.setattr(simulate, "build_model", build)
    elif stage == "surface":
        monkeypatch.setattr(stages, "run_frame_job", boom_at_1003(
            stages.run_frame_job, lambda job: job.frame if job.kind == "surface" else None))
    else:
        real_points = stages.usd_export.write_points
        monkeypatch.setattr(stages.usd_export, "write_points", boom_at_1003(real_points, lambda path, frame, *a: frame))
    cache = str(tmp_path / "cache")
    assert cli.main(["bake", scene_file(tmp_path), "--cache", cache, "--threads", "1"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    msg = [ln for ln in err.splitlines() if "ERROR" in ln][-1]
    assert f"internal error in stage {stage}, frame 1003: KeyError: 'injected bug'" in msg
    logs = glob.glob(os.path.join(cache, "logs", "crash-*.log"))
    assert len(logs) == 1 and logs[0] in msg
    text = open(logs[0]).read()
    assert "Traceback" in text and "injected bug" in text and f"stage {stage}, frame 1003" in text
    doc = json.load(open(os.path.join(cache, "bake.json")))
    assert set(doc["keys"]) == set(stages.STAGES)
    assert cli.main(["info", cache]) == 0
    out = capsys.readouterr().out
    if stage == "simulate":   # frames simulated before the bug are surfaced and exported
        assert "frames 1001-1002" in out and exported_frames(cache) == (1001, 1002)
    # with -v the traceback is on the terminal too
    if stage == "surface":
        assert cli.main(["bake", scene_file(tmp_path), "--cache", cache, "--threads", "1", "-v"]) == 1
        assert "Traceback" in capsys.readouterr().err


def test_a_bug_outside_the_stages_still_gives_one_line_and_a_log(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cli, "cmd_info", lambda args: 1 / 0)
    assert cli.main(["info", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and "ZeroDivisionError: division by zero" in err and "crash-" in err
    path = err.split("the full traceback is in ")[1].split(" (please")[0]
    assert "Traceback" in open(path).read()
    os.unlink(path)
