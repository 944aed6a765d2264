"""Lightmap preview: each baked object shows its lightmap as emission, removable exactly.

:func:`enable` routes the Surface of each baked object's material(s) through a node group named
"Radiosity Lightmap Preview" (an Emission shader fed by an Image Texture of
``object.radiosity.image`` on the "Lightmap" UV map); :func:`disable` removes every node it
added and relinks the original Surface input, so the user's node trees come back exactly.

A material only one previewed object uses (through its own slots, or its mesh that no other
object uses) gets the nodes inserted. Every other slot (a material shared with other objects,
linked from a library, or an empty slot) shows, while previewing, a copy of its material (or
a new material) assigned through an object-level slot (``slot.link = 'OBJECT'``), so each
object shows its own lightmap; :func:`disable` puts the slot's link and object material back
and deletes the copies. Objects without any slot get one empty mesh slot, removed again.

The bookkeeping lives in the file (custom properties holding JSON), so a file saved with the
preview on can still be restored after reopening it.
"""

from __future__ import annotations

import json

import bpy

# Inside Blender this package is ``bl_ext.<repo>.radiosity_baker``: only relative imports work.
from ..core.model.errors import InputError
from .blender.images import ENCODING_KEY, decoded_image
from .blender.uvs import UV_LAYER

GROUP_NAME = "Radiosity Lightmap Preview"
KEY = "radiosity_preview"
"""Custom property with the bookkeeping: on objects (slot records), on materials (the nodes
added and the Surface links replaced), on meshes (an empty slot added)."""
OURS = "radiosity_preview_ours"
"""Mark of the data the preview created (nodes, material copies, the node group)."""
IMAGE_NODE = GROUP_NAME + " Image"
UV_NODE = GROUP_NAME + " UV"


def is_on() -> bool:
    """True while some object of the file shows its lightmap preview."""
    return any(KEY in obj for obj in bpy.data.objects if obj.library is None)


def previewable(obj) -> bool:
    """A local mesh object with a baked image and a "Lightmap" UV layer."""
    settings = getattr(obj, "radiosity", None)
    return (
        obj.type == "MESH"
        and obj.library is None
        and obj.data is not None
        and obj.data.library is None
        and settings is not None
        and settings.image is not None
        and UV_LAYER in obj.data.uv_layers
    )


# --------------------------------------------------------------------------------------------
# the node group


def _our_group():
    for group in bpy.data.node_groups:
        if group.get(OURS) and group.library is None and group.bl_idname == "ShaderNodeTree":
            return group
    return None


def _group():
    """The "Radiosity Lightmap Preview" node group (Lightmap colour in, Emission out)."""
    group = _our_group()
    if group is not None:
        return group
    group = bpy.data.node_groups.new(GROUP_NAME, "ShaderNodeTree")
    group[OURS] = 1
    group.interface.new_socket("Lightmap", in_out="INPUT", socket_type="NodeSocketColor")
    group.interface.new_socket("Emission", in_out="OUTPUT", socket_type="NodeSocketShader")
    nodes = group.nodes
    node_in = nodes.new("NodeGroupInput")
    node_out = nodes.new("NodeGroupOutput")
    emission = nodes.new("ShaderNodeEmission")
    emission.inputs["Strength"].default_value = 1.0
    node_in.location, emission.location, node_out.location = (-300, 0), (0, 0), (250, 0)
    group.links.new(node_in.outputs[0], emission.inputs["Color"])
    group.links.new(emission.outputs[0], node_out.inputs[0])
    return group


# --------------------------------------------------------------------------------------------
# one material


def _output_nodes(node_tree) -> list:
    """The active Material Output of each render engine (EEVEE, Cycles), distinct."""
    outs = []
    for target in ("EEVEE", "CYCLES"):
        node = node_tree.get_output_node(target)
        if node is not None and node not in outs:
            outs.append(node)
    return outs


def _new_node(nodes, kind: str, name: str, location):
    node = nodes.new(kind)
    node.name = name
    node.label = name
    node[OURS] = 1
    node.location = location
    return node


