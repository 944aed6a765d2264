"""The texels' final gather: stratified rays into the solved patch radiosity.

A texel's bounce light is the irradiance the solved patches send it,
``H(x) = integral over the hemisphere of L(y(w)) cos(w) dw`` with ``y(w)`` the first surface
along ``w``. With cosine-distributed directions that is ``pi`` times the mean radiance along
them, and a patch of radiosity ``B`` shows the radiance ``B / pi``: the irradiance is the
mean of the hit patches' radiosities, and the rays that hit nothing see the world. The
directions follow one stratified pattern in every point's normal frame
(:func:`core.hidden.hemisphere_directions`, the pattern of the sky estimate), so neighbouring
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
cluster cut with 64 shadow rays (:class:`core.hierarchy.CutGatherer`) 5.1 %, in 12x the
time.
"""

from __future__ import annotations

import numpy as np

from .hidden import hemisphere_directions
from .parallel import ordered_map
from .rays import make_tracer, surface_origins

__all__ = ["RayGatherer"]

# rays traced at a time (directions, hits and looked-up radiosities: about 100 bytes a ray)
RAY_CHUNK = 1 << 20


class RayGatherer:
    """Rays into the patches: the texels' final gather and the patches' own transport
    (:func:`core.ray_transport.ray_operator`), built once per bake.

    Parameters
    ----------
    corners : (m, 3, 3) float
        The patches (front winding).
    back : (m,) bool
        Patches of the added back sides (they lie on their fronts).
    two_sided : (m,) bool
        Front patches whose triangle has an added back side.
    backend, threads : the ray tracer's (:func:`core.rays.make_tracer`).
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

    @property
    def rays_cast(self) -> int:
        return self.front.rays_cast + (self.backs.rays_cast if self.backs is not None else 0)

    def gather(self, points, normals, src, offset: float, rays: int, check=None):
        """``(H, open)``: the irradiance ``(s, c)`` the patches' radiosity ``src`` ``(m, c)``
        sends the points and the share of each point's cosine-weighted hemisphere that sees
        nothing ``(s,)`` (the world, for the caller's sky). ``check(fraction)`` is called
        after every chunk (progress; it may raise)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        src = np.maximum(np.asarray(src, dtype=np.float64), 0.0)
        s, c = len(points), src.shape[1]
        H, open_ = np.zeros((s, c)), np.zeros(s)
        per = max(1, RAY_CHUNK // max(rays, 1))
        # a zero row last: a ray that meets no patch (-1) reads it
        src0 = np.concatenate([src, np.zeros((1, c))])

        def chunk(a):
            patch, miss = self.hits(points[a : a + per], normals[a : a + per], offset, rays)
            H[a : a + per] = src0[patch].mean(axis=1)
            open_[a : a + per] = miss.mean(axis=1)
            return a

        # (chunks write disjoint rows; settings.threads of them at once)
        for a in ordered_map(chunk, range(0, s, per), self.threads):
            if check is not None:
                check(min(1.0, (a + per) / max(s, 1)))
        return H, open_

    def hits(self, points, normals, offset: float, rays: int, rng=None):
        """``(patch, miss)``, both ``(s, rays)``: the patch each stratified ray meets (-1 for
        none: a miss, or the back of a patch without a back side) and whether it met nothing.
        ``rng``: each point's pattern turned at random (:func:`core.hidden.hemisphere_directions`).
        """
        n = len(points)
        d = hemisphere_directions(normals, rays, rng).reshape(-1, 3)
        o = surface_origins(points, normals, d, offset)
        hit, _ = self.front.intersect(o, d)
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
        return patch.reshape(n, rays), miss.reshape(n, rays)
