"""`python -m radiosity_baker bake ...` as a subprocess: outputs, report, safety, errors."""

import contextlib
import hashlib
import json
import os
import subprocess
import sys

import bpy
import numpy as np
import pytest
import radiosity_baker
from radiosity_baker.addon import is_registered
from radiosity_baker.core.uv.unwrap import resolution_for_area

from .conftest import emissive_lamp, plane_mesh, principled, tiny_room

HOSTILE = ["../../x", "/abs/name", "CON", "aux.txt", "x" * 300, "Würfel 日本", "a/b", "a_b",
           "A_B", "..", "C:\\evil"]


def run_cli(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "radiosity_baker", *map(str, args)],
        cwd=cwd, capture_output=True, text=True, timeout=600,
    )


def _sha(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


@contextlib.contextmanager
def _building():
    """An empty factory scene with the add-on registered; leaves the registration as it was."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    registered_here = not is_registered()
    if registered_here:
        radiosity_baker.register()
    try:
        yield
    finally:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        if registered_here:
            radiosity_baker.unregister()


def _save(path):
    bpy.ops.wm.save_as_mainfile(filepath=str(path))


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """Two small .blend files baked in one CLI run."""
    root = tmp_path_factory.mktemp("cli")
    scene_blend = root / "scene.blend"
    other_blend = root / "other.blend"
    with _building():
        floor, box, lamp = tiny_room(resolution=16)
        box.radiosity.resolution = 24  # --resolution must win over this
        names = []
        for k, name in enumerate(HOSTILE):
            mesh = plane_mesh(f"HostileMesh{k}", 0.2)
            obj = bpy.data.objects.new(name, mesh)
            bpy.context.scene.collection.objects.link(obj)
            obj.location = (-1.5 + 0.3 * (k % 10), -1.5 + 0.5 * (k // 10), 0.01)
            obj.data.materials.append(principled(f"HostileMat{k}", (0.5, 0.5, 0.5)))
            names.append(obj.name)  # Blender may shorten the 300-character one
        _save(scene_blend)
        topology = {o.name: (len(o.data.vertices), len(o.data.loops), len(o.data.polygons))
                    for o in bpy.data.objects if o.type == "MESH"}
    with _building():
        floor = bpy.data.objects.new("Ground", plane_mesh("GroundMesh", 1.0))
        bpy.context.scene.collection.objects.link(floor)
        emissive_lamp("Sun Lamp", z=1.0, half=0.3, strength=3.0)
        _save(other_blend)

    hashes = {p: _sha(p) for p in (scene_blend, other_blend)}
    out = root / "out"
    proc = run_cli("bake", scene_blend, other_blend, "--out", out, "--preset", "draft",
                   "--resolution", 16, cwd=root)
    return dict(root=root, out=out, proc=proc, names=names, hashes=hashes, topology=topology,
                scene_blend=scene_blend)


def test_cli_succeeds_quietly(baked):
    proc = baked["proc"]
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    summary = [ln for ln in proc.stdout.splitlines() if "lightmaps ->" in ln]
    assert len(summary) == 2
    assert summary[0].startswith("scene.blend: 14 lightmaps")
    assert summary[1].startswith("other.blend: 2 lightmaps")


def test_cli_outputs_stay_inside_and_are_distinct(baked):
    out = baked["out"]
    real_out = os.path.realpath(out)
    files = []
    for dirpath, _dirs, filenames in os.walk(out):
        for f in filenames:
            p = os.path.realpath(os.path.join(dirpath, f))
            assert os.path.commonpath([real_out, p]) == real_out
            files.append(os.path.relpath(p, real_out))
    assert sorted(os.listdir(out)) == ["other", "scene"]
    scene_files = sorted(f for f in files if f.startswith("scene" + os.sep))
    exrs = [f for f in scene_files if f.endswith(".exr")]
    assert len(exrs) == 3 + len(HOSTILE)  # every baked object has its own file
    assert len({f.casefold() for f in exrs}) == len(exrs)
    assert os.path.join("scene", "scene.blend") in scene_files
    assert os.path.join("scene", "report.json") in scene_files
    for f in exrs:
        name = os.path.basename(f)
        assert len(name.encode()) <= 255
        assert not name.startswith(".")
        assert name.split(".")[0].upper() not in {"CON", "AUX", "NUL", "PRN"}
    assert "Würfel 日本.exr" in {os.path.basename(f) for f in exrs}
    # nothing escaped next to the output folder or to the file system root
    assert sorted(os.listdir(baked["root"])) == ["other.blend", "out", "scene.blend"]
    assert not os.path.exists("/abs/name.exr")


def test_cli_report(baked):
    sub = baked["out"] / "scene"
    report = json.loads((sub / "report.json").read_text(encoding="utf-8"))
    for key in ("objects", "timings", "rays", "patches", "solver", "energy", "settings",
                "warnings"):
        assert key in report, key
    assert set(report["objects"]) == set(baked["names"]) | {"Floor", "Box", "Lamp"}
    images = set()
    for name, entry in report["objects"].items():
        assert entry["resolution"] == [16, 16], name  # --resolution beats the object's 24
        assert (sub / entry["image"]).is_file()
        assert not os.path.isabs(entry["image"]) and ".." not in entry["image"].split("/")
        images.add(entry["image"])
        assert entry["triangles"] == (12 if name == "Box" else 2)
    assert len(images) == len(report["objects"])
    assert report["settings"]["preset"] == "draft"
    assert report["patches"] > 0 and report["timings"]["total"] > 0
    other = json.loads((baked["out"] / "other" / "report.json").read_text(encoding="utf-8"))
    assert set(other["objects"]) == {"Ground", "Sun Lamp"}


def test_cli_never_touches_the_input(baked):
    for path, digest in baked["hashes"].items():
        assert _sha(path) == digest
    assert sorted(p.name for p in baked["root"].iterdir()) == ["other.blend", "out",
                                                                "scene.blend"]


def test_cli_blend_copy_has_uvs_and_images(addon, baked):
    sub = baked["out"] / "scene"
    bpy.ops.wm.open_mainfile(filepath=str(sub / "scene.blend"), load_ui=False)
    report = json.loads((sub / "report.json").read_text(encoding="utf-8"))
    for obj in bpy.data.objects:
        if obj.type != "MESH":
            continue
        mesh = obj.data
        counts = (len(mesh.vertices), len(mesh.loops), len(mesh.polygons))
        assert counts == baked["topology"][obj.name]
        assert "Lightmap" in mesh.uv_layers and mesh.uv_layers.active.name == "UVMap"
        img = obj.radiosity.image
        assert img is not None, obj.name
        assert img.filepath.startswith("//")  # relative to the copy
        path = bpy.path.abspath(img.filepath)
        assert os.path.samefile(path, sub / report["objects"][obj.name]["image"])
        assert tuple(img.size) == (16, 16)
        px = np.empty(16 * 16 * 4, np.float32)
        img.pixels.foreach_get(px)
        px = px.reshape(16, 16, 4)
        assert set(np.unique(px[..., 3])) <= {0.0, 1.0} and px[..., 3].max() == 1.0
        assert np.isfinite(px).all()
        if obj.name == "Lamp":
            assert px[px[..., 3] == 1, :3].min() >= 5.0 - 1e-4


def _no_emitter_blend(path):
    with _building():
        obj = bpy.data.objects.new("Floor", plane_mesh("F", 1.0))
        bpy.context.scene.collection.objects.link(obj)
        _save(path)


@pytest.mark.parametrize(
    "case",
    ["missing", "not_blend_content", "wrong_extension", "unknown_object", "both_sizes",
     "no_out", "bad_resolution", "no_command", "no_emitters", "out_is_file"],
)
def test_cli_bad_input_one_line(baked, tmp_path, case):
    blend = baked["scene_blend"]
    out = tmp_path / "o"
    code = 2
    if case == "missing":
        args = ["bake", tmp_path / "nope.blend", "--out", out]
    elif case == "not_blend_content":
        fake = tmp_path / "fake.blend"
        fake.write_text("hello")
        args = ["bake", fake, "--out", out]
    elif case == "wrong_extension":
        fake = tmp_path / "scene.txt"
        fake.write_bytes(open(blend, "rb").read())
        args = ["bake", fake, "--out", out]
    elif case == "unknown_object":
        args = ["bake", blend, "--out", out, "--objects", "Floor", "NoSuchThing"]
    elif case == "both_sizes":
        args = ["bake", blend, "--out", out, "--resolution", 16, "--texels-per-meter", 3]
    elif case == "no_out":
        args = ["bake", blend]
    elif case == "bad_resolution":
        args = ["bake", blend, "--out", out, "--resolution", "abc"]
    elif case == "no_command":
        args = []
    elif case == "no_emitters":
        dark = tmp_path / "dark.blend"
        _no_emitter_blend(dark)
        args = ["bake", dark, "--out", out, "--resolution", 16]
        code = 1
    elif case == "out_is_file":
        (tmp_path / "o").write_text("x")
        args = ["bake", blend, "--out", out]
    proc = run_cli(*args, cwd=tmp_path)
    assert proc.returncode == code, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("radiosity_baker: error: ")
    assert "Traceback" not in proc.stderr + proc.stdout
    if case == "unknown_object":
        assert "NoSuchThing" in lines[0]
    if case == "no_emitters":
        assert "emitter" in lines[0]


def test_sanitised_names_unit():
    from radiosity_baker.addon.paths import sanitize_stem, unique_file_names

    names = unique_file_names(HOSTILE + ["", ".hidden", "nul", "LPT1.x"])
    assert len({n.casefold() for n in names}) == len(names)
    for n in names:
        assert "/" not in n and "\\" not in n and ":" not in n
        assert not n.startswith(".") and n.endswith(".exr")
        assert len(n.encode("utf-8")) <= 255
        assert n.split(".")[0].upper() not in {"CON", "AUX", "NUL", "LPT1"}
    assert sanitize_stem("Würfel 日本") == "Würfel 日本"
    assert len(sanitize_stem("é" * 200).encode("utf-8")) <= 120


def test_cli_density_objects_and_mode(baked, tmp_path):
    other = baked["root"] / "other.blend"
    out = tmp_path / "dens"
    proc = run_cli("bake", other, "--out", out, "--preset", "draft", "--texels-per-meter", 8,
                   "--objects", "Ground", "--mode", "irradiance", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / "other" / "report.json").read_text(encoding="utf-8"))
    assert list(report["objects"]) == ["Ground"]  # the lamp only emits and occludes
    side = resolution_for_area(4.0, 8.0)  # the ground is 2 m x 2 m
    assert report["objects"]["Ground"]["resolution"] == [side, side]
    assert report["settings"]["mode"] == "irradiance"
    assert sorted(os.listdir(out / "other")) == ["Ground.exr", "other.blend", "report.json"]


def test_cli_texel_budget_sets_the_density_of_a_large_scene(tmp_path):
    level = tmp_path / "level.blend"
    with _building():
        ground = bpy.data.objects.new("Ground", plane_mesh("GroundMesh", 30.0))  # 3,600 m^2
        bpy.context.scene.collection.objects.link(ground)
        emissive_lamp("Lamp", z=3.0, half=1.0, strength=3.0)
        props = bpy.context.scene.radiosity
        assert props.resolution_mode == "AUTO" and props.texel_budget == 1_000_000
        props.texels_per_meter = 32.0
        _save(level)
    out = tmp_path / "out"
    proc = run_cli("bake", level, "--out", out, "--preset", "draft", "--objects", "Ground",
                   "--texel-budget", "4e4", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / "level" / "report.json").read_text(encoding="utf-8"))
    density = (0.7 * 4e4 / 3600.0) ** 0.5  # 2.79 texels/m instead of 32
    side = resolution_for_area(3600.0, density)
    assert report["objects"]["Ground"]["resolution"] == [side, side]
    assert report["lightmap_size"] == {
        "mode": "auto", "texels_per_meter": pytest.approx(density, abs=1e-4),
        "texel_budget": 40000, "object_cap": 200, "texels": side * side,
    }
    assert side * side == pytest.approx(4e4, rel=0.05)


def test_cli_tests_leave_the_addon_unregistered(baked):
    assert not is_registered()
