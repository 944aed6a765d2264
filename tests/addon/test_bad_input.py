"""Bad input through bpy.ops.radiosity.bake() and the command line: a correct bake with a
warning naming the object and a count, or a clear one-line error; never a traceback, never a
half-changed file."""

import hashlib
import math
import os
import stat

import bpy
import numpy as np
import pytest
from radiosity_baker.addon import cli, operators, pipeline
from radiosity_baker.addon.blender import images
from radiosity_baker.core.pipeline import bake as core_bake
from radiosity_baker.core.pipeline import patch_stages

from ..support import cycles_ref
from .conftest import files_under, snapshot_file

NAN, INF = float("nan"), float("inf")


def _pixels(img):
    w, h = img.size
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    return px.reshape(h, w, 4)


def _covered(img):
    px = _pixels(img)
    return px[px[..., 3] == 1, :3]


def _bake_ok(capfd):
    """Run the operator, expect FINISHED; return the warnings it reported."""
    capfd.readouterr()
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    out = capfd.readouterr()
    text = out.out + out.err
    assert "Traceback" not in text
    return [ln[len("Warning: "):] for ln in text.splitlines() if ln.startswith("Warning: ")]


def _bake_error(match):
    """Run the operator, expect a CANCELLED bake with an ERROR report matching ``match``."""
    # in background mode an ERROR report of a CANCELLED operator surfaces as RuntimeError
    with pytest.raises(RuntimeError, match=match) as err:
        bpy.ops.radiosity.bake()
    message = str(err.value).strip()
    assert message.startswith("Error: ") and "\n" not in message and "Traceback" not in message
    return message


def _sha(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


# --------------------------------------------------------------------------------------------
# nothing to bake, nothing to light


def test_empty_scene_is_a_clear_error(addon):
    before = snapshot_file()
    _bake_error("nothing to bake: no visible mesh object")
    assert snapshot_file() == before


def test_only_non_meshes_is_a_clear_error(addon):
    light = bpy.data.objects.new("Bulb", bpy.data.lights.new("Bulb", "POINT"))
    bpy.context.scene.collection.objects.link(light)
    text = bpy.data.objects.new("Text", bpy.data.curves.new("Text", "FONT"))
    bpy.context.scene.collection.objects.link(text)
    _bake_error("nothing to bake")


def test_no_emitters_no_lights_leaves_no_uv_layer(addon, build):
    floor = build.link("Floor", build.plane_mesh("FloorMesh", 1.0))
    box = build.link("Box", build.cube_mesh("BoxMesh", 0.3), (0, 0, 0.3))
    props = bpy.context.scene.radiosity
    props.preset, props.resolution_mode, props.resolution, props.output_dir = (
        "draft", "FIXED", 16, "")
    before = snapshot_file()
    _bake_error("no emitters")
    # the Lightmap layers made before the emitters were checked are gone again
    assert snapshot_file() == before
    assert [u.name for u in floor.data.uv_layers] == ["UVMap"]
    assert [u.name for u in box.data.uv_layers] == ["UVMap"]


# --------------------------------------------------------------------------------------------
# broken geometry


def test_object_without_faces_is_skipped_with_a_warning(addon, build, capfd):
    build.tiny_room(resolution=16)
    mesh = bpy.data.meshes.new("WireMesh")
    mesh.from_pydata([(0, 0, 1), (1, 0, 1), (1, 1, 1)], [(0, 1), (1, 2)], [])
    wire = build.link("Wire", mesh)
    warnings = _bake_ok(capfd)
    assert "object 'Wire' has no faces after its modifiers: skipped" in warnings
    assert wire.radiosity.image is None
    assert len(mesh.uv_layers) == 0
    assert bpy.data.objects["Floor"].radiosity.image is not None


def test_charts_that_do_not_fit_grow_the_lightmap_with_a_warning(addon, build, capfd):
    floor, cube, _ = build.tiny_room(resolution=8)  # six charts and their padding need more
    warnings = _bake_ok(capfd)
    grown = [w for w in warnings if w.startswith("BoxMesh: ") and "grown to" in w]
    assert len(grown) == 1, warnings
    side = int(grown[0].split("grown to ")[1].split(" x ")[0])
    assert 8 < side <= 64
    assert tuple(cube.radiosity.image.size) == (side, side)
    assert tuple(floor.radiosity.image.size) == (8, 8)  # the floor's one chart fits
    # every triangle of the cube is covered by texels of its own lightmap, charts apart
    uv = np.empty(len(cube.data.loops) * 2, np.float32)
    cube.data.uv_layers["Lightmap"].uv.foreach_get("vector", uv)
    assert uv.min() >= 0.0 and uv.max() <= 1.0
    px = _pixels(cube.radiosity.image)
    assert (px[..., 3] == 1).sum() >= 6  # at least a texel per face
    lit = (px[px[..., 3] == 1, :3] > 0).all(axis=1)
    assert np.isfinite(px).all() and lit.mean() > 0.6  # all but the face on the floor


def test_only_faceless_objects_is_a_clear_error(addon, build):
    mesh = bpy.data.meshes.new("WireMesh")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0)], [(0, 1)], [])
    build.link("Wire", mesh)
    bpy.context.scene.radiosity.output_dir = ""
    _bake_error("the objects to bake have no faces")


