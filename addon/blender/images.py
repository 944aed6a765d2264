"""Output images: the lightmaps written into the blend file's images and saved as files (EXR,
HDR, PNG RGBM / LogLuv), one per object or one atlas; and an encoded lightmap decoded back
to float for the preview."""

from __future__ import annotations

import os
import uuid
from types import SimpleNamespace

import bpy
import numpy as np

# Inside Blender this package is ``bl_ext.<repo>.radiosity_baker``: only relative imports work.
from ...core.model.errors import InputError, RadiosityError
from ...core.model.report import BakeResult
from ...core.output import atlas as _atlas
from ...core.output import encode as _encode
from .. import paths
from .scene import ReadInfo
from .uvs import UV_KEY, UV_LAYER, UV_MARK

IMAGE_MARK = "radiosity_baker"
"""Image custom property marking an image that Radiosity Baker created (and may replace)."""
IMAGE_PREFIX = "Lightmap_"
LINEAR_COLORSPACE = "Linear Rec.709"


def _target_image(obj, name: str, width: int, height: int, claimed: set):
    """Our existing image for ``obj`` (re-sized in place) or a new float image.

    ``claimed`` holds the pointers of images already given to other objects in this write.
    """
    candidates = [getattr(obj.radiosity, "image", None), bpy.data.images.get(name)]
    for img in candidates:
        if (
            img is not None
            and img.get(IMAGE_MARK)
            and img.library is None
            and img.as_pointer() not in claimed
        ):
            if (
                img.source != "GENERATED"
                or tuple(img.size) != (width, height)
                or not img.is_float
            ):
                img.source = "GENERATED"
                img.filepath_raw = ""
                img.generated_width = width
                img.generated_height = height
                img.use_generated_float = True
            if img.name != name and bpy.data.images.get(name) is None:
                img.name = name
            return img
    img = bpy.data.images.new(name, width, height, alpha=True, float_buffer=True)
    img[IMAGE_MARK] = 1
    return img


def save_exr(image, path: str, color_depth: str = "32") -> None:
    """Save ``image`` as a float RGBA OpenEXR at ``path`` (temporary file, then rename).

    Uses ``Image.save_render`` with a temporary scene: in bpy 5.0 ``Image.save`` of a generated
    float image writes display-transformed (sRGB) values, while ``save_render`` to EXR writes
    the linear values exactly (colorInteropID ``lin_rec709_scene``), unpremultiplied.
    ``color_depth`` "32" writes FLOAT channels, "16" HALF channels.
    """
    folder = os.path.dirname(path)
    tmp = os.path.join(folder, f".radiosity_baker-{uuid.uuid4().hex}.tmp.exr")
    scene = bpy.data.scenes.new("radiosity_baker_exr")
    try:
        settings = scene.render.image_settings
        settings.file_format = "OPEN_EXR"
        settings.color_depth = color_depth
        settings.color_mode = "RGBA"
        settings.exr_codec = "ZIP"
        image.save_render(filepath=tmp, scene=scene)
        os.replace(tmp, path)
    finally:
        bpy.data.scenes.remove(scene)
        if os.path.exists(tmp):
            os.remove(tmp)


def _stage_exr(arr: np.ndarray, path: str, color_depth: str = "32") -> None:
    """Save the (h, w, 4) float32 ``arr`` as a float EXR at ``path`` through a temporary image."""
    height, width = arr.shape[:2]
    tmp = bpy.data.images.new("radiosity_baker_staging", width, height, alpha=True,
                              float_buffer=True)
    try:
        tmp.colorspace_settings.name = LINEAR_COLORSPACE
        tmp.alpha_mode = "CHANNEL_PACKED"
        tmp.pixels.foreach_set(arr.ravel())
        tmp.update()
        save_exr(tmp, path, color_depth)
    finally:
        bpy.data.images.remove(tmp)


def _save_all(arrays: list, paths_out: list, stage=_stage_exr, suffix: str = ".exr") -> None:
    """Write every file (``stage(arr, path)``) to a temporary name, then rename them all: an
    error or an interrupt on the way leaves no half-written file and replaces no earlier file."""
    staged = []
    try:
        for arr, path in zip(arrays, paths_out, strict=True):
            tmp = os.path.join(os.path.dirname(path),
                               f".radiosity_baker-{uuid.uuid4().hex}.staged{suffix}")
            staged.append(tmp)
            stage(arr, tmp)
        for tmp, path in zip(staged, paths_out, strict=True):
            os.replace(tmp, path)
    except (OSError, RuntimeError) as e:
        where = getattr(e, "filename", None) or os.path.dirname(paths_out[0])
        reason = getattr(e, "strerror", None) or str(e)
        raise RadiosityError(f"cannot write the lightmaps to {where}: {reason}") from None
    finally:
        for tmp in staged:
            if os.path.exists(tmp):
                os.remove(tmp)


