"""The settings of a bake: quality, budgets and tolerances, and the named presets (the one
source of the preset, mode and solver names)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from .errors import InputError

DEFAULT_TEXEL_BUDGET = 1_000_000
MAX_OBJECT_SHARE = 0.25
MIN_TEXEL_BUDGET = 4096


@dataclass
class Tolerances:
    """Scale-relative tolerances; absolute values are ``rel * scene_size``.

    Attributes
    ----------
    ray_offset : float
        Shadow-ray end offset, relative to the scene's bounding-box diagonal.
    degenerate_area : float
        Triangles with area below ``degenerate_area * diagonal**2`` are dropped.
    weld : float
        Positions closer than ``weld * diagonal`` are the same vertex (interpolation).
    """

    ray_offset: float = 3e-7
    degenerate_area: float = 1e-14
    weld: float = 1e-7


@dataclass
class BakeSettings:
    """Quality and budget settings of one bake (see :func:`preset`).

    Attributes
    ----------
    patch_size : float or None
        Target patch edge length in scene units; None means ``patch_size_rel * diagonal``.
    patch_size_rel : float
        Scale-relative default patch size.
    receiver_points : int
        Quadrature points per receiving patch for the unoccluded form factor (1, 3, 6 or 12);
        near pairs are refined further automatically.
    visibility_rays : int
        Shadow rays per patch pair whose visibility is not certain.
    direct_rays : int
        Shadow rays per texel for the direct term (more in penumbrae).
    indirect_rays : int
        Shadow rays per texel for the final gather of the indirect term (more where partial).
    patch_light_rays : int
        Shadow rays per patch sample point towards each soft light (the lights' first bounce).
    refine_levels : int
        Most times a patch whose direct light varies strongly (shadow edges, contacts) is
        split in turn (each level splits only the children of the last one's splits; the
        first ``bake.REFINE_FINE_LEVELS`` down to a texel of the patch's lightmap, later ones
        down to ``bake.REFINE_MIN_TEXELS`` texels of the finest lightmap). When it is not 0,
        ``bake.LOOK_LEVELS`` more follow for the patches that other patches look at from
        close by (``core.pipeline.refine.look_probes``: the ground under a racetrack).
    refine_spread : float
        Spread of a patch's direct light, relative to its mean, above which it is split.
    refine_budget : float
        At most this share of the patches is split per level.
    sky_rays : int
        Stratified rays per texel (one pattern in every texel's normal frame, so it varies
        smoothly) whose share that hits nothing is the texel's view of the world (only with a
        world colour). The hierarchical and ray transports' final gather takes the texels'
        bounce light from the same rays, world or not (:mod:`core.texels.final_gather`).
    interpolate_tolerance : float
        Indirect light is gathered exactly on a lattice of every ``2**interpolate_levels``-th
        texel and filled in between by cubic interpolation (same island, facets within 8
        degrees) where the estimated error of a fill is at most this share of the texel's
        whole light (the fill plus its direct light); elsewhere exactly
        (:func:`core.texels.adaptive.adaptive_evaluate`). 0: every texel exactly.
    interpolate_levels : int
    footprint_spread : float
        Texels whose direct light bends by more than this share of the largest around them
        (the second difference along an axis; at a border, the difference from the one
        neighbour: shadow edges), or that border hidden texels (contacts), average their direct
        light over their footprint (Cycles' bake jitter, a square 0.5 texel wide, as a rule of 9
        points). 0: centre samples only.
    tolerance : float
        Relative residual at which the solver stops.
    max_iterations : int
        Solver iteration cap (reaching it is reported as a warning).
    mode : {"radiance", "irradiance"}
        Radiance stores L = L_e + rho H / pi; irradiance stores H / pi.
    directional : bool
        Also return directional lightmaps: per texel the L1 spherical-harmonic coefficients
        of the irradiance as a function of the normal (``BakeResult.directional``,
        :mod:`core.texels.directional`), from ``directional_rays`` uniform rays a texel
        more.
    directional_rays : int
    ambient_occlusion : bool
        Also return an ambient-occlusion map per object (``BakeResult.ao``,
        :mod:`core.texels.occlusion`): ``ao_rays`` cosine rays a texel over its centre and
        footprint (the Cornell box against Cycles' AO bake: 288 rays 1.0-2.9 %, 576
        0.8-1.9 % per object), occluded by any surface nearer than ``ao_distance`` (scene
        units; Blender's world AO distance).
    ao_rays : int
    ao_distance : float
    keep_irradiance : bool
        Also return every object's H / pi image (``BakeResult.irradiance``, laid out, dilated
        and stitched as the images are): what engines multiply by the albedo (the glTF export's
        lightmaps). In ``irradiance`` mode it is the images themselves.
    padding : int
        Texels of dilation around every chart.
    stitch_seams : bool
        Adjust the texels along smooth UV seams so bilinear lookups agree on both sides.
    fix_hidden : bool
        Texels inside other geometry (under an object standing on them) take the values of
        their visible neighbours, so filtering does not darken contact edges.
    two_sided_emission : bool
        Emissive triangles emit (and reflect) from both sides, as Cycles' mesh lights do
        (back sides enclosed by geometry are left out); False: the front side only.
    two_sided_reflection : bool
        The back sides of reflecting triangles reflect too, as Cycles' diffuse BSDF does on
        both sides (a single-sided plane lit from behind, walls whose normals point out of
        the room); only back sides that see other geometry are added. Lightmaps hold the
        front side, as Cycles' bake does. False: surfaces reflect on their front side only.
    shaft_culling : bool
        Skip the rays of patch pairs, and of texels towards sources, whose shaft (the convex
        hull of both ends) provably contains no occluder (:mod:`core.geometry.shaft`).
    memory_budget : int
        Bytes the patch interactions may use: the dense form factors, or the hierarchical
        solver's links. 0 (the default): half of the memory free when the bake starts.
    solver : {"auto", "dense", "hierarchical", "rays"}
        How patches interact. ``dense``: every pair's form factor (N^2 memory, exact to the
        rays). ``hierarchical``: links between clusters of patches refined by their estimated
        B x F error (:mod:`core.transport.hr`; memory and time about N log N). ``rays``: each
        patch's
        stratified rays into the others (:mod:`core.transport.ray_transport`; memory and time about
        N).
        Both of the latter gather the texels' indirect light by rays into the solved patches
        (:mod:`core.texels.final_gather`). ``auto``: dense up to ``hierarchy_patches`` patches while
        the dense matrix fits the budget, ``core.transport.memory.LARGE_SOLVER`` beyond.
    hierarchy_patches : int
        Patch count above which ``auto`` chooses the hierarchical solver.
    link_eps : float
        Hierarchical solver: a link's estimated irradiance error may be at most this share of
        the scene's mean radiosity (smaller: more links, closer to the dense result), for a
        receiver in a closed room of albedo 0.5; each patch's share is scaled by how much of
        its light's error comes back to the texels (``hr.link_allowance``: 0.02x in a closed
        room of albedo near 1, up to 10x on open ground).
    seed : int
        Seed of every random stream of the bake.
    threads : int
        Ray-casting threads.
    tolerances : Tolerances
    """

    patch_size: float | None = None
    patch_size_rel: float = 0.12
    receiver_points: int = 6
    visibility_rays: int = 16
    direct_rays: int = 32
    indirect_rays: int = 64
    patch_light_rays: int = 8
    refine_levels: int = 6
    refine_spread: float = 0.5
    refine_budget: float = 0.25
    sky_rays: int = 256
    interpolate_tolerance: float = 0.01
    interpolate_levels: int = 2
    footprint_spread: float = 0.1
    tolerance: float = 1e-4
    max_iterations: int = 10_000
    mode: str = "radiance"
    keep_irradiance: bool = False
    directional: bool = False
    directional_rays: int = 128
    ambient_occlusion: bool = False
    ao_rays: int = 576
    ao_distance: float = 10.0
    padding: int = 4
    stitch_seams: bool = True
    fix_hidden: bool = True
    two_sided_emission: bool = True
    two_sided_reflection: bool = True
    shaft_culling: bool = True
    memory_budget: int = 0
    solver: str = "auto"
    hierarchy_patches: int = 12_000
    link_eps: float = 0.005
    seed: int = 0
    threads: int = 2
    preset: str = "default"
    tolerances: Tolerances = field(default_factory=Tolerances)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


_PRESETS = {
    "draft": dict(
        patch_size_rel=0.2,
        receiver_points=3,
        visibility_rays=8,
        direct_rays=16,
        indirect_rays=32,
        refine_levels=3,
        sky_rays=64,
        interpolate_tolerance=0.03,
    ),
    "default": dict(),  # the defaults of BakeSettings
    "high": dict(
        patch_size_rel=0.04,
        receiver_points=12,
        visibility_rays=32,
        direct_rays=64,
        indirect_rays=256,
        refine_levels=8,
        sky_rays=1024,
        interpolate_tolerance=0.0,
    ),
}
#: the preset names, the output modes and the solvers: the Blender properties and the command
#: line list these (``addon/properties.py``, ``addon/cli.py``)
PRESETS = tuple(_PRESETS)
MODES = ("radiance", "irradiance")
SOLVERS = ("auto", "dense", "hierarchical", "rays")


def preset(name: str = "default", **overrides) -> BakeSettings:
    """Settings of a named preset (``draft``, ``default`` or ``high``) with overrides applied."""
    if name not in _PRESETS:
        raise InputError(f"unknown preset {name!r}; choose one of {', '.join(_PRESETS)}")
    values = dict(_PRESETS[name], preset=name)
    values.update({k: v for k, v in overrides.items() if v is not None})
    return BakeSettings(**values)