def test_degenerate_faces_and_duplicate_vertices(addon, build, capfd):
    build.tiny_room(resolution=16)
    verts = [
        (0, 0, 0), (1, 0, 0), (2, 0, 0),  # collinear triangle
        (0, 0, 0.5), (0, 0, 0.5), (0, 0, 0.5),  # all corners at one point
        # a good quad whose corners are duplicated (unwelded) vertices of a second quad
        (-1, -1, 0.2), (-0.5, -1, 0.2), (-0.5, -0.5, 0.2), (-1, -0.5, 0.2),
        (-1, -1, 0.2), (-0.5, -1, 0.2), (-0.5, -0.5, 0.2), (-1, -0.5, 0.2),
    ]
    faces = [(0, 1, 2), (3, 4, 5), (6, 7, 8, 9), (10, 11, 12, 13)]
    obj = build.link("Degen", build.make_mesh("DegenMesh", verts, faces), (0, 0, 0.1))
    warnings = _bake_ok(capfd)
    assert "Degen: 2 degenerate or non-finite triangles skipped" in warnings
    assert any(w.startswith("DegenMesh: ") and "2 degenerate (zero-area) triangles" in w
               for w in warnings)
    texels = _covered(obj.radiosity.image)
    assert len(texels) > 0 and np.isfinite(texels).all() and texels.max() > 0


@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_nan_and_inf_coordinates_are_skipped_with_a_warning(addon, build, capfd, bad):
    build.tiny_room(resolution=16)
    props = bpy.context.scene.radiosity
    props.resolution_mode, props.texels_per_meter = "DENSITY", 4.0  # areas with NaN in them
    verts = [(0, 0, 0), (0.5, 0, 0), (0.5, 0.5, 0), (0, 0.5, 0), (bad, 0, 1), (2, 0, 1),
             (2, 2, 1)]
    part = build.link("Part", build.make_mesh("PartMesh", verts, [(0, 1, 2, 3), (4, 5, 6)]),
                      (1, 1, 0.2))
    broken = build.link("Broken", build.make_mesh("BrokenMesh", [(bad, 0, 0), (1, bad, 0),
                                                                  (1, 1, 0)], [(0, 1, 2)]))
    warnings = _bake_ok(capfd)
    assert ("object 'Part': 1 of its 3 triangles have NaN or infinite coordinates: skipped"
            in warnings)
    assert ("object 'Broken': 1 of its 1 triangles have NaN or infinite coordinates: the object "
            "is skipped" in warnings)
    assert broken.radiosity.image is None and "Lightmap" not in broken.data.uv_layers
    for name in ("Part", "Floor", "Box", "Lamp"):
        px = _pixels(bpy.data.objects[name].radiosity.image)
        assert np.isfinite(px).all(), name
    assert _covered(part.radiosity.image).max() > 0


