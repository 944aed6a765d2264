"""glTF export with lightmaps (issue 17): the file the Khronos validator accepts, TEXCOORD_1 and
MOZ_lightmap on every baked object's own materials, the lightmap's factor against the bake's
images, UV-layer orders, atlases, the Export glTF button; the frame three.js draws of it in
headless Chromium against Cycles rendering each material's lightmap times its albedo."""

from __future__ import annotations

import json
import math
import os
import struct

import bpy
import numpy as np
import pytest
from radiosity_baker.addon import cli
from radiosity_baker.core.output.encode import srgb8_scaled_decode

from ..support import engine_view
from .conftest import REPO, snapshot_file

CORNELL = str(REPO / "sample_blends" / "cornell_box.blend")
VIEW_TOLERANCE = 0.03
"""The engine's frame against Cycles' lightmap-times-albedo frame: mean relative difference
over the lit interior pixels (the 8-bit lightmap and frame, bilinear and mip filtering)."""


def _glb_chunks(path):
    data = open(path, "rb").read()
    jlen = struct.unpack("<I", data[12:16])[0]
    doc = json.loads(data[20:20 + jlen])
    blen = struct.unpack("<I", data[20 + jlen:24 + jlen])[0]
    return doc, data[28 + jlen:28 + jlen + blen]


def _png_of(doc, binary, texture_index, folder):
    """The lightmap's bytes as an (h, w, 4) uint8 array, rows from the bottom."""
    view = doc["bufferViews"][doc["images"][doc["textures"][texture_index]["source"]]["bufferView"]]
    off = view.get("byteOffset", 0)
    path = os.path.join(folder, f"tex{texture_index}.png")
    with open(path, "wb") as f:
        f.write(binary[off:off + view["byteLength"]])
    img = bpy.data.images.load(path, check_existing=False)
    w, h = img.size
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    bpy.data.images.remove(img)
    return np.rint(px.reshape(h, w, 4) * 255).astype(np.uint8)


def _bake(src, out, *extra):
    assert cli.main(["bake", src, "--out", str(out), "--gltf", "-q", *extra]) == 0
    stem = os.path.splitext(os.path.basename(src))[0]
    d = os.path.join(str(out), stem)
    return d, os.path.join(d, stem + ".glb"), json.load(open(os.path.join(d, "report.json")))


def _nodes(doc):
    return {n["name"]: n for n in doc["nodes"] if "mesh" in n}


def _lightmap_of(doc, node):
    mats = [p["material"] for p in doc["meshes"][node["mesh"]]["primitives"]]
    return [doc["materials"][m]["extensions"]["MOZ_lightmap"] for m in mats], mats


def _exr(path):
    img = bpy.data.images.load(path, check_existing=False)
    w, h = img.size
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    bpy.data.images.remove(img)
    return px.reshape(h, w, 4)


needs_node = pytest.mark.skipif(engine_view.validator_missing() is not None,
                                reason=f"no glTF validator: {engine_view.validator_missing()}")


@needs_node
def test_cornell_glb_is_valid_with_a_lightmap_per_object(addon, tmp_path, capfd):
    d, glb, report = _bake(CORNELL, tmp_path, "--resolution", "32", "--preset", "draft")
    assert capfd.readouterr().out == ""  # -q: the exporter's log does not reach stdout
    val = engine_view.validate_glb(glb)
    assert val["issues"]["numErrors"] == 0 and val["issues"]["numWarnings"] == 0, val
    doc, binary = _glb_chunks(glb)
    assert "MOZ_lightmap" in doc["extensionsUsed"]
    assert "MOZ_lightmap" not in doc.get("extensionsRequired", [])
    baked = sorted(report["objects"])
    assert report["gltf"]["objects"] == baked and report["gltf"]["texcoord"] == 1
    nodes = _nodes(doc)
    used, textures = [], []
    for name in baked:
        exts, mats = _lightmap_of(doc, nodes[name])
        for p in doc["meshes"][nodes[name]["mesh"]]["primitives"]:
            assert "TEXCOORD_1" in p["attributes"]
        assert all(e["texCoord"] == 1 and e["intensity"] > 0 for e in exts)
        assert len({e["index"] for e in exts}) == 1  # one lightmap per object
        used += mats
        textures.append(exts[0]["index"])
    # five objects share the "White" material: each has its own copy and texture
    assert len(set(used)) == len(used) and len(set(textures)) == len(baked)
    white = [doc["materials"][m]["name"] for m in used].count("White")
    assert white >= 4
    assert "lights" not in doc.get("extensions", {}).get("KHR_lights_punctual", {})


