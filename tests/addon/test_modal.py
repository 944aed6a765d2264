"""The modal bake (radiosity.bake with INVOKE_DEFAULT), driven from the test without a window:
the operator delegates to operators.ModalBake, which takes any context and event."""

import threading
import time
from types import SimpleNamespace

import bpy
import numpy as np
import pytest
from radiosity_baker.addon import operators, pipeline
from radiosity_baker.core.model.errors import BakeCancelled, InputError
from radiosity_baker.core.model.scene import Scene
from radiosity_baker.core.pipeline import bake as core_bake

from .conftest import ESC, TIMER, fake_context, run_modal, snapshot_file


def _pixels(img):
    w, h = img.size
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    return px.reshape(h, w, 4)


class _Reports:
    def __init__(self):
        self.lines = []

    def __call__(self, level, text):
        self.lines.append((next(iter(level)), text))

    def of(self, level):
        return [t for lv, t in self.lines if lv == level]


@pytest.fixture
def no_cache(monkeypatch):
    """Every bake from scratch, so two bakes of one scene can be compared exactly."""
    monkeypatch.setattr(pipeline, "session_cache", lambda: None)


@pytest.fixture(autouse=True)
def _no_job_left():
    yield
    job = pipeline.active_job()
    if job is not None:  # a failed test must not block the next one
        job.progress.cancel()
        job.wait(10)
        pipeline.forget_active_job()


def test_modal_bake_shows_progress_and_matches_exec(addon, build, no_cache):
    floor, box, lamp = build.tiny_room(resolution=16)
    assert bpy.ops.radiosity.bake("EXEC_DEFAULT") == {"FINISHED"}
    expected = {o.name: _pixels(o.radiosity.image).copy() for o in (floor, box, lamp)}

    ctx = fake_context()
    reports = _Reports()
    ctl = operators.ModalBake(reports)
    assert ctl.invoke(ctx, None) == {"RUNNING_MODAL"}
    wm = ctx.window_manager
    assert len(wm.timers) == 1 and wm.timers[0].time_step == operators.TIMER_STEP
    assert wm.handlers == [ctl] and wm.began == 1
    assert wm.radiosity.running is True
    # the worker thread is running the core on plain arrays
    assert ctl.job.thread.is_alive() or ctl.job.done
    assert isinstance(ctl.job.prepared.scene, Scene)
    # events other than the timer and Esc pass through: the UI stays usable
    assert ctl.modal(ctx, SimpleNamespace(type="MOUSEMOVE", value="NOTHING")) == {"PASS_THROUGH"}
    assert ctl.modal(ctx, SimpleNamespace(type="ESC", value="RELEASE")) == {"PASS_THROUGH"}

    assert run_modal(ctl, ctx) == {"FINISHED"}
    shown = wm.progress
    assert len(shown) >= 2
    assert np.all(np.diff(shown) >= 0), shown  # monotonic
    assert shown[-1] == 1.0 and ctl.history[-1] == 1.0
    assert 0.0 <= shown[0] < 1.0
    # status text with stage and ETA while running, cleared at the end
    texts = ctx.workspace.texts
    assert texts[-1] is None
    assert any(t and t.startswith("Radiosity bake: ") and "Esc to cancel" in t for t in texts)
    assert any(t and " s left" in t for t in texts[:-1])
    # timer removed, progress ended, panel status reset
    assert wm.removed == wm.timers and wm.ended == 1
    assert wm.radiosity.running is False
    assert pipeline.active_job() is None
    assert reports.of("INFO") == [reports.of("INFO")[0]]
    assert reports.of("INFO")[0].startswith("Baked 3 lightmaps in ")
    for obj in (floor, box, lamp):
        np.testing.assert_array_equal(_pixels(obj.radiosity.image), expected[obj.name])


def _slow_room(build, monkeypatch):
    """The tiny room, with a core that takes long enough to be cancelled in the middle: every
    progress check pauses (the real core still decides where it stops)."""
    build.tiny_room(resolution=16)
    # (a from-scratch bake: an earlier test's bake of the same room in the session cache
    # would re-shade it without a pause)
    pipeline.session_cache().clear()
    real_check = pipeline.ThreadProgress.check

    def slow_check(self, stage, fraction):
        real_check(self, stage, fraction)
        time.sleep(0.15)

    monkeypatch.setattr(pipeline.ThreadProgress, "check", slow_check)


def test_esc_cancels_within_a_second_and_restores_the_file(addon, build, monkeypatch, tmp_path):
    _slow_room(build, monkeypatch)
    bpy.context.scene.radiosity.output_dir = str(tmp_path / "maps")
    before = snapshot_file()
    ctx = fake_context()
    reports = _Reports()
    ctl = operators.ModalBake(reports)
    assert ctl.invoke(ctx, None) == {"RUNNING_MODAL"}
    assert snapshot_file() != before  # Lightmap UVs were added for the bake
    deadline = time.monotonic() + 10
    while ctl.job.progress.read()[1] < 0.05 and time.monotonic() < deadline:
        assert ctl.modal(ctx, TIMER) == {"PASS_THROUGH"}
        time.sleep(0.01)
    assert not ctl.job.done  # mid-bake
    t0 = time.monotonic()
    assert ctl.modal(ctx, ESC) == {"CANCELLED"}
    assert time.monotonic() - t0 < 1.0
    assert snapshot_file() == before
    assert not (tmp_path / "maps").exists()  # the folder the bake made is gone again
    assert reports.of("WARNING") == ["Bake cancelled: the file is as it was before the bake"]
    wm = ctx.window_manager
    assert wm.removed == wm.timers and wm.ended == 1 and ctx.workspace.texts[-1] is None
    assert pipeline.active_job() is None
    # the core itself stops at its next check, within a second
    assert ctl.job.wait(1.0)
    assert isinstance(ctl.job.error, BakeCancelled)
    assert snapshot_file() == before
    # and a new bake can start right away
    assert bpy.ops.radiosity.bake("EXEC_DEFAULT") == {"FINISHED"}


