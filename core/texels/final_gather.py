"""The texels' final gather: stratified rays into the solved patch radiosity.

A texel's bounce light is the irradiance the solved patches send it,
``H(x) = integral over the hemisphere of L(y(w)) cos(w) dw`` with ``y(w)`` the first surface
along ``w``. With cosine-distributed directions that is ``pi`` times the mean radiance along
them, and a patch of radiosity ``B`` shows the radiance ``B / pi``: the irradiance is the
mean of the hit patches' radiosities, and the rays that hit nothing see the world. The
directions follow one stratified pattern in every point's normal frame
(:func:`core.geometry.hidden.hemisphere_directions`, the pattern of the sky estimate), so
neighbouring
texels see nearly the same directions and the estimate varies smoothly over a surface: no
grain for the adaptive fill to chase.

The rays meet the patches themselves (an Embree scene over the patch triangles), so a hit
reads the radiosity of the patch it lands on, refined patches included. The back sides the
bake adds (reversed copies of reflecting triangles, ``BACK_EMITTERS``) coincide with their
fronts: the front patches alone block the rays, and a ray that meets one from behind reads
the back side's patch where there is one (a second scene over those), else nothing (a back
side the bake left out sees nothing it could light).

Measured on truck_town's captured lattice texels (11,760 points, against the same estimate
with 4,096 rays): 256 rays 0.74 % RMS of each texel's whole light, 1.9 % with 64; the
cluster cut with 64 shadow rays (:class:`core.transport.hierarchy.CutGatherer`) 5.1 %, in 12x the
time.

A patch's radiosity is its mean: where a ray meets a patch closer than the patch's own size
(:data:`NEAR_HIT`), the texel sees a small part of it whose light may differ from the mean
(a sun shadow across a floor patch next to the wall the texel is on, the darker corner of a
wall patch). And where a ray meets the back of a face that has no back-side patch (one the
bake left out), the patch solution has nothing for it. Those hits read the radiance at the
hit point instead (:class:`LocalRadiance`): the Blender lights' irradiance there by shadow
rays, plus a gather of :data:`LOCAL_RAYS` stratified rays into the solved patches, times
the hit patch's albedo: one bounce of path tracing, whose noise averages out over the many
near hits of a texel. Measured on zdm2_sun (a game level; Cycles 2 x 256 samples on the
same UVs): 3.59 % -> 2.85 %; 25 % of its 38M gather rays met a patch nearer than its size and
0.8 % a back without a patch, and the gather took 1.4x its time before. The rays that met
a back without a patch alone: 3.31 %; the near hits with the lights' part alone read at
the hit (the patch's mean light replaced): 3.04 %. A hit's gather ray that meets a back
without a patch reads the light there in turn (:data:`LOCAL_BACK_DEPTH`): 2.74 %; one that
meets a patch near too (:data:`LOCAL_NEAR_DEPTH`, with the seams gated): 2.62 % -> 2.47 %,
and past those levels by Russian roulette (:data:`LOCAL_NEAR_ROULETTE`): 2.41 %.

The dense path (small scenes) gathers its texels differently (``core.transport.gather``: analytic
factors to every patch, shadow rays for their visibility), and its near patches show their
means too. The points whose shadow rays end near a patch cast :data:`LOCAL_GATHER_RAYS`
cosine rays of their own into the patches (:func:`near_light`), and the near hits replace
their patch's mean light from the Blender lights and the world by the light there
(:func:`near_correction`, light-independent in the gather's record, so a re-shade from the
cache stays right). A ledge 3 cm over a sunlit ground (32 x 32, Cycles 2 x 64 samples):
15.1 % -> 6.3 % off Cycles; the accuracy scenes (``bench/accuracy.py``): point 0.88 ->
0.63 %, spot 0.59 -> 0.44 %, sun 0.76 -> 0.52 %, area 1.23 -> 1.18 %, world 1.47 -> 1.31 %.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from ..geometry.hidden import hemisphere_directions
from ..geometry.rays import make_tracer, surface_origins
from ..model.chunks import STEP_BLOCK
from ..model.parallel import ordered_map
from ..model.scene import Lights
from ..sources.lights import light_irradiance
from .ray_record import HitLevel, RayLight, RayRecord

__all__ = ["LocalRadiance", "RayGatherer", "near_correction", "near_light"]

# a hit nearer than this many of its patch's sizes (the square root of its area) reads the
# radiance at the hit point, not the patch's mean (zdm2_sun against Cycles, 3.59 % without:
# 0.5 2.91 %, 1 2.87 %, 2 2.86 % with 4 to 8 gather rays a hit; 2 took 1.2x the time of 1)
NEAR_HIT = 1.0
# the gather rays at such a hit (zdm2_sun: 1 2.85 %, 2 2.88 %, 4 2.87 %, 16 2.87 %: their
# noise averages out over a texel's near hits, a quarter of its rays there; truck_town_sun
# 1.79 % with 1 and with 4) and the shadow rays to each soft light (1 and 4: 2.86 and
# 2.87 % with 4 gather rays)
LOCAL_RAYS = 1
LOCAL_LIGHT_RAYS = 1
# the dense path's near hits (near_light) take this many shadow rays to each area light: one
# ray reads its penumbra as all or nothing, and a texel's few near hits do not average that
# out (sample_blends/light_area, pooled against Cycles 2 x 4096: 1 ray 1.05 %, 8 rays 0.61 %;
# the box's face by the light's shadow edge showed spikes on the adaptive lattice's exact
# samples). Other soft lights keep LOCAL_LIGHT_RAYS (light_sun's box 0.66 % with 1, 0.69 %
# with 8); the large path's hits are many
DENSE_LOCAL_AREA_RAYS = 8
# how many times more a hit's gather ray that meets a back without a patch reads the light
# there in turn (zdm2_sun: 0 2.85 %, 3 2.75 %, 8 2.74 %, for 0.4M more rays of 123M)
LOCAL_BACK_DEPTH = 8
# and one that meets a patch nearer than NEAR_HIT of its size (a crevice's two faces see
# each other near: the first hit's gather ray reads the other face's mean, which carries
# the sunlit part of that patch into the crevice). zdm2_sun (twentieth session, seams
# gated): 0 2.62 %, 1 2.56 %, 3 2.47 %, 8 2.42 %, for 7M / 15M / 25M more rays of 124M
# (its indirect gather 15 s -> 17 s with 3); truck_town_sun 1.767 -> 1.774 %,
# truck_town_emissive 2.95 -> 2.93 % with 3; the ledge over a sunlit ground
# (tests/addon/test_real_surfaces.py, the ray transport) 7.0 % -> 3.2 % off Cycles
LOCAL_NEAR_DEPTH = 3
# past those levels the chain of near hits goes on by Russian roulette: each near hit with
# probability LOCAL_NEAR_SURVIVE, its light counted 1 / that, for LOCAL_NEAR_ROULETTE more
# levels at most; the others read nothing, so a crevice's chain ends unbiased instead of on
# a patch's mean (a ledge's underside 2.5 cm over zdm2's sunlit floor: 0.24-0.30 with the
# fixed levels alone, 0.05-0.07 with the roulette, Cycles 0.04-0.08 and bench/path_ref.py
# 0.069). zdm2_sun 2.469 % -> 2.410 % (0.5 survival and 16 levels: 2.463 %; 0.8 and 16:
# 2.412 %) for 4M more rays of 139M and 2 % of the indirect gather's time, back to back;
# truck_town_sun 1.774 -> 1.773 %, truck_town_emissive 2.933 -> 2.946 %; the ledge test on
# the ray transport 3.2 % -> 1.2 % off Cycles
LOCAL_NEAR_SURVIVE = 0.8
LOCAL_NEAR_ROULETTE = 6
# the dense path's gather (core.transport.gather) reads the light where it meets a patch nearer than
# its size by this many cosine rays from each point with such a ray (:func:`near_light`),
# and at each near hit the share of LOCAL_SKY_RAYS rays open to the world (one pattern
# turned at random per hit: their noise averages over a point's hits). bench/accuracy.py,
# point / spot / sun / area / world against Cycles 2 x 1024: 16 rays 0.64 / 0.48 / 0.55 /
# 1.20 / 1.39 %, 32 0.63 / 0.46 / 0.52 / 1.19 / 1.34 %, 64 0.63 / 0.44 / 0.52 / 1.18 /
# 1.31 %, 128 0.63 / 0.43 / 0.52 / 1.17 / 1.34 % (none: 0.88 / 0.59 / 0.76 / 1.23 / 1.47 %)
LOCAL_GATHER_RAYS = 64
LOCAL_SKY_RAYS = 4


@dataclass
class LocalRadiance:
    """What the final gather needs to read the radiance at a hit point (see the module
    docstring): each patch's albedo ``(m, c)``, the Blender ``lights`` with a ``tracer`` over
    the occluders and a distance ``far`` beyond the scene (sun shadow rays), the world colour
    ``(c,)`` (None: no world light) and ``emitter_light`` ``(m, c)``, the emitting faces'
    irradiance on each patch (its mean; None: no emitters); ``seed`` the hits' random
    streams. The emitters' part of a hit's light is its patch's mean: one gather ray a hit
    would see a small emitter seldom and brightly (truck_town_emissive 2.72 % -> 3.37 %
    against Cycles when it did). The values (albedo, the lights' colours, emitter light,
    world) enter only the evaluation of what the rays met (:mod:`core.texels.ray_record`)."""

    albedo: np.ndarray
    lights: Lights
    tracer: object
    far: float
    world: np.ndarray | None = None
    emitter_light: np.ndarray | None = None
    seed: int = 0

    def light(self, radiosity: np.ndarray) -> RayLight:
        """The light values of a gather into the patches' reflected ``radiosity``."""
        lit = self.lights is not None and len(self.lights)
        return RayLight(radiosity=radiosity, albedo=self.albedo,
                        colors=self.lights.color if lit else None,
                        emitter_light=self.emitter_light, world=self.world)