def _insert(mat, image, group) -> None:
    """Route ``mat``'s Surface through the preview group fed by ``image`` (bookkeeping on
    ``mat[KEY]``)."""
    nt = mat.node_tree
    nodes = nt.nodes
    outs = _output_nodes(nt)
    added = []
    if not outs:
        out = _new_node(nodes, "ShaderNodeOutputMaterial", GROUP_NAME + " Output", (300, 0))
        added.append(out.name)
        outs = [out]
    records = []
    for out in outs:
        sock = out.inputs["Surface"]
        link = sock.links[0] if sock.is_linked else None
        records.append({
            "output": out.name,
            "from_node": link.from_node.name if link is not None else "",
            "from_socket": link.from_socket.identifier if link is not None else "",
            "muted": bool(link.is_muted) if link is not None else False,
        })
    x, y = outs[0].location
    uv = _new_node(nodes, "ShaderNodeUVMap", UV_NODE, (x - 760, y - 320))
    uv.uv_map = UV_LAYER
    tex = _new_node(nodes, "ShaderNodeTexImage", IMAGE_NODE, (x - 560, y - 320))
    tex.image = image
    tex.interpolation = "Linear"
    grp = _new_node(nodes, "ShaderNodeGroup", GROUP_NAME, (x - 240, y - 320))
    grp.node_tree = group
    added += [uv.name, tex.name, grp.name]
    nt.links.new(uv.outputs["UV"], tex.inputs["Vector"])
    nt.links.new(tex.outputs["Color"], grp.inputs[0])
    for out in outs:
        nt.links.new(grp.outputs[0], out.inputs["Surface"])
    mat[KEY] = json.dumps({"nodes": added, "outputs": records})


def _remove(mat) -> None:
    """Undo :func:`_insert`: our nodes removed, the original Surface links back."""
    try:
        data = json.loads(mat[KEY])
    except (TypeError, ValueError):
        data = {"nodes": [], "outputs": []}
    nt = mat.node_tree
    if nt is not None:
        nodes = nt.nodes
        for name in data.get("nodes", []):
            node = nodes.get(name)
            if node is not None and node.get(OURS):
                nodes.remove(node)
        for rec in data.get("outputs", []):
            out = nodes.get(rec.get("output", ""))
            src = nodes.get(rec.get("from_node", ""))
            if out is None or src is None:
                continue
            sock = next((s for s in src.outputs if s.identifier == rec.get("from_socket")), None)
            if sock is None:
                continue
            link = nt.links.new(sock, out.inputs["Surface"])
            link.is_muted = bool(rec.get("muted", False))
    del mat[KEY]


# --------------------------------------------------------------------------------------------
# objects


def _find_material(name: str, library: str):
    for mat in bpy.data.materials:
        lib = mat.library.filepath if mat.library is not None else ""
        if mat.name == name and lib == library:
            return mat
    return None


def _usage(objects) -> dict:
    """ID -> set of the IDs that use it, for the objects' meshes and materials."""
    subset = set()
    for obj in objects:
        subset.add(obj.data)
        subset.update(s.material for s in obj.material_slots if s.material is not None)
    return bpy.data.user_map(subset=list(subset)) if subset else {}


def _exclusive(mat, obj, usage) -> bool:
    """True if the preview may edit ``mat`` in place: only ``obj`` shows it."""
    if mat.library is not None or mat.node_tree is None or mat.get(OURS):
        return False
    users = usage.get(mat, set())
    allowed = {obj}
    if usage.get(obj.data, set()) <= {obj}:
        allowed.add(obj.data)
    return bool(users) and users <= allowed


def _shown_image(image):
    """The image the preview samples: ``image`` itself, or for an 8-bit RGBM / LogLuv
    lightmap a float image of its decoded radiance (ours, removed by :func:`disable`)."""
    encoding = image.get(ENCODING_KEY)
    if encoding not in ("RGBM", "LOGLUV"):
        return image
    for other in bpy.data.images:
        if other.get(OURS) and other.get("radiosity_decoded_from") == image.name:
            return other
    decoded = decoded_image(image, f"{image.name} (preview)")
    decoded[OURS] = 1
    decoded["radiosity_decoded_from"] = image.name
    return decoded


