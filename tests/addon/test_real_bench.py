"""The real-scene benchmark's pieces (bench/real_scenes.py, bench/real.py) on tiny inputs.

The scene builder runs on a synthetic OBJ room this test writes itself (in centimetres, one
texture present and one missing) committed to a throw-away git repository standing in for a
fetched snapshot; the figures are checked against the room's closed-form area and counts.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import bpy
import numpy as np
import pytest
from mathutils import Vector

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bench"))

import real  # noqa: E402
import real_scenes  # noqa: E402
import speed  # noqa: E402

# floor 10 m x 8 m at y = 0 (OBJ: y up), four 3 m walls facing in, no ceiling; in centimetres
W, D, H = 1000.0, 800.0, 300.0
OBJ = f"""mtllib room.mtl
v 0 0 0
v {W} 0 0
v {W} 0 {D}
v 0 0 {D}
v 0 {H} 0
v {W} {H} 0
v {W} {H} {D}
v 0 {H} {D}
vt 0 0
vt 1 0
vt 1 1
vt 0 1
usemtl floor
f 1/1 4/4 3/3 2/2
usemtl wall
f 1/1 2/2 6/3 5/4
f 2/1 3/2 7/3 6/4
f 3/1 4/2 8/3 7/4
f 4/1 1/2 5/3 8/4
"""
MTL = """newmtl floor
Kd 0.5 0.5 0.5
map_Kd tex/floor.png

