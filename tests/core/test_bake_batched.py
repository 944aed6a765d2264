"""The texel stage casts the rays of all baked objects at once: same results as one at a time."""

import dataclasses

import numpy as np
import pytest
from radiosity_baker.core import Lights, ObjectInfo, Scene, preset
from radiosity_baker.core.geometry.shaft import make_clusters, plane_groups
from radiosity_baker.core.model.scene import POINT, SQUARE
from radiosity_baker.core.pipeline.bake import bake
from radiosity_baker.core.texels.batching import batches, object_clusters, source_clusters
from radiosity_baker.core.transport import gather as gather_mod
from radiosity_baker.core.transport.gather import source_shafts

from ..support.scenes import cornell_scene, grid_uvs, quad_grid


def _with_light(scene: Scene) -> Scene:
    """The Cornell box with a point light too (the lights' batched gather)."""
    light = Lights(
        kind=np.array([POINT]), position=np.array([[1.0, 1.0, 1.6]]),
        direction=np.array([[0.0, 0.0, -1.0]]), axis_u=np.array([[1.0, 0.0, 0.0]]),
        axis_v=np.array([[0.0, 1.0, 0.0]]), color=np.array([[20.0, 20.0, 20.0]]),
        radius=np.array([0.0]), spot_size=np.array([np.pi / 4]), spot_blend=np.array([0.0]),
        shape=np.array([SQUARE]), size=np.array([[1.0, 1.0]]), cast_shadow=np.array([True]),
        name=["L"],
    )
    return dataclasses.replace(scene, lights=light)


def _covered_mean(img):
    return img[img[..., 3] == 1, :3].mean()


@pytest.mark.parametrize("solver", ["dense", "hierarchical"])
def test_objects_baked_together_match_each_baked_alone(solver):
    # Every object's texels are gathered in shared calls with the other objects' texels. Baked
    # with the others present but not baked, each object must come out the same: exactly
    # where the result is deterministic (coverage, hidden texels, emitting texels), within
    # the Monte Carlo noise where it is not (the random streams differ).
    scene = _with_light(cornell_scene(res=16, n=2))
    settings = preset("draft", solver=solver, seed=3)
    together = bake(scene, settings)
    baked = [i for i, o in enumerate(scene.objects) if o.bake]
    assert sorted(together.images) == baked
    assert together.report.rays["lights"] > 0 and together.report.texels["footprint"] > 0
    assert sum(int(h.sum()) for h in together.hidden.values()) > 0  # blocks on the floor
    for oi in baked:
        objects = [dataclasses.replace(o, bake=(i == oi)) for i, o in enumerate(scene.objects)]
        alone = bake(dataclasses.replace(scene, objects=objects), settings)
        assert sorted(alone.images) == [oi]
        a, b = together.images[oi], alone.images[oi]
        np.testing.assert_array_equal(a[..., 3], b[..., 3])
        np.testing.assert_array_equal(together.hidden[oi], alone.hidden[oi])
        np.testing.assert_array_equal(together.emitting[oi], alone.emitting[oi])
        # measured: object means within 0.55 %, texel L1 within 2.5 % (another seed moves
        # them by up to 0.9 % and 2.9 %)
        ma, mb = _covered_mean(a), _covered_mean(b)
        assert abs(ma - mb) <= 0.015 * mb, (scene.objects[oi].name, ma, mb)
        cov = a[..., 3] == 1
        l1 = np.abs(a[cov, :3] - b[cov, :3]).mean() / b[cov, :3].mean()
        assert l1 < 0.05, (scene.objects[oi].name, l1)


def test_batched_bake_is_deterministic_for_a_seed():
    scene = _with_light(cornell_scene(res=12, n=2))
    settings = preset("draft", seed=11)
    first, second = bake(scene, settings), bake(scene, settings)
    for oi, img in first.images.items():
        np.testing.assert_array_equal(img, second.images[oi])
    assert first.report.rays == second.report.rays