@needs_node
def test_lightmap_texel_times_intensity_is_the_irradiance(addon, tmp_path):
    """Default (radiance) bake: the engine's diffuse term texel * k * albedo / pi gives back
    the radiance image, texel by texel (untextured, non-emitting walls)."""
    d, glb, report = _bake(CORNELL, tmp_path, "--resolution", "32", "--preset", "draft")
    doc, binary = _glb_chunks(glb)
    nodes = _nodes(doc)
    for name in ("BackWall", "LeftWall", "Floor"):
        exts, mats = _lightmap_of(doc, nodes[name])
        rgba8 = _png_of(doc, binary, exts[0]["index"], str(tmp_path))
        albedo = np.array(doc["materials"][mats[0]]["pbrMetallicRoughness"]["baseColorFactor"][:3])
        # the PNG holds irradiance / pi / scale; intensity = pi * scale; top row first in the
        # file, bottom first here (Blender's pixel order, like the EXR)
        irr = srgb8_scaled_decode(rgba8, exts[0]["intensity"] / math.pi) * math.pi
        radiance = _exr(os.path.join(d, report["objects"][name]["image"]))
        cov = radiance[..., 3] == 1
        engine = irr[cov] * albedo / math.pi
        ref = radiance[cov, :3]
        # channels between a tenth of the scale and the scale (above it: the 0.1 % that
        # clip): within the 8-bit sRGB step there, 1.25 % (test_encode)
        top = exts[0]["intensity"] * albedo / math.pi
        inside = (ref > 0.1 * top) & (ref <= top)
        rel = np.abs(engine[inside] - ref[inside]) / ref[inside]
        assert inside.mean() > 0.5 and rel.max() < 0.0126, (name, rel.max())
        assert np.median(rel) < 0.004, (name, np.median(rel))


@needs_node
def test_uv_orders_and_meshes_without_material(addon, tmp_path, build):
    """Lightmap as the third UV layer (the base texture on the second): Lightmap moves to
    TEXCOORD_1, the texture's texCoord follows to 2; a mesh with no UV map shares its one
    accessor as TEXCOORD_0 and _1; a mesh with no material gets Blender's default surface."""
    floor = build.link("Floor", build.plane_mesh("FloorMesh", 2.0))
    floor.data.uv_layers.new(name="Extra")
    mat = build.principled("Tiles")
    nt = mat.node_tree
    tex = nt.nodes.new("ShaderNodeTexImage")
    img = bpy.data.images.new("Checker", 8, 8)
    px = np.ones((8, 8, 4), np.float32)
    px[::2, ::2, :3] = 0.2
    img.pixels.foreach_set(px.ravel())
    img.pack()
    tex.image = img
    uvn = nt.nodes.new("ShaderNodeUVMap")
    uvn.uv_map = "Extra"
    nt.links.new(uvn.outputs["UV"], tex.inputs["Vector"])
    nt.links.new(tex.outputs["Color"], nt.nodes["Principled BSDF"].inputs["Base Color"])
    floor.data.materials.append(mat)
    twin = build.link("FloorTwin", floor.data, location=(0, 0, -3))  # the same mesh, no bake
    twin.radiosity.include = False
    build.link("Box", build.make_mesh("BoxMesh", [(-.5, -.5, 0), (.5, -.5, 0), (.5, .5, 0),
                                                        (-.5, .5, 0), (-.5, -.5, 1),
                                                        (.5, -.5, 1), (.5, .5, 1), (-.5, .5, 1)],
                                            [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4),
                                             (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)],
                                            uv_name=None))
    build.emissive_lamp(z=2.0)
    bpy.context.scene.radiosity.preset = "draft"
    src = str(tmp_path / "orders.blend")
    bpy.ops.wm.save_as_mainfile(filepath=src)
    d, glb, report = _bake(src, tmp_path / "out", "--resolution", "16")
    assert engine_view.validate_glb(glb)["issues"]["numErrors"] == 0
    doc, _ = _glb_chunks(glb)
    nodes = _nodes(doc)
    fp = doc["meshes"][nodes["Floor"]["mesh"]]["primitives"][0]
    assert sorted(k for k in fp["attributes"] if k.startswith("TEXCOORD")) == [
        "TEXCOORD_0", "TEXCOORD_1", "TEXCOORD_2"]
    fm = doc["materials"][fp["material"]]
    assert fm["pbrMetallicRoughness"]["baseColorTexture"].get("texCoord") == 2
    assert fm["extensions"]["MOZ_lightmap"]["texCoord"] == 1
    # the twin has no lightmap, but its UVs moved with the mesh's: its texture follows too
    tm = doc["materials"][doc["meshes"][nodes["FloorTwin"]["mesh"]]["primitives"][0]["material"]]
    assert tm["pbrMetallicRoughness"]["baseColorTexture"].get("texCoord") == 2
    assert "MOZ_lightmap" not in (tm.get("extensions") or {})
    # the accessors: Lightmap (third Blender layer) is TEXCOORD_1 now
    bp = doc["meshes"][nodes["Box"]["mesh"]]["primitives"][0]
    assert bp["attributes"]["TEXCOORD_0"] == bp["attributes"]["TEXCOORD_1"]
    bm = doc["materials"][bp["material"]]
    assert bm["pbrMetallicRoughness"]["baseColorFactor"][:3] == pytest.approx([0.8] * 3)
    assert bm["pbrMetallicRoughness"]["metallicFactor"] == 0.0
    assert "MOZ_lightmap" in bm["extensions"]


