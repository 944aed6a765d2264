"""Engine-ready output: every format through the operator and the CLI, and the atlas.

Each file is read back without the writer (tests/core/test_encode.py's PNG / HDR readers, an
EXR header parser, Blender's own image loading) and compared with the float bake of the same
scene: bytes exactly where the format is exact, within the format's bound after decoding.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest
from radiosity_baker.addon.blender.images import write_images
from radiosity_baker.addon.blender.scene import read_scene
from radiosity_baker.addon.blender.uvs import ensure_lightmap_uvs
from radiosity_baker.core import BakeReport, BakeResult, InputError
from radiosity_baker.core.output import encode as E

from ..core.test_encode import read_hdr, read_png
from .conftest import files_under, snapshot_file

SAMPLES = Path(__file__).resolve().parents[2] / "sample_blends"
EXT = {"EXR": ".exr", "EXR_HALF": ".exr", "HDR": ".hdr", "PNG_RGBM": ".png",
       "PNG_LOGLUV": ".png"}


def _pixels(img):
    w, h = img.size
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    return px.reshape(h, w, 4)


def _exr_channel_types(path):
    """{channel: pixel type} from an OpenEXR header (0 UINT, 1 HALF, 2 FLOAT)."""
    data = open(path, "rb").read()
    assert data[:4] == b"\x76\x2f\x31\x01"
    i = 8
    while data[i] != 0:
        j = data.index(b"\0", i)
        name = data[i:j]
        k = data.index(b"\0", j + 1)
        (size,) = struct.unpack("<i", data[k + 1:k + 5])
        value = data[k + 5:k + 5 + size]
        i = k + 5 + size
        if name == b"channels":
            out, c = {}, 0
            while value[c] != 0:
                e = value.index(b"\0", c)
                out[value[c:e].decode()] = struct.unpack("<i", value[e + 1:e + 5])[0]
                c = e + 17
            return out
    raise AssertionError("no channels attribute")


def _max_rel(decoded, reference):
    """Largest channel error relative to the texel's largest channel (texels above 1e-3)."""
    ref = reference[..., :3].astype(np.float64)
    top = ref.max(axis=-1)
    keep = top > 1e-3
    err = np.abs(decoded[..., :3].astype(np.float64) - ref).max(axis=-1)
    return float((err[keep] / top[keep]).max()) if keep.any() else 0.0


def check_file(path, fmt, ref):
    """The file at ``path`` holds ``ref`` (h, w, 4 float32) in ``fmt``: exactly where the
    format can, else within its bound. Returns the decoded (h, w, 3)."""
    data = open(path, "rb").read()
    if fmt in ("EXR", "EXR_HALF"):
        kind = 2 if fmt == "EXR" else 1
        assert _exr_channel_types(path) == {c: kind for c in "RGBA"}
        img = bpy.data.images.load(str(path), check_existing=False)
        try:
            img.alpha_mode = "CHANNEL_PACKED"
            px = _pixels(img)
        finally:
            bpy.data.images.remove(img)
        expect = ref if fmt == "EXR" else ref.astype(np.float16).astype(np.float32)
        assert np.array_equal(px, expect)  # half: exactly the float16 quantisation
        if fmt == "EXR_HALF":
            assert _max_rel(px, ref) <= 2.0**-11  # half a step of the 10-bit mantissa
        return px[..., :3]
    if fmt == "HDR":
        rgbe, header = read_hdr(data)
        assert header[:2] == ["#?RADIANCE", "FORMAT=32-bit_rle_rgbe"]
        assert np.array_equal(rgbe, E.rgbe_encode(ref))
        dec = E.rgbe_decode(rgbe)
        assert _max_rel(dec, ref) <= 1 / 255
        return dec
    enc, chunks = read_png(data)
    assert chunks == ["IHDR", "IDAT", "IEND"]
    if fmt == "PNG_RGBM":
        assert np.array_equal(enc, E.rgbm_encode(ref))
        dec = E.rgbm_decode(enc)
        clipped = np.minimum(ref[..., :3], E.RGBM_RANGE)
        step = enc[..., 3:4] / 255.0 * E.RGBM_RANGE / 255.0
        assert (np.abs(dec - clipped) <= 0.5 * step + 1e-6).all()
    else:
        assert np.array_equal(enc, E.logluv_encode(ref))
        dec = E.logluv_decode(enc)
        assert _max_rel(dec, ref) < 0.025
    return dec


# --------------------------------------------------------------------------------------------
# the operator


def _float_bake(build, resolution=16, before=None):
    floor, box, lamp = build.tiny_room(resolution=resolution)
    if before is not None:
        before.update(snapshot_file())
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    objs = (floor, box, lamp)
    return objs, {o.name: _pixels(o.radiosity.image) for o in objs}