newmtl wall
Kd 0.7 0.6 0.5
map_Kd packages/missing/wall.jpg
"""


def _git(cwd, *args):
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True,
                          text=True).stdout.strip()


@pytest.fixture
def snapshot(tmp_path):
    """A git repository "test/room" under ``tmp_path / "snaps"`` holding the room; returns
    (snapshots folder, Source)."""
    from PIL import Image

    repo = tmp_path / "snaps" / "test+room"
    (repo / "models" / "tex").mkdir(parents=True)
    (repo / "models" / "room.obj").write_text(OBJ)
    (repo / "models" / "room.mtl").write_text(MTL)
    Image.new("RGB", (4, 4), (128, 64, 32)).save(repo / "models" / "tex" / "floor.png")
    (repo / "LICENCE.txt").write_text("test data\n")
    _git(repo, "init", "-q")
    _git(repo, "add", ".")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "room")
    commit = _git(repo, "rev-parse", "HEAD")
    src = real_scenes.Source(repo="test/room", commit=commit, path="models/room.obj",
                             licence="test", kind="obj", scale=0.01, extra=("LICENCE.txt",))
    return tmp_path / "snaps", src


def test_build_scene_from_snapshot(snapshot, tmp_path):
    snaps, src = snapshot
    out = tmp_path / "corpus"
    entry = real_scenes.build_scene("room", src, str(snaps), str(out))
    assert entry["missing_files"] == ["models/packages/missing/wall.jpg"]
    assert "LICENCE.txt" in entry["copied_files"]
    w, d, h = W / 100, D / 100, H / 100
    for variant in ("sun", "emissive"):
        info = entry["variants"][variant]
        assert info["triangles"] == 10
        assert info["meshes"] == 1 and info["materials"] == 2 and info["images"] == 1
        assert info["area_m2"] == pytest.approx(w * d + 2 * (w + d) * h, rel=1e-6)
        assert len(info["removed_textures"]) == 1
        assert info["removed_textures"][0].endswith("packages/missing/wall.jpg")
    try:
        # sun + sky: one sun of the documented strength, the uniform sky colour
        bpy.ops.wm.open_mainfile(filepath=str(out / "room_sun.blend"))
        lights = [ob for ob in bpy.data.objects if ob.type == "LIGHT"]
        assert len(lights) == 1 and lights[0].data.type == "SUN"
        assert lights[0].data.energy == pytest.approx(real_scenes.SUN_STRENGTH)
        # the sun points down at the documented elevation
        direction = -(lights[0].matrix_world.to_3x3() @ Vector((0.0, 0.0, 1.0)))
        assert math.degrees(math.asin(-direction.z)) == pytest.approx(
            real_scenes.SUN_ELEVATION, abs=1e-3)
        bg = bpy.context.scene.world.node_tree.nodes["Background"]
        assert tuple(bg.inputs["Color"].default_value)[:3] == pytest.approx(
            real_scenes.SKY_COLOUR)
        # the floor's texture is packed, the wall's missing one is gone (no magenta)
        assert [img.packed_file is not None for img in bpy.data.images] == [True]
        wall = bpy.data.materials["wall"]
        assert not [n for n in wall.node_tree.nodes if n.type == "TEX_IMAGE"]
        # metres, z up: the floor spans 10 x 8 m at z = 0, the walls reach 3 m
        room = next(ob for ob in bpy.data.objects if ob.type == "MESH")
        co = np.array([v.co[:] for v in room.data.vertices])
        assert np.ptp(co, axis=0) == pytest.approx([w, d, h])  # OBJ y up -> Blender z up
        assert co[:, 2].min() == pytest.approx(0.0, abs=1e-6)
        assert co[:, 2].max() == pytest.approx(h)

        # emissive only: black world, no lights, 9 panels 2.5 m over the floor, facing down
        bpy.ops.wm.open_mainfile(filepath=str(out / "room_emissive.blend"))
        assert not [ob for ob in bpy.data.objects if ob.type == "LIGHT"]
        bg = bpy.context.scene.world.node_tree.nodes["Background"]
        assert tuple(bg.inputs["Color"].default_value)[:3] == (0.0, 0.0, 0.0)
        panels = [ob for ob in bpy.data.objects if ob.name.startswith("Panel_")]
        assert len(panels) == 9 == entry["variants"]["emissive"]["panels"]
        for ob in panels:
            me = ob.data
            assert me.polygons[0].normal.z == pytest.approx(-1.0)
            assert me.polygons[0].area == pytest.approx(real_scenes.PANEL_SIZE ** 2)
            assert all(v.co.z == pytest.approx(2.5) for v in me.vertices)
        assert bpy.context.scene.camera is not None
    finally:
        bpy.ops.wm.read_factory_settings(use_empty=True)


def test_missing_model_is_a_build_error(snapshot, tmp_path):
    snaps, src = snapshot
    bad = real_scenes.Source(**{**src.__dict__, "path": "models/none.obj"})
    with pytest.raises(real_scenes.BuildError, match="has no models/none.obj"):
        real_scenes.build_scene("none", bad, str(snaps), str(tmp_path / "c"))
    with pytest.raises(real_scenes.BuildError, match="no snapshot of nobody/x"):
        real_scenes.git_dir(str(snaps), "nobody/x")


def test_panel_positions_free_height():
    """A floor at z = 0 everywhere; the ceiling at 3 m over x < 5 and at 1 m elsewhere: panels
    hang at half the free height (1.5 m) where that is at least 0.8 m, none under the 1 m
    ceiling (0.5 m)."""
    def cast(origin, direction):
        x = origin[0]
        if direction[2] < 0:
            return True, (x, origin[1], 0.0), (0.0, 0.0, 1.0)
        ceiling = 3.0 if x < 5.0 else 1.0
        return True, (x, origin[1], ceiling), (0.0, 0.0, -1.0)

    got = real_scenes.panel_positions(cast, (0.0, 0.0, 0.0), (10.0, 10.0, 3.0))
    xs = sorted({p[0] for p in got})
    assert xs == pytest.approx([2.0])  # the grid's x = 2, 5, 8: only 2 lies under 3 m
    assert len(got) == 3 and all(p[2] == pytest.approx(1.5) for p in got)


def test_auto_scale():
    """Unknown units: over 300 units long is centimetres, else metres."""
    assert real_scenes.auto_scale((0, 0, 0), (3500.0, 1500.0, 1500.0)) == 0.01
    assert real_scenes.auto_scale((-17, -8, 0), (18.0, 8.0, 15.0)) == 1.0


def test_report_summary():
    report = {"objects": {"a": {"resolution": [64, 32], "triangles": 10},
                          "b": {"resolution": [16, 16], "triangles": 2}},
              "rays": {"total": 12345, "texels": 100}, "patches": 7,
              "solver": {"method": "dense"}, "timings": {"pipeline": 1.5},
              "warnings": ["x"]}
    s = real.report_summary(report)
    assert s["texels"] == 64 * 32 + 16 * 16 and s["lightmaps"] == 2
    assert s["rays"] == 12345 and s["triangles"] == 12 and s["max_resolution"] == 64
    assert s["solver"] == "dense" and s["warnings"] == 1
    assert real.row_args("defaults", 2) == []
    assert real.row_args("density", 2.5) == ["--texels-per-meter", "2.5"]


def test_object_errors_split_the_pooled_error():
    # two objects against a noise-free reference (both bakes equal): one 10 % bright all
    # over, one exact; the bright one holds all the squared error, and its mean shows the bias
    ref = {"a": np.ones((4, 4, 4), np.float32), "b": np.ones((2, 8, 4), np.float32)}
    ours = {"a": ref["a"].copy(), "b": ref["b"].copy()}
    ours["a"][..., :3] *= 1.1
    mask = {n: np.ones(v.shape[:2], bool) for n, v in ref.items()}
    pooled, per = speed.score({"ours": ours}, {}, ref, ref, mask)
    obj = real.object_errors(ours, ref, ref, mask, per["ours"], pooled["ours"])
    assert obj["a"]["share_err2"] == pytest.approx(1.0) and obj["b"]["share_err2"] == 0.0
    assert obj["a"]["relative_rmse"] == pytest.approx(0.1, rel=1e-5)
    assert obj["a"]["mean_ratio"] == pytest.approx(1.1, rel=1e-6)
    assert obj["b"]["mean_ratio"] == 1.0 and obj["a"]["n_texels"] == 16
    rows = [{"scene": "s", "row": "defaults", "status": "ok",
             "cycles": {"status": "ok", "objects": obj, "relative_rmse": 0.07,
                        "upper_bound": 0.07, "ref_noise_relative": 0.0, "ladder": [],
                        "crossover": {"lower_bound": False, "cycles_seconds": 1.0,
                                      "speedup": 1.0}}}]
    md = real.markdown(rows, {"machine": "m", "rows": ["defaults"], "timeout": 60})
    assert "| s | defaults | a | 16 | 10.00 | 100.0 % | 1.100 |" in md


def test_hidden_ring_is_the_neighbours_of_hidden_texels():
    hidden = np.zeros((6, 7), bool)
    hidden[2:4, 3] = True
    ring = real.hidden_ring(hidden, 1)
    want = np.zeros((6, 7), bool)
    want[1:5, 2:5] = True
    want[2:4, 3] = False
    assert np.array_equal(ring, want)
    assert not (ring & hidden).any()
    assert real.hidden_ring(hidden, 0).sum() == 0
    assert real.hidden_ring(np.zeros((3, 3), bool), 1).sum() == 0


def test_log_progress(tmp_path):
    log = tmp_path / "ours.log"
    log.write_text("\n".join([
        "00:01.3  blend | Read blend",
        json.dumps({"event": "start", "file": "x.blend", "index": 1, "count": 1}),
        json.dumps({"event": "progress", "file": "x.blend", "stage": "rays", "fraction": 0.2,
                    "elapsed": 10.0}),
        json.dumps({"event": "progress", "file": "x.blend", "stage": "solve", "fraction": 0.5,
                    "elapsed": 30.0}),
        "{not json",
        json.dumps({"event": "error", "file": "x.blend", "message": "boom", "code": 1}),
    ]))
    got = real.log_progress(str(log))
    assert got == {"last_progress": {"stage": "solve", "fraction": 0.5, "elapsed": 30.0},
                   "error_message": "boom"}
    assert real.log_progress(str(tmp_path / "none.log")) == {"last_progress": None,
                                                              "error_message": None}


def test_run_child_timeout(tmp_path):
    t0 = time.perf_counter()
    with pytest.raises(speed.BenchTimeout, match="timed out after 1 s"):
        speed.run_child([sys.executable, "-c", "import time; time.sleep(60)"],
                        str(tmp_path / "log"), timeout=1.0)
    assert time.perf_counter() - t0 < 20


def test_failed_bake_is_a_row(tmp_path):
    """A scene without emitters: our CLI exits 1 with its one-line error; the row records it."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    try:
        me = bpy.data.meshes.new("plane")
        me.from_pydata([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], [], [(0, 1, 2, 3)])
        bpy.context.scene.collection.objects.link(bpy.data.objects.new("plane", me))
        bpy.context.scene.world = None
        blend = tmp_path / "dark.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    finally:
        bpy.ops.wm.read_factory_settings(use_empty=True)
    args = SimpleNamespace(density=4.0, timeout=300.0, no_cycles=True)
    row = real.bench_row(str(blend), "density", args, str(tmp_path))
    assert row["status"] == "failed" and "no emitters" in row["message"], row
    assert row["cli_args"] == ["--texels-per-meter", "4"]
    md = real.markdown([row], {"density": 4.0, "ref_samples": 8, "samples": [4],
                               "timeout": 300.0, "cycles_timeout": 300.0, "machine": "x"})
    assert "| dark | density 4 | failed |" in md and "no emitters" in md


