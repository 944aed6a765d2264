"""Form factors against closed forms (Howell's catalogue) and independent numerical checks."""

import numpy as np
import pytest
from radiosity_baker.core.geometry.rays import EmbreeTracer, NumpyTracer
from radiosity_baker.core.model.errors import InputError
from radiosity_baker.core.transport.contour import point_triangle_factor
from radiosity_baker.core.transport.formfactor import (
    facing_mask,
    patch_factor_matrix,
    triangle_rule,
)
from radiosity_baker.core.transport.visibility import visibility_matrix

# ---------------------------------------------------------------------------------------------
# Closed forms
# ---------------------------------------------------------------------------------------------


def parallel_rectangles(a, b, c):
    """Directly opposed parallel a x b rectangles at distance c (Howell C-11)."""
    X, Y = a / c, b / c
    x1, y1 = np.sqrt(1 + X * X), np.sqrt(1 + Y * Y)
    return (2 / (np.pi * X * Y)) * (
        np.log(x1 * y1 / np.sqrt(1 + X * X + Y * Y))
        + X * y1 * np.arctan(X / y1)
        + Y * x1 * np.arctan(Y / x1)
        - X * np.arctan(X)
        - Y * np.arctan(Y)
    )


def perpendicular_rectangles(h, w, l):
    """Rectangle l x w to rectangle l x h sharing the edge l at 90 degrees (Howell C-14)."""
    H, W = h / l, w / l
    a = (1 + W * W) * (1 + H * H) / (1 + W * W + H * H)
    b = (W * W * (1 + W * W + H * H) / ((1 + W * W) * (W * W + H * H))) ** (W * W)
    c = (H * H * (1 + H * H + W * W) / ((1 + H * H) * (H * H + W * W))) ** (H * H)
    r = np.sqrt(H * H + W * W)
    s = W * np.arctan(1 / W) + H * np.arctan(1 / H) - r * np.arctan(1 / r)
    return (s + 0.25 * np.log(a * b * c)) / (np.pi * W)


def element_to_parallel_rectangle(a, b, c):
    """Differential element to a parallel a x b rectangle at height c, normal through a corner."""
    A, B = a / c, b / c
    sa, sb = np.sqrt(1 + A * A), np.sqrt(1 + B * B)
    return (A / sa * np.arctan(B / sa) + B / sb * np.arctan(A / sb)) / (2 * np.pi)


def test_closed_forms_match_the_catalogue_values():
    assert parallel_rectangles(1, 1, 1) == pytest.approx(0.19982, abs=1e-5)
    assert parallel_rectangles(1, 1, 0.1) == pytest.approx(0.826995, abs=1e-6)
    assert perpendicular_rectangles(1, 1, 1) == pytest.approx(0.20004, abs=1e-5)


# ---------------------------------------------------------------------------------------------
# Geometry helpers
# ---------------------------------------------------------------------------------------------


def grid(origin, u, v, n=4):
    """Square origin + [0,1]u + [0,1]v as n x n quads, 2 n^2 triangles; front normal u x v."""
    o, u, v = (np.asarray(x, dtype=float) for x in (origin, u, v))
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    i, j = i.ravel()[:, None], j.ravel()[:, None]
    p00 = o + (i * u + j * v) / n
    p10 = o + ((i + 1) * u + j * v) / n
    p01 = o + (i * u + (j + 1) * v) / n
    p11 = o + ((i + 1) * u + (j + 1) * v) / n
    return np.concatenate([np.stack([p00, p10, p11], 1), np.stack([p00, p11, p01], 1)])


def areas(tris):
    return 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)


def group_factor(a_tris, b_tris, **kw):
    """F from surface A to surface B = sum_i sum_j A_i F_ij / A_A, and the matrix."""
    tris = np.concatenate([a_tris, b_tris])
    F = patch_factor_matrix(tris, **kw)
    A = areas(tris)
    n = len(a_tris)
    return (A[:n, None] * F[:n, n:]).sum() / A[:n].sum(), F, A


