"""Panels: registration, poll, draw() on a recording layout, and Bake Selected."""

import bpy
import numpy as np
import pytest
import radiosity_baker
from radiosity_baker.addon import panels

from .conftest import FakeLayout, draw_panel

PANELS = {
    "RENDER_PT_radiosity_baker": ("PROPERTIES", "WINDOW", "render", None),
    "RENDER_PT_radiosity_baker_advanced": ("PROPERTIES", "WINDOW", "render",
                                           "RENDER_PT_radiosity_baker"),
    "OBJECT_PT_radiosity_lightmap": ("PROPERTIES", "WINDOW", "object", None),
    "VIEW3D_PT_radiosity_baker": ("VIEW_3D", "UI", None, None),
    "VIEW3D_PT_radiosity_baker_object": ("VIEW_3D", "UI", None, "VIEW3D_PT_radiosity_baker"),
}


def test_panels_register_and_unregister_cleanly(blank):
    assert sorted(c.__name__ for c in panels.CLASSES) == sorted(PANELS)
    for _ in range(2):
        radiosity_baker.register()
        for name, (space, region, ctx, parent) in PANELS.items():
            cls = getattr(bpy.types, name)
            assert cls.is_registered
            assert (cls.bl_space_type, cls.bl_region_type) == (space, region)
            assert getattr(cls, "bl_context", None) == ctx
            assert getattr(cls, "bl_parent_id", None) == parent
        assert bpy.types.VIEW3D_PT_radiosity_baker.bl_category == "Radiosity"
        assert bpy.types.RENDER_PT_radiosity_baker.bl_label == "Radiosity Bake"
        assert bpy.types.OBJECT_PT_radiosity_lightmap.bl_label == "Lightmap"
        # the Advanced options are folded until opened
        assert "DEFAULT_CLOSED" in panels.RENDER_PT_radiosity_baker_advanced.bl_options
        radiosity_baker.unregister()
        for name in PANELS:
            assert not hasattr(bpy.types, name), name
            assert not getattr(panels, name).is_registered


def _ops(layout):
    return [(op.idname, dict(op.values)) for op in layout.operators]


def test_render_panel_draws_settings_and_the_five_buttons(addon, build):
    props = bpy.context.scene.radiosity
    layout = draw_panel(panels.RENDER_PT_radiosity_baker)
    names = [name for owner, name in layout.props]
    assert names == ["preset", "resolution_mode", "texels_per_meter", "texel_budget", "mode",
                     "output_dir", "output_format", "atlas", "directional",
                     "ambient_occlusion", "tolerance"]
    assert _ops(layout) == [
        ("radiosity.bake", {"selected_only": False}),
        ("radiosity.bake", {"selected_only": True}),
        ("radiosity.clear", {}),
        ("radiosity.preview", {"action": "TOGGLE"}),
        ("radiosity.export_gltf", {}),
    ]
    assert [op.kwargs["text"] for op in layout.operators] == [
        "Bake", "Bake Selected", "Clear", "Preview", "Export glTF"]
    assert layout.operators[3].kwargs["depress"] is False  # preview is off
    assert layout.progress_bars == []  # no bake running
    props.resolution_mode = "FIXED"
    names = [name for owner, name in draw_panel(panels.RENDER_PT_radiosity_baker).props]
    assert "resolution" in names and "texels_per_meter" not in names
    adv = draw_panel(panels.RENDER_PT_radiosity_baker_advanced)
    assert [name for owner, name in adv.props] == ["reuse_uv", "threads", "seed", "solver",
                                                   "memory_budget_gib"]
    # every scene setting is drawn somewhere
    drawn = {name for owner, name in layout.props + adv.props} | {"resolution"}
    settings = {p.identifier for p in props.bl_rna.properties} - {"rna_type", "name", "preview"}
    assert settings == drawn


