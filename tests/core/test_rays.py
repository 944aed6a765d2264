"""Ray backends: embree against the brute-force numpy reference, segments, threading."""

import numpy as np
import pytest
from radiosity_baker.core.geometry.rays import EmbreeTracer, NumpyTracer, Tracer, make_tracer
from radiosity_baker.core.model.errors import InputError


def random_scene(rng, n=300, spread=0.25, offset=(0.0, 0.0, 0.0)):
    centres = rng.uniform(-1, 1, (n, 1, 3))
    return centres + rng.normal(0, spread, (n, 3, 3)) + np.asarray(offset)


def random_rays(rng, k, offset=(0.0, 0.0, 0.0)):
    o = rng.uniform(-1.5, 1.5, (k, 3)) + np.asarray(offset)
    d = rng.normal(size=(k, 3))
    return o, d


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (1000.0, -500.0, 250.0)])
def test_embree_matches_numpy_on_random_scenes(offset):
    """Far from the origin too: the embree scene is re-centred before going to float32."""
    rng = np.random.default_rng(0)
    tris = random_scene(rng, offset=offset)
    o, d = random_rays(rng, 12000, offset=offset)
    d[:3000] *= 3.0  # non-unit directions: t is in multiples of d
    tmax = rng.uniform(0, 3, len(o))
    emb, ref = EmbreeTracer(tris), NumpyTracer(tris)

    occ_e, occ_r = emb.occluded(o, d, tmax), ref.occluded(o, d, tmax)
    assert 0.1 < occ_r.mean() < 0.9
    assert (occ_e != occ_r).mean() < 1e-3  # grazing rays only

    tri_e, t_e = emb.intersect(o, d)
    tri_r, t_r = ref.intersect(o, d)
    assert 0.1 < (tri_r >= 0).mean() < 0.9
    same = tri_e == tri_r
    assert same.mean() > 0.999
    hit = same & (tri_r >= 0)
    np.testing.assert_allclose(t_e[hit], t_r[hit], rtol=1e-4, atol=1e-4)
    assert (t_e[tri_e < 0] == np.inf).all() and (t_r[tri_r < 0] == np.inf).all()
    assert t_e.dtype == np.float64 and tri_e.dtype == np.int64
    assert emb.rays_cast == ref.rays_cast == 24000


def test_single_triangle_semantics():
    tri = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])
    o = np.array([[0.2, 0.2, 1.0]] * 4 + [[2.0, 2.0, 1.0]])
    d = np.array([[0, 0, -1.0]] * 3 + [[0, 0, 1.0], [0, 0, -1.0]])
    tmax = np.array([2.0, 0.5, 0.0, 5.0, 5.0])
    for tracer in (EmbreeTracer(tri), NumpyTracer(tri)):
        hit = tracer.occluded(o, d, tmax)
        np.testing.assert_array_equal(hit, [True, False, False, False, False])
        idx, t = tracer.intersect(o, d)
        np.testing.assert_array_equal(idx, [0, 0, 0, -1, -1])
        np.testing.assert_allclose(t[:3], 1.0, rtol=1e-6)
        # the triangle is hit from both sides
        idx, _ = tracer.intersect(np.array([[0.2, 0.2, -1.0]]), np.array([[0, 0, 1.0]]))
        assert idx[0] == 0


def test_segments_are_shortened_at_both_ends():
    plane = np.array([[[-5.0, -5, 1], [5, -5, 1], [0, 5, 1]]])  # z = 1
    off = 1e-3
    a = np.zeros((5, 3))
    b = np.zeros((5, 3))
    b[:, 2] = [1.0, 1.0 + 0.5 * off, 1.0 + 2 * off, 1.0 - 0.5 * off, 0.9]
    a[4, 2] = 1.0 - 0.5 * off  # starts just under the plane, goes away from it
    b[4, 2] = 0.0
    expected = [False, False, True, False, False]
    for tracer in (EmbreeTracer(plane), NumpyTracer(plane)):
        np.testing.assert_array_equal(tracer.segments_occluded(a, b, off), expected)
    # Segments between two faces of a closed box never hit the faces they join.
    tracer = EmbreeTracer(plane)
    assert not tracer.segments_occluded(np.array([[0, 0, 1.0]]), np.array([[0, 0, 1.0]]), off)[0]
    assert tracer.rays_cast == 0  # zero-length segment: no ray


def test_thread_pool_matches_single_thread():
    rng = np.random.default_rng(1)
    tris = random_scene(rng, n=2000, spread=0.05)
    o, d = random_rays(rng, 100_000)
    tmax = rng.uniform(0, 2, len(o))
    one = EmbreeTracer(tris, threads=1, batch=1 << 20)
    two = EmbreeTracer(tris, threads=2, batch=10_000)
    np.testing.assert_array_equal(one.occluded(o, d, tmax), two.occluded(o, d, tmax))
    i1, t1 = one.intersect(o, d)
    i2, t2 = two.intersect(o, d)
    np.testing.assert_array_equal(i1, i2)
    np.testing.assert_array_equal(t1, t2)
    a, b = o, o + d
    s1, s2 = one.segments_occluded(a, b, 1e-4), two.segments_occluded(a, b, 1e-4)
    np.testing.assert_array_equal(s1, s2)


def test_degenerate_rays_and_empty_scene():
    tri = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])
    o = np.array([[0.2, 0.2, 1.0], [np.nan, 0, 0], [0.2, 0.2, 1.0]])
    d = np.array([[0.0, 0, 0], [0, 0, -1], [0, 0, -1]])
    for tracer in (EmbreeTracer(tri), NumpyTracer(tri)):
        np.testing.assert_array_equal(tracer.occluded(o, d, np.full(3, 5.0)), [False, False, True])
        idx, t = tracer.intersect(o, d)
        np.testing.assert_array_equal(idx, [-1, -1, 0])
        assert tracer.rays_cast == 2
    for backend in ("embree", "numpy"):
        empty = make_tracer(np.zeros((0, 3, 3)), backend=backend)
        assert isinstance(empty, Tracer)
        assert not empty.occluded(o, d, np.ones(3)).any()
        assert (empty.intersect(o, d)[0] == -1).all()
        assert empty.occluded(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)).shape == (0,)
    # A non-finite and a zero-area triangle are ignored by both backends.
    junk = np.array([[[np.nan, 0, 0], [1, 0, 5], [0, 1, 5]], [[0.2, 0.2, 0.5]] * 3])
    scene = np.concatenate([tri, junk])
    for tracer in (EmbreeTracer(scene), NumpyTracer(scene)):
        up = tracer.occluded(o[:1], -d[2:], np.array([10.0]))
        idx, _ = tracer.intersect(o[2:], d[2:])
        assert not up[0] and idx[0] == 0
    with pytest.raises(InputError):
        make_tracer(tri, backend="optix")
