"""A deliberately simple path tracer at chosen texels: a second reference beside Cycles.

Usage::

    .venv/bin/python bench/path_ref.py BAKED.blend --object NAME --texels Y,X [Y,X ...]
        [--points 8] [--paths 512] [--bounces 40] [--seed 0]

``BAKED.blend`` is a bake's output copy (it holds the ``Lightmap`` UV layer; the scene is read
through the add-on as a bake reads it, every lightmap at its baked size). For each texel
``(y, x)`` (row 0 at the bottom, as the images) it prints the outgoing radiance (the mean of
the RGB channels, the bake's ``radiance`` mode) that a Cycles bake of that texel converges
to, computed independently of the radiosity pipeline: Cycles' bake jitter (a square
``TEXEL_JITTER`` texels wide around the centre, ``--points`` x ``--points`` strata) folded
into the texel's triangle as Cycles folds it (mirrored in its barycentrics), cosine paths of
``--bounces`` diffuse bounces from each point (every face two-sided, as Cycles shades it),
next-event estimation at every vertex towards the emitting triangles (by area) and the suns
(their direction; the angular size is ignored), the world colour where a path escapes. The
texel's triangle is the one whose barycentrics at the centre are the least negative (on an
edge Blender's rasteriser may pick the other one). Limits: one channel, the albedos,
emissions, sun strengths and world colour each taken as their channels' mean (exact where
the surfaces are grey, as zdm2's are); albedo is each triangle's mean (``Scene.albedo``:
image textures enter as their triangle's mean); point, spot and area
lights are not supported (an error says so); next to a concave edge the emitters' area
samples are heavy-tailed (a closed box's furnace texels 0.16 m from an edge: 1.96-2.11
against 2.0 over six seeds, 1 % at its centre), so run a few seeds there.

Used where Cycles and the bake disagree on a few texels of a real scene: which of the two
a third, independent estimate sides with (``docs/history.md``, twentieth session).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
SUN = 2  # core.model.scene.SUN
TEXEL_JITTER = 0.5  # core.materials.texel_filter.TEXEL_JITTER: Cycles' bake jitter, in texels
OFFSET = 1e-5  # ray origins off the surface (scene units)


def _frames(n):
    helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t = np.cross(n, helper)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return t, np.cross(n, t)


def _cosine(n, rng):
    """One cosine-distributed unit direction about each unit row of ``n``."""
    u1, u2 = rng.random((2, len(n)))
    r, phi = np.sqrt(u1), 2.0 * np.pi * u2
    t, b = _frames(n)
    return ((r * np.cos(phi))[:, None] * t + (r * np.sin(phi))[:, None] * b
            + np.sqrt(1.0 - u1)[:, None] * n)


def _fold(z, size):
    """Cycles' mirrored repeat of a barycentric into ``[0, size]``."""
    y = z / size
    f = np.floor(y)
    y = y - f
    return np.where(np.mod(f, 2.0) == 1.0, 1.0 - y, y) * size