def test_combine_runs(tmp_path):
    """Rows of two runs merge into one table; a later run's row replaces the same row."""
    settings = {"density": 8.0, "ref_samples": 64, "samples": [8, 32], "timeout": 600.0,
                "cycles_timeout": 600.0, "machine": "x"}
    a = {"settings": settings, "rows": [
        {"scene": "s1", "row": "defaults", "status": "timeout", "seconds": 600.0,
         "peak_mib": 900.0, "message": "timed out after 600 s (killed)"}]}
    b = {"settings": settings, "rows": [
        {"scene": "s1", "row": "defaults", "status": "failed", "message": "xatlas could not"},
        {"scene": "s2", "row": "density 8", "status": "ok", "seconds": 12.0, "peak_mib": 50.0,
         "lightmaps": 2, "texels": 4096, "rays": 99}]}
    paths = []
    for name, data in (("a.json", a), ("b.json", b)):
        (tmp_path / name).write_text(json.dumps(data))
        paths.append(str(tmp_path / name))
    assert real.main(["--combine", *paths, "--out", str(tmp_path / "out")]) == 0
    md = (tmp_path / "out" / "real.md").read_text()
    assert "| s1 | defaults | failed |" in md and "timed out" not in md
    assert "| s2 | density 8 | ok | 12 | 50 | 2 / 4,096 | 99 |" in md
    assert (tmp_path / "out" / "real.png").stat().st_size > 0
    data = json.loads((tmp_path / "out" / "real.json").read_text())
    assert len(data["rows"]) == 2 and len(data["settings"]["runs"]) == 2