@needs_node
def test_atlas_objects_share_one_lightmap_texture(addon, tmp_path):
    d, glb, report = _bake(CORNELL, tmp_path, "--resolution", "16", "--preset", "draft",
                           "--atlas")
    doc, _ = _glb_chunks(glb)
    nodes = _nodes(doc)
    idx = {e["index"] for n in report["objects"] for e in _lightmap_of(doc, nodes[n])[0]}
    assert len(idx) == 1 and report["gltf"]["lightmaps"] == 1
    assert engine_view.validate_glb(glb)["issues"]["numErrors"] == 0


def test_export_button_needs_a_bake_and_leaves_the_file_as_it_was(addon, tmp_path, build):
    build.tiny_room(resolution=16)
    assert not bpy.ops.radiosity.export_gltf.poll()
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    before = snapshot_file()
    path = str(tmp_path / "room.glb")
    assert bpy.ops.radiosity.export_gltf(filepath=path) == {"FINISHED"}
    assert snapshot_file() == before
    doc, _ = _glb_chunks(path)
    nodes = _nodes(doc)
    for name in ("Floor", "Box"):
        exts, _ = _lightmap_of(doc, nodes[name])
        assert exts and all(e["texCoord"] == 1 for e in exts)


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["cornell", "textured"])
def test_threejs_frame_matches_cycles_lightmap_frame(addon, tmp_path, scene, build):
    """three.js (headless Chromium, software WebGL) draws the .glb's camera with its
    MOZ_lightmap lightmaps; Cycles renders the same camera with each material's surface
    replaced by Emission(lightmap x albedo) + its emission: the engine's diffuse term."""
    why = engine_view.viewer_missing()
    if why:
        pytest.skip(why)
    if scene == "cornell":
        src = CORNELL
    else:
        src = str(tmp_path / "textured.blend")
        engine_view.textured_cornell(CORNELL, src)
    d, glb, report = _bake(src, tmp_path / "out", "--mode", "irradiance", "--resolution", "64")
    size = 192
    try:
        stats = engine_view.render_three(glb, str(tmp_path / "three.png"), size, size)
    except engine_view.ViewerUnavailable as e:
        pytest.skip(f"Chromium cannot start: {e}")
    doc = _glb_chunks(glb)[0]
    prims = sum(len(doc["meshes"][n["mesh"]]["primitives"]) for n in _nodes(doc).values())
    assert stats["lightmapped"] == stats["meshes"] == prims  # three.js: a mesh per primitive
    bpy.ops.wm.open_mainfile(filepath=os.path.join(d, os.path.basename(glb)[:-4] + ".blend"))
    ref, ids = engine_view.cycles_lightmap_frame(str(tmp_path), size, size, samples=32)
    eng = engine_view.read_png_linear(str(tmp_path / "three.png"))
    got = engine_view.compare_frames(eng, ref, ids)
    assert got["pixels"] > 0.5 * size * size, got
    assert got["mean_relative"] < VIEW_TOLERANCE, got
    assert abs(got["mean_ratio"] - 1.0) < 0.01, got


