"""The world: a constant Background shader's radiance."""

from __future__ import annotations

import numpy as np

# Inside Blender this package is ``bl_ext.<repo>.radiosity_baker``: only relative imports work.
from .materials import surface_node


def _socket_color(node, name: str) -> tuple[np.ndarray, bool]:
    sock = node.inputs.get(name)
    if sock is None:
        return np.zeros(3), False
    return np.array(sock.default_value[:3], dtype=np.float64), sock.is_linked


def _socket_float(node, name: str, default: float = 0.0) -> tuple[float, bool]:
    sock = node.inputs.get(name)
    if sock is None:
        return default, False
    return float(sock.default_value), sock.is_linked


def world_color(scene, view_layer=None) -> tuple[np.ndarray, str | None]:
    """Uniform world radiance (Background Color x Strength) and an optional warning.

    Only a Background shader on the active World Output with constant (unlinked) Color and
    Strength is a uniform world; anything else (textures, sky, mixes, other shaders) is baked
    as black, with a warning. No world: black. A world without a node tree: its viewport
    colour (what Cycles renders then).

    Returns
    -------
    color : (3,) float
    warning : str or None
    """
    world = getattr(view_layer, "world_override", None) if view_layer is not None else None
    if world is None:
        world = scene.world if scene is not None else None
    black = np.zeros(3)
    if world is None:
        return black, None
    if world.node_tree is None:
        return np.array(world.color[:3], dtype=np.float64), None

    def fall(reason: str):
        return black, f"world '{world.name}' {reason}: the world is baked as black"

    node, reason = surface_node(world.node_tree, "ShaderNodeOutputWorld")
    if node is None:
        return fall(reason)
    if node.bl_idname != "ShaderNodeBackground":
        return fall(f"uses a '{node.name}' ({node.bl_idname}) node, not a Background shader")
    color, color_linked = _socket_color(node, "Color")
    strength, strength_linked = _socket_float(node, "Strength", 1.0)
    if color_linked or strength_linked:
        return fall("has a node link (e.g. a texture or sky) on its Background, only a constant "
                    "colour is supported")
    value = color * strength
    visibility = getattr(world, "cycles_visibility", None)
    if value.any() and visibility is not None and not visibility.diffuse:
        return fall("is invisible to diffuse rays (Ray Visibility)")
    return value, None
