"""Clearing a bake: everything bakes added to the open blend file, removed."""

from __future__ import annotations

import bpy

# Inside Blender this package is ``bl_ext.<repo>.radiosity_baker``: only relative imports work.
from .images import IMAGE_MARK
from .uvs import UV_KEY, UV_LAYER, UV_MARK


def clear_bake() -> dict:
    """Remove from the open blend file everything bakes added to it.

    The "Lightmap" UV layers Radiosity Baker created (not ones it found and reused), the
    images it created (unless something else, e.g. a material, uses them now: those are kept
    and named in ``kept``) and every ``object.radiosity.image``. Linked library data is not
    touched; the EXR files on disk are not deleted.

    Returns
    -------
    dict
        ``{"uv_layers": int, "images": int, "kept": [image names]}``.
    """
    ours = [im for im in bpy.data.images if im.get(IMAGE_MARK) and im.library is None]
    ours_ptr = {im.as_pointer() for im in ours}
    for obj in bpy.data.objects:
        settings = getattr(obj, "radiosity", None)
        if obj.library is not None or settings is None:
            continue
        img = settings.image
        if img is not None and img.as_pointer() in ours_ptr:
            settings.image = None
    layers = 0
    for mesh in bpy.data.meshes:
        if mesh.library is not None or UV_MARK not in mesh:
            continue
        layer = mesh.uv_layers.get(UV_LAYER)
        if layer is not None:
            mesh.uv_layers.remove(layer)
            layers += 1
        del mesh[UV_MARK]
        if UV_KEY in mesh:
            del mesh[UV_KEY]
        mesh.update()
    removed, kept = 0, []
    for im in ours:
        if im.users - int(im.use_fake_user) > 0:
            kept.append(im.name)
            continue
        bpy.data.images.remove(im)
        removed += 1
    return {"uv_layers": layers, "images": removed, "kept": kept}