ATLAS_IMAGE = IMAGE_PREFIX + "Atlas"
"""Name of the one image of an atlas bake."""
ATLAS_FILE = "atlas"
"""File stem of an atlas bake's image (``atlas.<ext>`` in the output folder)."""
ATLAS_RECTS = "radiosity_atlas"
"""Custom property of the atlas image: object name -> ``[x0, y0, w, h]`` in texels."""
ENCODING_KEY = "radiosity_encoding"
"""Custom property of an image whose file holds encoded bytes: "RGBM" or "LOGLUV"."""
RGBM_RANGE_KEY = "radiosity_rgbm_range"
"""Custom property of an RGBM image: the range R of ``rgb = R * a * rgb8``."""
NON_COLOR = "Non-Color"

OUTPUT_FORMATS = tuple(_encode.FORMATS)
"""Keys of ``output_format``: EXR, EXR_HALF, HDR, PNG_RGBM, PNG_LOGLUV."""


def output_options(props) -> dict:
    """``write_images`` keyword arguments from ``scene.radiosity`` (its ``output_format``
    and ``atlas``; EXR float without an atlas when the properties are missing)."""
    return {"output_format": str(getattr(props, "output_format", "EXR") or "EXR"),
            "atlas": bool(getattr(props, "atlas", False))}


def _stage_file(fmt: str):
    """The ``stage(arr, path)`` function writing one file of ``fmt``."""
    if fmt == "EXR":
        return _stage_exr
    if fmt == "EXR_HALF":
        # half floats end at 65504: clip instead of writing inf
        return lambda arr, path: _stage_exr(np.clip(arr, -65504.0, 65504.0), path, "16")

    def stage(arr, path):
        with open(path, "wb") as f:
            f.write(_encode.encode_file(arr, fmt))
    return stage


def check_atlas(read_info: ReadInfo) -> None:
    """Raise :class:`InputError` if the baked objects cannot share an atlas (before a bake)."""
    _check_atlas_meshes(list(read_info.baked().values()))


def _check_atlas_meshes(entries) -> None:
    """The atlas rewrites each object's Lightmap UVs: they must be ours and not shared."""
    users: dict[int, list] = {}
    for entry in entries:
        mesh = entry.object.data
        if not mesh.get(UV_MARK):
            raise InputError(
                f"the atlas rewrites the '{UV_LAYER}' UVs, but mesh '{mesh.name}' of object "
                f"'{entry.name}' uses its own '{UV_LAYER}' layer (Reuse Existing Lightmap UVs): "
                "bake it without the atlas"
            )
        users.setdefault(mesh.as_pointer(), []).append(entry.name)
    for names in users.values():
        if len(names) > 1:
            raise InputError(
                f"objects '{names[0]}' and '{names[1]}' share one mesh (linked duplicates), so "
                "their Lightmap UVs cannot point at two places of an atlas: make them "
                "single-user, or bake without the atlas"
            )


def _claim_image(obj, name: str, width: int, height: int, claimed: set, shared: bool):
    """:func:`_target_image` for ``obj`` (None: the atlas). An atlas image is reused only as
    the atlas, a per-object image only per object."""
    current = getattr(getattr(obj, "radiosity", None), "image", None) if obj else None
    if current is not None and bool(current.get(ATLAS_RECTS) is not None) != shared:
        current = None
    return _target_image(SimpleNamespace(radiosity=SimpleNamespace(image=current)), name,
                         width, height, claimed)


def _set_image_format(img, fmt: str, path: str | None) -> None:
    """Colour space, alpha and encoding marks of a written image; file images of formats
    Blender reads differently from the float pixels (HDR, PNG) are loaded from the file."""
    for key in (ENCODING_KEY, RGBM_RANGE_KEY):
        if key in img:
            del img[key]
    if path is None:
        return  # a generated image: setting its colour space again would regenerate it
    encoding = _encode.ENCODINGS.get(fmt)
    img.colorspace_settings.name = NON_COLOR if encoding else LINEAR_COLORSPACE
    img.alpha_mode = "CHANNEL_PACKED"
    if encoding:
        img[ENCODING_KEY] = encoding
        if encoding == "RGBM":
            img[RGBM_RANGE_KEY] = float(_encode.RGBM_RANGE)
    if fmt != "EXR":
        img.reload()  # the file's (quantised / encoded) values, not the float bake


def _remap_lightmap_uvs(entry, offset, size, atlas_size) -> None:
    mesh = entry.object.data
    layer = mesh.uv_layers.get(UV_LAYER)
    n = len(mesh.loops)
    if layer is None or not n:
        return
    uv = np.empty(2 * n, dtype=np.float32)
    layer.uv.foreach_get("vector", uv)
    out = _atlas.remap_uvs(uv.reshape(n, 2), offset, size, atlas_size)
    layer.uv.foreach_set("vector", np.ascontiguousarray(out).ravel())
    if UV_KEY in mesh:  # (no longer the unwrap's UVs: the next bake unwraps again)
        del mesh[UV_KEY]
    mesh.update()