def closed_box(n=4):
    """Unit cube, each face n x n quads split into triangles, normals pointing inwards."""
    return np.concatenate(
        [
            grid([0, 0, 0], [1, 0, 0], [0, 1, 0], n),  # z = 0, +z
            grid([0, 0, 1], [0, 1, 0], [1, 0, 0], n),  # z = 1, -z
            grid([0, 0, 0], [0, 1, 0], [0, 0, 1], n),  # x = 0, +x
            grid([1, 0, 0], [0, 0, 1], [0, 1, 0], n),  # x = 1, -x
            grid([0, 0, 0], [0, 0, 1], [1, 0, 0], n),  # y = 0, +y
            grid([0, 1, 0], [1, 0, 0], [0, 0, 1], n),  # y = 1, -y
        ]
    )


def brute_force_factor(x, n, tri, level=7):
    """Independent check: midpoint sum of cos cos / (pi r^2) over 4^level sub-triangles."""
    bary = []
    k = 2**level
    for i in range(k):
        for j in range(k - i):
            bary.append(((i + 1 / 3) / k, (j + 1 / 3) / k))
            if i + j < k - 1:
                bary.append(((i + 2 / 3) / k, (j + 2 / 3) / k))
    b = np.array(bary)
    p = tri[0] + b[:, :1] * (tri[1] - tri[0]) + b[:, 1:] * (tri[2] - tri[0])
    nt = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    area = 0.5 * np.linalg.norm(nt)
    nt /= np.linalg.norm(nt)
    r = p - x
    d2 = (r * r).sum(axis=1)
    cos_x = np.maximum(r @ n, 0) / np.sqrt(d2)
    cos_y = np.maximum(-(r @ nt), 0) / np.sqrt(d2)
    return (cos_x * cos_y / (np.pi * d2)).sum() * area / len(b)


# ---------------------------------------------------------------------------------------------
# point_triangle_factor
# ---------------------------------------------------------------------------------------------


def test_point_to_parallel_rectangle_closed_form():
    for a, b, c in [(1.0, 1.0, 1.0), (1.3, 0.6, 0.8), (5.0, 0.2, 0.3), (0.1, 0.1, 10.0)]:
        q = np.array([[0, 0, c], [0, b, c], [a, b, c], [a, 0, c]], dtype=float)
        tris = np.stack([q[[0, 1, 2]], q[[0, 2, 3]]])  # clockwise from above: faces -z
        F = point_triangle_factor(np.zeros((2, 3)), np.tile([0.0, 0, 1], (2, 1)), tris)
        assert F.sum() == pytest.approx(element_to_parallel_rectangle(a, b, c), rel=1e-10)


def test_point_under_disk():
    r, h, k = 1.0, 0.7, 4096
    ang = np.linspace(0, 2 * np.pi, k + 1)
    rim = np.stack([r * np.cos(ang), r * np.sin(ang), np.full(k + 1, h)], axis=1)
    tris = np.stack([np.broadcast_to([0, 0, h], (k, 3)), rim[1:], rim[:-1]], axis=1)
    n = np.tile([0.0, 0, 1], (k, 1))
    F = point_triangle_factor(np.zeros((k, 3)), n, tris).sum()
    assert F == pytest.approx(r * r / (r * r + h * h), rel=1e-6)  # inscribed polygon: ~1e-7
    # Seen from behind (reversed winding) the disk emits nothing.
    assert point_triangle_factor(np.zeros((k, 3)), n, tris[:, ::-1]).sum() == 0.0


def test_clipping_by_the_tangent_plane_matches_brute_force():
    rng = np.random.default_rng(1)
    tri = np.array([[-1.0, -0.5, 0.8], [1.0, -0.7, -0.6], [0.2, 1.0, 0.9]])
    nt = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    if nt[2] > 0:  # make it face the point below
        tri = tri[::-1]
    x = np.array([0.1, 0.0, -1.0])
    checked = 0
    for _ in range(6):
        n = rng.normal(size=3)
        n[2] = abs(n[2]) + 0.3
        n /= np.linalg.norm(n)
        d = (tri - x) @ n
        if not (d.min() < 0 < d.max()):
            continue
        F = point_triangle_factor(x[None], n[None], tri[None])[0]
        assert F == pytest.approx(brute_force_factor(x, n, tri), rel=2e-4)  # reached ~4e-6
        checked += 1
    assert checked >= 2


def test_point_inside_closed_box_sees_everything():
    """Inside a closed box the factors to all faces sum to 1 for any normal (heavy clipping)."""
    tris = closed_box(3)
    rng = np.random.default_rng(2)
    for _ in range(5):
        x = rng.uniform(0.2, 0.8, 3)
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        F = point_triangle_factor(np.tile(x, (len(tris), 1)), np.tile(n, (len(tris), 1)), tris)
        assert F.sum() == pytest.approx(1.0, abs=1e-12)
        assert (F >= 0).all()


