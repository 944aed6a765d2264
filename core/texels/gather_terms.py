"""The texels' indirect gather as geometry terms: one interface for the dense and the large
path, so a re-shade (the geometry cache) lights either without casting a ray.

Each baked object's exactly gathered samples hold a :class:`GatherTerms`:
``irradiance(light)`` is their indirect irradiance ``(q, c)`` (the world's open share apart)
for the light values of a :class:`ShadingLight`. The dense path's terms are the analytic
factors of its gather (:func:`core.transport.gather.regather`) with the near hits'
correction (:func:`core.texels.final_gather.near_correction`); the large path's are what the
final gather's rays met (:class:`core.texels.ray_record.RayRecord`), shared by every object
(one adaptive evaluation gathers all objects' samples at once), each object taking its rows.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model.parallel import ordered_map
from ..transport.gather import regather
from .final_gather import near_correction
from .footprint import apply_footprint
from .ray_record import RayLight

__all__ = ["DenseGather", "DenseFootprint", "FixedValues", "GatherTerms", "RayGather",
           "RayGatherRows", "ShadingLight"]


@dataclass
class ShadingLight:
    """The light values a bake's texels are shaded with.

    ``reflected`` ``(m, c)``: the patches' reflected radiosity (the solve's, less the
    emission); ``albedo`` ``(m, c)`` each patch's; ``colors`` ``(k, 3)`` the Blender lights'
    (None: none); ``world`` ``(3,)`` the world colour (None: no world light); ``emitter_light``
    ``(m, 3)`` the emitters' mean irradiance on each patch where the transport does not carry
    it (None otherwise); ``light_patch`` ``(k, m)`` and ``escape`` ``(m,)``: the patches'
    mean light per light at unit colour and their open share (the dense near correction's)."""

    reflected: np.ndarray
    albedo: np.ndarray
    colors: np.ndarray | None
    world: np.ndarray | None
    emitter_light: np.ndarray | None
    light_patch: np.ndarray | None = None
    escape: np.ndarray | None = None
    # the light values the terms were gathered with (their bake's own shade): the values the
    # gather computed serve as they are
    gathered: bool = False
    threads: int = 1  # records evaluated at once
    # per shared term (id), its values for this light (objects share one evaluation)
    memo: dict = field(default_factory=dict, repr=False)

    def rays(self) -> RayLight:
        """These values as the final gather's records read them."""
        if "rays" not in self.memo:
            self.memo["rays"] = RayLight(radiosity=self.reflected, albedo=self.albedo,
                                         colors=self.colors, emitter_light=self.emitter_light,
                                         world=self.world)
        return self.memo["rays"]


class GatherTerms:
    """An object's exactly gathered samples' indirect light, apart from the light values."""

    nbytes: int = 0
    relightable = True  # (False: the values of one bake's light only)

    def irradiance(self, light: ShadingLight) -> np.ndarray:
        """``(q, c)`` the samples' indirect irradiance (the world's open share apart)."""
        raise NotImplementedError


class DenseGather(GatherTerms):
    """The dense path's: its gather record (``core.transport.gather.regather``, with the
    near hits' lights of :func:`core.texels.final_gather.near_light`)."""

    def __init__(self, record: dict):
        self.record = record
        self.nbytes = int(sum(v.nbytes for v in record.values() if isinstance(v, np.ndarray)))

    def irradiance(self, light: ShadingLight) -> np.ndarray:
        rec = self.record
        vals = regather(rec, light.reflected)
        if len(rec.get("local_patch", ())):
            vals = np.maximum(vals + near_correction(rec, light.albedo, light.light_patch,
                                                     light.colors, light.escape, light.world),
                              0.0)
        return vals


@dataclass
class DenseFootprint:
    """The dense path's indirect footprint filter of one object: ``gather`` the
    :class:`DenseGather` of the filtered texels' centres and footprint points (``open_sky``
    their open share, None without a world), and per filtered texel ``rows`` ``(f,)`` its
    row of the object's visible samples, ``centre`` ``(f,)`` and ``subs`` ``(f, k)`` its
    points in the gather (:func:`core.texels.footprint.apply_footprint`)."""

    gather: DenseGather
    open_sky: np.ndarray | None
    rows: np.ndarray
    centre: np.ndarray
    subs: np.ndarray

    @property
    def nbytes(self) -> int:
        return int(self.gather.nbytes + self.rows.nbytes + self.subs.nbytes)

    def apply(self, vals: np.ndarray, light: ShadingLight) -> None:
        """In place on the visible samples' indirect irradiance ``vals`` (the world's open
        share in): the filtered texels take their footprint's mean."""
        H = self.gather.irradiance(light)
        if self.open_sky is not None and light.world is not None:
            H = H + np.pi * light.world[None, :H.shape[1]] * self.open_sky[:, None]
        apply_footprint(vals, H, self.rows, self.centre, self.subs)


@dataclass
class RayGather:
    """The large path's final gather of every object's exact samples (in the order of the
    gather's calls): ``calls``, per call its chunks' records; the indirect footprint filter's
    records ``footprint`` (None: no sample filtered) over its points, and per filtered row of
    the values ``fp_rows`` ``(r,)`` its centre's point ``fp_centre`` ``(r,)`` and its
    footprint's ``fp_subs`` ``(r, k)`` (:func:`core.texels.footprint.indirect_footprint`)."""

    calls: list
    footprint: list | None = None
    fp_rows: np.ndarray | None = None
    fp_centre: np.ndarray | None = None
    fp_subs: np.ndarray | None = None
    # the values the gather computed for its own bake's light (not kept in the cache:
    # the first shade takes them, and drops them)
    gathered: np.ndarray | None = None

    def __getstate__(self):
        return {**self.__dict__, "gathered": None}

    @property
    def nbytes(self) -> int:
        recs = [r for call in self.calls for r in call] + list(self.footprint or [])
        return int(sum(r.nbytes for r in recs))

    def values(self, light: RayLight, threads: int = 1) -> np.ndarray:
        """``(q, c)`` every exact sample's gathered light (``threads`` records at once: their
        numpy work releases the GIL: zdm2's 40 chunks 4.3 s -> 3.1 s on 2, back to back)."""
        def each(records):
            return list(ordered_map(lambda r: r.values(light), records, threads))

        vals = np.concatenate(each([r for call in self.calls for r in call])
                              or [np.zeros((0, light.c))])
        if self.footprint:
            H = np.concatenate(each(self.footprint))
            apply_footprint(vals, H, self.fp_rows, self.fp_centre, self.fp_subs)
        return vals


class RayGatherRows(GatherTerms):
    """One object's rows of the large path's shared :class:`RayGather`."""

    def __init__(self, shared: RayGather, rows: np.ndarray, owner_bytes: bool):
        self.shared, self.rows = shared, rows
        # (the shared records are counted once, with the first object)
        self.nbytes = int(rows.nbytes + (shared.nbytes if owner_bytes else 0))

    def irradiance(self, light: ShadingLight) -> np.ndarray:
        key, shared = id(self.shared), self.shared
        if key not in light.memo:
            if light.gathered and shared.gathered is not None:
                light.memo[key] = shared.gathered
            else:
                light.memo[key] = shared.values(light.rays(), light.threads)
            shared.gathered = None
        return light.memo[key][self.rows]


class FixedValues(GatherTerms):
    """Values gathered for one bake's light values only: the large path's without a cache,
    whose rays' records are not kept (they hold about 20 bytes a ray); such terms are
    shaded once, by the bake that gathered them."""

    relightable = False

    def __init__(self, values: np.ndarray):
        self.values = values
        self.nbytes = int(values.nbytes)

    def irradiance(self, light: ShadingLight) -> np.ndarray:
        return self.values