def test_colours_out_of_range_are_clamped_with_a_warning(addon, build, capfd):
    floor, box, lamp = build.tiny_room(resolution=16)
    # Blender clamps colour sockets at 0 but not above 1; strengths may be negative
    floor.data.materials.append(build.principled("Hot", (3.0, 0.0, 0.5)))
    dark = build.link("Dark", build.plane_mesh("DarkMesh", 0.3), (1.2, 1.2, 0.01))
    dark.data.materials.append(build.shader("Neg", "ShaderNodeEmission", Strength=-4.0))
    box.data.materials.append(build.shader("Sink", "ShaderNodeBsdfDiffuse",
                                           Color=(2.0, 0.5, 0.5, 1.0)))
    warnings = _bake_ok(capfd)
    assert ("object 'Floor': 2 triangles have a diffuse colour outside [0, 1]: clamped to "
            "[0, 1]" in warnings)
    assert ("object 'Box': 12 triangles have a diffuse colour outside [0, 1]: clamped to "
            "[0, 1]" in warnings)
    assert "object 'Dark': 2 triangles have a negative or non-finite emission: clamped to 0" \
        in warnings
    fl = _covered(floor.radiosity.image)
    assert (fl >= 0).all() and np.isfinite(fl).all()
    # albedo 1 (not 3) in red: the floor's red radiance stays below what a white floor under
    # the lamp's 5 W/m^2/sr can give (albedo x irradiance / pi <= 5 x (view factor < 1))
    assert 0 < fl[:, 0].max() < 5.0
    da = _covered(dark.radiosity.image)
    assert (da >= 0).all() and da.max() < 1.0  # no -4 emission, only reflected light


def test_emission_is_two_sided_as_in_cycles(addon, build):
    """Cycles' mesh emission is two-sided: a plane behind an emitting plane is lit by its back
    side as much as the plane in front (the set-up is mirror-symmetric). Both match Cycles."""
    build.emissive_lamp("Lamp", z=1.0, half=0.5, strength=5.0)  # faces down
    below = build.link("Below", build.plane_mesh("BelowMesh", 1.0))  # faces up, lit
    above = build.link("Above", build.plane_mesh("AboveMesh", 1.0), (0, 0, 2),
                       (math.pi, 0, 0))  # faces down at the lamp's back
    props = bpy.context.scene.radiosity
    props.preset, props.resolution_mode, props.resolution, props.output_dir = (
        "default", "FIXED", 16, "")
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    def pixels(image):
        return np.array(image.pixels[:], dtype=np.float32).reshape(16, 16, 4)

    ours = {o.name: pixels(o.radiosity.image) for o in (below, above)}
    ref, _ = cycles_ref.bake_cycles(["Below", "Above"], 64, 1, {"Below": (16, 16),
                                                              "Above": (16, 16)})
    means = {}
    for name in ("Below", "Above"):
        # the texels both cover (ours also keeps the partly covered border row)
        common = (ours[name][..., 3] == 1) & (ref[name][..., 3] == 1)
        means[name] = ours[name][common, :3].mean(), ref[name][common, :3].mean()
        assert abs(means[name][0] / means[name][1] - 1) < 0.02, (name, means[name])
    np.testing.assert_allclose(means["Above"][0], means["Below"][0], rtol=0.01)


# --------------------------------------------------------------------------------------------
# scene structure


def test_hidden_and_excluded_objects_neither_bake_nor_occlude(addon, build, capfd):
    floor, box, lamp = build.tiny_room(resolution=16)
    box.radiosity.include = False
    coll = bpy.data.collections.new("Blockers")
    bpy.context.scene.collection.children.link(coll)
    blocker = bpy.data.objects.new("Blocker", build.plane_mesh("BlockerMesh", 3.0))
    blocker.location = (0, 0, 1.5)
    coll.objects.link(blocker)
    hidden = build.link("Hidden", build.plane_mesh("HiddenMesh", 3.0), (0, 0, 1.6))
    hidden.hide_set(True)
    layer_coll = bpy.context.view_layer.layer_collection.children["Blockers"]
    layer_coll.exclude = True
    _bake_ok(capfd)
    open_sky = _covered(floor.radiosity.image).mean()
    assert open_sky > 0
    for obj in (blocker, hidden):
        assert obj.radiosity.image is None and "Lightmap" not in obj.data.uv_layers
    # the same blocker in the view layer shadows the floor
    layer_coll.exclude = False
    _bake_ok(capfd)
    assert _covered(floor.radiosity.image).mean() < 0.5 * open_sky
    # asking for a hidden object by name is a clear error
    dg = bpy.context.evaluated_depsgraph_get()
    with pytest.raises(pipeline.InputError, match="'Hidden' is not visible in the view layer"):
        pipeline.bake_scene(bpy.context.scene, dg, [hidden, floor])
    assert "Lightmap" not in hidden.data.uv_layers