def test_back_facing_in_plane_and_degenerate_rows():
    tri = np.array([[0.0, 0, 1], [0, 1, 1], [1, 0, 1]])  # faces -z
    up = np.array([0.0, 0, 1])
    pts = np.array(
        [
            [0.2, 0.2, 0.0],  # below, facing: > 0
            [0.2, 0.2, 2.0],  # behind the triangle
            [0.2, 0.2, 1.0],  # inside the triangle, in its plane
            [0.0, 0.5, 1.0],  # on an edge
            [0.0, 0.0, 1.0],  # on a vertex
            [5.0, 5.0, 1.0],  # in the plane, outside
            [0.2, 0.2, 1.0 - 1e-13],  # a hair below the plane
            [np.nan, 0, 0],  # non-finite
        ]
    )
    normals = np.tile(up, (len(pts), 1))
    normals[1] = -up
    F = point_triangle_factor(pts, normals, np.tile(tri, (len(pts), 1, 1)))
    assert np.isfinite(F).all()
    assert F[0] > 0
    np.testing.assert_array_equal(F[1:6], 0.0)
    assert 0 <= F[6] <= 1.0 and F[7] == 0.0
    # The point looking away from the triangle (triangle below its tangent plane).
    assert point_triangle_factor(pts[:1], -up[None], tri[None])[0] == 0.0
    # Degenerate triangle and zero normal.
    flat = np.array([[[0.0, 0, 1], [1, 0, 1], [2, 0, 1]]])
    assert point_triangle_factor(pts[:1], up[None], flat)[0] == 0.0
    assert point_triangle_factor(pts[:1], np.zeros((1, 3)), tri[None])[0] == 0.0


def test_point_on_the_edge_of_a_perpendicular_triangle_is_finite():
    wall = np.array([[0.0, 0, 0], [0, 0, 1], [0, 1, 0]])  # x = 0 plane, faces +x
    pts = np.array([[0.0, 0.5, 0.0], [1e-12, 0.5, 0.0], [1e-6, 0.5, 0.0], [0.0, 0.0, 0.0]])
    F = point_triangle_factor(pts, np.tile([0.0, 0, 1], (4, 1)), np.tile(wall, (4, 1, 1)))
    assert np.isfinite(F).all() and (F >= 0).all() and (F <= 0.5 + 1e-9).all()


# ---------------------------------------------------------------------------------------------
# patch_factor_matrix
# ---------------------------------------------------------------------------------------------


def test_rules_integrate_polynomials():
    rng = np.random.default_rng(3)
    for q, deg in [(1, 1), (3, 2), (6, 4), (12, 6)]:
        bary, w = triangle_rule(q)
        assert w.sum() == pytest.approx(1.0)
        for _ in range(3):
            i, j = rng.integers(0, deg + 1, 2)
            if i + j > deg:
                continue
            # int_T x^i y^j over the unit right triangle / area = 2 i! j! / (i + j + 2)!
            exact = 2 * np.prod(range(1, i + 1)) * np.prod(range(1, j + 1))
            exact /= np.prod(range(1, i + j + 3))
            assert (w * bary[:, 1] ** i * bary[:, 2] ** j).sum() == pytest.approx(exact)
    with pytest.raises(InputError):
        triangle_rule(7)


@pytest.mark.parametrize(
    "name, b_grid, exact",
    [
        ("parallel d=1", ([0, 0, 1], [0, 1, 0], [1, 0, 0]), parallel_rectangles(1, 1, 1)),
        ("parallel d=0.1", ([0, 0, 0.1], [0, 1, 0], [1, 0, 0]), parallel_rectangles(1, 1, 0.1)),
        ("perpendicular", ([0, 0, 0], [0, 1, 0], [0, 0, 1]), perpendicular_rectangles(1, 1, 1)),
    ],
)
def test_patch_matrix_closed_forms(name, b_grid, exact):
    a = grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 4)  # floor, faces +z
    b = grid(*b_grid, 4)
    f, F, A = group_factor(a, b)
    assert f == pytest.approx(exact, rel=1e-4), name  # required 0.5 %; reached ~1e-6
    G = A[:, None] * F
    np.testing.assert_allclose(G, G.T, rtol=1e-12, atol=1e-15)  # reciprocity
    assert (np.diag(F) == 0).all()


