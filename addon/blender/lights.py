"""Blender lights in Cycles' units: one row of :class:`Lights` per light instance."""

from __future__ import annotations

import numpy as np

# Inside Blender this package is ``bl_ext.<repo>.radiosity_baker``: only relative imports work.
from ...core.model.scene import AREA, DISK, ELLIPSE, POINT, RECTANGLE, SPOT, SQUARE, SUN, Lights

_LIGHT_KINDS = {"POINT": POINT, "SPOT": SPOT, "SUN": SUN, "AREA": AREA}
_AREA_SHAPES = {"SQUARE": SQUARE, "RECTANGLE": RECTANGLE, "DISK": DISK, "ELLIPSE": ELLIPSE}
CYCLES_LIGHT_MAX_BOUNCES = 1024
"""Cycles' default per-light bounce limit (``light.cycles.max_bounces``)."""


def _unit(v: np.ndarray) -> tuple[np.ndarray, float]:
    n = float(np.linalg.norm(v))
    return (v / n if n > 0 else np.zeros(3)), n


def _light_shape(light, kind, lengths, warn):
    """``(radius, spot_size, spot_blend, shape, size, area)`` of a light (``lengths``: its
    matrix's axis lengths; ``area`` what ``Normalize`` off multiplies the power by), or None
    for an area light of size zero."""
    len_u, len_v, len_w = lengths
    radius = 0.0
    spot_size = spot_blend = 0.0
    shape = SQUARE
    size = np.zeros(2)
    if kind in (POINT, SPOT):
        radius = float(light.shadow_soft_size)
        area = 4.0 * np.pi * radius**2 if radius > 0 else 4.0
        if kind == SPOT:
            spot_size = float(light.spot_size)
            spot_blend = float(light.spot_blend)
            lengths = np.array([len_u, len_v, len_w])
            if np.ptp(lengths) > 1e-4 * lengths.max():
                warn("is scaled non-uniformly, which makes Cycles' spot cone elliptical: baked "
                     "with a round cone")
    elif kind == SUN:
        radius = float(light.angle)
        half = 0.5 * radius
        area = np.pi * np.sin(half) ** 2 if half > 0 else 1.0
    else:
        shape = _AREA_SHAPES.get(light.shape, SQUARE)
        su = float(light.size)
        sv = su if shape in (SQUARE, DISK) else float(light.size_y)
        size = np.array([su * len_u, sv * len_v])
        area = float(size[0] * size[1]) * (np.pi / 4.0 if shape in (DISK, ELLIPSE) else 1.0)
        if area <= 0:
            return None
        if float(light.spread) < np.pi - 1e-6:
            warn(f"has a Spread of {np.degrees(light.spread):.0f} degrees: baked with 180 "
                 "degrees (a Lambertian emitter)")
    return radius, spot_size, spot_blend, shape, size, area


def _warn_unsupported(ob, light, lcycles, warn) -> None:
    """Warnings for what a light uses that the bake does not: nodes, linking, bounces."""
    if getattr(light, "use_nodes", False) and light.node_tree is not None:
        warn("uses shader nodes (Emission strength, textures, IES): they are ignored, the light "
             "is baked with its colour and power only")
    linking = getattr(ob, "light_linking", None)
    if linking is not None and (linking.receiver_collection is not None
                                or linking.blocker_collection is not None):
        warn("uses light or shadow linking, which is not supported: it lights and is blocked "
             "by everything")
    bounces = getattr(lcycles, "max_bounces", CYCLES_LIGHT_MAX_BOUNCES)
    if bounces < CYCLES_LIGHT_MAX_BOUNCES:
        warn(f"limits its light to {bounces} bounces in Cycles; it is baked with all bounces")


def read_light(ob, matrix, name: str) -> tuple[dict | None, list[str]]:
    """One Blender light object instance in Cycles' units, or None if it gives no light.

    Power = colour [x blackbody colour] x energy x 2^exposure, as Cycles' ``sync_light``;
    ``Normalize`` off is converted exactly (Cycles then drops its 1 / area factor: the
    equivalent normalised power is multiplied by 4 pi r^2 (4 for r = 0) for point and spot
    lights, by the world area for area lights and by pi sin^2(angle / 2) for suns). Area light
    sizes scale with the object's world X / Y axes (as in Cycles); point and spot radii do not.

    Parameters
    ----------
    ob : bpy.types.Object
        Evaluated LIGHT object.
    matrix : 4 x 4 matrix
        World matrix of this instance.
    name : str

    Returns
    -------
    fields : dict or None
        One row of :class:`Lights` (``kind``, ``position``, ... ``cast_shadow``).
    warnings : list of str
    """
    light = ob.data
    warnings: list[str] = []

    def warn(text: str) -> None:
        warnings.append(f"light '{name}' {text}")

    kind = _LIGHT_KINDS.get(light.type)
    if kind is None:
        warn(f"is a {light.type.lower()} light, which Cycles does not have: skipped")
        return None, warnings
    lcycles = getattr(light, "cycles", None)
    if kind == AREA and lcycles is not None and getattr(lcycles, "is_portal", False):
        return None, warnings  # portals guide world sampling, they do not emit
    m = np.array(matrix, dtype=np.float64).reshape(4, 4)
    axis_u, len_u = _unit(m[:3, 0])
    axis_v, len_v = _unit(m[:3, 1])
    direction, len_w = _unit(-m[:3, 2])

    color = np.array(light.color[:3], dtype=np.float64)
    if getattr(light, "use_temperature", False):
        color = color * np.array(light.temperature_color[:3], dtype=np.float64)
    power = float(light.energy) * 2.0 ** float(getattr(light, "exposure", 0.0))

    shaped = _light_shape(light, kind, (len_u, len_v, len_w), warn)
    if shaped is None:
        return None, warnings  # Cycles: an area light of size zero gives no light
    radius, spot_size, spot_blend, shape, size, area = shaped
    if not getattr(light, "normalize", True):
        power *= area
    color = color * power
    if not (np.isfinite(color).all() and (color != 0).any()):
        return None, warnings
    if not ob.visible_diffuse:
        warn("is invisible to diffuse rays (Object > Visibility > Ray Visibility > Diffuse), so "
             "Cycles does not let it light diffuse surfaces: skipped")
        return None, warnings
    _warn_unsupported(ob, light, lcycles, warn)
    row = dict(
        kind=kind,
        position=m[:3, 3].copy(),
        direction=direction,
        axis_u=axis_u,
        axis_v=axis_v,
        color=color,
        radius=radius,
        spot_size=spot_size,
        spot_blend=spot_blend,
        shape=shape,
        size=size,
        cast_shadow=bool(light.use_shadow),
        soft_falloff=bool(getattr(light, "use_soft_falloff", True)),
    )
    return row, warnings


def lights_from_rows(rows: list[dict], names: list[str]) -> Lights:
    if not rows:
        return Lights.empty()
    arrays = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    for k in ("kind", "shape"):
        arrays[k] = arrays[k].astype(np.int64)
    arrays["cast_shadow"] = arrays["cast_shadow"].astype(bool)
    return Lights(name=list(names), **arrays)