def _library(path):
    """A .blend with a mesh object 'LibBox' and a collection 'LibProps' holding 'LibProp'."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    box = bpy.data.objects.new("LibBox", bpy.data.meshes.new("LibBoxMesh"))
    box.data.from_pydata([(-0.3, -0.3, 0), (0.3, -0.3, 0), (0.3, 0.3, 0), (-0.3, 0.3, 0)], [],
                         [(0, 1, 2, 3)])
    bpy.context.scene.collection.objects.link(box)
    coll = bpy.data.collections.new("LibProps")
    prop = bpy.data.objects.new("LibProp", bpy.data.meshes.new("LibPropMesh"))
    prop.data.from_pydata([(0, 0, 0), (0.2, 0, 0), (0, 0.2, 0)], [], [(0, 1, 2)])
    coll.objects.link(prop)
    bpy.context.scene.collection.children.link(coll)
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_factory_settings(use_empty=True)


def test_linked_library_data(addon, build, capfd, tmp_path):
    lib_path = tmp_path / "lib.blend"
    _library(lib_path)
    digest = _sha(lib_path)
    floor, box, lamp = build.tiny_room(resolution=16)
    with bpy.data.libraries.load(str(lib_path), link=True) as (src, dst):
        dst.objects = ["LibBox"]
        dst.collections = ["LibProps"]
    lib_box = dst.objects[0]
    bpy.context.scene.collection.objects.link(lib_box)
    empty = bpy.data.objects.new("PropsInstance", None)
    empty.instance_type, empty.instance_collection = "COLLECTION", dst.collections[0]
    empty.location = (1.0, 1.0, 0.5)
    bpy.context.scene.collection.objects.link(empty)
    bpy.context.scene.radiosity.output_dir = str(tmp_path / "maps")
    warnings = _bake_ok(capfd)
    assert any(w.startswith("1 objects linked from a library ('LibBox')") for w in warnings)
    assert lib_box.radiosity.image is None and "Lightmap" not in lib_box.data.uv_layers
    assert files_under(tmp_path / "maps") == ["Box.exr", "Floor.exr", "Lamp.exr"]
    assert _sha(lib_path) == digest  # the library is never written
    # asking for the linked object by name is a clear error, and nothing changes
    before = snapshot_file()
    dg = bpy.context.evaluated_depsgraph_get()
    with pytest.raises(pipeline.InputError, match="'LibBoxMesh' of object 'LibBox' is linked"):
        pipeline.bake_scene(bpy.context.scene, dg, [floor, lib_box])
    assert snapshot_file() == before


def test_existing_lightmap_layer_is_refused_before_anything_changes(addon, build, capfd):
    floor, box, lamp = build.tiny_room(resolution=16)
    theirs = box.data.uv_layers.new(name="Lightmap")
    data = np.linspace(0, 1, 2 * len(box.data.loops)).astype(np.float32)
    theirs.uv.foreach_set("vector", data)
    before = snapshot_file()
    _bake_error("mesh 'BoxMesh' already has a UV layer named 'Lightmap'")
    assert snapshot_file() == before  # Floor and Lamp got no layer either
    bpy.context.scene.radiosity.reuse_uv = True
    _bake_ok(capfd)
    after = np.empty_like(data)
    box.data.uv_layers["Lightmap"].uv.foreach_get("vector", after)
    assert after.tobytes() == data.tobytes() and box.radiosity.image is not None


def test_existing_images_with_the_output_names_are_left_alone(addon, build, capfd, tmp_path):
    floor, box, lamp = build.tiny_room(resolution=16)
    user = bpy.data.images.new("Lightmap_Floor", 4, 4)
    user.pixels.foreach_set(np.linspace(0, 1, 64, dtype=np.float32))
    user_state = snapshot_file()["image_data"]["Lightmap_Floor"]
    for _ in range(2):  # the second bake reuses our image, it does not add another
        _bake_ok(capfd)
        assert snapshot_file()["image_data"]["Lightmap_Floor"] == user_state
        assert floor.radiosity.image.name == "Lightmap_Floor.001"
        assert sorted(im.name for im in bpy.data.images) == [
            "Lightmap_Box", "Lightmap_Floor", "Lightmap_Floor.001", "Lightmap_Lamp"]


HOSTILE = ["../../x", "/abs/name", "CON", "nul.txt", "x" * 300, "Würfel 日本", "a/b", "a_b",
           "A_B", "..", "C:\\evil"]


def test_hostile_object_names_stay_inside_and_distinct(addon, build, capfd, tmp_path):
    build.tiny_room(resolution=16)
    names = []
    for k, name in enumerate(HOSTILE):
        obj = build.link(name, build.plane_mesh(f"HostileMesh{k}", 0.1),
                         (-1.5 + 0.3 * k, 1.5, 0.01))
        names.append(obj.name)  # Blender shortens the 300-character one
    out = tmp_path / "out" / "maps"
    bpy.context.scene.radiosity.output_dir = str(out)
    _bake_ok(capfd)
    assert sorted(os.listdir(tmp_path)) == ["out"]  # nothing next to or above the folder
    assert sorted(os.listdir(tmp_path / "out")) == ["maps"]
    files = files_under(out)
    assert all("/" not in f for f in files)
    assert len(files) == 3 + len(HOSTILE)
    assert len({f.casefold() for f in files}) == len(files)
    assert {"_CON.exr", "_nul.txt.exr", "Würfel 日本.exr", "_abs_name.exr", "_.._x.exr",
            "a_b.exr", "a_b-2.exr", "A_B-3.exr", "object.exr", "C__evil.exr",
            "x" * 120 + ".exr"} <= set(files)
    assert all(len(f.encode()) <= 255 and not f.startswith(".") for f in files)
    for name in names:
        img = bpy.data.objects[name].radiosity.image
        assert os.path.dirname(bpy.path.abspath(img.filepath_raw)) == str(out)
    assert not os.path.exists("/abs/name.exr")


# --------------------------------------------------------------------------------------------
# output folder


def test_missing_output_folder_is_created(addon, build, capfd, tmp_path):
    build.tiny_room(resolution=16)
    bpy.context.scene.radiosity.output_dir = str(tmp_path / "a" / "b")
    _bake_ok(capfd)
    assert files_under(tmp_path) == ["a/b/Box.exr", "a/b/Floor.exr", "a/b/Lamp.exr"]


def test_read_only_output_folder_is_a_clear_error(addon, build, tmp_path):
    build.tiny_room(resolution=16)
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(stat.S_IRUSR | stat.S_IXUSR | stat.S_IRGRP | stat.S_IXGRP)
    bpy.context.scene.radiosity.output_dir = str(folder)
    before = snapshot_file()
    try:
        _bake_error(f"the output folder {folder} is read-only")
    finally:
        folder.chmod(0o755)
    assert snapshot_file() == before
    assert os.listdir(folder) == []


def test_output_folder_that_cannot_be_created_is_a_clear_error(addon, build, tmp_path):
    build.tiny_room(resolution=16)
    (tmp_path / "file").write_text("x")
    bpy.context.scene.radiosity.output_dir = str(tmp_path / "file" / "maps")
    before = snapshot_file()
    _bake_error("cannot create the output folder .*: Not a directory")
    bpy.context.scene.radiosity.output_dir = str(tmp_path / "file")
    _bake_error("exists and is not a folder")
    assert snapshot_file() == before
    assert files_under(tmp_path) == ["file"]


def test_cli_read_only_out_is_one_line(addon, build, tmp_path, capsys):
    build.tiny_room(resolution=16)
    blend = tmp_path / "room.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        code = cli.main(["bake", str(blend), "--out", str(ro), "--resolution", "16"])
    finally:
        ro.chmod(0o755)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert err[0] == f"radiosity_baker: error: --out {ro}: the output folder {ro} is read-only"
    assert os.listdir(ro) == []


# --------------------------------------------------------------------------------------------
# cancel and interrupt


def _cancel_at(monkeypatch, stage):
    """The operator's progress asks to stop once the core reports ``stage`` (what ESC does)."""
    seen = []

    def update(self, name, fraction):
        seen.append(name)

    monkeypatch.setattr(operators.WindowProgress, "update", update)
    monkeypatch.setattr(operators.WindowProgress, "cancelled",
                        lambda self: bool(seen) and seen[-1] == stage)
    return seen


