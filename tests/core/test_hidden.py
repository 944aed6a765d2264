"""Texels inside other geometry are found (and only those)."""

import numpy as np
from radiosity_baker.core.hidden import hidden_samples
from radiosity_baker.core.rays import make_tracer

from .scenes import closed_cube, quad_grid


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