@pytest.mark.parametrize("fmt", ["EXR", "EXR_HALF", "HDR", "PNG_RGBM", "PNG_LOGLUV"])
def test_operator_writes_each_format(addon, build, tmp_path, fmt):
    objs, ref = _float_bake(build)
    props = bpy.context.scene.radiosity
    props.output_dir = str(tmp_path)
    props.output_format = fmt
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    ext = EXT[fmt]
    assert files_under(tmp_path) == sorted(f"{o.name}{ext}" for o in objs)
    for obj in objs:
        img = obj.radiosity.image
        path = tmp_path / f"{obj.name}{ext}"
        assert img.name == "Lightmap_" + obj.name and img.source == "FILE"
        assert os.path.samefile(bpy.path.abspath(img.filepath_raw), path)
        dec = check_file(path, fmt, ref[obj.name])
        px = _pixels(img)  # what Blender shows is what the file holds
        if fmt in E.ENCODINGS:
            assert img.colorspace_settings.name == "Non-Color" and not img.is_float
            assert img.alpha_mode == "CHANNEL_PACKED"
            assert img["radiosity_encoding"] == E.ENCODINGS[fmt]
            assert ("radiosity_rgbm_range" in img) == (fmt == "PNG_RGBM")
            enc = np.rint(px * 255).astype(np.uint8)
            assert np.abs(px * 255 - enc).max() < 1e-3  # byte-exact, no colour management
            assert np.array_equal(E.decode(enc, fmt), dec)
        else:
            assert img.colorspace_settings.name == "Linear Rec.709" and img.is_float
            assert "radiosity_encoding" not in img
            assert np.array_equal(px[..., :3], dec)
            alpha = ref[obj.name][..., 3] if fmt != "HDR" else 1.0  # HDR has no alpha
            assert np.array_equal(px[..., 3], np.broadcast_to(alpha, px.shape[:2]))
    # back to float EXR: the marks go, the images are the float bake again
    props.output_format = "EXR"
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    for obj in objs:
        img = obj.radiosity.image
        assert "radiosity_encoding" not in img and img.is_float
        assert np.array_equal(_pixels(img), ref[obj.name])


def test_encoded_format_without_output_folder_keeps_float_images(addon, build):
    objs, ref = _float_bake(build)
    bpy.context.scene.radiosity.output_format = "PNG_LOGLUV"
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    for obj in objs:
        img = obj.radiosity.image
        assert img.source == "GENERATED" and img.is_float and "radiosity_encoding" not in img
        assert np.array_equal(_pixels(img), ref[obj.name])


def _bilinear(img, uv):
    """Bilinear sample of (h, w, c) ``img`` at (n, 2) ``uv`` (texel centres at (i + 0.5) / w,
    clamped at the border)."""
    h, w = img.shape[:2]
    x = uv[:, 0].astype(np.float64) * w - 0.5
    y = uv[:, 1].astype(np.float64) * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]

    def at(i, j):
        return img[np.clip(j, 0, h - 1), np.clip(i, 0, w - 1)].astype(np.float64)

    return ((1 - fx) * (1 - fy) * at(x0, y0) + fx * (1 - fy) * at(x0 + 1, y0)
            + (1 - fx) * fy * at(x0, y0 + 1) + fx * fy * at(x0 + 1, y0 + 1))


def _loop_uvs(obj):
    layer = obj.data.uv_layers["Lightmap"]
    a = np.empty(2 * len(obj.data.loops), np.float32)
    layer.uv.foreach_get("vector", a)
    return a.reshape(-1, 2)