def test_worker_error_is_reported_in_one_line(addon, build, monkeypatch):
    build.tiny_room(resolution=16)
    before = snapshot_file()
    main = threading.get_ident()
    where = []

    def broken(scene, settings, progress=None, cache=None):
        where.append(threading.get_ident())
        progress.check("patches", 0.0)
        raise InputError("the scene exploded\nsecond line never shown")

    monkeypatch.setattr(core_bake, "bake", broken)
    ctx = fake_context()
    reports = _Reports()
    ctl = operators.ModalBake(reports)
    assert ctl.invoke(ctx, None) == {"RUNNING_MODAL"}
    assert run_modal(ctl, ctx) == {"CANCELLED"}
    assert where and where[0] != main  # the core ran on the worker thread
    assert reports.lines == [("ERROR", "the scene exploded")]
    assert snapshot_file() == before
    assert ctx.window_manager.ended == 1 and ctx.window_manager.radiosity.running is False
    assert pipeline.active_job() is None


def test_scene_without_emitters_is_refused_in_one_line_and_restored(addon, build):
    build.link("Floor", build.plane_mesh("F", 1.0))
    props = bpy.context.scene.radiosity
    props.resolution_mode, props.resolution, props.output_dir = "FIXED", 16, ""
    before = snapshot_file()
    ctx = fake_context()
    reports = _Reports()
    ctl = operators.ModalBake(reports)
    # found while reading the scene (main thread), before any worker starts
    assert ctl.invoke(ctx, None) == {"CANCELLED"}
    errors = reports.of("ERROR")
    assert len(errors) == 1 and "no emitters" in errors[0] and "\n" not in errors[0]
    assert snapshot_file() == before
    assert ctx.window_manager.timers == [] and pipeline.active_job() is None


def test_input_errors_before_the_worker_starts(addon, build):
    bpy.context.scene.radiosity.output_dir = ""
    ctx = fake_context()
    reports = _Reports()
    ctl = operators.ModalBake(reports)
    assert ctl.invoke(ctx, None) == {"CANCELLED"}
    assert reports.lines == [
        ("ERROR", "nothing to bake: no visible mesh object has 'Bake Lightmap' enabled")]
    assert ctx.window_manager.timers == [] and pipeline.active_job() is None
    ctl = operators.ModalBake(reports, selected_only=True)
    assert ctl.invoke(ctx, None) == {"CANCELLED"}
    assert reports.lines[-1] == ("ERROR", "Bake Selected: no mesh object is selected")


def test_only_one_bake_at_a_time(addon, build, monkeypatch):
    _slow_room(build, monkeypatch)
    ctx = fake_context()
    first = operators.ModalBake(_Reports())
    assert first.invoke(ctx, None) == {"RUNNING_MODAL"}
    reports = _Reports()
    second = operators.ModalBake(reports)
    assert second.invoke(fake_context(), None) == {"CANCELLED"}
    assert reports.lines == [
        ("ERROR", "a bake is already running: wait for it, or press Esc to cancel it")]
    # a synchronous bake, a clear or a preview are refused too while it runs
    with pytest.raises(RuntimeError, match="a bake is already running"):
        bpy.ops.radiosity.bake("EXEC_DEFAULT")
    with pytest.raises(RuntimeError, match="a bake is running"):
        bpy.ops.radiosity.clear()
    with pytest.raises(RuntimeError, match="a bake is running"):
        bpy.ops.radiosity.preview()
    assert first.modal(ctx, ESC) == {"CANCELLED"}
    assert pipeline.active_job() is None
    assert first.job.wait(2.0)


def test_thread_progress_is_monotonic_with_an_eta():
    now = [10.0]
    p = pipeline.ThreadProgress(clock=lambda: now[0])
    assert p.read() == ("starting", 0.0, None)
    now[0] = 12.0
    p.check("rays", 0.25)
    assert p.read() == ("rays", 0.25, pytest.approx(6.0))  # 2 s for a quarter: 6 s left
    p.update("texels", 0.1)  # never backwards
    assert p.read()[:2] == ("texels", 0.25)
    p.update("texels", float("nan"))
    p.update("texels", 7.0)
    assert p.read()[1] == 1.0 and p.read()[2] == 0.0
    p.cancel()
    with pytest.raises(BakeCancelled, match="bake cancelled during solve"):
        p.check("solve", 1.0)


def test_objects_removed_during_the_bake_end_it_in_one_line(addon, build, monkeypatch):
    _slow_room(build, monkeypatch)
    ctx = fake_context()
    reports = _Reports()
    ctl = operators.ModalBake(reports)
    assert ctl.invoke(ctx, None) == {"RUNNING_MODAL"}
    box = bpy.data.objects["Box"]
    bpy.data.objects.remove(box)  # the UI stays usable: the user deletes a baked object
    assert run_modal(ctl, ctx) == {"CANCELLED"}
    assert reports.lines == [("ERROR", "objects of the bake were removed while it ran (undo, "
                                       "delete or file load): nothing was written, bake again")]
    assert pipeline.active_job() is None and ctx.window_manager.ended == 1
    assert bpy.data.objects["Floor"].radiosity.image is None