def test_near_field_needs_refinement():
    a = grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 4)
    b = grid([0, 0, 0.1], [0, 1, 0], [1, 0, 0], 4)
    f_plain, _, _ = group_factor(a, b, refine=False)
    f_ref, _, _ = group_factor(a, b)
    exact = parallel_rectangles(1, 1, 0.1)
    assert abs(f_ref - exact) < 0.1 * abs(f_plain - exact)


def test_closed_box_rows_sum_to_one():
    tris = closed_box(4)  # 192 patches
    F = patch_factor_matrix(tris)
    rows = F.sum(axis=1)
    assert np.abs(rows - 1).max() < 2e-5  # required 2e-3; reached ~1e-6
    assert abs(rows.mean() - 1) < 1e-6  # required 1e-4
    same_face = np.repeat(np.arange(6), 32)
    assert (F[same_face[:, None] == same_face[None, :]] == 0).all()  # coplanar: 0
    A = areas(tris)
    np.testing.assert_allclose(A[:, None] * F, (A[:, None] * F).T, rtol=1e-12, atol=1e-15)


def test_closed_tetrahedron_rows_sum_to_one():
    """Shared edges at 70.5 degrees (not only right angles), 64 patches per face."""
    P = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float)
    faces = []
    for f in ([0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]):
        tri = P[f]
        if np.cross(tri[1] - tri[0], tri[2] - tri[0]) @ tri.mean(axis=0) > 0:
            tri = tri[[0, 2, 1]]  # inward
        faces.append(tri)
    tris = np.array(faces)
    for _ in range(3):  # midpoint subdivision, 4^3 per face
        a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
        ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
        tris = np.concatenate(
            [np.stack(t, 1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))]
        )
    rows = patch_factor_matrix(tris).sum(axis=1)
    assert np.abs(rows - 1).max() < 1e-5  # reached ~5e-7
    assert abs(rows.mean() - 1) < 1e-6


def test_matrix_is_scale_and_translation_invariant():
    tris = closed_box(2)
    F = patch_factor_matrix(tris)
    for scale, shift in [(1e-4, 0.0), (1e4, 0.0), (1.0, 1e4)]:
        np.testing.assert_allclose(patch_factor_matrix(tris * scale + shift), F, atol=1e-7)


def test_back_facing_pairs_and_degenerate_patches_are_zero():
    a = grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)  # faces +z
    b = grid([0, 0, 1], [1, 0, 0], [0, 1, 0], 2)  # above, but also faces +z: away from a
    flat = np.array([[[0.0, 0, 0.5], [1, 0, 0.5], [2, 0, 0.5]]])
    F = patch_factor_matrix(np.concatenate([a, b, flat]))
    assert np.isfinite(F).all()
    assert (F == 0).all()
    assert patch_factor_matrix(np.zeros((0, 3, 3))).shape == (0, 0)


def test_unequal_patches_and_threads_agree():
    """Different patch sizes on the two squares (exercises the far/near split) and threads."""
    rng = np.random.default_rng(4)
    a = grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 5)
    b = grid([0, 0, 1], [0, 1, 0], [1, 0, 0], 2)
    tris = np.concatenate([a, b])
    perm = rng.permutation(len(tris))
    F1 = patch_factor_matrix(tris[perm], threads=1)
    F2 = patch_factor_matrix(tris[perm], threads=2, chunk_bytes=1)
    np.testing.assert_allclose(F1, F2, rtol=1e-12, atol=1e-15)
    F = np.empty_like(F1)
    F[np.ix_(perm, perm)] = F1
    A = areas(tris)
    k = len(a)
    f_ab = (A[:k, None] * F[:k, k:]).sum() / A[:k].sum()
    f_ba = (A[k:, None] * F[k:, :k]).sum() / A[k:].sum()
    exact = parallel_rectangles(1, 1, 1)
    assert f_ab == pytest.approx(exact, rel=1e-4)
    assert f_ba == pytest.approx(exact, rel=1e-4)


