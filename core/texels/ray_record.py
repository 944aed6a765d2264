"""What the final gather's rays met, apart from the light values: the gather re-lit.

The final gather's estimate (:class:`core.texels.final_gather.RayGatherer`) is linear in the
light values: a ray that meets a patch reads its reflected radiosity, and one that reads the
radiance at its hit (a near hit, a back without a patch) reads the hit patch's albedo times
the Blender lights' irradiance there, the patch's mean light from the emitters, its own
gather rays' reads and the world they see. A :class:`RayRecord` keeps what the rays met, the
patches, each hit's irradiance per light at unit colour, the shares that met nothing, so the
same estimate comes back for any light colours, emission values, albedos and world colour
(:meth:`RayRecord.values`) without casting a ray. The gather itself evaluates its records:
the estimate of a bake and of its re-shade from the geometry cache are one computation
(bit-identical for the same light values).

A record's hits form levels: level 0 holds the hits of the points' own rays that read the
radiance at the hit, level ``l + 1`` those of level ``l``'s gather rays that do in turn
(:data:`core.texels.final_gather.LOCAL_BACK_DEPTH` and the near levels).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse

__all__ = ["HitLevel", "RayLight", "RayRecord"]

# a kept level stores its lights' irradiance sparse (12 bytes a non-zero value against 8 a
# value) where at most this share of it is not 0 (a sun: all of it; twenty point lights in
# rooms: each reaches the hits of its own room)
SPARSE_UNIT = 0.5


@dataclass
class RayLight:
    """The light values a :class:`RayRecord` is evaluated with.

    ``radiosity`` ``(m, c)``: the patches' reflected radiosity (clipped at zero here; a ray
    that meets no patch reads a zero row); ``albedo`` ``(m, c)`` each patch's; ``colors``
    ``(k, 3)`` the Blender lights' (None: no lights); ``emitter_light`` ``(m, 3)`` the
    emitting faces' mean irradiance on each patch (None: no emitters apart from the
    transport); ``world`` ``(3,)`` the world colour (None: no world light)."""

    radiosity: np.ndarray
    albedo: np.ndarray | None = None
    colors: np.ndarray | None = None
    emitter_light: np.ndarray | None = None
    world: np.ndarray | None = None

    def __post_init__(self):
        r = np.maximum(np.asarray(self.radiosity, dtype=np.float64), 0.0)
        self.read = np.concatenate([r, np.zeros((1, r.shape[1]))])
        self.c = r.shape[1]


@dataclass
class HitLevel:
    """The hits of one level that read the radiance where they are (see the module
    docstring), ``n`` of them, each with ``rays`` gather rays of its own.

    ``ray`` ``(n,)``: the ray of the level above (level 0: of the points' own rays, flat)
    each hit ends; ``weight`` ``(n,)`` what its radiance counts (1, or 1 / the survival
    probability past the fixed levels); ``which`` ``(n,)`` the patch whose albedo (and
    emitter light) applies; ``emit`` ``(n,)`` whether it takes that patch's emitter light
    (not at a back without a patch); ``unit`` ``(k, n)`` the lights' irradiance there at unit
    colour (None: no lights); ``reads`` ``(n rays,)`` the patch each gather ray reads (-1:
    none, or the level below replaces it); ``miss`` ``(n rays,)`` the gather rays that met
    nothing (the world)."""

    ray: np.ndarray
    weight: np.ndarray
    which: np.ndarray
    emit: np.ndarray
    unit: np.ndarray | None
    reads: np.ndarray
    miss: np.ndarray
    rays: int

    @property
    def nbytes(self) -> int:
        arrays = (self.ray, self.weight, self.which, self.emit, self.reads, self.miss)
        unit = self.unit
        if sparse.issparse(unit):
            unit = (unit.data, unit.indices, unit.indptr)
        elif unit is not None:
            unit = (unit,)
        return int(sum(a.nbytes for a in (*arrays, *(unit or ())) if a is not None))

    def radiance(self, light: RayLight, below: np.ndarray | None,
                 level_below: HitLevel | None) -> np.ndarray:
        """``(n, c)`` the reflected radiosity at the hits (``below``: the values of the level
        below, ``level_below`` its hits)."""
        c, n = light.c, len(self.which)
        E = np.zeros((n, c))
        if self.unit is not None and light.colors is not None:
            E += np.asarray(self.unit.T @ light.colors)[:, :c]
        if light.emitter_light is not None:
            E += np.where(self.emit[:, None], light.emitter_light[self.which][:, :c], 0.0)
        read = light.read[self.reads]
        if below is not None:
            read[level_below.ray] = level_below.weight[:, None] * below
        E += read.reshape(n, self.rays, c).mean(axis=1)
        if light.world is not None:
            open_ = self.miss.reshape(n, self.rays).mean(axis=1)
            E += np.pi * light.world[None, :c] * open_[:, None]
        return light.albedo[self.which] * E

    def compact(self) -> HitLevel:
        """The level in its stored types (what the geometry cache keeps): the lights'
        irradiance sparse where at most SPARSE_UNIT of it is not 0."""
        unit = self.unit
        if unit is not None and unit.shape[0] > 1 and (
                np.count_nonzero(unit) <= SPARSE_UNIT * unit.size):
            unit = sparse.csr_matrix(unit)
        return HitLevel(
            ray=self.ray.astype(np.int32 if len(self.ray) < 2**31 else np.int64),
            weight=self.weight.astype(np.float32), which=self.which.astype(np.int32),
            emit=self.emit, unit=unit, reads=self.reads.astype(np.int32),
            miss=self.miss, rays=self.rays)


@dataclass
class RayRecord:
    """What the ``rays`` stratified rays of ``s`` points met (one chunk of a gather):
    ``reads`` ``(s rays,)`` the patch each ray reads (-1: none, or a hit of ``levels[0]``
    replaces it) and the hit ``levels`` below (:class:`HitLevel`)."""

    reads: np.ndarray
    rays: int
    levels: list = field(default_factory=list)

    @property
    def points(self) -> int:
        return len(self.reads) // max(self.rays, 1)

    @property
    def nbytes(self) -> int:
        return int(self.reads.nbytes + sum(lv.nbytes for lv in self.levels))

    def ray_values(self, light: RayLight) -> np.ndarray:
        """``(s rays, c)`` what each ray brings (its patch's radiosity, or the radiance at
        its hit)."""
        below = level_below = None
        for level in reversed(self.levels):
            below, level_below = level.radiance(light, below, level_below), level
        value = light.read[self.reads]
        if below is not None:
            # (level 0's weights are 1: the points' own rays count whole)
            value[level_below.ray] = below
        return value

    def values(self, light: RayLight) -> np.ndarray:
        """``(s, c)`` each point's irradiance from the patches (the mean over its rays)."""
        return self.ray_values(light).reshape(-1, self.rays, light.c).mean(axis=1)

    def compact(self) -> RayRecord:
        return RayRecord(reads=self.reads.astype(np.int32), rays=self.rays,
                         levels=[lv.compact() for lv in self.levels])