def test_cancel_on_a_fresh_file_leaves_it_as_it_was(addon, build, monkeypatch, tmp_path):
    build.tiny_room(resolution=16)
    bpy.context.scene.radiosity.output_dir = str(tmp_path / "maps")
    before = snapshot_file()
    seen = _cancel_at(monkeypatch, "texels")
    _bake_error("bake cancelled during texels")
    assert "texels" in seen
    assert snapshot_file() == before  # no Lightmap layer, no image, no pointer
    assert files_under(tmp_path) == []  # and the output folder it made is gone again


def test_cancel_of_a_rebake_keeps_the_previous_bake(addon, build, monkeypatch, tmp_path,
                                                    capfd):
    floor, box, lamp = build.tiny_room(resolution=16)
    maps = tmp_path / "maps"
    bpy.context.scene.radiosity.output_dir = str(maps)
    _bake_ok(capfd)
    before = snapshot_file()
    hashes = {f: _sha(maps / f) for f in files_under(maps)}
    box.scale = (1.5, 1.0, 1.0)  # new geometry: a full bake with new Lightmap UVs
    box.location.x += 0.3
    _cancel_at(monkeypatch, "solve")
    _bake_error("bake cancelled during solve")
    box.scale, box.location.x = (1.0, 1.0, 1.0), box.location.x - 0.3
    assert snapshot_file() == before
    assert {f: _sha(maps / f) for f in files_under(maps)} == hashes