def write_images(
    result: BakeResult, read_info: ReadInfo, out_dir: str | None = None,
    output_format: str = "EXR", atlas: bool = False,
) -> dict:
    """Create or replace one float image per baked object (or one atlas); optionally save them.

    Images are named ``Lightmap_<object name>``, float, linear (``Linear Rec.709``), alpha
    ``CHANNEL_PACKED`` (alpha is coverage, colours are not premultiplied), and set as
    ``object.radiosity.image``. With ``out_dir``, each is saved to
    ``<out_dir>/<sanitised object name>.<ext>`` (names made distinct) and becomes a file image
    pointing there, relative to the blend file when it has been saved. All files are written
    (to temporary names, then renamed) before any image of the blend file changes, so a
    failure leaves the images as they were.

    Parameters
    ----------
    result : BakeResult
    read_info : ReadInfo
    out_dir : str, optional
    output_format : {"EXR", "EXR_HALF", "HDR", "PNG_RGBM", "PNG_LOGLUV"}
        The files' format (:data:`core.output.encode.FORMATS`): float or half OpenEXR RGBA, Radiance
        HDR (RGBE, no alpha), or 8-bit PNG holding RGBM (range 8) or LogLuv bytes exactly.
        A PNG image is ``Non-Color`` and marked with the custom properties
        ``radiosity_encoding`` ("RGBM" / "LOGLUV") and ``radiosity_rgbm_range``. Without
        ``out_dir`` the images stay float in the blend file whatever the format.
    atlas : bool
        Pack every object's whole lightmap into one image ``Lightmap_Atlas`` (file
        ``atlas.<ext>``; :func:`core.output.atlas.pack`, power-of-two size, 4-texel gaps), rewrite
        each object's "Lightmap" UVs by ``u' = (x0 + u w) / W``, ``v' = (y0 + v h) / H`` and
        point every ``object.radiosity.image`` at the atlas. The atlas image's custom property
        ``radiosity_atlas`` holds ``{object name: [x0, y0, w, h]}``. Needs Lightmap layers
        Radiosity Baker created, one mesh per object.

    Returns
    -------
    dict of str -> bpy.types.Image
        Object name -> image (the same image for all with ``atlas``). The file of each image
        is ``bpy.path.abspath(image.filepath)``.
    """
    try:
        fmt = _encode.check_format(output_format)
    except ValueError as e:
        raise InputError(str(e)) from None
    ext = _encode.FORMATS[fmt][0]
    baked = read_info.baked()
    order = [i for i in sorted(result.images) if i in baked]
    arrays = []
    for oi in order:
        arr = np.ascontiguousarray(result.images[oi], dtype=np.float32)
        if arr.ndim != 3 or arr.shape[2] != 4:
            raise InputError(f"the bake returned a {arr.shape} image for '{baked[oi].name}'")
        arrays.append(arr)
    packing = None
    if atlas and order:
        _check_atlas_meshes([baked[oi] for oi in order])
        try:
            packing = _atlas.pack([(a.shape[1], a.shape[0]) for a in arrays])
        except ValueError as e:
            raise InputError(f"atlas: {e}") from None
        to_write = [_atlas.compose(arrays, packing)]
        file_names = [ATLAS_FILE + ext]
    else:
        to_write = arrays
        file_names = paths.unique_file_names([baked[i].name for i in order], ext)
    files = [None] * len(to_write)
    if out_dir is not None:
        out_dir = os.path.abspath(out_dir)
        try:
            os.makedirs(out_dir, exist_ok=True)
        except OSError as e:
            raise InputError(f"cannot create the output folder {out_dir}: {e.strerror}") from None
        try:
            files = [paths.child_path(out_dir, f) for f in file_names]
        except ValueError as e:
            raise InputError(str(e)) from None
        if files:
            _save_all(to_write, files, _stage_file(fmt), ext)
    images = {}
    claimed: set[int] = set()
    written = []
    for arr, path, oi in zip(to_write, files, order if packing is None else [None],
                             strict=True):
        obj = None if oi is None else baked[oi].object
        name = ATLAS_IMAGE if oi is None else IMAGE_PREFIX + baked[oi].name
        height, width = arr.shape[:2]
        img = _claim_image(obj, name, width, height, claimed, shared=oi is None)
        claimed.add(img.as_pointer())
        img.colorspace_settings.name = LINEAR_COLORSPACE
        img.alpha_mode = "CHANNEL_PACKED"
        img.pixels.foreach_set(arr.ravel())
        img.update()
        if ATLAS_RECTS in img:
            del img[ATLAS_RECTS]
        if path is not None:
            img.filepath_raw = bpy.path.relpath(path) if bpy.data.filepath else path
            img.source = "FILE"
        _set_image_format(img, fmt, path)
        written.append(img)
    if packing is None:
        for oi, img in zip(order, written, strict=True):
            baked[oi].object.radiosity.image = img
            images[baked[oi].name] = img
        return images
    img = written[0] if written else None
    rects = {}
    for oi, (x0, y0), (w, h) in zip(order, packing.offsets, packing.sizes, strict=True):
        entry = baked[oi]
        _remap_lightmap_uvs(entry, (int(x0), int(y0)), (int(w), int(h)), packing.size)
        rects[entry.name] = [int(x0), int(y0), int(w), int(h)]
        entry.object.radiosity.image = img
        images[entry.name] = img
    if img is not None:
        img[ATLAS_RECTS] = rects
    return images