def test_atlas_bake_samples_like_the_per_object_bake_and_clears_exactly(addon, build, tmp_path):
    before = {}
    objs, ref = _float_bake(build, before=before)
    uvs = {o.name: _loop_uvs(o) for o in objs}
    props = bpy.context.scene.radiosity
    props.output_dir = str(tmp_path)
    props.atlas = True
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    assert files_under(tmp_path) == ["atlas.exr"]
    img = objs[0].radiosity.image
    assert img.name == "Lightmap_Atlas" and all(o.radiosity.image == img for o in objs)
    assert os.path.samefile(bpy.path.abspath(img.filepath_raw), tmp_path / "atlas.exr")
    atlas = _pixels(img)
    W, H = img.size
    assert W & (W - 1) == 0 and H & (H - 1) == 0
    rects = {k: list(v) for k, v in img["radiosity_atlas"].items()}
    assert set(rects) == {o.name for o in objs}
    covered = np.zeros((H, W), bool)
    for obj in objs:
        x0, y0, w, h = rects[obj.name]
        per = ref[obj.name]
        assert (w, h) == (per.shape[1], per.shape[0])
        assert np.array_equal(atlas[y0:y0 + h, x0:x0 + w], per)  # float EXR: exact
        assert not covered[max(0, y0 - 4):y0 + h + 4, max(0, x0 - 4):x0 + w + 4].any()  # gap
        covered[y0:y0 + h, x0:x0 + w] = True
        # the Lightmap UVs were rewritten by u' = (x0 + u w) / W, v' = (y0 + v h) / H
        new = _loop_uvs(obj).astype(np.float64)
        old = uvs[obj.name].astype(np.float64)
        expect = (np.array([x0, y0]) + old * [w, h]) / [W, H]
        assert np.abs(new - expect).max() < 1e-6
        # sampling: every texel centre, and every loop UV half a texel inside the image
        i, j = np.meshgrid(np.arange(w), np.arange(h), indexing="xy")
        centres = np.stack([(i + 0.5) / w, (j + 0.5) / h], -1).reshape(-1, 2)
        for uv in (centres, old[((old * [w, h] >= 0.5) & (old * [w, h] <= [w - 0.5, h - 0.5]))
                                .all(axis=1)]):
            mapped = (np.array([x0, y0]) + uv * [w, h]) / [W, H]
            a, b = _bilinear(atlas, mapped), _bilinear(per, uv)
            assert np.abs(a - b).max() <= 1e-5 * max(1.0, np.abs(b).max())
    assert (atlas[~covered] == 0).all()
    # a bake without the atlas gives each object its own image and UVs back
    props.atlas = False
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    for obj in objs:
        assert obj.radiosity.image.name == "Lightmap_" + obj.name
        assert np.array_equal(_loop_uvs(obj), uvs[obj.name])
        assert np.array_equal(_pixels(obj.radiosity.image), ref[obj.name])
    # atlas again, then Clear: the file is as before the first bake
    props.atlas = True
    props.output_format = "PNG_RGBM"
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    assert "atlas.png" in files_under(tmp_path)
    assert bpy.ops.radiosity.clear() == {"FINISHED"}
    props.atlas = False
    props.output_format = "EXR"
    props.output_dir = ""
    assert snapshot_file() == before


def test_atlas_refuses_shared_meshes_and_leaves_the_file(addon, build, tmp_path, monkeypatch):
    from radiosity_baker.addon import pipeline

    def no_core(*args, **kwargs):  # the refusal comes before the core bake
        raise AssertionError("the core bake ran before the atlas check")

    monkeypatch.setattr(pipeline, "run_core", no_core)
    floor, box, lamp = build.tiny_room(resolution=16)
    twin = build.link("Twin", box.data, (1.2, 1.2, 0.5))  # a linked duplicate of the box
    assert twin.data is box.data
    props = bpy.context.scene.radiosity
    props.output_dir = str(tmp_path)
    props.atlas = True
    before = snapshot_file()
    with pytest.raises(RuntimeError, match="share one mesh"):
        bpy.ops.radiosity.bake()
    assert snapshot_file() == before
    assert files_under(tmp_path) == []


def test_write_images_rejects_an_unknown_format(addon, build):
    floor, box, lamp = build.tiny_room()
    dg = bpy.context.evaluated_depsgraph_get()
    ensure_lightmap_uvs([floor], bpy.context.scene.radiosity, dg)
    dg.update()
    _, info = read_scene(dg, [floor])
    oi = next(i for i, o in enumerate(info.objects) if o.name == "Floor")
    result = BakeResult({oi: np.zeros((8, 8, 4), np.float32)}, BakeReport())
    with pytest.raises(InputError, match="unknown output format 'TGA'"):
        write_images(result, info, None, output_format="TGA")


# --------------------------------------------------------------------------------------------
# the command line


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "radiosity_baker", *map(str, args)],
                          cwd=cwd, capture_output=True, text=True, timeout=600)


RUNS = {"exr": [], "exr-half": ["--format", "exr-half"], "hdr": ["--format", "hdr"],
        "png-rgbm": ["--format", "png-rgbm"], "png-logluv": ["--format", "png-logluv"],
        "atlas": ["--format", "png-logluv", "--atlas"]}


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("formats")
    blend = SAMPLES / "parallel_squares.blend"
    out = {}
    for name, extra in RUNS.items():
        proc = _cli("bake", blend, "--out", root / name, "--preset", "draft",
                    "--resolution", 8, "--quiet", *extra, cwd=root)
        assert proc.returncode == 0, proc.stderr
        sub = root / name / "parallel_squares"
        out[name] = (sub, json.loads((sub / "report.json").read_text(encoding="utf-8")))
    return out


def _exr_pixels(path):
    img = bpy.data.images.load(str(path), check_existing=False)
    try:
        img.alpha_mode = "CHANNEL_PACKED"
        return _pixels(img)
    finally:
        bpy.data.images.remove(img)


