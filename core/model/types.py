"""Plain-value types exchanged between the add-on and the core: scene, settings, report, errors."""

from __future__ import annotations

import dataclasses
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .numeric import TINY

if TYPE_CHECKING:
    from ..materials.textures import Textures

# albedos are clamped to this (a white material): a closed room of albedo 1 has no finite
# solution, and 0.9999 differs from 1 by less than any texture
ALBEDO_MAX = 0.9999


DEFAULT_TEXEL_BUDGET = 1_000_000
"""Lightmap texels of all baked objects together in the default (automatic) sizing: about one
1024 x 1024 page; a level-sized scene gets a lower texel density rather than tens of millions
of texels (29,000 m^2 at 32 texels/m would be 30 M texels)."""
MAX_OBJECT_SHARE = 0.25
"""Largest share of the texel budget one object's lightmap takes in the automatic sizing (a
ground plane of square kilometres must not leave the rest of a level a texel per metre)."""
MIN_TEXEL_BUDGET = 4096
"""Smallest texel budget accepted (one 64 x 64 lightmap)."""


class RadiosityError(Exception):
    """Base class of every domain error the core raises (the add-on catches exactly these)."""


class InputError(RadiosityError):
    """The scene or the settings cannot be baked as given."""


class MemoryBudgetError(RadiosityError):
    """The bake would need more memory than the budget allows."""


class BakeCancelled(RadiosityError):
    """The progress callback asked to stop."""


class Progress:
    """Progress and cancellation channel given to the core. The default does nothing.

    Subclass and override :meth:`update`; return ``True`` from :meth:`cancelled` to stop the
    bake at the next check (the core raises :class:`BakeCancelled`).
    """

    def update(self, stage: str, fraction: float) -> None:  # pragma: no cover - trivial
        pass

    def cancelled(self) -> bool:
        return False

    def check(self, stage: str, fraction: float) -> None:
        """Report progress, then raise :class:`BakeCancelled` if cancellation was requested."""
        self.update(stage, float(fraction))
        if self.cancelled():
            raise BakeCancelled(f"bake cancelled during {stage}")


def eta_seconds(elapsed: float, fraction: float) -> float | None:
    """Seconds left by linear extrapolation of the progress fraction; None before any."""
    f = float(fraction)
    if not (f > 0.0) or not math.isfinite(f):
        return None
    return max(0.0, float(elapsed) * (1.0 - min(f, 1.0)) / f)


def saturating_share(done: float, expected: float, knee: float = 0.5) -> float:
    """Progress of work whose amount is only estimated: ``done / expected`` up to ``knee``,
    then ``1 - (1 - knee) / (1 + (x - knee) / (1 - knee))`` for ``x = done / expected`` (the
    same slope at the knee). It moves with every unit done and stays below 1 however far the
    estimate is passed: with the knee at 0.5, 0.75 where the estimate is met, 0.875 at twice
    it and 0.99 at 25 times. (An exponential tail reached the stages' 0.99 cap at 2.3 times the
    estimate: zdm2's links, past it, reported nothing for minutes.) The stage's end reports 1."""
    x = max(float(done), 0.0) / max(float(expected), TINY)
    k = min(max(float(knee), 0.0), 0.999)
    if x <= k:
        return x
    return 1.0 - (1.0 - k) / (1.0 + (x - k) / (1.0 - k))


class Span:
    """One stage's part ``[lo, hi]`` of the bake's progress fraction.

    ``span(f)`` reports ``lo + (hi - lo) * f`` for the stage's own fraction ``f`` in [0, 1]
    (never going back); ``span()`` repeats the last one (a cancellation check only). Long
    loops call it once per chunk with the share of their work done, so the fraction moves
    inside every stage. ``span.part(a, b)`` is the sub-span ``[a, b]`` of this one.
    """

    def __init__(self, progress: Progress, stage: str, lo: float, hi: float):
        self.progress, self.stage, self.lo, self.hi = progress, stage, float(lo), float(hi)
        self.done = 0.0

    def __call__(self, fraction: float | None = None) -> None:
        if fraction is not None:
            self.done = max(self.done, min(max(float(fraction), 0.0), 1.0))
        self.progress.check(self.stage, self.lo + (self.hi - self.lo) * self.done)

    def part(self, a: float, b: float) -> Span:
        w = self.hi - self.lo
        return Span(self.progress, self.stage, self.lo + w * a, self.lo + w * b)