class RayGatherer:
    """Rays into the patches: the texels' final gather and the patches' own transport
    (:func:`core.transport.ray_transport.ray_operator`), built once per bake.

    Parameters
    ----------
    corners : (m, 3, 3) float
        The patches (front winding).
    back : (m,) bool
        Patches of the added back sides (they lie on their fronts).
    two_sided : (m,) bool
        Front patches whose triangle has an added back side.
    backend, threads : the ray tracer's (:func:`core.geometry.rays.make_tracer`).
    """

    def __init__(self, corners, back, two_sided, backend: str = "embree", threads: int = 2):
        corners = np.asarray(corners, dtype=np.float64).reshape(-1, 3, 3)
        back = np.asarray(back, dtype=bool)
        self.front_ids = np.flatnonzero(~back)
        self.back_ids = np.flatnonzero(back)
        fc = corners[self.front_ids]
        self.front_normals = np.cross(fc[:, 1] - fc[:, 0], fc[:, 2] - fc[:, 0])
        self.two_sided = np.asarray(two_sided, dtype=bool)[self.front_ids]
        self.threads = max(1, int(threads))
        self.front = make_tracer(fc, backend=backend, threads=threads)
        self.backs = (make_tracer(corners[self.back_ids], backend=backend, threads=threads)
                      if len(self.back_ids) else None)
        # each patch's size (the square root of its area), for the near hits
        area = np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0],
                                       corners[:, 2] - corners[:, 0]), axis=1) / 2
        self.size = np.sqrt(area)
        self.local_stats = {"near": 0, "open_back": 0}
        self._stats_lock = threading.Lock()  # (the gather's chunks run on several threads)

    @property
    def rays_cast(self) -> int:
        return self.front.rays_cast + (self.backs.rays_cast if self.backs is not None else 0)

    def gather(self, points, normals, src, offset: float, rays: int, check=None,
               local: LocalRadiance | None = None, error: float | None = None,
               record: list | None = None):
        """``(H, open)``: the irradiance ``(s, c)`` the patches' radiosity ``src`` ``(m, c)``
        sends the points and the share of each point's cosine-weighted hemisphere that sees
        nothing ``(s,)`` (the world, for the caller's sky). ``check(fraction)`` is called
        after every chunk (progress; it may raise). With ``local``, near hits and backs
        without a patch read the radiance at the hit (:meth:`local_radiance`). With
        ``error`` (the irradiance a ray that meets nothing brings, summed over the
        channels: pi times the world's), ``(H, open, se)``: ``se`` ``(s,)`` the standard
        error of each point's irradiance summed over the channels, world included, from the
        spread of its rays (an upper bound: the rays are stratified). ``record``: a list
        that receives, chunk by chunk in the points' order, what the rays met
        (:class:`core.texels.ray_record.RayRecord`, stored types), from which ``H`` comes
        back for other light values."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        s = len(points)
        light = RayLight(src) if local is None else local.light(src)
        c = light.c
        H, open_, se = np.zeros((s, c)), np.zeros(s), np.zeros(s)
        per = max(1, STEP_BLOCK // max(rays, 1))

        def chunk(a):
            patch, miss, o, d, t, face = self._trace(points[a : a + per],
                                                     normals[a : a + per], offset, rays)
            rec = RayRecord(reads=patch, rays=rays)
            if local is not None:
                rec.levels = self.local_radiance(patch, miss, o, d, t, face, offset, local,
                                                 np.random.default_rng((local.seed, a)))
            value = rec.ray_values(light).reshape(-1, rays, c)
            miss = miss.reshape(-1, rays)
            H[a : a + per] = value.mean(axis=1)
            open_[a : a + per] = miss.mean(axis=1)
            if error is not None:
                per_ray = value.sum(axis=2) + error * miss
                se[a : a + per] = per_ray.std(axis=1) / np.sqrt(max(rays - 1, 1))
            return a, (rec.compact() if record is not None else None)

        # (chunks write disjoint rows; settings.threads of them at once)
        for a, rec in ordered_map(chunk, range(0, s, per), self.threads):
            if record is not None:
                record.append(rec)
            if check is not None:
                check(min(1.0, (a + per) / max(s, 1)))
        return (H, open_) if error is None else (H, open_, se)

    def local_radiance(self, patch, miss, o, d, t, face, offset: float,
                       local: LocalRadiance, rng: np.random.Generator) -> list:
        """The hit levels (:class:`core.texels.ray_record.HitLevel`) of the rays (from
        :meth:`_trace`) that meet a patch nearer than :data:`NEAR_HIT` of its size or the
        back of a face without a back-side patch: their radiosity is that at the hit, the
        albedo of the patch met (the front's, at a back) times the irradiance there from the
        lights (:data:`LOCAL_LIGHT_RAYS` shadow rays a soft light), from the patches'
        radiosity and the world (:data:`LOCAL_RAYS` stratified rays; where one meets a back
        without a patch or a patch near, the light there in turn, :data:`LOCAL_BACK_DEPTH`
        and :data:`LOCAL_NEAR_DEPTH` deep) and, with ``emitter_light``, the patch's mean
        light from the emitters (none at a back without a patch: the mean of its front is
        the light on the other side). Empty when no ray does."""
        met = ~miss
        open_back = met & (patch < 0)
        near = np.zeros(len(patch), dtype=bool)
        own = np.flatnonzero(patch >= 0)
        near[own] = t[own] < NEAR_HIT * self.size[patch[own]]
        sel = np.flatnonzero(near | open_back)
        with self._stats_lock:
            self.local_stats["near"] += int(near.sum())
            self.local_stats["open_back"] += int(open_back.sum())
        levels = []
        if len(sel):
            self._hits_at(levels, sel, np.ones(len(sel)), o[sel], d[sel], t[sel], face[sel],
                          patch[sel], offset, local, rng, LOCAL_BACK_DEPTH, LOCAL_NEAR_DEPTH,
                          LOCAL_NEAR_ROULETTE)
        return levels

    def _hits_at(self, levels: list, ray, weight, o, d, t, face, patch, offset: float,
                 local: LocalRadiance, rng: np.random.Generator, depth: int,
                 near_depth: int = 0, roulette: int = 0) -> None:
        """Append to ``levels`` the level of the hits where the rays ``o + t d`` meet
        ``face`` (a front triangle, met from either side; ``patch``: the patch met, -1 for a
        back without one; ``ray``: the rays of the level above they end, ``weight`` what
        their radiance counts), and the levels below it. Where a hit's own gather rays meet
        a back without a patch in turn, their light is read there too, ``depth`` times more
        (a pocket of such backs passes light on by them alone), and where they meet a patch
        nearer than :data:`NEAR_HIT` of its size, ``near_depth`` times more (a crevice's
        faces light each other by the light where they are), then ``roulette`` levels more
        by Russian roulette (:data:`LOCAL_NEAR_SURVIVE`)."""
        y, ny = self._met_side(o, d, t, face)
        which = np.where(patch >= 0, patch, self.front_ids[face])
        unit = None
        if local.lights is not None and len(local.lights):
            unit = light_irradiance(y, ny, local.lights, local.tracer, offset, local.far,
                                    LOCAL_LIGHT_RAYS, rng, per_light=True)[0]
        p2, m2, o2, d2, t2, f2 = self._trace(y, ny, offset, LOCAL_RAYS, rng)
        level = HitLevel(ray=ray, weight=weight, which=which, emit=patch >= 0, unit=unit,
                         reads=p2, miss=m2, rays=LOCAL_RAYS)
        levels.append(level)
        if depth <= 0 and near_depth <= 0 and roulette <= 0:
            return
        back = ~m2 & (p2 < 0) if depth > 0 else np.zeros(len(p2), dtype=bool)
        near = np.zeros(len(p2), dtype=bool)
        own = np.flatnonzero(p2 >= 0)
        near[own] = t2[own] < NEAR_HIT * self.size[p2[own]]
        w2 = np.ones(len(p2))
        if near_depth == 0:
            # past the fixed levels a near hit goes on with probability LOCAL_NEAR_SURVIVE
            # (its light counted 1 / that) or reads nothing: a crevice's chain of near hits
            # ends unbiased, not on a patch's mean
            if roulette > 0:
                go_on = rng.random(len(p2)) < LOCAL_NEAR_SURVIVE
                level.reads = np.where(near & ~go_on, -1, p2)
                near &= go_on
                w2[near] = 1.0 / LOCAL_NEAR_SURVIVE
            else:
                near[:] = False
        again = np.flatnonzero(back | near)
        if len(again):
            self._hits_at(levels, again, w2[again], o2[again], d2[again], t2[again],
                          f2[again], p2[again], offset, local, rng, max(depth - 1, 0),
                          max(near_depth - 1, 0), roulette - 1 if near_depth == 0 else roulette)

    def _met_side(self, o, d, t, face):
        """Where the rays ``o + t d`` meet their front triangle ``face``, and the unit normal
        of the side they meet: ``(y, n)``, both ``(n, 3)``."""
        y = o + t[:, None] * d
        fn = self.front_normals[face]
        fn = fn / np.linalg.norm(fn, axis=1, keepdims=True)
        return y, np.where((np.einsum("ij,ij->i", fn, d) < 0)[:, None], fn, -fn)

    def _trace(self, points, normals, offset: float, rays: int, rng=None):
        """The stratified rays of :meth:`hits` and what they meet, flat ``(s rays,)``:
        ``(patch, miss, origins, directions, t, face)`` (``face``: the front triangle met,
        -1 for a miss)."""
        d = hemisphere_directions(normals, rays, rng).reshape(-1, 3)
        o = surface_origins(points, normals, d, offset)
        hit, t = self.front.intersect(o, d)
        patch, miss = self._patches_met(o, d, hit)
        return patch, miss, o, d, t, hit

    def meet(self, origins, directions):
        """``(patch, miss)`` of rays given as ``origins`` and unit ``directions`` ``(n, 3)``:
        the patch each meets (-1: none, or the back of a patch without a back side) and
        whether it met nothing (the directional lightmaps' own pattern)."""
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        hit, _ = self.front.intersect(o, d)
        return self._patches_met(o, d, hit)

    def hits(self, points, normals, offset: float, rays: int, rng=None):
        """``(patch, miss)``, both ``(s, rays)``: the patch each stratified ray meets (-1 for
        none: a miss, or the back of a patch without a back side) and whether it met nothing.
        ``rng``: each point's pattern turned at random
        (:func:`core.geometry.hidden.hemisphere_directions`).
        """
        n = len(points)
        patch, miss, *_ = self._trace(points, normals, offset, rays, rng)
        return patch.reshape(n, rays), miss.reshape(n, rays)

    def _patches_met(self, o, d, hit):
        """The patch each ray meets (see :meth:`hits`), flat, and whether it met nothing."""
        miss = hit < 0
        patch = np.full(len(o), -1, dtype=np.int64)
        h = np.flatnonzero(~miss)
        facing = np.einsum("ij,ij->i", self.front_normals[hit[h]], d[h])
        seen = h[facing < 0]
        patch[seen] = self.front_ids[hit[seen]]
        behind = h[(facing >= 0) & self.two_sided[hit[h]]]
        if len(behind) and self.backs is not None:
            # the back side lies on the front: the same ray meets it at about the same distance
            bh, _ = self.backs.intersect(o[behind], d[behind])
            ok = bh >= 0
            patch[behind[ok]] = self.back_ids[bh[ok]]
        return patch, miss


def near_light(record: dict, points: np.ndarray, normals: np.ndarray, gatherer: RayGatherer,
               lights: Lights | None, tracer, offset: float, far: float, world_on: bool,
               rng: np.random.Generator) -> None:
    """Where the dense path's gather (``core.transport.gather``, recorded with ``near_hit``) met a
    patch
    nearer than its size, the light at the hits, light-independent, into the record.

    A patch's radiosity is its mean; a point that sees it from closer than its size sees a
    small part of it, whose direct light may differ from the mean (a crevice under a ledge
    over a sunlit ground patch, the floor next to the wall a texel is on). The points with
    such rays (``record["near"] > 0``) cast :data:`LOCAL_GATHER_RAYS` cosine-distributed rays
    into the patches; where one meets a patch nearer than :data:`NEAR_HIT` of its size, the
    hit takes each light's irradiance at unit colour (:data:`LOCAL_LIGHT_RAYS` shadow rays
    a soft light, :data:`DENSE_LOCAL_AREA_RAYS` an area light) and, with ``world_on``, the
    share of :data:`LOCAL_SKY_RAYS` cosine rays that meet nothing: ``local_point``,
    ``local_patch``, ``local_lights`` (L, n), ``local_open`` (n,) and ``local_rays``, what
    :func:`near_correction` reads."""
    sel = np.flatnonzero(record.get("near", np.zeros(0)) > 0)
    record.update(local_point=np.zeros(0, np.int32), local_patch=np.zeros(0, np.int32),
                  local_rays=LOCAL_GATHER_RAYS)
    if not len(sel):
        return
    patch, miss, o, d, t, face = gatherer._trace(points[sel], normals[sel], offset,
                                                 LOCAL_GATHER_RAYS, rng)
    own = np.flatnonzero(patch >= 0)
    near = own[t[own] < NEAR_HIT * gatherer.size[patch[own]]]
    y, ny = gatherer._met_side(o[near], d[near], t[near], face[near])
    record["local_point"] = sel[near // LOCAL_GATHER_RAYS].astype(np.int32)
    record["local_patch"] = patch[near].astype(np.int32)
    if lights is not None and len(lights):
        record["local_lights"] = light_irradiance(y, ny, lights, tracer, offset, far,
                                                  LOCAL_LIGHT_RAYS, rng,
                                                  area_rays=DENSE_LOCAL_AREA_RAYS,
                                                  per_light=True)[0].astype(np.float32)
    if world_on and len(y):
        d2 = hemisphere_directions(ny, LOCAL_SKY_RAYS, rng).reshape(-1, 3)
        hit = tracer.occluded(surface_origins(y, ny, d2, offset), d2, np.full(len(d2), far))
        record["local_open"] = (1.0 - hit.reshape(len(y), LOCAL_SKY_RAYS).mean(axis=1)
                                ).astype(np.float32)


def near_correction(record: dict, albedo: np.ndarray, light_patch: np.ndarray | None,
                    colors: np.ndarray | None, escape: np.ndarray | None,
                    world: np.ndarray | None) -> np.ndarray:
    """``(s, c)``: what the near hits of :func:`near_light` add to the dense gather's
    estimate (``core.transport.gather.regather``): the mean over each point's local rays of the
    hit's
    direct light less its patch's mean (``light_patch`` (L, m) at unit colour, ``escape``
    (m,) the open share), times the patch's ``albedo`` (m, c). With cosine-distributed rays
    the mean radiosity they meet is the irradiance, so this replaces, in the near part of
    the view, each patch's mean direct light by the light where it is seen. Light values
    enter here only: a re-shade from the cache recomputes it for new colours, albedos and
    world."""
    s = len(record["F"])
    c = albedo.shape[1]
    j = record.get("local_patch", np.zeros(0, np.int32))
    if not len(j):
        return np.zeros((s, c))
    delta = np.zeros((len(j), c))
    if colors is not None and len(colors) and "local_lights" in record:
        delta += (record["local_lights"] - light_patch[:, j]).T @ colors[:, :c]
    if world is not None and escape is not None and "local_open" in record:
        delta += np.pi * world[None, :c] * (record["local_open"] - escape[j])[:, None]
    out = np.zeros((s, c))
    np.add.at(out, record["local_point"], albedo[j] * delta)
    return out / record["local_rays"]