class PathTracer:
    """Paths in a core :class:`~radiosity_baker.core.model.scene.Scene` (see the module
    docstring)."""

    def __init__(self, scene, seed: int = 0):
        from radiosity_baker.core.geometry.rays import make_tracer

        self.scene = scene
        t = scene.triangles
        cross = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        self.area = 0.5 * np.linalg.norm(cross, axis=1)
        self.normal = cross / np.maximum(2.0 * self.area, 1e-300)[:, None]
        self.albedo = scene.albedo.mean(axis=1)
        self.emission = np.nan_to_num(scene.emission).mean(axis=1)
        self.tracer = make_tracer(t)
        self.emitters = np.flatnonzero(self.emission > 0)
        a = self.area[self.emitters]
        self.emitter_area = float(a.sum())
        self.cdf = np.cumsum(a) / max(self.emitter_area, 1e-300)
        lights = scene.lights
        kinds = np.asarray(lights.kind) if len(lights) else np.zeros(0, int)
        if np.any(kinds != SUN):
            raise ValueError("path_ref: only suns among the Blender lights are supported")
        self.suns = [(-np.asarray(lights.direction[i], float) / np.linalg.norm(
            lights.direction[i]), float(np.mean(lights.color[i]))) for i in range(len(kinds))]
        self.world = float(np.mean(scene.world_color))
        self.rng = np.random.default_rng(seed)

    def direct(self, p, n, samples: int = 4):
        """Irradiance at points ``p`` (side of unit normals ``n``) from the emitting triangles
        (two-sided, ``samples`` area samples a point) and the suns (shadow rays)."""
        e = np.zeros(len(p))
        t = self.scene.triangles
        if len(self.emitters):
            s, k = len(p), samples
            j = self.emitters[np.searchsorted(self.cdf, self.rng.random((s, k)))]
            u = self.rng.random((s, k, 2))
            flip = u.sum(axis=-1) > 1
            u[flip] = 1.0 - u[flip]
            y = t[j, 0] + u[..., :1] * (t[j, 1] - t[j, 0]) + u[..., 1:] * (t[j, 2] - t[j, 0])
            d = y - p[:, None]
            r = np.linalg.norm(d, axis=-1)
            w = d / np.maximum(r, 1e-300)[..., None]
            cx = np.maximum((w * n[:, None]).sum(axis=-1), 0.0)
            ce = np.abs((w * self.normal[j]).sum(axis=-1))
            blocked = self.tracer.segments_occluded(
                np.repeat(p + OFFSET * n, k, axis=0), y.reshape(-1, 3), OFFSET).reshape(s, k)
            g = self.emission[j] * cx * ce / np.maximum(r * r, 1e-300) * ~blocked
            e += g.mean(axis=1) * self.emitter_area
        for to_sun, strength in self.suns:
            c = n @ to_sun
            lit = np.flatnonzero(c > 0)
            if len(lit):
                occ = self.tracer.occluded(p[lit] + OFFSET * n[lit],
                                           np.repeat(to_sun[None], len(lit), axis=0), np.inf)
                e[lit[~occ]] += strength * c[lit[~occ]]
        return e

    def radiance(self, p, n, tri, paths: int, bounces: int) -> float:
        """Mean outgoing radiance over the points ``p`` (normals ``n``) of triangle ``tri``."""
        e_direct = np.mean([self.direct(p, n, 16).mean() for _ in range(4)])
        o = np.repeat(p + OFFSET * n, paths, axis=0)
        d = _cosine(np.repeat(n, paths, axis=0), self.rng)
        gathered = np.zeros(len(o))
        weight = np.ones(len(o))
        alive = np.arange(len(o))
        for _ in range(bounces):
            hit, dist = self.tracer.intersect(o[alive], d[alive])
            met = hit >= 0
            gathered[alive[~met]] += weight[alive[~met]] * self.world
            alive, hit, dist = alive[met], hit[met], dist[met]
            if not len(alive):
                break
            y = o[alive] + d[alive] * dist[:, None]
            facing = np.sign(-(self.normal[hit] * d[alive]).sum(axis=1))
            ny = self.normal[hit] * np.where(facing == 0, 1.0, facing)[:, None]
            rho = self.albedo[hit]
            gathered[alive] += weight[alive] * rho / np.pi * self.direct(y, ny)
            weight[alive] *= rho
            d[alive] = _cosine(ny, self.rng)
            o[alive] = y + OFFSET * ny
        e_bounce = np.pi * gathered.mean()
        return float(self.emission[tri] + self.albedo[tri] / np.pi * (e_direct + e_bounce))

    def texel(self, obj: int, y: int, x: int, points: int = 8, paths: int = 512,
              bounces: int = 40) -> tuple[float, int]:
        """``(radiance, triangle)`` of texel ``(y, x)`` of the scene's object ``obj``."""
        scene = self.scene
        w, h = scene.objects[obj].resolution
        mine = np.flatnonzero(scene.object_index == obj)
        uv = scene.uvs[mine] * np.array([w, h], dtype=np.float64)
        c = np.array([x + 0.5, y + 0.5])
        a, e1, e2 = uv[:, 0], uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
        q = c[None] - a
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            b1 = (q[:, 0] * e2[:, 1] - q[:, 1] * e2[:, 0]) / det
            b2 = (e1[:, 0] * q[:, 1] - e1[:, 1] * q[:, 0]) / det
        least = np.minimum(np.minimum(1.0 - b1 - b2, b1), b2)
        k = int(np.argmax(np.where(np.isfinite(least) & (np.abs(det) > 1e-300), least, -np.inf)))
        if not least[k] > -0.5:
            raise ValueError(f"path_ref: texel {y},{x} is not on any triangle of the object")
        tri = int(mine[k])
        g = ((np.arange(points) + 0.5) / points - 0.5) * TEXEL_JITTER
        off = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
        m = np.linalg.inv(np.stack([e1[k], e2[k]], axis=1))
        bary = (c + off - a[k]) @ m.T
        u = _fold(1.0 - bary[:, 0] - bary[:, 1], 1.0)
        v = _fold(bary[:, 0], 1.0 - u)
        t = scene.triangles[tri]
        p = u[:, None] * t[0] + v[:, None] * t[1] + (1.0 - u - v)[:, None] * t[2]
        n = np.repeat(self.normal[tri][None], len(p), axis=0)
        return self.radiance(p, n, tri, paths, bounces), tri


def read_scene(blend: str):
    """The core Scene of a baked file, read as the bake reads it."""
    import bpy
    import radiosity_baker
    from radiosity_baker.addon import pipeline

    radiosity_baker.register()
    bpy.ops.wm.open_mainfile(filepath=blend, load_ui=False, use_scripts=False)
    with tempfile.TemporaryDirectory() as tmp:
        prep = pipeline.prepare_bake(bpy.context.scene, bpy.context.evaluated_depsgraph_get(),
                                     None, tmp)
    return prep.scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("blend")
    ap.add_argument("--object", required=True)
    ap.add_argument("--texels", nargs="+", required=True, help="Y,X (row 0 at the bottom)")
    ap.add_argument("--points", type=int, default=8)
    ap.add_argument("--paths", type=int, default=512)
    ap.add_argument("--bounces", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    scene = read_scene(os.path.abspath(args.blend))
    names = [o.name for o in scene.objects]
    if args.object not in names:
        print(f"path_ref: no object {args.object!r} in the bake ({', '.join(names)})",
              file=sys.stderr)
        return 2
    pt = PathTracer(scene, args.seed)
    for spec in args.texels:
        y, x = (int(v) for v in spec.split(","))
        value, tri = pt.texel(names.index(args.object), y, x, args.points, args.paths,
                              args.bounces)
        print(f"{args.object} texel {y},{x} (triangle {tri}): {value:.4f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