def brute_force_pair(ti, tj, level=4):
    """Independent check: double midpoint sum over 4^level x 4^level sub-triangle pairs."""
    pi, pj = sub_centroids(ti, level), sub_centroids(tj, level)
    ni = np.cross(ti[1] - ti[0], ti[2] - ti[0])
    ni /= np.linalg.norm(ni)
    nj = np.cross(tj[1] - tj[0], tj[2] - tj[0])
    aj = 0.5 * np.linalg.norm(nj)
    nj /= np.linalg.norm(nj)
    r = pj[None] - pi[:, None]
    d2 = (r * r).sum(axis=-1)
    ci = np.maximum((r @ ni), 0) / np.sqrt(d2)
    cj = np.maximum(-(r @ nj), 0) / np.sqrt(d2)
    return (ci * cj / (np.pi * d2)).mean() * aj


def sub_centroids(tri, level):
    k = 2**level
    bary = []
    for i in range(k):
        for j in range(k - i):
            bary.append(((i + 1 / 3) / k, (j + 1 / 3) / k))
            if i + j < k - 1:
                bary.append(((i + 2 / 3) / k, (j + 2 / 3) / k))
    b = np.array(bary)
    return tri[0] + b[:, :1] * (tri[1] - tri[0]) + b[:, 1:] * (tri[2] - tri[0])


def test_random_pairs_match_brute_force():
    """Arbitrary orientations: partly behind, straddling and interpenetrating pairs."""
    rng = np.random.default_rng(0)
    ti = rng.normal(size=(24, 3, 3))
    tj = rng.normal(size=(24, 3, 3)) + 2.5 * rng.normal(size=(24, 1, 3))
    checked = 0
    for a, b in zip(ti, tj, strict=True):
        F = patch_factor_matrix(np.stack([a, b]))
        A = areas(np.stack([a, b]))
        ref = 0.5 * (brute_force_pair(a, b) + A[1] / A[0] * brute_force_pair(b, a))
        assert F[0, 1] == pytest.approx(ref, rel=5e-3, abs=2e-5)
        checked += ref > 1e-3
    assert checked >= 5


# ---------------------------------------------------------------------------------------------
# facing_mask and visibility_matrix
# ---------------------------------------------------------------------------------------------


def centroids_normals(tris):
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    return tris.mean(axis=1), n / np.linalg.norm(n, axis=1)[:, None]


def test_facing_mask():
    tris = closed_box(2)
    c, n = centroids_normals(tris)
    mask = facing_mask(c, n, tris)
    face = np.repeat(np.arange(6), 8)
    assert (mask == mask.T).all()
    assert (mask == (face[:, None] != face[None, :])).all()
    # Flip one patch: it faces out of the box and sees nothing.
    c2, n2 = c.copy(), n.copy()
    n2[0] = -n2[0]
    assert not facing_mask(c2, n2, tris)[0].any()


def plates(n=4, occluder=True):
    a = grid([0, 0, 0], [1, 0, 0], [0, 1, 0], n)  # faces +z
    b = grid([0, 0, 1], [0, 1, 0], [1, 0, 0], n)  # faces -z
    scene = [a, b]
    if occluder:  # covers x < 0.5 at z = 0.5, both sides opaque
        scene.append(grid([-1, -1, 0.5], [1.5, 0, 0], [0, 3, 0], 1))
    return a, b, np.concatenate(scene)


@pytest.mark.parametrize("backend", [EmbreeTracer, NumpyTracer])
def test_visibility_without_occluder_is_exactly_one(backend):
    a, b, scene = plates(occluder=False)
    patches = np.concatenate([a, b])
    c, n = centroids_normals(patches)
    mask = facing_mask(c, n, patches)
    tracer = backend(scene)
    V = visibility_matrix(patches, mask, tracer, 16, np.random.default_rng(0), 1e-5 * np.sqrt(3))
    assert V.dtype == np.float32 and (V == 1).all()
    # adaptive: unanimous first passes (4 rays) get no second pass
    assert tracer.rays_cast == 4 * np.triu(mask, 1).sum()


