"""Hierarchical radiosity (core.transport.hr): the link operator against independent references, and
hierarchical bakes against the dense path and closed forms."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from radiosity_baker.core import MemoryBudgetError, preset
from radiosity_baker.core.geometry.patches import make_patches, triangle_areas_normals
from radiosity_baker.core.geometry.rays import make_tracer
from radiosity_baker.core.geometry.shaft import plane_groups
from radiosity_baker.core.model.progress import saturating_share
from radiosity_baker.core.pipeline import transports
from radiosity_baker.core.pipeline.bake import bake
from radiosity_baker.core.transport import hr, hr_leaves, hr_refine, memory
from radiosity_baker.core.transport.formfactor import patch_factor_matrix
from radiosity_baker.core.transport.hierarchy import build_tree

from ..support.scenes import closed_cube, cornell_scene, large_bake_progress, quad_grid
from .test_bake_core import _mean_covered, _scene


def _patched(scene, size):
    diag = scene.diagonal
    P = make_patches(scene.triangles, np.clip(scene.albedo, 0, 0.9999), scene.emission,
                     size * diag)
    _, tn = triangle_areas_normals(scene.triangles)
    grp = plane_groups(scene.triangles, tn, scene.object_index, 1e-6 * diag)[P.tri]
    return P, build_tree(P.corners, P.normal, P.area, grp)


def _links(P, tree, lum, tracer=None, **kw):
    b = hr.build_operator(tree, P.corners, P.normal, P.area, lum, tracer, 1e-7,
                          np.random.default_rng(0), hr.LinkSettings(**kw))
    return b, b.operator(P.area)


def _implied(op, P, tree, polygon=None):
    """The leaf matrix the links stand for, written out pair by pair (a deliberately simple
    reference for the push-pull product). ``polygon``: the builder's polygon-link flags of its
    visible links, whose kernel is all in ``g`` (areas only)."""
    t = tree
    K = op.exact.toarray()
    nn = hr.node_normals(t)
    poly = np.zeros(len(op.rec), bool) if polygon is None else np.concatenate([polygon] * 2)

    def kern(node, idx, u):
        n = P.normal[idx]
        if t.planar[node]:
            return P.area[idx] * np.maximum(nn[node] @ u, 0.0)
        pos = np.where(u[None, :] >= 0, np.maximum(n, 0.0), np.maximum(-n, 0.0))
        return P.area[idx] * (np.abs(u)[None, :] * pos).sum(axis=1)

    for rec, src, g, x in zip(op.rec, op.src, op.g, poly, strict=True):
        a = t.order[t.start[rec] : t.end[rec]]
        c = t.order[t.start[src] : t.end[src]]
        if x:
            K[np.ix_(a, c)] += g * np.outer(P.area[a], P.area[c])
            continue
        v = t.centre[src] - t.centre[rec]
        u = v / np.linalg.norm(v)
        K[np.ix_(a, c)] += g * np.outer(kern(rec, a, u), kern(src, c, -u))
    return K


def _plates_over_a_floor():
    """A 4 m floor of two triangles and three tilted 0.3 m plates of 32 triangles each, 1 m
    over it and facing it: every plate patch is near the floor triangles by the near-field
    rule, but each plate is small against its distance to them."""
    def plate(centre, n=4, size=0.3, tilt=0.5):
        g = (np.arange(n + 1) / n - 0.5) * size
        tris = []
        for a in range(n):
            for b in range(n):
                p00, p10, p01, p11 = ([g[a + i], g[b + j], 0.0]
                                      for i, j in ((0, 0), (1, 0), (0, 1), (1, 1)))
                tris += [[p00, p01, p10], [p10, p01, p11]]  # facing -z
        c, s = np.cos(tilt), np.sin(tilt)
        return np.array(tris) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]]).T + centre

    floor = np.array([[[-2, -2, 0], [2, -2, 0], [2, 2, 0]],
                      [[-2, -2, 0], [2, 2, 0], [-2, 2, 0]]], float)
    T = np.concatenate([floor] + [plate([x, y, 1.0]) for x, y in
                                  ((0.3, 0.2), (-1.0, 0.8), (1.2, -1.1))])
    n = len(T)
    P = make_patches(T, np.full((n, 3), 0.5), np.zeros((n, 3)), 10.0)
    _, tn = triangle_areas_normals(T)
    obj = np.r_[0, 0, np.repeat([1, 2, 3], 32)]
    grp = plane_groups(T, tn, obj, 1e-6)[P.tri]
    return P, build_tree(P.corners, P.normal, P.area, grp)


@pytest.mark.parametrize("lum_floor", [1.0, 0.05])
def test_polygon_links_carry_a_plate_and_a_floor_triangle_within_the_tolerance(lum_floor):
    # plate nodes take one polygon link each where the kernel's spread over them allows
    # (measured: 19 of them with a bright floor, 8 with a dim one, 128 exact pairs left);
    # every plate patch stays within eps of the dense reference (refined far beyond the
    # default; measured 0.25 % and 0.44 % of the mean radiosity) and the floor's totals
    # within 1e-5
    P, tree = _plates_over_a_floor()
    lum = np.where(np.arange(len(P.area)) < 2, lum_floor, 1.0)
    b, op = _links(P, tree, lum, eps=0.005)
    assert b.stats["polygon"] > 0 and b.X.sum() > 0
    m = len(P.area)
    G = P.area[:, None] * patch_factor_matrix(P.corners, max_level=8, tol=1e-8)
    K = _implied(op, P, tree, polygon=b.X[b.V > 0])
    x = np.random.default_rng(1).random((m, 3))
    np.testing.assert_allclose(op.power(x), K @ x, rtol=1e-6, atol=1e-9 * np.abs(K @ x).max())
    np.testing.assert_allclose(K, K.T, atol=1e-12 * np.abs(K).max())
    floor, plates = slice(0, 2), slice(2, m)
    for k in range(3):
        sl = slice(2 + 32 * k, 2 + 32 * (k + 1))
        assert abs(K[floor, sl].sum() / G[floor, sl].sum() - 1) < 1e-5
    # each plate patch's irradiance from the floor, against the tolerance in irradiance
    h_ref = hr.h_reference(P.area, lum)
    H = K[plates, floor] @ lum[floor] / P.area[plates]
    H_ref = G[plates, floor] @ lum[floor] / P.area[plates]
    assert np.abs(H - H_ref).max() <= 0.005 * h_ref


def _cover(b, t, m):
    """How many links (node or exact) carry each patch pair."""
    cover = np.zeros((m, m), dtype=np.int64)
    for p, q in zip(b.P, b.Q, strict=True):
        a = t.order[t.start[p] : t.end[p]]
        c = t.order[t.start[q] : t.end[q]]
        cover[np.ix_(a, c)] += 1
        cover[np.ix_(c, a)] += 1
    if b.EI:
        ei, ej = np.concatenate(b.EI), np.concatenate(b.EJ)
        np.add.at(cover, (ei, ej), 1)
        np.add.at(cover, (ej, ei), 1)
    return cover


def test_links_cover_every_pair_once_and_the_product_is_the_implied_matrix():
    scene = cornell_scene(n=2)
    P, tree = _patched(scene, 0.15)
    m = len(P.area)
    b, op = _links(P, tree, np.pi * P.emission.sum(axis=1) + 1.0)
    cover = _cover(b, tree, m)
    assert cover.max() == 1 and np.diag(cover).max() == 0
    K = _implied(op, P, tree)
    np.testing.assert_allclose(K, K.T, atol=1e-12 * np.abs(K).max())
    x = np.random.default_rng(1).random((m, 3))
    # (the channel coefficients are stored as float32)
    np.testing.assert_allclose(op.power(x), K @ x, rtol=1e-6, atol=1e-9 * np.abs(K @ x).max())


def test_unoccluded_rows_in_a_closed_cube_sum_to_one():
    # inside a closed convex room every patch sees the whole hemisphere: sum_j F_ij = 1. The
    # links carry each pair of nodes' total exactly to second order (mean row 1 within 2e-3);
    # a link gives all leaves of its receiver the same irradiance, so single rows scatter by
    # the first-order variation across receivers (measured: 3.4 % RMS, 8.7 % at worst on this
    # cube at eps 0.002; the Cornell test below shows what that leaves in the lightmaps)
    faces = closed_cube(4)
    scene = _scene(faces, [[0.5] * 3] * 6, [[1.0] * 3] * 6, [True] * 6)
    P, tree = _patched(scene, 0.07)
    _, op = _links(P, tree, np.ones(len(P.area)), eps=0.002)
    rows = op.sum(axis=1)
    dense = patch_factor_matrix(P.corners).sum(axis=1)
    np.testing.assert_allclose(dense, 1.0, atol=1e-4)  # the reference itself
    assert abs(np.average(rows, weights=P.area) - 1.0) < 2e-3
    assert np.sqrt(np.average((rows - 1.0) ** 2, weights=P.area)) < 0.05
    assert np.abs(rows - 1.0).max() < 0.12
    assert op.stats["node_links"] > 0 and op.stats["exact_links"] > 0


def test_nodes_of_at_most_min_area_are_not_split_and_every_pair_is_still_covered_once():
    # Hanrahan's A_eps: fewer links, each patch pair still carried by exactly one link, and
    # in the closed cube the rows still sum to one on average (two such nodes in each
    # other's near field are still split: linked where they are, touching nodes along the
    # cube's edges lost 8 % of the rows' sums)
    faces = closed_cube(4)
    scene = _scene(faces, [[0.5] * 3] * 6, [[1.0] * 3] * 6, [True] * 6)
    P, tree = _patched(scene, 0.07)
    m = len(P.area)
    a_eps = 8.0 * np.median(P.area)
    b, op = _links(P, tree, np.ones(m), eps=0.002, min_area=a_eps)
    b0, _ = _links(P, tree, np.ones(m), eps=0.002)
    assert b.stats["small"] > 0
    assert len(b.P) + b.n_exact < 0.8 * (len(b0.P) + b0.n_exact)
    cover = _cover(b, tree, m)
    facing = patch_factor_matrix(P.corners) > 0
    assert cover.max() == 1 and (cover[facing] == 1).all()
    # (measured: mean row 1.00025, RMS 4.8 % against 1.00005 and 3.4 % without; 47k node
    # and 16k exact links against 114k and 114k)
    rows = op.sum(axis=1)
    assert abs(np.average(rows, weights=P.area) - 1.0) < 1e-3
    assert np.sqrt(np.average((rows - 1.0) ** 2, weights=P.area)) < 0.06


def test_cornell_box_hierarchical_within_half_a_percent_of_dense():
    # 256 gather rays: the texel gathers' own noise stays well under the tolerance (the dense
    # bake's object means move by up to 0.25 % between seeds)
    scene = cornell_scene()
    dense = bake(scene, preset("default", solver="dense", indirect_rays=256))
    hier = bake(scene, preset("default", solver="hierarchical", indirect_rays=256))
    rep = hier.report.hierarchy
    assert rep["node_links"] > 0 and rep["exact_links"] > 0
    assert hier.report.memory["solver"] == "hierarchical" and rep["bytes"] > 0
    tot_a = tot_b = 0.0
    for oi, img in dense.images.items():
        cov = img[..., 3] > 0
        a = img[..., :3][cov].sum(axis=1)
        b = hier.images[oi][..., :3][cov].sum(axis=1)
        tot_a, tot_b = tot_a + a.sum(), tot_b + b.sum()
        # per object (measured: within 1.0 %, the short block -1.00 %, with the texel
        # gather's shown areas bracketed; -0.69 % with its projected tables alone, which
        # overstate the blocks' turned faces)
        assert abs(b.mean() / a.mean() - 1) < 0.015, (scene.objects[oi].name,
                                                      b.mean() / a.mean())
    assert abs(tot_b / tot_a - 1) < 0.005


@pytest.mark.parametrize("rho", [0.5, 0.9])
def test_furnace_hierarchical_reaches_le_over_one_minus_rho(rho):
    faces = closed_cube(4)
    scene = _scene(faces, [[rho] * 3] * 6, [[1.0] * 3] * 6, [True] * 6, res=16)
    result = bake(scene, preset("draft", patch_size=0.125, solver="hierarchical"))
    for oi in range(6):
        np.testing.assert_allclose(_mean_covered(result.images[oi]), 1 / (1 - rho), rtol=0.005)


def test_link_budget_is_respected_and_reported():
    scene = cornell_scene(n=2)
    P, tree = _patched(scene, 0.1)
    lum = np.pi * P.emission.sum(axis=1) + 1.0
    free, op_free = _links(P, tree, lum)
    budget = op_free.stats["link_bytes_estimate"] // 4
    tight, op = _links(P, tree, lum, budget_bytes=budget)
    assert op.stats["forced"] > 0
    assert op.stats["link_bytes_estimate"] <= budget
    # the estimate is what the operator holds at least: its sparse matrices once built
    for o in (op, op_free):
        o.power(np.ones((len(P.area), 3)))
        assert 0 < o.stats["bytes"] - o.basis.nbytes <= o.stats["link_bytes_estimate"]
    # the links the budget made where they were are counted apart; the others meet the bound
    assert op.stats["forced_links"] > 0 and op_free.stats["forced_links"] == 0
    for o in (op, op_free):
        assert o.stats["error_bound"] <= o.stats["eps"] * (1 + 1e-9)


def test_auto_chooses_the_large_solver_above_the_patch_threshold_and_refuses_below_its_nodes():
    scene = cornell_scene(n=2, res=8)
    small = bake(scene, preset("draft", hierarchy_patches=10**6))
    assert small.report.memory["solver"] == "dense" and not small.report.hierarchy
    big = bake(scene, preset("draft", hierarchy_patches=10))
    assert big.report.memory["solver"] == memory.LARGE_SOLVER == "rays"
    assert big.report.hierarchy["entries"] > 0
    with pytest.raises(MemoryBudgetError, match="hierarchical solver.*budget"):
        bake(scene, preset("draft", solver="hierarchical", memory_budget=10_000))
    # the refusal names the transport that would have run
    with pytest.raises(MemoryBudgetError, match="ray transport.*budget"):
        bake(scene, preset("draft", hierarchy_patches=10, memory_budget=10_000))


def test_pair_factors_match_the_dense_matrix():
    from radiosity_baker.core.transport.formfactor import normals_areas, pair_factors

    rng = np.random.default_rng(3)
    soup = rng.random((60, 3, 3))
    A = normals_areas(soup)[2]
    G = A[:, None] * patch_factor_matrix(soup)
    I, J = np.triu_indices(60, 1)
    got = pair_factors(soup, I, J)
    assert abs(got.sum() / G[I, J].sum() - 1) < 1e-3
    assert np.abs(got - G[I, J]).max() < 0.01 * G.max()
    # uneven sizes (a floor and small patches over it): one direction, over the small one,
    # against the dense matrix refined further
    big = np.array([[[0, 0, 0], [4, 0, 0], [0, 4, 0]]], float)
    small = rng.random((200, 3, 3)) * 0.2 + 0.5 + rng.random((200, 1, 3)) * [2, 2, 1]
    small[..., 2] -= 0.2
    C = np.concatenate([big, small])
    A = normals_areas(C)[2]
    ref = (A[:, None] * patch_factor_matrix(C, max_level=8, tol=1e-7))[0, 1:]
    got = pair_factors(C, np.zeros(200, int), np.arange(1, 201))
    assert abs(got.sum() / ref.sum() - 1) < 1e-3
    big_ones = ref > 1e-4
    np.testing.assert_allclose(got[big_ones], ref[big_ones], rtol=0.02)


def test_refinement_in_small_chunks_makes_the_same_links(monkeypatch):
    # the refinement takes its candidate pairs depth first, REFINE_CHUNK at a time: every
    # pair's decision is its own, so the chunk size must not change which links are made
    # (nor, without a tracer, their kernels); here 7 pairs at a time instead of 2^19
    scene = cornell_scene(n=2)
    P, tree = _patched(scene, 0.15)
    lum = np.pi * P.emission.sum(axis=1) + 1.0
    b1, op1 = _links(P, tree, lum)
    monkeypatch.setattr(hr_refine, "REFINE_CHUNK", 7)
    b2, op2 = _links(P, tree, lum)
    assert b2.stats["rounds"] > 10 * b1.stats["rounds"]
    key = lambda b: np.sort(b.P.astype(np.int64) * len(tree) + b.Q)  # noqa: E731
    np.testing.assert_array_equal(key(b1), key(b2))
    assert b1.n_exact == b2.n_exact > 0
    x = np.random.default_rng(3).random((len(P.area), 3))
    np.testing.assert_allclose(op2.power(x), op1.power(x), rtol=1e-12, atol=1e-15)


def _links_with_rays(P, tree, lum, scene, threads, check=None):
    tracer = make_tracer(scene.triangles, threads=threads)
    b = hr.build_operator(tree, P.corners, P.normal, P.area, lum, tracer, 1e-7,
                          np.random.default_rng(0), hr.LinkSettings(threads=threads),
                          check=check)
    return b


def _box_in_chunks(monkeypatch, size, chunk):
    """The small Cornell box's patches, tree and a first radiosity, refined ``chunk`` pairs
    at a time."""
    scene = cornell_scene(n=2)
    P, tree = _patched(scene, size)
    monkeypatch.setattr(hr_refine, "REFINE_CHUNK", chunk)
    return scene, P, tree, np.pi * P.emission.sum(axis=1) + 1.0


def test_links_and_their_rays_do_not_depend_on_the_threads(monkeypatch):
    # chunks of a batch run on threads and are merged in the order they were taken, each with
    # its own random stream: one thread or two, the same links with the same visibility
    scene, P, tree, lum = _box_in_chunks(monkeypatch, 0.15, 32)
    runs = [_links_with_rays(P, tree, lum, scene, threads) for threads in (1, 2, 2)]
    b1 = runs[0]
    assert b1.stats["rounds"] > 4 * hr_refine.REFINE_LANES and b1.n_exact > 0
    assert 0 < (b1.V < 1).sum() < len(b1.V)  # (the box's blocks shadow some links)
    for b in runs[1:]:
        for name in "PQVFXG":
            np.testing.assert_array_equal(getattr(b, name), getattr(b1, name))
        for name in ("EI", "EJ", "EC"):
            np.testing.assert_array_equal(np.concatenate(getattr(b, name)),
                                          np.concatenate(getattr(b1, name)))
        assert b.stats == b1.stats


def test_a_parallel_refinement_stops_when_cancelled(monkeypatch):
    # check raising (Esc, Ctrl+C) while a batch's chunks run on threads (progress polled all
    # the time) stops the refinement, and no chunk runs on after it
    scene, P, tree, lum = _box_in_chunks(monkeypatch, 0.1, 64)
    monkeypatch.setattr(hr_refine, "PROGRESS_POLL", 1e-4)
    calls = []
    threads_before = threading.active_count()

    def check(fraction):
        calls.append(fraction)
        if len(calls) == 50:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _links_with_rays(P, tree, lum, scene, 2, check=check)
    assert len(calls) == 50
    assert threading.active_count() == threads_before


def test_budget_counts_the_waiting_pairs_of_a_chunked_refinement(monkeypatch):
    # in small chunks most candidates wait on the stack; once forced, each becomes at most one
    # link, so the budget still holds
    _, P, tree, lum = _box_in_chunks(monkeypatch, 0.1, 16)
    _, op_free = _links(P, tree, lum)
    budget = op_free.stats["link_bytes_estimate"] // 4
    _, op = _links(P, tree, lum, budget_bytes=budget)
    assert op.stats["forced_links"] > 0
    assert op.stats["link_bytes_estimate"] <= budget


def test_refinement_progress_follows_the_candidates_taken(monkeypatch):
    # progress of the links stage: the candidate pairs taken against LINK_CANDIDATES_PER_PATCH
    # per patch, saturating (types.saturating_share); with small chunks it rises chunk by
    # chunk from 0 and stays below 1 (the stage's end reports 1)
    _, P, tree, lum = _box_in_chunks(monkeypatch, 0.15, 7)
    seen = []
    b = hr.build_operator(tree, P.corners, P.normal, P.area, lum, None, 1e-7,
                          np.random.default_rng(0), hr.LinkSettings(), check=seen.append)
    assert seen[0] == 0.0 and np.all(np.diff(seen) >= 0)
    # it moves on nearly every batch of chunks (and inside batches, as their chunks finish)
    assert len(set(seen)) > 0.5 * b.stats["rounds"] / hr_refine.REFINE_LANES > 10
    expected = hr_refine.LINK_CANDIDATES_PER_PATCH * len(P.area)
    assert b.progress == pytest.approx(saturating_share(b.stats["candidates"], expected))
    assert max(seen) < 1.0


def test_hierarchical_bake_progress_moves_inside_links_and_texel_gather(monkeypatch):
    monkeypatch.setattr(hr_refine, "REFINE_CHUNK", 64)
    # the stages' shares by their expected time (the bake's own layout, rebuilt)
    seen, layout = large_bake_progress(cornell_scene(n=2), "hierarchical")
    links = {f for s, f in seen if s == "links"}
    assert len({f for f in links if f < layout.map(0.45)}) > 5  # the first refinement
    texels = sorted({f for s, f in seen if s == "texels"})
    lo, hi = layout.map(0.8), layout.map(0.9)
    # the gather's share is its expected time's, not the nominal tenth (0.034 here under the
    # fifteenth session's per-stage model, progress_model.TEXEL_STAGE_SECONDS; 0.082 under the
    # fourteenth's, which gave every texel stage one constant)
    assert 0.02 < hi - lo < 0.09
    assert len([f for f in texels if lo <= f < hi]) > 1  # inside the hierarchical gather


def test_link_allowance_follows_the_bounces():
    rho = np.array([0.2, 0.5, 0.9, 0.99])
    # a closed room (c = 1): the furnace's 1 / (rho / (1 - rho)), within the clip
    np.testing.assert_allclose(hr.link_allowance(rho, np.ones(4)),
                               np.clip((1 - rho) / rho, hr.ALLOW_MIN, hr.ALLOW_MAX))
    # the channels' mean counts, as the links' luminance
    np.testing.assert_allclose(hr.link_allowance(np.array([[0.9, 0.3, 0.3]]), [1.0]), 1.0)
    # open ground and black surfaces: the loosest; half covered: half the bounce
    assert (hr.link_allowance(np.array([0.5, 0.0]), np.array([0.0, 1.0])) == hr.ALLOW_MAX).all()
    np.testing.assert_allclose(hr.link_allowance([0.8], [0.5]), (1 - 0.4) / 0.4)


def test_a_node_takes_its_patches_mean_inverse_allowance():
    scene = cornell_scene(n=2)
    P, tree = _patched(scene, 0.2)
    vals = np.random.default_rng(3).uniform(0.1, 10.0, len(P.area))
    got = hr.node_allowance(tree, P.area, vals)
    want = []
    for k in range(len(tree.start)):
        idx = tree.order[tree.start[k]:tree.end[k]]
        want.append(P.area[idx].sum() / (P.area[idx] / vals[idx]).sum())
    np.testing.assert_allclose(got, want, rtol=1e-10)
    # a leaf keeps its own; the root lies between the extremes
    leaf = np.flatnonzero(tree.is_leaf)
    np.testing.assert_allclose(got[leaf], vals[tree.order[tree.start[leaf]]], rtol=1e-12)
    assert vals.min() < got[0] < vals.max()


def test_open_ground_links_loosely_and_bakes_as_when_linked_tightly(monkeypatch):
    # a creased terrain under the sky with a box on it: the ground's light hardly comes back
    # (most of its hemisphere is sky), so its links may err more than the box's, and its
    # creases' exact pairs, whose whole light is under that, keep their first rule; the
    # texels come out as with every patch held to the tolerance of a closed room and every
    # exact pair integrated to its tolerance (measured: 12,005 of 13,758 exact links kept
    # their first rule; 11 % fewer candidate pairs; object means within 0.08 %, texels
    # 0.16-0.35 % RMS apart)
    from .test_world import _bumpy
    from .test_world import _scene as world_scene

    floor = _bumpy(24, 0.01) * [2, 2, 1] - [1, 1, 0]
    lo, s, h = -0.25, 0.5, 0.5  # the box's walls and lid, faces out
    box = [quad_grid([lo, lo, 0], [s, 0, 0], [0, 0, h], 3),
           quad_grid([lo + s, lo, 0], [0, s, 0], [0, 0, h], 3),
           quad_grid([lo + s, lo + s, 0], [-s, 0, 0], [0, 0, h], 3),
           quad_grid([lo, lo + s, 0], [0, -s, 0], [0, 0, h], 3),
           quad_grid([lo, lo, h], [s, 0, 0], [0, s, 0], 3)]
    scene = world_scene([floor, *box], [[0.5] * 3] + [[0.7] * 3] * len(box),
                        np.array([1.0, 1.0, 1.0]), res=16)
    settings = preset("default", solver="hierarchical")
    loose = bake(scene, settings)
    allow = loose.report.hierarchy["allowance"]
    # the open ground at the loosest; the tightest inside the box, closed: the back sides of
    # its walls (albedo 0.7, (1 - 0.7) / 0.7; the floor's bumps leave gaps of up to 1 cm under
    # the walls, which the back sides' probes near their corners find, so they are kept),
    # the floor in it (albedo 0.5) at 1
    assert allow["max"] == hr.ALLOW_MAX
    assert allow["min"] == pytest.approx((1 - 0.7) / 0.7, rel=0.05)
    assert loose.report.hierarchy["bounded"] > 0
    monkeypatch.setattr(transports, "link_allowance", lambda rho, c: np.ones(len(c)))
    exact = hr_leaves.pair_factors
    monkeypatch.setattr(hr_leaves, "pair_factors", lambda *a, coarse=None, **kw: exact(*a, **kw))
    tight = bake(scene, settings)
    assert tight.report.hierarchy["bounded"] > 0  # (counted, but integrated in full)
    assert loose.report.hierarchy["candidates"] < 0.95 * tight.report.hierarchy["candidates"]
    for oi, img in tight.images.items():
        cov = img[..., 3] == 1
        if not cov.any():
            continue
        a, b = img[..., :3][cov].sum(axis=1), loose.images[oi][..., :3][cov].sum(axis=1)
        assert abs(b.mean() / a.mean() - 1) < 0.002
        assert np.sqrt(np.mean((b / a - 1) ** 2)) < 0.01
