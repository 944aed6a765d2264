"""Fixtures for the add-on tests: a factory-fresh empty Blender per test, the add-on registered."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import SimpleNamespace

import bpy
import numpy as np
import pytest
import radiosity_baker

REPO = Path(__file__).resolve().parents[2]


def load_script(name: str, path: Path):
    """A script of the repository (``bench/``, ``sample_blends/``) as the module ``name``."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def blank():
    """Factory settings with an empty scene; the add-on is NOT registered."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield bpy.context.scene


@pytest.fixture
def addon(blank):
    """Factory settings, empty scene, add-on registered for the test and unregistered after."""
    radiosity_baker.register()
    try:
        yield blank
    finally:
        radiosity_baker.unregister()


# --------------------------------------------------------------------------------------------
# scene building helpers (data API only, no operators, so they work without a window)


def _link(name, mesh, location=(0, 0, 0), rotation=(0, 0, 0), scale=(1, 1, 1)):
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = location
    obj.rotation_euler = rotation
    obj.scale = scale
    return obj


def make_mesh(name, vertices, faces, uv_name="UVMap"):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(v) for v in vertices], [], [tuple(f) for f in faces])
    mesh.update()
    if uv_name:
        layer = mesh.uv_layers.new(name=uv_name)
        n = len(mesh.loops)
        # distinctive user data, to check it is left byte-identical
        uv = np.stack([np.linspace(0.1, 0.9, n), np.linspace(0.9, 0.2, n)], 1).astype(np.float32)
        layer.uv.foreach_set("vector", uv.ravel())
    return mesh


def cube_mesh(name="CubeMesh", half=1.0):
    h = half
    v = [(-h, -h, -h), (h, -h, -h), (h, h, -h), (-h, h, -h),
         (-h, -h, h), (h, -h, h), (h, h, h), (-h, h, h)]
    f = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    return make_mesh(name, v, f)


def plane_mesh(name="PlaneMesh", half=1.0):
    """A square in z = 0 facing +z."""
    h = half
    return make_mesh(name, [(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)], [(0, 1, 2, 3)])


def principled(name, base=(0.8, 0.8, 0.8), emission=(1, 1, 1), strength=0.0):
    mat = bpy.data.materials.new(name)
    node = mat.node_tree.nodes["Principled BSDF"]
    node.inputs["Base Color"].default_value = (*base, 1.0)
    node.inputs["Emission Color"].default_value = (*emission, 1.0)
    node.inputs["Emission Strength"].default_value = strength
    return mat


def shader(name, kind, **inputs):
    """A material whose output is one shader node of type ``kind`` with ``inputs`` set."""
    mat = bpy.data.materials.new(name)
    nodes = mat.node_tree.nodes
    for n in list(nodes):
        if n.bl_idname != "ShaderNodeOutputMaterial":
            nodes.remove(n)
    out = nodes["Material Output"]
    node = nodes.new(kind)
    for key, value in inputs.items():
        node.inputs[key].default_value = value
    mat.node_tree.links.new(node.outputs[0], out.inputs["Surface"])
    return mat


def emissive_lamp(name="Lamp", z=2.0, half=0.5, color=(1, 1, 1), strength=5.0):
    """A downward-facing emissive Principled square at height ``z``."""
    obj = _link(name, plane_mesh(name + "Mesh", half), (0, 0, z), (math.pi, 0, 0))
    obj.data.materials.append(principled(name + "Mat", (0.5, 0.5, 0.5), color, strength))
    return obj


def tiny_room(resolution=16):
    """Floor, a cube on it and an emissive square above: the smallest useful bake."""
    floor = _link("Floor", plane_mesh("FloorMesh", 2.0))
    cube = _link("Box", cube_mesh("BoxMesh", 0.5), (0, 0, 0.5))
    lamp = emissive_lamp(z=2.0)
    props = bpy.context.scene.radiosity
    props.preset = "draft"
    props.resolution_mode = "FIXED"
    props.resolution = resolution
    props.output_dir = ""
    return floor, cube, lamp


@pytest.fixture
def build():
    """The scene-building helpers as one namespace."""
    return SimpleNamespace(
        link=_link, make_mesh=make_mesh, cube_mesh=cube_mesh, plane_mesh=plane_mesh,
        principled=principled, shader=shader, emissive_lamp=emissive_lamp, tiny_room=tiny_room,
    )


# --------------------------------------------------------------------------------------------
# snapshots of the open file (for "nothing lost" checks)

_ID_COLLECTIONS = ("objects", "meshes", "materials", "images", "scenes", "collections",
                   "node_groups", "worlds", "textures", "libraries", "lights", "cameras")


def _value(v):
    if hasattr(v, "__len__") and not isinstance(v, str):
        return tuple(float(x) for x in v)
    if isinstance(v, float):
        return float(v)
    return v


def _node_tree(nt):
    if nt is None:
        return None
    nodes = {}
    for n in nt.nodes:
        inputs = tuple((s.identifier, _value(s.default_value)) for s in n.inputs
                       if hasattr(s, "default_value"))
        extra = getattr(n, "image", None)
        nodes[n.name] = (n.bl_idname, inputs, extra.name if extra is not None else None,
                         n.mute)
    links = sorted((lk.from_node.name, lk.from_socket.identifier, lk.to_node.name,
                    lk.to_socket.identifier, lk.is_muted) for lk in nt.links)
    return nodes, links


def snapshot_file():
    """Everything a bake could change in the open blend file, as comparable plain values:
    ID counts and names, per mesh its geometry, UV layers (names, data bytes, active ones),
    attributes and custom properties, per material its node tree (nodes, types, default
    values, links), per image its settings and pixels, per object its lightmap pointer."""
    snap = {c: sorted(i.name for i in getattr(bpy.data, c)) for c in _ID_COLLECTIONS}
    meshes = {}
    for m in bpy.data.meshes:
        n = len(m.loops)
        uvs = {}
        for layer in m.uv_layers:
            a = np.empty(2 * n, np.float32)
            if n:
                layer.uv.foreach_get("vector", a)
            uvs[layer.name] = a.tobytes()
        co = np.empty(3 * len(m.vertices), np.float32)
        m.vertices.foreach_get("co", co)
        meshes[m.name] = dict(
            uv_names=[u.name for u in m.uv_layers], uvs=uvs,
            active=m.uv_layers.active_index,
            render=[u.name for u in m.uv_layers if u.active_render],
            attributes=sorted(a.name for a in m.attributes), keys=sorted(m.keys()),
            co=co.tobytes(), counts=(len(m.vertices), len(m.edges), n, len(m.polygons)),
            materials=[x.name if x else None for x in m.materials],
        )
    snap["mesh_data"] = meshes
    snap["material_data"] = {m.name: _node_tree(m.node_tree) for m in bpy.data.materials}
    images = {}
    for im in bpy.data.images:
        px = np.empty(len(im.pixels), np.float32)  # len() loads a file image's pixels
        if len(px):
            im.pixels.foreach_get(px)
        images[im.name] = (im.source, im.filepath_raw, tuple(im.size), im.is_float,
                           im.colorspace_settings.name, sorted(im.keys()), px.tobytes())
    snap["image_data"] = images
    snap["object_data"] = {
        o.name: (o.radiosity.image.name if o.radiosity.image else None,
                 [s.material.name if s.material else None for s in o.material_slots])
        for o in bpy.data.objects if hasattr(o, "radiosity")
    }
    return snap


def files_under(folder):
    """Sorted paths (relative, '/'-separated) of every file below ``folder``."""
    import os

    out = []
    for dirpath, _dirs, names in os.walk(folder):
        for name in names:
            out.append(os.path.relpath(os.path.join(dirpath, name), folder).replace(os.sep, "/"))
    return sorted(out)


# --------------------------------------------------------------------------------------------
# headless stand-ins for the UI (panels and the modal bake without a window)


class FakeOperatorProps:
    """What ``layout.operator()`` returns: records the properties a panel sets."""

    def __init__(self, idname, kwargs):
        object.__setattr__(self, "idname", idname)
        object.__setattr__(self, "kwargs", kwargs)
        object.__setattr__(self, "values", {})

    def __setattr__(self, name, value):
        self.values[name] = value


class FakeLayout:
    """A UILayout that records what a panel's draw() asks for: ``props`` as (owner, name),
    ``operators`` as FakeOperatorProps, ``labels`` and ``progress`` as texts / factors.
    Sub-layouts (row, column, box, split) share the records of their root."""

    def __init__(self, root=None):
        self._root = root or self
        if root is None:
            self.props, self.operators, self.labels, self.progress_bars = [], [], [], []
        self.use_property_split = self.use_property_decorate = False
        self.enabled = self.active = True

    def _sub(self, *args, **kwargs):
        return type(self)(self._root)

    row = column = box = split = column_flow = grid_flow = _sub

    def prop(self, data, name, **kwargs):
        assert name in data.bl_rna.properties, f"{name} is not a property of {data}"
        self._root.props.append((data.bl_rna.identifier, name))

    def operator(self, idname, **kwargs):
        op = FakeOperatorProps(idname, kwargs)
        self._root.operators.append(op)
        return op

    def label(self, text="", **kwargs):
        self._root.labels.append(text)

    def progress(self, factor=0.0, type="BAR", text=""):
        self._root.progress_bars.append((factor, text))

    def separator(self, **kwargs):
        pass


def draw_panel(panel_cls, context=None):
    """Run ``panel_cls.draw`` on a :class:`FakeLayout` (no window needed); the layout."""
    layout = FakeLayout()
    panel_cls.draw(type("P", (), {"layout": layout})(), context or bpy.context)
    return layout


class FakeWindowManager:
    """Records what the modal bake asks of the window manager; ``radiosity`` is the real
    status group of ``bpy.context.window_manager``."""

    def __init__(self):
        self.radiosity = bpy.context.window_manager.radiosity
        self.timers, self.removed, self.handlers, self.progress = [], [], [], []
        self.began = self.ended = 0

    def event_timer_add(self, step, window=None):
        timer = SimpleNamespace(time_step=step)
        self.timers.append(timer)
        return timer

    def event_timer_remove(self, timer):
        self.removed.append(timer)

    def modal_handler_add(self, operator):
        self.handlers.append(operator)
        return True

    def progress_begin(self, lo, hi):
        self.began += 1

    def progress_update(self, value):
        self.progress.append(value)

    def progress_end(self):
        self.ended += 1


class FakeWorkspace:
    def __init__(self):
        self.texts = []

    def status_text_set(self, text):
        self.texts.append(text)


def fake_context(selected=()):
    """A context for :class:`addon.operators.ModalBake` without a window."""
    return SimpleNamespace(
        scene=bpy.context.scene, window_manager=FakeWindowManager(), window=None,
        workspace=FakeWorkspace(), screen=None, mode="OBJECT",
        evaluated_depsgraph_get=bpy.context.evaluated_depsgraph_get,
        selected_objects=list(selected),
    )


TIMER = SimpleNamespace(type="TIMER", value="NOTHING")
ESC = SimpleNamespace(type="ESC", value="PRESS")


def run_modal(ctl, context, timeout=30.0, tick=0.02):
    """Send timer events to ``ctl.modal`` until it ends; its result."""
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        out = ctl.modal(context, TIMER)
        if out != {"PASS_THROUGH"}:
            return out
        time.sleep(tick)
    raise AssertionError("the modal bake did not end")
