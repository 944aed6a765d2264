"""The scene a bake reads: triangles, materials, objects, Blender lights and the world."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ..materials.textures import Textures

# albedos are clamped to this (a white material): a closed room of albedo 1 has no finite
# solution, and 0.9999 differs from 1 by less than any texture
ALBEDO_MAX = 0.9999


"""Lightmap texels of all baked objects together in the default (automatic) sizing: about one
1024 x 1024 page; a level-sized scene gets a lower texel density rather than tens of millions
of texels (29,000 m^2 at 32 texels/m would be 30 M texels)."""
"""Largest share of the texel budget one object's lightmap takes in the automatic sizing (a
ground plane of square kilometres must not leave the rest of a level a texel per metre)."""
"""Smallest texel budget accepted (one 64 x 64 lightmap)."""


#: Cycles' default Shadow Terminator Geometry Offset (Object Properties > Shading): shadow
#: rays of smooth-shaded points within this cosine of the terminator start from the lifted
#: surface (:func:`core.sources.lights.terminator_lift`)
TERMINATOR_OFFSET = 0.1


@dataclass
class ObjectInfo:
    """One object of the scene.

    Attributes
    ----------
    name : str
        Object name (used for reports and, sanitised, for file names).
    bake : bool
        True if the object gets a lightmap; False if it only occludes and reflects.
    resolution : (int, int)
        Lightmap ``(width, height)`` in texels (ignored when ``bake`` is False).
    terminator : float
        Blender's Shadow Terminator Geometry Offset of the object (Cycles' default 0.1; 0:
        the shadow rays of its smooth-shaded texels leave the flat facets, see
        :func:`core.sources.lights.terminator_lift`).
    """

    name: str
    bake: bool = True
    resolution: tuple[int, int] = (64, 64)
    terminator: float = TERMINATOR_OFFSET


POINT, SPOT, SUN, AREA = 0, 1, 2, 3
SQUARE, RECTANGLE, DISK, ELLIPSE = 0, 1, 2, 3


@dataclass
class Lights:
    """Blender light objects as arrays, in world space, in Cycles' units (see docs/units.md).

    Attributes
    ----------
    kind : (k,) int
        POINT, SPOT, SUN or AREA.
    position : (k, 3) float
        World position (ignored for suns).
    direction : (k, 3) float
        Unit emission direction: the light's local -Z axis (spot axis, sun direction of travel,
        area light normal).
    axis_u, axis_v : (k, 3) float
        Unit local X and Y axes (area lights).
    color : (k, 3) float
        Colour x power in watts (point, spot, area) or colour x strength in W/m^2 (sun).
    radius : (k,) float
        Sphere radius of point and spot lights (soft shadows); sun: angular diameter (rad).
    spot_size : (k,) float
        Full cone angle (rad) of spots.
    spot_blend : (k,) float
    shape : (k,) int
        SQUARE, RECTANGLE, DISK or ELLIPSE (area lights).
    size : (k, 2) float
        Area light size along axis_u and axis_v (SQUARE and DISK use size[:, 0] for both).
    cast_shadow : (k,) bool
    name : list of str
    soft_falloff : (k,) bool
        Blender's "Soft Falloff" (default on): a point or spot of radius r > 0 is a disk of
        radius r facing each receiver (irradiance P cos / (4 pi (d^2 + r^2))); off, a sphere
        (P cos / (4 pi d^2) while above the horizon).
    """

    kind: np.ndarray
    position: np.ndarray
    direction: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    color: np.ndarray
    radius: np.ndarray
    spot_size: np.ndarray
    spot_blend: np.ndarray
    shape: np.ndarray
    size: np.ndarray
    cast_shadow: np.ndarray
    name: list[str] = field(default_factory=list)
    soft_falloff: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.soft_falloff is None:
            self.soft_falloff = np.ones(len(self.kind), dtype=bool)  # Blender's default

    def __len__(self) -> int:
        return len(self.kind)

    @classmethod
    def empty(cls) -> Lights:
        z3 = np.zeros((0, 3))
        z = np.zeros(0)
        return cls(
            kind=np.zeros(0, dtype=np.int64),
            position=z3,
            direction=z3,
            axis_u=z3,
            axis_v=z3,
            color=z3,
            radius=z,
            spot_size=z,
            spot_blend=z,
            shape=np.zeros(0, dtype=np.int64),
            size=np.zeros((0, 2)),
            cast_shadow=np.zeros(0, dtype=bool),
            name=[],
        )


@dataclass
class Scene:
    """Triangle soup in world space with per-triangle materials and lightmap UVs.

    Attributes
    ----------
    triangles : (n, 3, 3) float
        World-space corner positions; the front face is counter-clockwise (right-hand normal).
    albedo : (n, 3) float
        Diffuse reflectance per triangle, linear RGB in [0, 1].
    emission : (n, 3) float
        Emitted radiance L_e per triangle (W / (m^2 sr) per channel), on both sides
        (``BakeSettings.two_sided_emission``) or the front side only.
    object_index : (n,) int
        Index into ``objects`` for each triangle.
    uvs : (n, 3, 2) float
        Lightmap UV of each corner in [0, 1] (any value for objects that are not baked).
    objects : list of ObjectInfo
    world_color : (3,) float
        Uniform world radiance (colour x strength).
    lights : Lights
        Blender light objects.
    textures : Textures or None
        Image textures on the diffuse colour of some triangles (``core.materials.textures``);
        ``albedo``
        then holds each textured triangle's mean. None: ``albedo`` is all there is.
    shading_normals : (n, 3, 3) float or None
        Unit shading normal at each corner (smooth shading, custom normals), interpolated
        across the triangle for the texels' cosines as Cycles shades with them; the patches
        and every ray offset keep the geometric normal. None: flat shading.
    passed_on : (n, 3) float or None
        The albedo each triangle passes light on to other surfaces with, where it differs from
        the albedo its lightmap shows: a Principled BSDF's specular layer reflects light that
        lights other surfaces but not its own lightmap (``core.materials.principled``). The
        transport
        takes it as diffuse reflection; textured triangles keep their texture's detail (the
        difference to ``albedo`` is added). None: ``albedo``.
    """

    triangles: np.ndarray
    albedo: np.ndarray
    emission: np.ndarray
    object_index: np.ndarray
    uvs: np.ndarray
    objects: list[ObjectInfo]
    world_color: np.ndarray = field(default_factory=lambda: np.zeros(3))
    lights: Lights = field(default_factory=Lights.empty)
    warnings: list[str] = field(default_factory=list)
    textures: Textures | None = None
    shading_normals: np.ndarray | None = None
    passed_on: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.triangles = np.ascontiguousarray(self.triangles, dtype=np.float64).reshape(-1, 3, 3)
        n = len(self.triangles)
        if self.shading_normals is not None:
            self.shading_normals = np.ascontiguousarray(
                self.shading_normals, dtype=np.float64).reshape(n, 3, 3)
        self.albedo = np.ascontiguousarray(self.albedo, dtype=np.float64).reshape(n, 3)
        if self.passed_on is not None:
            self.passed_on = np.ascontiguousarray(self.passed_on, dtype=np.float64).reshape(n, 3)
        self.emission = np.ascontiguousarray(self.emission, dtype=np.float64).reshape(n, 3)
        self.object_index = np.ascontiguousarray(self.object_index, dtype=np.int64).reshape(n)
        self.uvs = np.ascontiguousarray(self.uvs, dtype=np.float64).reshape(n, 3, 2)
        self.world_color = np.asarray(self.world_color, dtype=np.float64).reshape(3)

    @property
    def diagonal(self) -> float:
        """Length of the bounding-box diagonal (the scene's scale)."""
        if len(self.triangles) == 0:
            return 1.0
        pts = self.triangles.reshape(-1, 3)
        finite = pts[np.isfinite(pts).all(axis=1)]
        if len(finite) == 0:
            return 1.0
        d = float(np.linalg.norm(finite.max(axis=0) - finite.min(axis=0)))
        return d if d > 0 else 1.0