def _interrupt_core(monkeypatch, stage):
    """The core raises KeyboardInterrupt (Ctrl+C) when it reports ``stage``."""
    real = core_bake.bake

    class _Interrupt(core_bake.Progress):
        def update(self, name, fraction):
            if name == stage:
                raise KeyboardInterrupt

    def bake(scene, settings, progress=None, cache=None):
        return real(scene, settings, _Interrupt(), cache=cache)

    monkeypatch.setattr(core_bake, "bake", bake)


def _saved_room(build, tmp_path):
    build.tiny_room(resolution=16)
    blend = tmp_path / "room.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    return blend, _sha(blend)


def test_ctrl_c_in_the_cli_writes_nothing(addon, build, monkeypatch, tmp_path, capsys):
    blend, digest = _saved_room(build, tmp_path)
    _interrupt_core(monkeypatch, "texels")
    code = cli.main(["bake", str(blend), "--out", str(tmp_path / "out"), "--resolution", "16",
                     "--preset", "draft"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 130 and len(err) == 1 and err[0].startswith("radiosity_baker: error: inter")
    assert files_under(tmp_path / "out") == []
    assert _sha(blend) == digest


def test_ctrl_c_while_writing_the_images_leaves_no_file(addon, build, monkeypatch, tmp_path,
                                                        capsys):
    blend, digest = _saved_room(build, tmp_path)
    real, calls = images.save_exr, []

    def save_exr(image, path, *args, **kwargs):
        calls.append(path)
        if len(calls) == 2:
            raise KeyboardInterrupt
        real(image, path, *args, **kwargs)

    monkeypatch.setattr(images, "save_exr", save_exr)
    code = cli.main(["bake", str(blend), "--out", str(tmp_path / "out"), "--resolution", "16",
                     "--preset", "draft"])
    assert code == 130 and len(calls) == 2
    assert files_under(tmp_path / "out") == []  # the first EXR was staged, never renamed
    assert _sha(blend) == digest
    capsys.readouterr()


# --------------------------------------------------------------------------------------------
# memory budget


def _tiny_budget(monkeypatch):
    real = pipeline.settings_from_props

    def settings(props):
        s = real(props)
        s.memory_budget = 4096
        return s

    monkeypatch.setattr(pipeline, "settings_from_props", settings)
    pipeline.session_cache().clear()  # no cached geometry of the room

    def never(*args, **kwargs):
        raise AssertionError("form factors allocated")

    monkeypatch.setattr(patch_stages, "patch_factor_matrix", never)


def test_scene_over_the_memory_budget_is_refused_before_allocating(addon, build, monkeypatch):
    build.tiny_room(resolution=16)
    _tiny_budget(monkeypatch)
    before = snapshot_file()
    # (the default solver turns to the hierarchy over the dense budget, and its nodes do not
    # fit 4 KiB either)
    _bake_error(r"over the .* budget: use a coarser preset")
    assert snapshot_file() == before


def test_cli_memory_budget_is_one_line(addon, build, monkeypatch, tmp_path, capsys):
    blend, digest = _saved_room(build, tmp_path)
    _tiny_budget(monkeypatch)
    code = cli.main(["bake", str(blend), "--out", str(tmp_path / "out"), "--resolution", "16"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1
    assert err[0].startswith("radiosity_baker: error: room.blend: ")
    assert "coarser preset" in err[0]
    assert files_under(tmp_path / "out") == [] and _sha(blend) == digest

