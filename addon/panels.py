"""Panels: Render Properties > Radiosity Bake (with Advanced), Object Properties > Lightmap,
and the 3D View sidebar tab "Radiosity"."""

from __future__ import annotations

import bpy


def _scene_ready(context) -> bool:
    return context.scene is not None and hasattr(context.scene, "radiosity")


def _mesh_object(context):
    obj = getattr(context, "object", None)
    if obj is not None and obj.type == "MESH" and hasattr(obj, "radiosity"):
        return obj
    return None


def draw_size(layout, props) -> None:
    """Lightmap size: the mode and the resolution or texel density it uses."""
    col = layout.column()
    col.prop(props, "resolution_mode")
    if props.resolution_mode == "FIXED":
        col.prop(props, "resolution")
    else:
        col.prop(props, "texels_per_meter")
        if props.resolution_mode == "AUTO":
            col.prop(props, "texel_budget")


def draw_progress(layout, context) -> bool:
    """The running bake's progress bar and stage; False (nothing drawn) when idle."""
    status = getattr(context.window_manager, "radiosity", None)
    if status is None or not status.running:
        return False
    eta = f", {status.eta:.0f} s left" if status.eta >= 0 else ""
    text = f"{status.stage} {100.0 * status.progress:.0f}%{eta}"
    col = layout.column(align=True)
    if hasattr(col, "progress"):  # Blender 4.0+
        col.progress(factor=status.progress, type="BAR", text=text)
    else:
        col.prop(status, "progress", text=text, slider=True)
    col.label(text="Press Esc to cancel", icon="CANCEL")
    return True


def draw_buttons(layout, context) -> None:
    """Bake / Bake Selected / Clear / Preview / Export glTF."""
    props = context.scene.radiosity
    running = draw_progress(layout, context)
    col = layout.column(align=True)
    col.enabled = not running
    row = col.row(align=True)
    op = row.operator("radiosity.bake", text="Bake", icon="RENDER_STILL")
    op.selected_only = False
    op = row.operator("radiosity.bake", text="Bake Selected", icon="RESTRICT_SELECT_OFF")
    op.selected_only = True
    row = col.row(align=True)
    row.operator("radiosity.clear", text="Clear", icon="TRASH")
    on = bool(props.preview)
    op = row.operator("radiosity.preview", text="Preview", icon="HIDE_OFF" if on else "HIDE_ON",
                      depress=on)
    op.action = "TOGGLE"
    col.operator("radiosity.export_gltf", text="Export glTF", icon="EXPORT")


def _split(layout):
    layout.use_property_split = True
    layout.use_property_decorate = False
    return layout


class RENDER_PT_radiosity_baker(bpy.types.Panel):
    """Scene bake settings and the Bake / Bake Selected / Clear / Preview buttons."""

    bl_label = "Radiosity Bake"
    bl_idname = "RENDER_PT_radiosity_baker"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context):
        return _scene_ready(context)

    def draw(self, context):
        layout = _split(self.layout)
        props = context.scene.radiosity
        layout.prop(props, "preset")
        draw_size(layout, props)
        layout.prop(props, "mode")
        layout.prop(props, "output_dir")
        layout.prop(props, "output_format")
        layout.prop(props, "atlas")
        layout.prop(props, "directional")
        layout.prop(props, "ambient_occlusion")
        layout.prop(props, "tolerance")
        draw_buttons(layout, context)


class RENDER_PT_radiosity_baker_advanced(bpy.types.Panel):
    """The settings most bakes leave alone (folded by default)."""

    bl_label = "Advanced"
    bl_idname = "RENDER_PT_radiosity_baker_advanced"
    bl_parent_id = "RENDER_PT_radiosity_baker"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context):
        return _scene_ready(context)

    def draw(self, context):
        layout = _split(self.layout)
        props = context.scene.radiosity
        layout.prop(props, "reuse_uv")
        layout.prop(props, "threads")
        layout.prop(props, "seed")
        layout.prop(props, "solver")
        layout.prop(props, "memory_budget_gib")


def draw_object(layout, obj) -> None:
    """An object's lightmap settings and its result image."""
    settings = obj.radiosity
    layout.prop(settings, "include")
    if not settings.include:
        layout.label(text="Occluder only: casts shadows and reflects light, no lightmap",
                     icon="INFO")
    col = layout.column()
    col.active = settings.include
    col.prop(settings, "resolution", text="Resolution Override")
    layout.prop(settings, "image")
    image = settings.image
    if image is not None:
        w, h = image.size
        layout.label(text=f"{w} x {h} texels", icon="IMAGE_DATA")


class OBJECT_PT_radiosity_lightmap(bpy.types.Panel):
    """Per-object lightmap settings and the baked image."""

    bl_label = "Lightmap"
    bl_idname = "OBJECT_PT_radiosity_lightmap"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "object"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context):
        return _mesh_object(context) is not None

    def draw(self, context):
        draw_object(_split(self.layout), context.object)


class VIEW3D_PT_radiosity_baker(bpy.types.Panel):
    """The essentials in the 3D View sidebar (N panel), tab "Radiosity"."""

    bl_label = "Radiosity Bake"
    bl_idname = "VIEW3D_PT_radiosity_baker"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Radiosity"

    @classmethod
    def poll(cls, context):
        return _scene_ready(context)

    def draw(self, context):
        layout = _split(self.layout)
        props = context.scene.radiosity
        layout.prop(props, "preset")
        draw_size(layout, props)
        layout.prop(props, "mode")
        layout.prop(props, "output_dir", text="Output")
        draw_buttons(layout, context)


class VIEW3D_PT_radiosity_baker_object(bpy.types.Panel):
    """The active object's lightmap in the sidebar."""

    bl_label = "Active Object"
    bl_idname = "VIEW3D_PT_radiosity_baker_object"
    bl_parent_id = "VIEW3D_PT_radiosity_baker"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Radiosity"

    @classmethod
    def poll(cls, context):
        return _mesh_object(context) is not None

    def draw(self, context):
        draw_object(_split(self.layout), context.object)


CLASSES = (
    RENDER_PT_radiosity_baker,
    RENDER_PT_radiosity_baker_advanced,
    OBJECT_PT_radiosity_lightmap,
    VIEW3D_PT_radiosity_baker,
    VIEW3D_PT_radiosity_baker_object,
)
