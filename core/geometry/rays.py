"""Ray casting behind one interface: an embreex backend and a brute-force numpy reference."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..model.chunks import PAIR_BLOCK
from ..model.errors import InputError

__all__ = ["Tracer", "EmbreeTracer", "NumpyTracer", "make_tracer", "surface_origins"]


class Tracer:
    """Common interface of the ray backends.

    Subclasses implement :meth:`_occluded` and :meth:`_intersect`; the public methods validate
    shapes, count rays in :attr:`rays_cast` and handle empty input.

    Attributes
    ----------
    triangles : (n, 3, 3) float64
        The scene the tracer was built from (world space).
    rays_cast : int
        Number of rays cast so far (each segment counts as one ray).
    two_sided : (n,) bool or None
        Triangles whose back side is a surface of the scene too (a reflecting or emitting
        back side): the tests for points inside closed geometry (:mod:`core.geometry.hidden`) do not
        count hits on their back as enclosing back faces. None: no such triangle.
    """

    def __init__(self, triangles: np.ndarray):
        self.triangles = np.ascontiguousarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
        self.rays_cast = 0
        self.two_sided = None
        self._face_normals = None
        # (callers may trace from several threads at once: the count stays exact)
        self._count_lock = threading.Lock()

    @property
    def face_normals(self) -> np.ndarray:
        """(n, 3) unnormalised front normals (the edges' cross product), made on first use and
        kept: the hidden tests read them for every ray that hits."""
        if self._face_normals is None:
            t = self.triangles
            self._face_normals = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        return self._face_normals

    def _count(self, n: int) -> None:
        with self._count_lock:
            self.rays_cast += int(n)

    def occluded(self, origins, directions, tmax) -> np.ndarray:
        """Whether each ray hits any triangle at a distance ``0 < t < tmax``.

        Parameters
        ----------
        origins : (n, 3) float
        directions : (n, 3) float
            Need not be unit; ``t`` is measured in multiples of the direction.
        tmax : (n,) float

        Returns
        -------
        hit : (n,) bool
            False for rays with ``tmax <= 0`` or a zero / non-finite direction.
        """
        o, d = _rows3(origins), _rows3(directions)
        tmax = np.broadcast_to(np.asarray(tmax, dtype=np.float64), (len(o),))
        ok = _valid(o, d) & (tmax > 0)
        if len(self.triangles) == 0 or not ok.any():
            return np.zeros(len(o), dtype=bool)
        if ok.all():
            self._count(len(o))
            return self._occluded(o, d, tmax)
        out = np.zeros(len(o), dtype=bool)
        idx = np.flatnonzero(ok)
        self._count(len(idx))
        out[idx] = self._occluded(o[idx], d[idx], tmax[idx])
        return out

    def intersect(self, origins, directions) -> tuple[np.ndarray, np.ndarray]:
        """Nearest hit of each ray (``t > 0``).

        Parameters
        ----------
        origins : (n, 3) float
        directions : (n, 3) float

        Returns
        -------
        tri : (n,) int64
            Index of the triangle hit, -1 for a miss (or a degenerate ray).
        t : (n,) float64
            Hit distance in multiples of the direction, ``inf`` for a miss.
        """
        o, d = _rows3(origins), _rows3(directions)
        ok = _valid(o, d)
        if len(self.triangles) == 0 or not ok.any():
            return np.full(len(o), -1, dtype=np.int64), np.full(len(o), np.inf)
        if ok.all():
            self._count(len(o))
            return self._intersect(o, d)
        tri = np.full(len(o), -1, dtype=np.int64)
        t = np.full(len(o), np.inf)
        idx = np.flatnonzero(ok)
        self._count(len(idx))
        tri[idx], t[idx] = self._intersect(o[idx], d[idx])
        return tri, t

    def segments_occluded(self, a, b, offset: float) -> np.ndarray:
        """Whether the open segment ``a -> b``, shortened by ``offset`` at both ends, is blocked.

        Parameters
        ----------
        a : (n, 3) float
        b : (n, 3) float
        offset : float
            Absolute length cut off at each end (callers pass
            ``Tolerances.ray_offset * scene diagonal``).

        Returns
        -------
        blocked : (n,) bool
            False for segments not longer than ``2 * offset``.
        """
        a, b = _rows3(a), _rows3(b)
        d = b - a
        length = np.sqrt((d * d).sum(axis=1))
        with np.errstate(invalid="ignore", divide="ignore"):
            u = d / length[:, None]
        u[~(length > 0)] = 0.0
        offset = float(offset)
        return self.occluded(a + offset * u, u, length - 2.0 * offset)

    def _occluded(self, o, d, tmax):  # pragma: no cover - abstract
        raise NotImplementedError

    def _intersect(self, o, d):  # pragma: no cover - abstract
        raise NotImplementedError


def surface_origins(points, normals, directions, offset: float) -> np.ndarray:
    """Origins of rays leaving surface points, ``(s r, 3)`` for ``(s r, 3)`` unit directions
    (``r`` rays a point, point-major).

    Each ray starts ``offset`` off the surface along its normal. Every other ray of a point
    starts ``offset`` along itself as well, so that another surface through the point (a wall
    standing on a floor or crossing a face, along a row of texel centres: grid-built levels
    put both on the same lines) stops half of the point's rays at ``t = 0`` and lets the
    other half pass. Cycles' jittered samples of that texel fall on either side of the wall,
    and from either side the wall hides the half of the hemisphere behind it: over the two
    sides every direction is hidden once, as here. With every ray stopped, such a texel came
    out black (zdm2); with none, it saw through the wall. Shadow rays to lights and
    emitters start along themselves (:meth:`Tracer.segments_occluded`); the texels whose
    light changes over their footprint are then filtered on either side.
    """
    points = _rows3(points)
    d = _rows3(directions)
    s = len(points)
    r = len(d) // max(s, 1)
    out = np.repeat(points + float(offset) * _rows3(normals), r, axis=0)
    # (the odd rays of each point, in place: millions of rays a call)
    out.reshape(s, r, 3)[:, 1::2] += float(offset) * d.reshape(s, r, 3)[:, 1::2]
    return out


def _rows3(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64).reshape(-1, 3)


def _valid(o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Rays with a finite origin and a finite, non-zero direction."""
    dd = np.einsum("ij,ij->i", d, d)
    return np.isfinite(np.einsum("ij->i", o)) & np.isfinite(dd) & (dd > 0)


class EmbreeTracer(Tracer):
    """Embree (embreex) backend: float32, batched, batches run on a thread pool.

    The scene is translated so its bounding-box centre is at the origin (rays are translated the
    same way), which keeps float32 round-off relative to the scene's size.

    Parameters
    ----------
    triangles : (n, 3, 3) float
    threads : int
        Worker threads; each embreex call is single threaded but releases the GIL.
    batch : int
        Rays per embreex call (at least 10^4).
    """

    def __init__(self, triangles, threads: int = 2, batch: int = 65536):
        super().__init__(triangles)
        from embreex import mesh_construction, rtcore_scene  # noqa: PLC0415 - the optional backend

        self.threads = max(1, int(threads))
        self.batch = max(10_000, int(batch))
        pts = self.triangles.reshape(-1, 3)
        finite = pts[np.isfinite(pts).all(axis=1)]
        if len(finite):
            self.center = 0.5 * (finite.min(axis=0) + finite.max(axis=0))
        else:
            self.center = np.zeros(3)
        self._scene = None
        if len(self.triangles):
            self._scene = rtcore_scene.EmbreeScene()
            tris = np.ascontiguousarray(self.triangles - self.center, dtype=np.float32)
            self._mesh = mesh_construction.TriangleMesh(self._scene, tris)

    def _batch(self, o, d, s, e):
        """float32 contiguous, re-centred copies of rays ``s:e`` (made inside the worker)."""
        o32 = np.empty((e - s, 3), dtype=np.float32)
        np.subtract(o[s:e], self.center, out=o32, casting="same_kind")
        return o32, np.ascontiguousarray(d[s:e], dtype=np.float32)

    def _map(self, fn, n):
        """Run ``fn(start, stop)`` over batches of rays, on the pool when it pays."""
        bounds = [(s, min(s + self.batch, n)) for s in range(0, n, self.batch)]
        if self.threads == 1 or len(bounds) == 1:
            return [fn(s, e) for s, e in bounds]
        with ThreadPoolExecutor(self.threads) as pool:
            return list(pool.map(lambda se: fn(*se), bounds))

    def _occluded(self, o, d, tmax):
        out = np.empty(len(o), dtype=bool)

        def run(s, e):
            o32, d32 = self._batch(o, d, s, e)
            t32 = np.ascontiguousarray(tmax[s:e], dtype=np.float32)
            # embreex returns the geometry id of the blocker, -1 when NOT occluded.
            res = self._scene.run(o32, d32, query="OCCLUDED", dists=t32)
            np.not_equal(res, -1, out=out[s:e])

        self._map(run, len(o))
        return out

    def _intersect(self, o, d):
        tri = np.empty(len(o), dtype=np.int64)
        t = np.empty(len(o), dtype=np.float64)

        def run(s, e):
            o32, d32 = self._batch(o, d, s, e)
            res = self._scene.run(o32, d32, output=1)
            prim = np.asarray(res["primID"])
            miss = prim < 0
            tri[s:e] = np.where(miss, -1, prim)
            t[s:e] = np.where(miss, np.inf, res["tfar"])

        self._map(run, len(o))
        return tri, t


class NumpyTracer(Tracer):
    """Brute-force Möller–Trumbore in float64: every ray against every triangle, chunked.

    Deliberately simple; the reference the tests cross-check :class:`EmbreeTracer` against.

    Parameters
    ----------
    triangles : (n, 3, 3) float
    chunk : int
        Upper bound on ray x triangle tests held in memory at once.
    """

    def __init__(self, triangles, chunk: int = PAIR_BLOCK):
        super().__init__(triangles)
        self.chunk = int(chunk)
        tri = self.triangles
        self._v0 = tri[:, 0]
        self._e1 = tri[:, 1] - tri[:, 0]
        self._e2 = tri[:, 2] - tri[:, 0]

    def _hits(self, o, d):
        """Hit distance of every (ray, triangle) of a chunk, ``inf`` where there is none."""
        e1, e2, v0 = self._e1[None], self._e2[None], self._v0[None]
        p = np.cross(d[:, None], e2)
        det = (e1 * p).sum(axis=-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = o[:, None] - v0
            u = (s * p).sum(axis=-1) * inv
            q = np.cross(s, e1)
            v = (d[:, None] * q).sum(axis=-1) * inv
            t = (e2 * q).sum(axis=-1) * inv
        ok = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        return np.where(ok, t, np.inf)

    def _chunks(self, n):
        step = max(1, self.chunk // max(1, len(self.triangles)))
        return range(0, n, step), step

    def _occluded(self, o, d, tmax):
        out = np.zeros(len(o), dtype=bool)
        starts, step = self._chunks(len(o))
        for s in starts:
            t = self._hits(o[s : s + step], d[s : s + step])
            out[s : s + step] = (t < tmax[s : s + step, None]).any(axis=1)
        return out

    def _intersect(self, o, d):
        tri = np.full(len(o), -1, dtype=np.int64)
        tt = np.full(len(o), np.inf)
        starts, step = self._chunks(len(o))
        for s in starts:
            t = self._hits(o[s : s + step], d[s : s + step])
            k = np.argmin(t, axis=1)
            best = t[np.arange(len(t)), k]
            hit = np.isfinite(best)
            tri[s : s + step] = np.where(hit, k, -1)
            tt[s : s + step] = best
        return tri, tt


def make_tracer(triangles, backend: str = "embree", threads: int = 2) -> Tracer:
    """Build a tracer over ``triangles`` ((n, 3, 3) float) with the named backend.

    Parameters
    ----------
    triangles : (n, 3, 3) float
    backend : {"embree", "numpy"}
    threads : int
        Ray-casting threads (embree only).
    """
    if backend == "embree":
        return EmbreeTracer(triangles, threads=threads)
    if backend == "numpy":
        return NumpyTracer(triangles)
    raise InputError(f"unknown ray backend {backend!r}; choose 'embree' or 'numpy'")