@pytest.mark.slow
def test_threejs_directional_lightmaps_match_the_decode(addon, tmp_path):
    """The directional lightmaps in the .glb (RADIOSITY_BAKER_lightmap_sh) through the
    viewer's shader chunk: at the surfaces' own normals the frame is the plain lightmap's;
    with every texel decoded at one forced world normal it matches Cycles rendering each
    material as Emission(albedo x the L1 decode of the _sh_ EXRs at that normal)."""
    why = engine_view.viewer_missing()
    if why:
        pytest.skip(why)
    d, glb, report = _bake(CORNELL, tmp_path / "out", "--mode", "irradiance", "--resolution",
                           "64", "--directional")
    assert report["gltf"]["directional"]
    val = engine_view.validate_glb(glb)
    assert val["issues"]["numErrors"] == 0 and val["issues"]["numWarnings"] == 0
    doc = _glb_chunks(glb)[0]
    for name in report["objects"]:
        for m in _lightmap_of(doc, _nodes(doc)[name])[1]:
            ext = doc["materials"][m]["extensions"]["RADIOSITY_BAKER_lightmap_sh"]
            assert len(ext["textures"]) == 4 and ext["texCoord"] == 1
    size = 192
    try:
        engine_view.render_three(glb, str(tmp_path / "plain.png"), size, size)
    except engine_view.ViewerUnavailable as e:
        pytest.skip(f"Chromium cannot start: {e}")
    stats = engine_view.render_three(glb, str(tmp_path / "sh.png"), size, size, "sh=1")
    assert stats["directional"] == stats["meshes"]
    plain = engine_view.read_png_linear(str(tmp_path / "plain.png"))
    same = engine_view.read_png_linear(str(tmp_path / "sh.png"))
    lit = (plain.max(axis=2) > 0.02) & (plain.max(axis=2) < 0.99)
    assert np.abs(same[lit] - plain[lit]).max() < 0.01  # exact at n0 up to the 8-bit steps
    n = np.array([0.3, -0.8, 0.5])
    n /= np.linalg.norm(n)
    gl = (n[0], n[2], -n[1])  # glTF axes
    force = "sh=1&force=" + ",".join(f"{v:.6f}" for v in gl)
    engine_view.render_three(glb, str(tmp_path / "forced.png"), size, size, force)
    files = {k: [os.path.join(d, f) for f in v["directional"]]
             for k, v in report["objects"].items()}
    bpy.ops.wm.open_mainfile(filepath=os.path.join(d, os.path.basename(glb)[:-4] + ".blend"))
    ref, ids = engine_view.cycles_lightmap_frame(str(tmp_path), size, size, samples=32,
                                                 sh=(files, n))
    got = engine_view.compare_frames(
        engine_view.read_png_linear(str(tmp_path / "forced.png")), ref, ids)
    print(got)
    assert got["pixels"] > 0.3 * size * size, got
    assert got["mean_relative"] < VIEW_TOLERANCE, got
    assert abs(got["mean_ratio"] - 1.0) < 0.02, got


def test_panel_toggles_write_the_directional_and_ao_maps(addon, tmp_path, build):
    """Directional and Ambient Occlusion in the panel: the bake writes their files into the
    output folder; without a folder it says so and writes nothing extra."""
    floor, box, _ = build.tiny_room(resolution=16)
    props = bpy.context.scene.radiosity
    props.directional = props.ambient_occlusion = True
    assert bpy.ops.radiosity.bake() == {"FINISHED"}  # no output folder: a warning only
    props.output_dir = str(tmp_path / "maps")
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    files = sorted(os.listdir(tmp_path / "maps"))
    for name in ("Floor", "Box"):
        assert f"{name}_ao.png" in files
        assert all(f"{name}_sh_{k}.exr" in files for k in ("l0", "l1x", "l1y", "l1z"))
