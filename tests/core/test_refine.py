"""Patch refinement where the direct light varies: children partition their parents."""

import numpy as np
from radiosity_baker.core import Lights, preset
from radiosity_baker.core.bake import _varying_patches
from radiosity_baker.core.patches import make_patches, refine_patches, triangle_areas_normals
from radiosity_baker.core.rays import make_tracer
from radiosity_baker.core.types import POINT, SQUARE

from .scenes import RecordProgress, cornell_scene, quad_grid


def test_children_partition_their_parents():
    rng = np.random.default_rng(0)
    tris = rng.random((6, 3, 3))
    p = make_patches(tris, np.full((6, 3), 0.5), np.zeros((6, 3)), 0.2)
    mask = rng.random(len(p)) < 0.4
    r = refine_patches(p, mask)
    assert len(r) == len(p) + 3 * mask.sum()
    np.testing.assert_allclose(np.bincount(r.tri, r.area), np.bincount(p.tri, p.area))
    _, n = triangle_areas_normals(r.corners)
    assert (np.einsum("ij,ij->i", n, r.normal) > 0.999).all()  # winding kept


def test_only_patches_across_a_shadow_edge_are_split():
    # a plate at z = 0.5 shadows part of the floor from a point light at z = 2
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 4)
    plate = quad_grid([-0.5, -0.5, 0.5], [0.95, 0, 0], [0, 2.0, 0], 1)[:, ::-1]  # faces down
    p = make_patches(floor, np.full((len(floor), 3), 0.5), np.zeros((len(floor), 3)), 0.1)
    tracer = make_tracer(np.concatenate([floor, plate]))
    lights = Lights(
        kind=np.array([POINT]),
        position=np.array([[0.5, 0.5, 2.0]]),
        direction=np.array([[0, 0, -1.0]]),
        axis_u=np.array([[1.0, 0, 0]]),
        axis_v=np.array([[0, 1.0, 0]]),
        color=np.array([[10.0] * 3]),
        radius=np.zeros(1),
        spot_size=np.zeros(1),
        spot_blend=np.zeros(1),
        shape=np.array([SQUARE]),
        size=np.ones((1, 2)),
        cast_shadow=np.array([True]),
        name=["L"],
    )
    split = _varying_patches(
        p, lights, np.zeros(3), tracer, 1e-6, 1.7, preset("default"), np.random.default_rng(0)
    )
    # the plate's edge x = 0.45 at z = 0.5, seen from the light at x = 0.5, z = 2, casts the
    # shadow edge x = 0.5 - 0.05 * 2 / 1.5 onto the floor
    edge = 0.5 - 0.05 * 2 / 1.5
    xs = p.corners[:, :, 0]
    across = (xs.min(axis=1) < edge) & (xs.max(axis=1) > edge)
    assert split.any() and not split[~across].any()


def test_patch_refinement_probes_in_blocks_report_progress(monkeypatch):
    # the refinement's probes run PROBE_BLOCK patches at a time with a progress check after
    # each block: blocks of 7 patches give the same patches split as one block
    from radiosity_baker.core import bake as core_bake

    scene = cornell_scene(n=2)
    one = core_bake.bake(scene, preset("draft"))
    monkeypatch.setattr(core_bake, "PROBE_BLOCK", 7)
    rec = RecordProgress()
    many = core_bake.bake(scene, preset("draft"), rec)
    assert many.report.patches == one.report.patches
    assert many.report.patches_refined == one.report.patches_refined > 0
    probe = [f for s, f in rec.seen if s == "patches" and 0 < f < 0.05]
    assert len(set(probe)) > 10 and np.all(np.diff(probe) >= 0)