class Remapped(Progress):
    """A progress channel that maps the fractions the stages report on their nominal layout
    to fractions proportional to the expected time: ``np.interp(f, nominal, actual)`` with
    knots set once the bake knows its work (:meth:`set_knots`; identity until then, so a
    fraction reported before is never taken back as long as the knots below it stay put)."""

    def __init__(self, inner: Progress):
        self.inner = inner
        self.nominal = (0.0, 1.0)
        self.actual = (0.0, 1.0)

    def set_knots(self, nominal, actual) -> None:
        import numpy as np

        nominal, actual = (np.asarray(a, dtype=np.float64) for a in (nominal, actual))
        if (len(nominal) != len(actual) or np.any(np.diff(nominal) <= 0)
                or np.any(np.diff(actual) < 0) or nominal[0] != 0 or nominal[-1] != 1
                or actual[0] != 0 or actual[-1] != 1):
            raise ValueError("progress knots must rise from 0 to 1")
        self.nominal, self.actual = tuple(nominal), tuple(actual)

    def map(self, fraction: float) -> float:
        import numpy as np

        return float(np.interp(fraction, self.nominal, self.actual))

    def update(self, stage: str, fraction: float) -> None:
        self.inner.update(stage, self.map(fraction))

    def cancelled(self) -> bool:
        return self.inner.cancelled()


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


@dataclass
class BakeReport:
    """What a bake did: timings per stage (s), rays cast, solver figures, energy balance, and
    ``skipped``: the work a scene did not need, counted per kind (patch pairs facing away,
    pairs proven clear by shaft culling, pairs needing no second visibility pass, texel-source
    ray weight proven clear, light-point pairs out of reach, texels filled by interpolation)."""

    timings: dict[str, float] = field(default_factory=dict)
    rays: dict[str, int] = field(default_factory=dict)
    patches: int = 0
    patches_partly_hidden: int = 0
    patches_probed: int = 0
    patches_refined: int = 0
    triangles: int = 0
    solver: dict = field(default_factory=dict)
    energy: dict = field(default_factory=dict)
    memory: dict = field(default_factory=dict)
    seams: dict = field(default_factory=dict)
    hidden_texels: dict = field(default_factory=dict)
    coincident_texels: dict = field(default_factory=dict)
    texels: dict = field(default_factory=dict)
    cache: dict = field(default_factory=dict)
    skipped: dict = field(default_factory=dict)
    hierarchy: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @contextmanager
    def stage(self, name: str):
        """Time the ``with`` block into ``timings[name]`` (added to what is there)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0


@dataclass
class BakeResult:
    """Baked images and the report.

    Attributes
    ----------
    images : dict of int -> (h, w, 4) float32
        Linear RGBA per baked object index; alpha = 1 on texels covered by the object's
        triangles, 0 elsewhere (dilated texels keep alpha 0).
    report : BakeReport
    hidden : dict of int -> (h, w) bool
        Texels found inside other geometry (never visible; filled from their visible
        neighbours when ``fix_hidden`` is set).
    emitting : dict of int -> (h, w) bool
        Texels sampled on an emissive triangle.
    coincident : dict of int -> (h, w) bool
        Texels on a face that lies on another face facing the same way (z-fighting,
        :mod:`core.texels.coincident`); baked as lit from outside.
    object_names : list of str
        ``scene.objects[i].name`` for the indices above.
    """

    images: dict[int, np.ndarray]
    report: BakeReport
    hidden: dict[int, np.ndarray] = field(default_factory=dict)
    emitting: dict[int, np.ndarray] = field(default_factory=dict)
    coincident: dict[int, np.ndarray] = field(default_factory=dict)
    object_names: list[str] = field(default_factory=list)
