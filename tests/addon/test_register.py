"""register()/unregister() are exact mirrors and can be repeated."""

from types import SimpleNamespace

import bpy
import radiosity_baker
from radiosity_baker.addon import MODULES, is_registered


def _all_classes():
    return [cls for module in MODULES for cls in module.CLASSES]


def _state():
    return {
        "scene_prop": hasattr(bpy.types.Scene, "radiosity"),
        "object_prop": hasattr(bpy.types.Object, "radiosity"),
        "operator": hasattr(bpy.types, "RADIOSITY_OT_bake"),
        "panel": hasattr(bpy.types, "RENDER_PT_radiosity_baker"),
        "classes": [cls.is_registered for cls in _all_classes()],
    }


def test_register_unregister_twice(blank):
    n = len(_all_classes())
    assert _state() == {"scene_prop": False, "object_prop": False, "operator": False,
                        "panel": False, "classes": [False] * n}
    for _ in range(2):
        radiosity_baker.register()
        assert is_registered()
        assert _state() == {"scene_prop": True, "object_prop": True, "operator": True,
                            "panel": True, "classes": [True] * n}
        radiosity_baker.unregister()
        assert not is_registered()
        assert _state() == {"scene_prop": False, "object_prop": False, "operator": False,
                            "panel": False, "classes": [False] * n}


def test_register_is_idempotent(blank):
    radiosity_baker.register()
    radiosity_baker.register()  # second call is a no-op, not an "already registered" error
    radiosity_baker.unregister()
    assert not hasattr(bpy.types.Scene, "radiosity")
    radiosity_baker.unregister()  # nothing left to remove


def test_properties_defaults_and_tooltips(addon):
    scene = bpy.context.scene
    props = scene.radiosity
    assert props.preset == "default"
    assert props.resolution_mode == "AUTO" and props.texel_budget == 1_000_000
    assert props.mode == "radiance"
    assert props.reuse_uv is False
    assert {i.identifier for i in props.bl_rna.properties["preset"].enum_items} == {
        "draft", "default", "high"}
    mesh = bpy.data.meshes.new("m")
    obj = bpy.data.objects.new("o", mesh)
    assert obj.radiosity.include is True
    assert obj.radiosity.resolution == 0
    assert obj.radiosity.image is None
    for group in (props, obj.radiosity, bpy.context.window_manager.radiosity):
        for prop in group.bl_rna.properties:
            if prop.identifier in ("rna_type", "name"):
                continue
            assert prop.description, f"{prop.identifier} has no tooltip"


def test_every_operator_panel_and_property_has_a_tooltip(addon):
    from radiosity_baker.addon import operators, panels, properties

    assert [c.bl_idname for c in operators.CLASSES] == [
        "radiosity.bake", "radiosity.clear", "radiosity.preview", "radiosity.export_gltf"]
    checked = 0
    for cls in operators.CLASSES:
        module, name = cls.bl_idname.split(".")
        rna = getattr(getattr(bpy.ops, module), name).get_rna_type()
        assert rna.description, f"{cls.bl_idname} has no tooltip"
        for prop in rna.properties:
            if prop.identifier == "rna_type":
                continue
            assert prop.description, f"{cls.bl_idname}.{prop.identifier} has no tooltip"
            if prop.type == "ENUM":
                for item in prop.enum_items:
                    assert item.description, f"{prop.identifier}: {item.identifier}"
            checked += 1
    # bake.selected_only, preview.action, export_gltf.filepath / check_existing / filter_glob
    assert checked == 5
    for group in properties.CLASSES:
        for prop in group.bl_rna.properties:
            if prop.type == "ENUM":
                for item in prop.enum_items:
                    assert item.description, f"{prop.identifier}: {item.identifier}"
    for cls in panels.CLASSES:
        assert cls.__doc__, cls.__name__
    # Bake Selected has its own tooltip
    bake = bpy.types.RADIOSITY_OT_bake
    assert "selected" in bake.description(bpy.context, SimpleNamespace(selected_only=True))
    assert bake.description(bpy.context, SimpleNamespace(selected_only=False)) is None


def test_window_manager_status_is_registered_and_removed(blank):
    radiosity_baker.register()
    status = bpy.context.window_manager.radiosity
    assert (status.running, status.progress, status.stage, status.eta) == (False, 0.0, "", -1.0)
    assert bpy.context.scene.radiosity.preview is False
    radiosity_baker.unregister()
    assert not hasattr(bpy.types.WindowManager, "radiosity")
    assert not hasattr(bpy.types, "RADIOSITY_OT_preview")