def test_cached_masks_are_made_again_when_the_hidden_test_changed(tmp_path, monkeypatch):
    # masks cached by another version of the hidden test would score texels the bake fills
    # from their neighbours as baked: a report whose hidden count differs makes them again
    shape = (4, 4)
    old = np.zeros(shape, bool)
    old[0, :3] = True
    np.savez(tmp_path / "masks_k.npz", **{"emitting|A": np.zeros(shape, bool),
                                          "hidden|A": old, "coincident|A": np.zeros(shape, bool)})
    new = np.zeros(shape, bool)
    new[0, :2] = True
    calls = []

    def baker_masks(names, res_of):
        calls.append(names)
        return ({"A": np.zeros(shape, bool)}, {"A": new}, {"A": np.zeros(shape, bool)})

    monkeypatch.setattr(speed, "baker_masks", baker_masks)
    kept = real.cached_masks(["A"], {"A": shape}, str(tmp_path), "k", {"A": 3})
    assert not calls and int(kept[1]["A"].sum()) == 3
    made = real.cached_masks(["A"], {"A": shape}, str(tmp_path), "k", {"A": 2})
    assert calls == [["A"]] and np.array_equal(made[1]["A"], new)
    again = real.cached_masks(["A"], {"A": shape}, str(tmp_path), "k", {"A": 2})
    assert len(calls) == 1 and np.array_equal(again[1]["A"], new)