def test_shaft_culling_survives_batching():
    # four receivers side by side under one emitter, nothing in between: in the shared calls
    # every texel's direct light is still proven unoccluded, so no direct shadow ray is cast
    faces = [quad_grid([2.0 * i, 0, 0], [1, 0, 0], [0, 1, 0], 2) for i in range(4)]
    faces.append(quad_grid([0, 0, 1], [0, 1, 0], [7, 0, 0], 2))  # facing down over them
    n = len(faces[0])
    scene = Scene(
        triangles=np.concatenate(faces),
        albedo=np.repeat([[0.5] * 3] * 4 + [[0.0] * 3], n, axis=0),
        emission=np.repeat([[0.0] * 3] * 4 + [[1.0] * 3], n, axis=0),
        object_index=np.repeat(np.arange(5), n),
        uvs=np.concatenate([grid_uvs(2)] * 5),
        objects=[ObjectInfo(f"f{i}", i < 4, (16, 16)) for i in range(5)],
    )
    rep = bake(scene, preset("default")).report
    assert rep.rays["direct"] == 0
    assert rep.skipped["texels_emitters_clear"] >= 4 * 16 * 16


def test_batches_keep_each_objects_culling_and_bounds():
    rng = np.random.default_rng(0)
    sizes = rng.integers(0, 400, 60)
    clusters = -(-sizes // 16) + rng.integers(0, 3, 60) * (sizes > 0)
    strict, loose = 30.0, 45.0
    runs = batches(sizes, clusters, (strict, loose), limit=1000)
    seen = np.concatenate([items for items, _ in runs])
    np.testing.assert_array_equal(np.sort(seen), np.arange(60))  # each object once
    for items, cull in runs:
        c, s = clusters[items], sizes[items]
        # culled in its batch <=> culled alone, and a shared batch stays within the bound
        if cull:
            assert (c <= loose).all()
            if len(items) > 1:
                assert (c <= strict).all() and c.sum() <= strict
        else:
            assert (c > loose).all()
        if len(items) > 1:
            assert s.sum() <= 1000
    assert max(len(items) for items, _ in runs) > 1  # it does batch
    # no culling: every batch unculled, up to the point limit
    plain = batches(sizes, clusters, None, limit=1000)
    assert not any(cull for _, cull in plain)
    assert len(plain) <= 2 + sizes.sum() // 500


def test_cluster_counts_match_the_shaft_module(monkeypatch):
    # the batching predicts the clusters make_clusters and gather.source_shafts form; the
    # culling's work bound depends on exactly these counts
    scene = cornell_scene(res=8, n=3)
    tris = scene.triangles
    nrm = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    planes = plane_groups(tris, nrm, scene.object_index, 1e-6)
    rng = np.random.default_rng(1)
    pick = np.sort(rng.choice(len(tris), 3000))  # texel points: repeated triangles, sorted
    owner = scene.object_index[pick]
    counts = object_clusters(planes[pick], owner, len(scene.objects), 16)
    pts = tris[pick].mean(axis=1)
    for oi in range(len(scene.objects)):
        mine = owner == oi
        assert counts[oi] == len(make_clusters(pts[mine], nrm[pick][mine], planes[pick][mine],
                                               leaf=16))
    assert counts.sum() == len(make_clusters(pts, nrm[pick], planes[pick], leaf=16))

    A = make_clusters(pts, nrm[pick], planes[pick], leaf=16)
    emitters = tris[(scene.emission > 0).any(axis=1)]
    sources = np.concatenate([emitters, tris[:40]])  # a lamp and some of the walls
    src_n = np.cross(sources[:, 1] - sources[:, 0], sources[:, 2] - sources[:, 0])
    src_n /= np.linalg.norm(src_n, axis=1, keepdims=True)
    seen = []

    def spy(*args, **kwargs):
        out = make_clusters(*args, **kwargs)
        seen.append(len(out))
        return out

    monkeypatch.setattr(gather_mod, "make_clusters", spy)
    source_shafts((A, tris, 1e-6), sources, src_n, 1e-6, 10**9)
    assert seen and seen[0] == source_clusters(sources, 1e-6) > 1
