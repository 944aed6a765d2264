"""Uniform world light: lights the open part of every hemisphere, with occlusion, and bounces."""

import numpy as np
from radiosity_baker.core import ObjectInfo, Scene, preset
from radiosity_baker.core.pipeline.bake import bake
from radiosity_baker.core.transport.contour import point_triangle_factor

from ..support.scenes import closed_cube, grid_uvs, quad_grid


def _scene(faces, albedo, world, res=16, bake_mask=None):
    """One object per face (each a quad grid), per-face albedo, a uniform world."""
    k = len(faces)
    counts = [len(f) for f in faces]
    bake_mask = bake_mask or [True] * k
    return Scene(
        triangles=np.concatenate(faces),
        albedo=np.repeat(np.asarray(albedo, float), counts, axis=0),
        emission=np.zeros((sum(counts), 3)),
        object_index=np.repeat(np.arange(k), counts),
        uvs=np.concatenate([grid_uvs(int(round(np.sqrt(c / 2)))) for c in counts]),
        objects=[ObjectInfo(f"o{i}", b, (res, res)) for i, b in enumerate(bake_mask)],
        world_color=world,
    )


def _covered(img):
    return img[..., :3][img[..., 3] == 1]


def test_open_plane_sees_the_whole_sky():
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    world = np.array([0.2, 0.5, 1.0])
    result = bake(_scene([floor], [[0.6, 0.6, 0.6]], world), preset("draft"))
    got = _covered(result.images[0])
    np.testing.assert_allclose(got, np.broadcast_to(0.6 * world, got.shape), rtol=1e-6)
    assert result.report.rays.get("indirect", 0) == 0  # nothing to occlude: no shadow rays


def test_a_black_plate_above_occludes_its_form_factor():
    # the open share comes from the preset's 256 stratified rays per texel (one pattern in
    # every texel's frame): the plate's edges cut it at a few rays' resolution
    floor = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    plate = quad_grid([0.25, 0.25, 0.5], [0, 0.5, 0], [0.5, 0, 0], 1)  # faces down
    world = np.array([1.0, 1.0, 1.0])
    scene = _scene([floor, plate], [[0.5] * 3, [0.0] * 3], world, res=16, bake_mask=[True, False])
    img = bake(scene, preset("default", interpolate_tolerance=0.0)).images[0]
    ys, xs = np.nonzero(img[..., 3] == 1)
    pts = np.c_[(xs + 0.5) / 16, (ys + 0.5) / 16, np.zeros(len(xs))]
    up = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    tris = plate
    F = sum(point_triangle_factor(pts, up, np.repeat(t[None], len(pts), 0)) for t in tris)
    expect = 0.5 * (1.0 - F)
    rel = img[ys, xs, 0] / expect - 1.0
    # (measured: mean -0.04 %, RMS 0.53 %, worst texel 1.8 %)
    assert abs(rel.mean()) < 2e-3
    assert np.sqrt(np.mean(rel**2)) < 8e-3
    assert np.abs(rel).max() < 0.025


def test_closed_box_gets_no_world_light():
    faces = closed_cube(1)
    scene = _scene(faces, [[0.5] * 3] * 6, np.array([1.0, 1.0, 1.0]), res=8)
    scene.emission[:] = 0.0
    scene.emission[:2] = 1.0  # one emissive face so the world is not the only light
    result = bake(scene, preset("draft", patch_size=0.5))
    rep = result.report
    assert rep.energy["relative_error"] < 1e-3
    # the world is outside: with it or without it the box is the same
    scene.world_color = np.zeros(3)
    again = bake(scene, preset("draft", patch_size=0.5))
    for i in range(6):
        np.testing.assert_allclose(_covered(result.images[i]), _covered(again.images[i]), rtol=2e-3)



def _bumpy(n, amplitude, seed=5):
    """A bumpy height field over the unit square: ``n`` x ``n`` quads, vertex heights uniform
    in +-``amplitude`` (seeded): every edge a crease of a few degrees, as a game level's
    terrain."""
    t = quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], n)
    z = np.random.default_rng(seed).uniform(-amplitude, amplitude, (n + 1, n + 1))
    ij = np.rint(t[..., :2] * n).astype(int)
    t[..., 2] = z[ij[..., 0], ij[..., 1]]
    return t


def _fills(floor):
    """The adaptive bake of ``floor`` under a black plate in a white world against the bake
    with every texel exact: (share of texels evaluated exactly, RMS and largest relative
    difference)."""
    plate = quad_grid([0.3, 0.3, 0.4], [0, 0.4, 0], [0.4, 0, 0], 1)  # faces down
    scene = _scene([floor, plate], [[0.5] * 3, [0.0] * 3], np.array([1.0, 1.0, 1.0]), res=32,
                   bake_mask=[True, False])
    fast = bake(scene, preset("default"))
    slow = bake(scene, preset("default", interpolate_tolerance=0.0))
    covered = fast.images[0][..., 3] == 1
    rel = fast.images[0][..., 0][covered] / slow.images[0][..., 0][covered] - 1.0
    t = fast.report.texels
    return (t["evaluated"] / (t["evaluated"] + t["interpolated"]), np.sqrt(np.mean(rel**2)),
            np.abs(rel).max())


def test_a_creased_terrain_is_interpolated_as_well_as_a_flat_floor():
    # triangles of about a texel with creases of a few degrees between them: their texels
    # are pulled off the creases and their normals differ from face to face, yet the adaptive
    # evaluation fills about half of them (it filled none: pulled samples and any normal
    # 1.8 degrees off were evaluated exactly), as close to the every-texel-exact bake as on a
    # flat floor (measured: flat 27 % exact, RMS 0.54 %, worst 2.2 %; bumpy 54 % exact,
    # 0.51 %, 2.6 %; both include the exact bake's own noise)
    share_flat, rms_flat, max_flat = _fills(quad_grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 24))
    share, rms, worst = _fills(_bumpy(24, 0.001))
    assert share < 0.6, share
    assert rms < 1.2 * rms_flat and worst < 1.5 * max_flat, (rms, rms_flat, worst, max_flat)
