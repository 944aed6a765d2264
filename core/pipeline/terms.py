"""The geometry terms of a bake: what its rays and form factors found, independent of the
lights' values (what the cache keeps and :func:`core.pipeline.shade.shade` lights).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ObjectTexels:
    """One object's texel samples while :func:`geometry` casts all objects' rays at once."""

    oi: int
    w: int
    h: int
    tris: np.ndarray
    samples: object
    tri: np.ndarray
    bary: np.ndarray
    pts: np.ndarray
    nrm: np.ndarray  # shading normal (the cosines of the light it gets)
    gnrm: np.ndarray  # geometric normal (hidden tests, plane tests of the interpolation)
    island: np.ndarray
    direct: np.ndarray | None = None
    hidden: np.ndarray | None = None
    lights: np.ndarray | None = None
    visible: np.ndarray | None = None
    exact: np.ndarray | None = None
    gather: object = None
    open_sky: np.ndarray | None = None
    plan: list | None = None
    sub_parent: np.ndarray | None = None
    sub_direct: np.ndarray | None = None
    sub_lights: np.ndarray | None = None
    indirect_footprint: object = None


@dataclass
class ObjectTerms:
    """What the texels of one object need besides the lights' values (all geometry)."""

    w: int
    h: int
    tris: np.ndarray  # the object's valid triangles
    samples: object  # TexelSamples
    tri: np.ndarray  # (s,) triangle of each sample
    bary: np.ndarray  # (s, 3) sample barycentrics (pulled inside)
    island: np.ndarray  # (s,) UV island
    hidden: np.ndarray  # (s,) inside other geometry
    direct: np.ndarray  # (s, G) irradiance per emitter group at unit luminance
    lights: np.ndarray  # (k, s) irradiance per light at unit colour
    visible: np.ndarray  # (v,) indices of the samples not hidden
    exact: np.ndarray  # (q,) indices into ``visible`` gathered exactly
    gather: object  # their indirect gather (core.texels.gather_terms.GatherTerms)
    open_sky: np.ndarray | None  # (q,) share of the hemisphere that sees the world
    plan: list  # the adaptive fills (adaptive.replay)
    seams: tuple | None  # (ua, ub) texel pairs to stitch
    sub_parent: np.ndarray  # (8 f,) texel of each footprint point (shadow edges, contacts)
    sub_direct: np.ndarray  # (8 f, G) their ``direct``
    sub_lights: np.ndarray  # (k, 8 f) their ``lights``
    directional: object = None  # core.texels.directional.DirectionalRays (settings.directional)
    ao: np.ndarray | None = None  # (v,) the visible samples' ambient occlusion
    # the dense path's indirect footprint filter (core.texels.gather_terms.DenseFootprint)
    indirect_footprint: object = None


@dataclass
class GeometryTerms:
    """Everything a bake computes that depends on geometry only (cacheable).

    Re-shading these with other light colours or powers, emission values, albedos, world
    colours or mode casts no ray (:func:`shade`).
    """

    patches: object  # Patches (after refinement)
    F: np.ndarray  # (m, m) form factors with visibility, hidden parts corrected
    area: np.ndarray  # (m,) visible area
    light_patch: np.ndarray  # (k, m) patches' mean irradiance per light at unit colour
    escape: np.ndarray | None  # (m,) the patches' share of the hemisphere open to the world
    emitter_tri: np.ndarray  # (g,) a triangle of each emitter group (for its emission)
    emitter_patches: np.ndarray  # (e,) emitting patches
    emitter_group: np.ndarray  # (e,) their group
    objects: dict  # object index -> ObjectTerms
    rays: dict = field(default_factory=dict)
    nbytes: int = 0
    # the patch radiosity and albedo solved for the scene's own lights while the terms were
    # made (not stored in the cache: a re-lit scene needs its own solve)
    solved: tuple | None = None
    # (m, g) the emitters' irradiance on the patches per emitter group at unit luminance,
    # where the transport does not carry their emission (the ray transport); None: the
    # emission is in the transport's source
    emitter_unit: np.ndarray | None = None
    # (m,) the error allowance the hierarchical links were refined to, and the share of each
    # patch's hemisphere other surfaces cover, that it was set for (None: no links)
    allowance: np.ndarray | None = None
    closure: np.ndarray | None = None
    # what the geometry checks found before the terms were made (core.pipeline.validate)
    prepared: object = None
    # per object, its texels' albedo filtered over their footprints and the fingerprint of
    # the textures and colours it was filtered from (a re-shade with the same textures
    # takes it as it is: the filter is most of a textured scene's re-shade)
    texture_albedo: dict = field(default_factory=dict)

    @property
    def relightable(self) -> bool:
        """Whether :func:`shade` can light these terms with other light values (every
        object's gather kept what its rays met)."""
        return all(ob.gather is None or ob.gather.relightable for ob in self.objects.values())

    def emitter_light(self, emission: np.ndarray) -> np.ndarray | None:
        """(m, 3) the emitters' irradiance on the patches for the triangles' ``emission``
        (None where the transport carries it)."""
        if self.emitter_unit is None:
            return None
        return self.emitter_unit @ (np.pi * emission[self.emitter_tri])


def emitter_groups(emission: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Group id per triangle: triangles of equal emission share one, -1 for non-emitters."""
    group = np.full(len(emission), -1, dtype=np.int64)
    emits = np.flatnonzero(valid & (emission > 0).any(axis=1))
    if len(emits):
        _, inv = np.unique(emission[emits], axis=0, return_inverse=True)
        group[emits] = inv.ravel()
    return group


def terms_nbytes(geo: GeometryTerms) -> int:
    total = geo.F.nbytes + geo.light_patch.nbytes
    for ob in geo.objects.values():
        total += ob.direct.nbytes + ob.lights.nbytes + ob.gather.nbytes
        if ob.indirect_footprint is not None:
            total += ob.indirect_footprint.nbytes
        if ob.directional is not None:
            total += ob.directional.nbytes
        if ob.ao is not None:
            total += ob.ao.nbytes
    total += sum(alb.nbytes for _, alb in geo.texture_albedo.values())
    return int(total)