@pytest.mark.parametrize("first", [32, 4], ids=["full", "adaptive"])
def test_visibility_with_half_occluder(first):
    a, b, scene = plates(occluder=True)
    patches = np.concatenate([a, b])
    c, n = centroids_normals(patches)
    mask = facing_mask(c, n, patches)
    tracer = EmbreeTracer(scene)
    r = 32
    V = visibility_matrix(
        patches, mask, tracer, r, np.random.default_rng(5), 1e-5 * 3, first_rays=first
    )
    assert (V == V.T).all()
    assert (V[~mask] == 1).all()
    k = len(a)
    cross = V[:k, k:]
    # A segment from (x1, ., 0) to (x2, ., 1) crosses z = 0.5 at (x1 + x2) / 2: blocked if < 0.5.
    # Uniform points on both squares: the unoccluded fraction is exactly 1/2.
    assert cross.mean() == pytest.approx(0.5, abs=0.01)
    # Per pair against an independent Monte Carlo estimate of P(x1 + x2 > 1).
    rng = np.random.default_rng(6)
    u = rng.random((2, 4000, 2))
    s = np.sqrt(u[..., 0])
    bary = np.stack([1 - s, s * (1 - u[..., 1]), s * u[..., 1]], axis=-1)  # (2, 4000, 3)
    xa = bary[0] @ a[:, :, 0].T  # (4000, k) x of points on each patch of a
    xb = bary[1] @ b[:, :, 0].T
    ref = ((xa[:, :, None] + xb[:, None, :]) > 1).mean(axis=0)
    err = cross - ref
    if first == r:
        assert np.abs(err).max() < 0.2  # 32 stratified rays per pair
        assert np.sqrt((err**2).mean()) < 0.06
        assert abs(err.mean()) < 0.01
    else:
        # a unanimous first pass can miss a partial occluder: larger per-pair errors, small bias
        assert np.sqrt((err**2).mean()) < 0.1
        assert abs(err.mean()) < 0.02


def test_visibility_is_seeded():
    a, b, scene = plates(n=2)
    patches = np.concatenate([a, b])
    c, n = centroids_normals(patches)
    mask = facing_mask(c, n, patches)
    tracer = NumpyTracer(scene)
    v1 = visibility_matrix(patches, mask, tracer, 8, np.random.default_rng(7), 1e-5)
    v2 = visibility_matrix(patches, mask, tracer, 8, np.random.default_rng(7), 1e-5)
    v3 = visibility_matrix(patches, mask, tracer, 8, np.random.default_rng(8), 1e-5)
    assert (v1 == v2).all() and not (v1 == v3).all()


def test_visibility_inside_an_empty_box_is_exactly_one():
    # rays between faces that meet at an edge must not graze the edge: in an empty closed box
    # every pair is fully visible and the visibility-weighted rows still sum to 1
    C = closed_box(4)
    F = patch_factor_matrix(C)
    V = visibility_matrix(
        C, F > 0, EmbreeTracer(C), 16, np.random.default_rng(1), 1e-5 * np.sqrt(3)
    )
    assert (V == 1).all()
    assert np.abs((F * V).sum(axis=1) - 1).max() < 1e-5


def test_pair_factors_per_pair_tolerance_against_the_closed_form():
    # two unit squares sharing an edge at 90 degrees (Howell C-14: F = 0.20004), as two
    # triangles each: the four cross pairs touch, so each is integrated adaptively
    from radiosity_baker.core.transport.formfactor import pair_factors

    floor = [[[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 0, 0], [1, 1, 0], [0, 1, 0]]]
    wall = [[[0, 0, 0], [0, 1, 0], [0, 1, 1]], [[0, 0, 0], [0, 1, 1], [0, 0, 1]]]  # faces +x
    C = np.array(floor + wall, dtype=float)
    I, J = np.array([0, 0, 1, 1]), np.array([2, 3, 2, 3])
    exact = perpendicular_rectangles(1, 1, 1)
    tight = pair_factors(C, I, J, tol=1e-5)
    assert tight.sum() == pytest.approx(exact, abs=1e-4)  # the floor's area is 1
    for tol in (1e-3, 1e-2):
        loose = pair_factors(C, I, J, tol=tol)
        # each F within its tolerance (G = A F, the triangles' area is 1/2)
        assert np.abs(loose - tight).max() <= 0.5 * tol + 1e-5
        assert abs(loose.sum() - exact) <= 2 * tol
    # the tolerance applies per pair: the tight pair is the same as in the all-tight call
    mixed = pair_factors(C, I, J, tol=np.array([1e-5, 1e-2, 1e-2, 1e-2]))
    assert mixed[0] == tight[0]
    np.testing.assert_array_equal(mixed[1:], pair_factors(C, I, J, tol=1e-2)[1:])


