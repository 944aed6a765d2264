"""Texels inside other geometry are found (and only those)."""

import numpy as np
from radiosity_baker.core.geometry.hidden import hidden_samples
from radiosity_baker.core.geometry.rays import make_tracer

from ..support.scenes import closed_cube, quad_grid


def test_floor_under_an_open_bottomed_box_is_hidden_and_nothing_else():
    # a 0.4 m box without a bottom face standing on a 2 x 2 m floor (the Cornell blocks)
    box = [f * 0.4 + [0.8, 0.8, 0.0] for f in closed_cube(1)[1:]]  # drop the floor face
    # closed_cube faces point inwards: flip them so the box's faces point outwards
    box = [f[:, ::-1] for f in box]
    floor = quad_grid([0, 0, 0], [2, 0, 0], [0, 2, 0], 4)
    tracer = make_tracer(np.concatenate([floor] + box))
    c = (np.arange(40) + 0.5) / 40 * 2
    X, Y = np.meshgrid(c, c)
    pts = np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]
    up = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    hidden = hidden_samples(pts, up, tracer, 1e-6, 0.3)
    inside = ((pts[:, :2] > 0.81) & (pts[:, :2] < 1.19)).all(axis=1)
    outside = ((pts[:, :2] < 0.79) | (pts[:, :2] > 1.21)).any(axis=1)
    assert hidden[inside].all()
    assert not hidden[outside].any()
    # points on the box's outer walls see the floor's front face: not hidden
    side = np.c_[np.full(20, 0.8), np.linspace(0.85, 1.15, 20), np.linspace(0.02, 0.38, 20)]
    assert not hidden_samples(side, np.tile([-1.0, 0, 0], (20, 1)), tracer, 1e-6, 0.3).any()


def test_floor_under_a_wide_box_is_hidden_beyond_the_ray_length():
    # a 1.6 m box (with a bottom face) on a 4 x 4 m floor; the horizontal rays reach only
    # 0.1 m, so points more than that from every side are found by the hemisphere test alone
    box = [f[:, ::-1] * 1.6 + [1.2, 1.2, 0.0] for f in closed_cube(1)]
    floor = quad_grid([0, 0, 0], [4, 0, 0], [0, 4, 0], 4)
    tracer = make_tracer(np.concatenate([floor] + box))
    c = (np.arange(80) + 0.5) / 80 * 4
    X, Y = np.meshgrid(c, c)
    pts = np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]
    up = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    hidden = hidden_samples(pts, up, tracer, 1e-6, 0.1)
    inside = ((pts[:, :2] > 1.21) & (pts[:, :2] < 2.79)).all(axis=1)
    outside = ((pts[:, :2] < 1.19) | (pts[:, :2] > 2.81)).any(axis=1)
    assert inside.sum() > 1000
    assert hidden[inside].all()
    assert not hidden[outside].any()
    # without the hemisphere test most of the inside is missed (what the test adds)
    short = hidden_samples(pts, up, tracer, 1e-6, 0.1, hemisphere_rays=0)
    assert short[inside].mean() < 0.5


def test_points_in_chunks_give_the_same_answer(monkeypatch):
    # large point sets are traced POINT_BLOCK at a time (memory): the answer must not depend
    # on the chunk size (the rays are a fixed pattern per point)
    from radiosity_baker.core.geometry import hidden

    box = [f[:, ::-1] for f in (f * 0.4 + [0.8, 0.8, 0.0] for f in closed_cube(1)[1:])]
    floor = quad_grid([0, 0, 0], [2, 0, 0], [0, 2, 0], 4)
    tracer = make_tracer(np.concatenate([floor] + box))
    rng = np.random.default_rng(5)
    pts = np.c_[rng.random((500, 2)) * 2, np.zeros(500)]
    up = np.tile([0.0, 0.0, 1.0], (500, 1))
    whole = hidden.hidden_samples(pts, up, tracer, 1e-6, 0.3)
    frac = hidden.backface_fraction(pts, up, tracer, 1e-6, 16)
    assert whole.any() and not whole.all() and (frac > 0).any()
    monkeypatch.setattr(hidden, "POINT_BLOCK", 37)
    np.testing.assert_array_equal(hidden.hidden_samples(pts, up, tracer, 1e-6, 0.3), whole)
    np.testing.assert_array_equal(hidden.backface_fraction(pts, up, tracer, 1e-6, 16), frac)


def test_one_pass_gives_the_sky_cover_and_the_back_face_share():
    # hemisphere_shares traces backface_fraction's rays once (nearest hits): its two shares
    # are the any-face cover and the back-face share of the separate queries
    from radiosity_baker.core.geometry import hidden

    box = [f[:, ::-1] for f in (f * 0.4 + [0.8, 0.8, 0.0] for f in closed_cube(1)[1:])]
    floor = quad_grid([0, 0, 0], [2, 0, 0], [0, 2, 0], 4)
    tracer = make_tracer(np.concatenate([floor] + box))
    rng = np.random.default_rng(3)
    pts = np.c_[rng.random((400, 2)) * 2, np.zeros(400)]
    up = np.tile([0.0, 0.0, 1.0], (400, 1))
    covered, back = hidden.hemisphere_shares(pts, up, tracer, 1e-6, 16)
    np.testing.assert_array_equal(
        covered, hidden.backface_fraction(pts, up, tracer, 1e-6, 16, any_face=True))
    np.testing.assert_array_equal(back, hidden.backface_fraction(pts, up, tracer, 1e-6, 16))
    assert (back > 0).any() and (covered > back).any()
