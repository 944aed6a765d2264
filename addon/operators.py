"""Operators: ``radiosity.bake``."""

from __future__ import annotations

import bpy

# Inside Blender this package is ``bl_ext.<repo>.radiosity_baker``: only relative imports work.
from ..core.types import Progress, RadiosityError  # noqa: TID252
from . import pipeline


class _WindowProgress(Progress):
    """Shows the bake's progress in the window manager's progress indicator."""

    def __init__(self, wm):
        self.wm = wm

    def update(self, stage: str, fraction: float) -> None:
        if self.wm is not None:
            self.wm.progress_update(max(0.0, min(1.0, fraction)))


class RADIOSITY_OT_bake(bpy.types.Operator):
    """Bake diffuse global illumination (emitters, lights, world) into a lightmap per object"""

    bl_idname = "radiosity.bake"
    bl_label = "Bake Radiosity"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        return context.scene is not None and hasattr(context.scene, "radiosity")

    def execute(self, context):
        scene = context.scene
        props = scene.radiosity
        out_dir = None
        if props.output_dir:
            if props.output_dir.startswith("//") and not bpy.data.filepath:
                self.report(
                    {"WARNING"},
                    "The blend file is not saved, so the relative output folder has no place: "
                    "images are kept in the blend file only",
                )
            else:
                out_dir = bpy.path.abspath(props.output_dir)
        if context.mode != "OBJECT" and bpy.ops.object.mode_set.poll():
            bpy.ops.object.mode_set(mode="OBJECT")
        wm = context.window_manager
        progress = _WindowProgress(wm if context.window is not None else None)
        if progress.wm is not None:
            wm.progress_begin(0.0, 1.0)
        try:
            result, images, report = pipeline.bake_scene(
                scene, context.evaluated_depsgraph_get(), None, out_dir, progress,
                cache=pipeline.session_cache(),
            )
        except RadiosityError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        finally:
            if progress.wm is not None:
                wm.progress_end()
        for warning in report["warnings"]:
            self.report({"WARNING"}, warning)
        total = report["timings"].get("pipeline", 0.0)
        self.report({"INFO"}, f"Baked {len(images)} lightmaps in {total:.1f} s")
        return {"FINISHED"}


CLASSES = (RADIOSITY_OT_bake,)