def _enable_object(obj, group, usage) -> None:
    image = _shown_image(obj.radiosity.image)
    mesh = obj.data
    if len(obj.material_slots) == 0:
        mesh.materials.append(None)  # an empty slot renders like no slot for every user
        mesh[KEY] = 1
    records = []
    for index, slot in enumerate(obj.material_slots):
        mat = slot.material
        if mat is not None and _exclusive(mat, obj, usage):
            if KEY not in mat:  # once, even if two slots use it
                _insert(mat, image, group)
            continue
        if mat is None:
            own = bpy.data.materials.new(f"{GROUP_NAME} ({obj.name})")
        else:
            own = mat.copy()
            own.name = f"{mat.name} ({GROUP_NAME}: {obj.name})"
            if KEY in own:  # a copy of a material we edited in place for another object
                del own[KEY]
        own[OURS] = 1
        _insert(own, image, group)
        link = slot.link
        slot.link = "OBJECT"
        before = slot.material  # the object-level material the link hid (usually none)
        slot.material = own
        records.append({
            "index": index,
            "link": link,
            "object_material": before.name if before is not None else "",
            "object_library": before.library.filepath
            if before is not None and before.library is not None else "",
            "material": own.name,
        })
    obj[KEY] = json.dumps(records)


def _disable_object(obj) -> None:
    try:
        records = json.loads(obj[KEY])
    except (TypeError, ValueError):
        records = []
    slots = obj.material_slots
    for rec in reversed(records):
        index = rec.get("index", -1)
        if not 0 <= index < len(slots):
            continue
        slot = slots[index]
        link = slot.link
        slot.link = "OBJECT"
        shown = slot.material
        if shown is not None and shown.get(OURS):
            name = rec.get("object_material", "")
            slot.material = _find_material(name, rec.get("object_library", "")) if name else None
            slot.link = rec.get("link", "DATA")
        else:  # the user assigned something else meanwhile: keep it
            slot.link = link
    del obj[KEY]


def enable(objects=None) -> int:
    """Show the lightmap of every previewable object (default: all of them in the file).

    Calling it while the preview is on refreshes it (new images, newly baked objects).

    Returns
    -------
    int
        Objects now showing their lightmap.
    """
    if is_on():
        disable()
    if objects is None:
        objects = bpy.data.objects
    objects = [o for o in objects if previewable(o)]
    if not objects:
        raise InputError("nothing to preview: no object has a baked lightmap (bake first)")
    group = _group()
    usage = _usage(objects)
    for obj in objects:
        _enable_object(obj, group, usage)
    return len(objects)


def disable() -> int:
    """Remove the preview: every material, slot and mesh back as :func:`enable` found it.

    Returns
    -------
    int
        Objects that were showing their lightmap.
    """
    count = 0
    for obj in bpy.data.objects:
        if obj.library is None and KEY in obj:
            _disable_object(obj)
            count += 1
    for mesh in bpy.data.meshes:
        if mesh.library is None and KEY in mesh:
            # we added the one empty slot to a mesh without any; clear() (not pop()) also
            # shrinks the slots of the objects using the mesh
            if len(mesh.materials) == 1 and mesh.materials[0] is None:
                mesh.materials.clear()
            del mesh[KEY]
    for mat in list(bpy.data.materials):
        if mat.library is not None:
            continue
        if mat.get(OURS):
            if mat.users == 0:
                bpy.data.materials.remove(mat)
            elif KEY in mat:  # the user put our copy somewhere else: keep it, without us
                _remove(mat)
                del mat[OURS]
        elif KEY in mat:
            _remove(mat)
    group = _our_group()
    if group is not None and group.users == 0:
        bpy.data.node_groups.remove(group)
    for image in list(bpy.data.images):  # decoded RGBM / LogLuv lightmaps
        if image.library is None and image.get(OURS) and image.users == 0:
            bpy.data.images.remove(image)
    return count
