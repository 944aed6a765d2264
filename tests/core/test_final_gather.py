"""The texels' final gather into the patch radiosity (core.final_gather) against closed forms."""

import numpy as np
from radiosity_baker.core.final_gather import RayGatherer

from .scenes import closed_cube, quad_grid


def _disk(radius, height, segments=256):
    """A disk of triangles at ``height`` facing down (a fan: the polygon's area is within
    1e-4 of the circle's at 256 segments)."""
    a = np.linspace(0, 2 * np.pi, segments + 1)
    rim = np.c_[radius * np.cos(a), radius * np.sin(a), np.full(len(a), height)]
    centre = np.array([0.0, 0.0, height])
    # (centre, next, this): the normal points down
    return np.stack([np.broadcast_to(centre, (segments, 3)), rim[1:], rim[:-1]], axis=1)


def test_a_point_under_a_disk_gathers_its_configuration_factor():
    # point-to-coaxial-disk factor R^2 / (h^2 + R^2) times the disk's radiosity; the open
    # share is the rest of the hemisphere
    R, h = 1.0, 0.8
    disk = _disk(R, h)
    src = np.tile([2.0, 1.0, 0.5], (len(disk), 1))
    g = RayGatherer(disk, np.zeros(len(disk), bool), np.zeros(len(disk), bool))
    p = np.array([[0.0, 0.0, 0.0], [0.1, -0.05, 0.0]])
    n = np.tile([0.0, 0.0, 1.0], (2, 1))
    H, open_ = g.gather(p, n, src, 1e-6, 4096)
    F = R * R / (h * h + R * R)
    assert abs(H[0, 0] / (2.0 * F) - 1) < 2e-3
    assert np.allclose(H[0], [2.0 * H[0, 1], H[0, 1], 0.5 * H[0, 1]])
    assert abs(open_[0] - (1 - F)) < 2e-3
    # a point off the axis sees a little less (the factor falls off the axis)
    assert H[1, 0] < H[0, 0]
    assert g.rays_cast == 2 * 4096


def test_each_hit_reads_the_patch_it_lands_on():
    # a 2 x 2 ceiling of two halves of radiosity 1 and 3 seen from below its centre: each half
    # covers half of the view, so the gather is their mean times the square's factor
    h = 0.5
    left = quad_grid([-1, -1, h], [0, 2, 0], [1, 0, 0], 8)   # faces down
    right = quad_grid([0, -1, h], [0, 2, 0], [1, 0, 0], 8)
    corners = np.concatenate([left, right])
    src = np.concatenate([np.ones((len(left), 3)), np.full((len(right), 3), 3.0)])
    g = RayGatherer(corners, np.zeros(len(corners), bool), np.zeros(len(corners), bool))
    H, open_ = g.gather(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), src, 1e-6, 4096)
    # the square's factor from below its centre: four a x a rectangles seen from a corner,
    # each (1 / 2 pi) 2 X / sqrt(1 + X^2) atan(X / sqrt(1 + X^2)) with X = a / h
    X = 1.0 / h
    F = 4 * (1 / (2 * np.pi)) * 2 * X / np.sqrt(1 + X * X) * np.arctan(X / np.sqrt(1 + X * X))
    assert abs(H[0, 0] / (2.0 * (1 - open_[0])) - 1) < 5e-3  # the two halves' mean
    assert abs((1 - open_[0]) / F - 1) < 5e-3


def test_back_sides_read_their_own_patch_or_nothing():
    # a ceiling facing up (its front away from the point), once with an added back side of
    # radiosity 2 (reversed corners, as back_sides.with_back_sides adds them), once without
    h = 0.5
    up = quad_grid([-5, -5, h], [10, 0, 0], [0, 10, 0], 2)  # faces up
    down = up[:, ::-1].copy()
    corners = np.concatenate([up, down])
    src = np.concatenate([np.full((len(up), 3), 5.0), np.full((len(down), 3), 2.0)])
    back = np.r_[np.zeros(len(up), bool), np.ones(len(down), bool)]
    p, n = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    g = RayGatherer(corners, back, ~back)
    H, open_ = g.gather(p, n, src, 1e-6, 1024)
    seen = 1 - open_[0]
    assert seen > 0.95
    assert abs(H[0, 0] - 2.0 * seen) < 1e-9
    # without the back side the ceiling's back sends nothing, but it still blocks the sky
    g = RayGatherer(up, np.zeros(len(up), bool), np.zeros(len(up), bool))
    H, open_ = g.gather(p, n, src[: len(up)], 1e-6, 1024)
    assert H[0, 0] == 0.0 and abs(1 - open_[0] - seen) < 1e-9


def test_inside_a_uniform_closed_room_the_gather_is_the_walls_radiosity():
    # every ray meets a wall: irradiance = the walls' radiosity exactly, no open sky
    faces = np.concatenate(closed_cube(4))  # faces point inwards
    src = np.full((len(faces), 3), 0.7)
    g = RayGatherer(faces, np.zeros(len(faces), bool), np.zeros(len(faces), bool))
    rng = np.random.default_rng(3)
    p = 0.1 + 0.8 * rng.random((50, 3))
    n = rng.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    H, open_ = g.gather(p, n, src, 1e-6, 256)
    assert np.allclose(H, 0.7, rtol=1e-12) and np.all(open_ == 0)