def test_progress_bar_while_a_bake_runs(addon):
    status = bpy.context.window_manager.radiosity
    status.running, status.progress, status.stage, status.eta = True, 0.25, "visibility", 12.0
    try:
        for cls in (panels.RENDER_PT_radiosity_baker, panels.VIEW3D_PT_radiosity_baker):
            layout = draw_panel(cls)
            assert layout.progress_bars == [(0.25, "visibility 25%, 12 s left")]
            assert "Press Esc to cancel" in layout.labels
    finally:
        status.running = False
    # Blender < 4.0 has no layout.progress: the factor is drawn as a slider instead
    layout = _OldLayout()
    status.running = True
    try:
        assert panels.draw_progress(layout, bpy.context)
    finally:
        status.running = False
    assert layout.progress_bars == [] and ("RadiosityBakeStatus", "progress") in layout.props
    assert not panels.draw_progress(FakeLayout(), bpy.context)  # idle: nothing


class _OldLayout(FakeLayout):
    @property
    def progress(self):
        raise AttributeError("progress")


def test_object_and_sidebar_panels(addon, build):
    floor, box, lamp = build.tiny_room(resolution=16)
    assert not panels.OBJECT_PT_radiosity_lightmap.poll(bpy.context)  # no active object
    bpy.context.view_layer.objects.active = box
    assert panels.OBJECT_PT_radiosity_lightmap.poll(bpy.context)
    layout = draw_panel(panels.OBJECT_PT_radiosity_lightmap)
    assert [name for owner, name in layout.props] == ["include", "resolution", "image"]
    assert layout.labels == []
    box.radiosity.include = False
    layout = draw_panel(panels.OBJECT_PT_radiosity_lightmap)
    assert layout.labels == ["Occluder only: casts shadows and reflects light, no lightmap"]
    box.radiosity.include = True
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    layout = draw_panel(panels.VIEW3D_PT_radiosity_baker_object)
    assert layout.labels == ["16 x 16 texels"]
    side = draw_panel(panels.VIEW3D_PT_radiosity_baker)
    assert [name for owner, name in side.props] == [
        "preset", "resolution_mode", "resolution", "mode", "output_dir"]
    assert [op.kwargs["text"] for op in side.operators] == [
        "Bake", "Bake Selected", "Clear", "Preview", "Export glTF"]
    assert bpy.ops.radiosity.preview() == {"FINISHED"}
    side = draw_panel(panels.VIEW3D_PT_radiosity_baker)
    assert side.operators[3].kwargs["depress"] is True
    assert bpy.ops.radiosity.preview() == {"FINISHED"}
    # a light is no mesh: no Lightmap panel
    light = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    bpy.context.scene.collection.objects.link(light)
    bpy.context.view_layer.objects.active = light
    assert not panels.OBJECT_PT_radiosity_lightmap.poll(bpy.context)


def test_bake_selected_bakes_exactly_the_selected_objects(addon, build):
    floor, box, lamp = build.tiny_room(resolution=16)
    other = build.link("Other", build.cube_mesh("OtherMesh", 0.2), (1.2, 1.2, 0.2))
    other.radiosity.include = False  # an explicit selection wins over the include flag
    for obj in bpy.context.scene.objects:
        obj.select_set(obj in (floor, other))
    assert bpy.ops.radiosity.bake(selected_only=True) == {"FINISHED"}
    assert floor.radiosity.image is not None and other.radiosity.image is not None
    assert box.radiosity.image is None and lamp.radiosity.image is None
    assert "Lightmap" in floor.data.uv_layers and "Lightmap" in other.data.uv_layers
    assert "Lightmap" not in box.data.uv_layers and "Lightmap" not in lamp.data.uv_layers
    # the unselected still occlude and reflect: the box shadows the floor, the lamp lights it
    w, h = floor.radiosity.image.size
    px = np.empty(w * h * 4, np.float32)
    floor.radiosity.image.pixels.foreach_get(px)
    px = px.reshape(h, w, 4)
    lit = px[px[..., 3] == 1, :3].sum(axis=1)
    assert lit.max() > 0 and lit.min() < 0.5 * lit.max()
    # nothing selected: one line, nothing baked
    for obj in bpy.context.scene.objects:
        obj.select_set(False)
    with pytest.raises(RuntimeError, match="Bake Selected: no mesh object is selected"):
        bpy.ops.radiosity.bake(selected_only=True)