def test_near_pairs_whose_points_agree_keep_the_first_rule():
    # two parallel unit squares 1 apart (Howell C-11: F = 0.19982), as two triangles each:
    # every cross pair is near (within 3 diameters), wholly in front and a diameter away, so
    # where the tolerance is loose the rule's six points agree to within it and the pairs
    # keep the unsubdivided rule, still within the tolerance of the closed form
    from radiosity_baker.core.transport.formfactor import pair_factors

    down = [[[0, 0, 1], [1, 1, 1], [1, 0, 1]], [[0, 0, 1], [0, 1, 1], [1, 1, 1]]]
    up = [[[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 0, 0], [1, 1, 0], [0, 1, 0]]]
    C = np.array(down + up, dtype=float)
    I, J = np.array([0, 0, 1, 1]), np.array([2, 3, 2, 3])
    exact = parallel_rectangles(1, 1, 1)
    coarse = pair_factors(C, I, J, max_level=0)  # the first rule alone
    tight = pair_factors(C, I, J, tol=1e-7)
    assert tight.sum() == pytest.approx(exact, abs=1e-5)
    tol = 0.05  # (the six points' values differ by less than NEAR_SPREAD x tol here)
    loose = pair_factors(C, I, J, tol=tol)
    np.testing.assert_array_equal(loose, coarse)
    assert np.abs(loose - tight).max() <= 0.5 * tol  # each F within tol (G = A F, A = 1/2)
    assert abs(loose.sum() - exact) <= 2 * tol
    # squares that touch along an edge are refined whatever their points say (a peak of the
    # integrand lies at the shared edge, between the points)
    floor = [[[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 0, 0], [1, 1, 0], [0, 1, 0]]]
    wall = [[[0, 0, 0], [0, 1, 0], [0, 1, 1]], [[0, 0, 0], [0, 1, 1], [0, 0, 1]]]
    T = np.array(floor + wall, dtype=float)
    assert (pair_factors(T, I, J, tol=1.0) != pair_factors(T, I, J, max_level=0)).any()


def test_pair_factors_reports_progress_through_many_near_pairs():
    # a chunk of many touching pairs (each subdivided along its shared edge) reports after
    # every NEAR_PART pairs, not after a fixed number of parts
    from radiosity_baker.core.transport.formfactor import NEAR_PART, pair_factors

    floor = [[[0, 0, 0], [1, 0, 0], [1, 1, 0]]]
    wall = [[[0, 0, 0], [0, 1, 0], [0, 1, 1]]]
    C = np.array(floor + wall, dtype=float)
    n = 8 * NEAR_PART + 1
    seen = []
    G = pair_factors(C, np.zeros(n, int), np.ones(n, int), tol=1e-3, threads=1,
                     check=seen.append)
    assert np.all(G == G[0]) and G[0] > 0
    subdivision = [f for f in seen if f > 0.2]
    assert len(subdivision) >= -(-n // NEAR_PART) and subdivision[-1] == pytest.approx(1.0)
    assert np.all(np.diff(seen) >= 0)


def test_a_creased_pair_takes_at_most_the_half_plane_share_and_keeps_its_first_rule():
    # two triangles sharing an edge, folded by a crease of 2-60 degrees (concave): the share
    # of a hemisphere facing the front of the other's plane, (1 - n_i . n_j) / 2 (the
    # factor to the whole half-plane, closed form), bounds F both ways; ``coarse`` keeps the
    # first receiver rule for them, which lies within that bound of the refined factor
    from radiosity_baker.core.transport.formfactor import pair_factors

    C, I, J, bound = [], [], [], []
    for k, deg in enumerate([2.0, 5.0, 15.0, 30.0, 60.0]):
        t = np.radians(deg)
        a = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 1.0, 0.0]])  # normal +z
        # the other folded up about the x axis by ``t``, facing a
        b = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0],
                      [0.5, -np.cos(t), np.sin(t)]])
        C += [a, b]
        I.append(2 * k)
        J.append(2 * k + 1)
        n_b = np.cross(b[1] - b[0], b[2] - b[0])
        bound.append(0.5 * (1.0 - n_b[2] / np.linalg.norm(n_b)))
    C = np.array(C)
    area = 0.5
    fine = pair_factors(C, I, J, tol=1e-7, max_level=8) / area
    first = pair_factors(C, I, J, tol=1e-7, coarse=np.ones(len(I), bool)) / area
    bound = np.array(bound)
    assert (fine > 0).all() and (fine <= bound).all(), (fine, bound)
    assert (np.abs(first - fine) <= bound).all()
    # the first rule is the coarse one (the refinement moved these pairs)
    assert np.abs(first - fine).max() > 1e-5