def test_cli_formats_decode_within_bounds_of_the_float_bake(cli_runs):
    ref_sub, ref_report = cli_runs["exr"]
    assert ref_report["format"] == "exr" and ref_report["atlas"] is None
    ref = {n: _exr_pixels(ref_sub / e["image"]) for n, e in ref_report["objects"].items()}
    assert len(ref) == 2 and all(r[..., :3].max() > 0 for r in ref.values())
    for name, fmt in (("exr-half", "EXR_HALF"), ("hdr", "HDR"), ("png-rgbm", "PNG_RGBM"),
                      ("png-logluv", "PNG_LOGLUV")):
        sub, report = cli_runs[name]
        assert report["format"] == name and report["atlas"] is None
        for obj, entry in report["objects"].items():
            assert entry["image"] == obj + EXT[fmt] and "atlas_rect" not in entry
            check_file(sub / entry["image"], fmt, ref[obj])
        assert sorted(files_under(sub)) == sorted(
            ["parallel_squares.blend", "report.json"]
            + [e["image"] for e in report["objects"].values()])


def test_cli_atlas_report_and_file(cli_runs):
    _, ref_report = cli_runs["exr"]
    ref_sub = cli_runs["exr"][0]
    sub, report = cli_runs["atlas"]
    assert report["format"] == "png-logluv"
    assert report["atlas"]["image"] == "atlas.png"
    assert files_under(sub) == ["atlas.png", "parallel_squares.blend", "report.json"]
    enc, _ = read_png((sub / "atlas.png").read_bytes())
    H, W = enc.shape[:2]
    assert report["atlas"]["resolution"] == [W, H]
    for obj, entry in report["objects"].items():
        x0, y0, w, h = entry["atlas_rect"]
        assert entry["image"] == "atlas.png" and [w, h] == entry["resolution"] == [8, 8]
        ref = _exr_pixels(ref_sub / ref_report["objects"][obj]["image"])
        assert np.array_equal(enc[y0:y0 + h, x0:x0 + w], E.logluv_encode(ref))


def test_cli_atlas_blend_copy_points_into_the_atlas(addon, cli_runs):
    sub, report = cli_runs["atlas"]
    bpy.ops.wm.open_mainfile(filepath=str(sub / "parallel_squares.blend"), load_ui=False)
    for name, entry in report["objects"].items():
        obj = bpy.data.objects[name]
        img = obj.radiosity.image
        assert img.name == "Lightmap_Atlas" and img["radiosity_encoding"] == "LOGLUV"
        assert os.path.samefile(bpy.path.abspath(img.filepath_raw), sub / "atlas.png")
        x0, y0, w, h = entry["atlas_rect"]
        W, H = report["atlas"]["resolution"]
        uv = _loop_uvs(obj).astype(np.float64) * [W, H]
        assert (uv >= [x0, y0]).all() and (uv <= [x0 + w, y0 + h]).all()


def test_cli_rejects_an_unknown_format(tmp_path):
    proc = _cli("bake", SAMPLES / "parallel_squares.blend", "--out", tmp_path / "o",
                "--format", "tga", cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--format" in lines[0] and "Traceback" not in proc.stderr


@pytest.mark.parametrize("fmt", ["PNG_RGBM", "PNG_LOGLUV"])
def test_preview_of_an_encoded_lightmap_shows_the_decoded_radiance(addon, build, tmp_path, fmt):
    objs, ref = _float_bake(build)
    props = bpy.context.scene.radiosity
    props.output_dir = str(tmp_path)
    props.output_format = fmt
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    before = snapshot_file()
    assert bpy.ops.radiosity.preview(action="ENABLE") == {"FINISHED"}
    for obj in objs:
        mat = obj.material_slots[0].material
        shown = [n.image for n in mat.node_tree.nodes
                 if n.bl_idname == "ShaderNodeTexImage" and n.get("radiosity_preview_ours")]
        assert len(shown) == 1 and shown[0].is_float  # a decoded float image, not the bytes
        px = _pixels(shown[0])
        want = ref[obj.name][..., :3]
        cov = ref[obj.name][..., 3] == 1
        # within the encoding's bound (RGBM: 1/255 of the texel's largest channel, clipped
        # at 8; LogLuv: 2.5 % of it)
        bound = (1.0 / 255.0 if fmt == "PNG_RGBM" else 0.025) * np.minimum(
            want.max(axis=-1, keepdims=True), 8.0) + 1e-4
        assert (np.abs(px[..., :3] - np.minimum(want, 8.0))[cov] <= bound[cov]).all()
    assert bpy.ops.radiosity.preview(action="DISABLE") == {"FINISHED"}
    assert snapshot_file() == before  # the decoded images are gone again