SH_LAYERS = ("l0", "l1x", "l1y", "l1z")
"""The directional lightmap files of an object: ``<object>_sh_<layer>.exr``, float RGBA, RGB
the coefficients L00, L1x, L1y, L1z per colour (Blender's world axes; the decode in
``core.texels.directional``), alpha coverage."""


def write_directional(result: BakeResult, read_info: ReadInfo, out_dir: str,
                      taken=()) -> dict:
    """Save every object's directional lightmaps (``result.directional``) as the float EXRs
    of :data:`SH_LAYERS` in ``out_dir`` (names distinct from ``taken``, the folder's other
    files); returns object name -> the four file names. Nothing is written into the blend
    file."""
    baked = read_info.baked()
    order = [oi for oi in sorted(result.directional) if oi in baked]
    names = paths.unique_file_names(
        [f"{baked[oi].name}_sh_{layer}" for oi in order for layer in SH_LAYERS], ".exr",
        taken=taken)
    arrays = [np.ascontiguousarray(result.directional[oi][k], dtype=np.float32)
              for oi in order for k in range(len(SH_LAYERS))]
    if arrays:
        _save_all(arrays, [paths.child_path(out_dir, n) for n in names])
    k = len(SH_LAYERS)
    return {baked[oi].name: names[i * k:(i + 1) * k] for i, oi in enumerate(order)}


def write_ao(result: BakeResult, read_info: ReadInfo, out_dir: str, taken=()) -> dict:
    """Save every object's ambient occlusion (``result.ao``) as ``<object>_ao.png``: 8-bit
    linear grey (``round(255 ao)``, no sRGB curve: load it as non-colour data, as engines
    read occlusion), alpha 255 on covered texels; returns object name -> file name."""
    baked = read_info.baked()
    order = [oi for oi in sorted(result.ao) if oi in baked]
    names = paths.unique_file_names([f"{baked[oi].name}_ao" for oi in order], ".png",
                                    taken=taken)

    def stage(arr, path):
        rgba = np.empty(arr.shape[:2] + (4,), dtype=np.uint8)
        rgba[..., :3] = np.rint(np.clip(arr[..., :1], 0.0, 1.0) * 255.0).astype(np.uint8)
        rgba[..., 3] = np.where(arr[..., 3] > 0, 255, 0)
        with open(path, "wb") as f:
            f.write(_encode.png_bytes(rgba))

    if order:
        _save_all([result.ao[oi] for oi in order], [paths.child_path(out_dir, n) for n in names],
                  stage, ".png")
    return {baked[oi].name: n for oi, n in zip(order, names, strict=True)}


def decoded_image(image, name: str):
    """A new float image ``name`` (linear, alpha 1) of the radiance an 8-bit RGBM or LogLuv
    lightmap ``image`` holds (its :data:`ENCODING_KEY`; :data:`RGBM_RANGE_KEY` the RGBM range)."""
    w, h = image.size
    px = np.empty(w * h * 4, dtype=np.float32)
    image.pixels.foreach_get(px)
    # Blender gives the stored bytes / 255 for a Non-Color, channel-packed 8-bit image
    rgba8 = np.rint(px.reshape(-1, 4) * 255.0).astype(np.uint8)
    if image.get(ENCODING_KEY) == "RGBM":
        rgb = _encode.rgbm_decode(rgba8, float(image.get(RGBM_RANGE_KEY, _encode.RGBM_RANGE)))
    else:
        rgb = _encode.logluv_decode(rgba8)
    out = np.ones((w * h, 4), dtype=np.float32)
    out[:, :3] = rgb.reshape(-1, 3)
    decoded = bpy.data.images.new(name, w, h, alpha=True, float_buffer=True)
    decoded.colorspace_settings.name = LINEAR_COLORSPACE
    decoded.pixels.foreach_set(out.ravel())
    return decoded
