"""Cache of geometry terms: re-bakes that change only light values cast no rays.

A bake's form factors, visibility, texel samples and the light-independent part of every light
term (:class:`core.pipeline.terms.GeometryTerms`) depend on the geometry, the UVs, the light
*layout* and the settings, not on light colours or powers, emission values, albedos, the world
colour or the output mode. :func:`geometry_key` hashes exactly the former; :class:`GeometryCache`
keeps the terms of recent keys in memory (the add-on) and, with a folder, on disk (the
command line's ``--cache``). Editing geometry, UVs, lights' positions / shapes / shadows, the
set of emitting surfaces or a setting that shapes the rays gives a new key, so nothing stale
is ever used.

Every transport is cached: the dense form factors and gather records, the ray transport's
and the hierarchical operator, and the large path's final gather as what its rays met
(:class:`core.texels.ray_record.RayRecord`, about 20 bytes a ray: 0.2-0.5 GB on a real level),
re-lit at shade time. A re-shade with the light values of the bake that filled the cache
gives that bake's images bit for bit (to rounding with several Blender lights, whose
irradiance at the near hits is kept sparse). The records are kept up to
``core.pipeline.texel_gather.RECORD_SHARE`` of the memory budget; past it the bake warns
and its terms are not cached.

One approximation is accepted: the patch refinement, the adaptive fill's plan, the texels the
footprint filters take and the importance sampling of the dense gather were chosen for the
light values of the bake that filled the cache. Re-shading with other values stays a
consistent estimate (the hall of ``bench/rebake.py``: 0.6-0.8 % per texel from a fresh bake of
the new values) but is not bit-identical to a fresh bake with those values. One choice is
checked: the hierarchical links were refined to an error allowance the albedos set (brighter
surfaces bring errors back over more bounces); cached links too loose for the new albedos
are stale, and the scene is baked afresh (``report.cache["stale"]``).
"""

from __future__ import annotations

import hashlib
import os
import pickle
import tempfile
from collections import OrderedDict

import numpy as np

from .terms import emitter_groups

#: Bumped whenever GeometryTerms or what it means changes: old cache files are ignored.
CACHE_VERSION = 7
#: Settings that do not shape the geometry terms (the solve and the output only).
_SHADING_SETTINGS = ("mode", "keep_irradiance", "tolerance", "max_iterations", "threads",
                     "memory_budget")
_LIGHT_LAYOUT = (
    "kind", "position", "direction", "axis_u", "axis_v", "radius", "spot_size", "spot_blend",
    "shape", "size", "cast_shadow", "soft_falloff",
)


def geometry_key(scene, settings, valid: np.ndarray) -> str:
    """Hash of everything the geometry terms depend on (not the light values)."""
    h = hashlib.sha256()

    def add(*arrays):
        for a in arrays:
            a = np.ascontiguousarray(a)
            h.update(str((a.dtype.str, a.shape)).encode())
            h.update(a.tobytes())

    h.update(f"radiosity-baker geometry v{CACHE_VERSION}".encode())
    add(scene.triangles, scene.uvs, scene.object_index, valid)
    if scene.shading_normals is not None:  # (the texels' light follows them)
        add(scene.shading_normals)
    for o in scene.objects:
        h.update(repr((o.name, bool(o.bake), tuple(int(v) for v in o.resolution),
                       float(o.terminator))).encode())
    emission = np.where(np.isfinite(scene.emission), np.maximum(scene.emission, 0.0), 0.0)
    add(emitter_groups(emission, valid))
    lights = scene.lights
    h.update(repr(len(lights)).encode())
    for name in _LIGHT_LAYOUT:
        add(getattr(lights, name))
    h.update(repr(bool((np.nan_to_num(scene.world_color) > 0).any())).encode())
    cfg = {k: v for k, v in settings.to_dict().items() if k not in _SHADING_SETTINGS}
    h.update(repr(sorted(cfg.items())).encode())
    return h.hexdigest()[:32]


class GeometryCache:
    """Geometry terms of the most recent keys, in memory and optionally in a folder.

    Parameters
    ----------
    directory : str, optional
        Folder for ``geometry-<key>.pkl`` files (written to a temporary name and renamed, so a
        cancelled bake leaves no half file). None keeps the cache in memory only.
    max_bytes : int
        Terms larger than this are not kept in memory; older entries are dropped to stay
        below it.
    max_entries : int
    """

    def __init__(self, directory: str | None = None, max_bytes: int = 2 * 1024**3,
                 max_entries: int = 2):
        self.directory = directory
        self.max_bytes = int(max_bytes)
        self.max_entries = int(max_entries)
        self._mem: OrderedDict[str, object] = OrderedDict()

    def _path(self, key: str) -> str:
        return os.path.join(self.directory, f"geometry-{key}.pkl")

    def get(self, key: str):
        """The terms stored under ``key``, or None."""
        if key in self._mem:
            self._mem.move_to_end(key)
            return self._mem[key]
        if self.directory is None:
            return None
        try:
            with open(self._path(key), "rb") as f:
                version, stored_key, geo = pickle.load(f)
        except (OSError, EOFError, pickle.UnpicklingError, ValueError, TypeError):
            return None
        if version != CACHE_VERSION or stored_key != key:
            return None
        self._remember(key, geo)
        return geo

    def put(self, key: str, geo) -> bool:
        """Store ``geo``; returns whether it was kept (memory or disk)."""
        kept = self._remember(key, geo)
        if self.directory is not None:
            os.makedirs(self.directory, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=".geometry-", suffix=".tmp", dir=self.directory)
            try:
                with os.fdopen(fd, "wb") as f:
                    pickle.dump((CACHE_VERSION, key, geo), f, protocol=pickle.HIGHEST_PROTOCOL)
                umask = os.umask(0)
                os.umask(umask)
                os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private
                os.replace(tmp, self._path(key))
                kept = True
            except BaseException:
                if os.path.exists(tmp):
                    os.remove(tmp)
                raise
        return kept

    def _remember(self, key: str, geo) -> bool:
        size = int(getattr(geo, "nbytes", 0))
        if size > self.max_bytes or self.max_entries < 1:
            return False
        self._mem[key] = geo
        self._mem.move_to_end(key)
        while len(self._mem) > self.max_entries or (
            sum(int(getattr(g, "nbytes", 0)) for g in self._mem.values()) > self.max_bytes
            and len(self._mem) > 1
        ):
            self._mem.popitem(last=False)
        return True

    def __len__(self) -> int:
        """The entries held in memory."""
        return len(self._mem)

    def clear(self) -> None:
        """Forget the in-memory entries (files stay)."""
        self._mem.clear()
