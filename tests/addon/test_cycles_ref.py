"""The Cycles reference (tests/support/cycles_ref.py) against closed forms on the squares."""

from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from .conftest import REPO, load_script  # noqa: E402

RES = 16
SAMPLES = 64


from ..support import cycles_ref  # noqa: E402

# ------------------------------------------------------------------------------------------
# closed forms


def f_parallel_squares() -> float:
    """Form factor between coaxial parallel unit squares at distance 1 (X = Y = 1)."""
    x = y = 1.0
    a = math.log(math.sqrt((1 + x * x) * (1 + y * y) / (1 + x * x + y * y)))
    b = x * math.sqrt(1 + y * y) * math.atan(x / math.sqrt(1 + y * y))
    c = y * math.sqrt(1 + x * x) * math.atan(y / math.sqrt(1 + x * x))
    d = x * math.atan(x) + y * math.atan(y)
    return 2.0 / (math.pi * x * y) * (a + b + c - d)


def f_perpendicular_squares() -> float:
    """Form factor between perpendicular unit squares sharing an edge (W = H = 1)."""
    w = h = 1.0
    s = math.sqrt(w * w + h * h)
    t = w * math.atan(1 / w) + h * math.atan(1 / h) - s * math.atan(1 / s)
    q1 = (1 + w * w) * (1 + h * h) / (1 + w * w + h * h)
    q2 = (w * w * (1 + w * w + h * h) / ((1 + w * w) * (w * w + h * h))) ** (w * w)
    q3 = (h * h * (1 + h * h + w * w) / ((1 + h * h) * (h * h + w * w))) ** (h * h)
    return (t + 0.25 * math.log(q1 * q2 * q3)) / (math.pi * w)


def point_form_factor(points, normal, polygon):
    """Lambert's formula: form factor from differential areas at ``points`` (m, 3) with
    ``normal`` (3,) to the polygon (k, 3)."""
    r0 = polygon[None, :, :] - points[:, None, :]
    r1 = np.roll(r0, -1, axis=1)
    cross = np.cross(r0, r1)
    norm = np.linalg.norm(cross, axis=-1)
    cos = np.sum(r0 * r1, -1) / (np.linalg.norm(r0, axis=-1) * np.linalg.norm(r1, axis=-1))
    gamma = np.arccos(np.clip(cos, -1.0, 1.0))
    unit = cross / np.where(norm > 0, norm, 1.0)[..., None]
    return np.abs(np.sum(gamma * (unit @ normal), axis=1)) / (2.0 * math.pi)


EMITTERS = {
    "parallel_squares": (np.array([[-0.5, -0.5, 1.0], [-0.5, 0.5, 1.0], [0.5, 0.5, 1.0],
                                   [0.5, -0.5, 1.0]]), f_parallel_squares),
    "perpendicular_squares": (np.array([[-0.5, 0.5, 0.0], [0.5, 0.5, 0.0], [0.5, 0.5, 1.0],
                                        [-0.5, 0.5, 1.0]]), f_perpendicular_squares),
}


def receiver_point_factors(stem: str, n: int) -> np.ndarray:
    """Point form factor at the texel centres of an n x n map of the receiver, indexed [y, x]."""
    c = (np.arange(n) + 0.5) / n - 0.5
    x, y = np.meshgrid(c, c)
    pts = np.stack([x, y, np.zeros_like(x)], axis=-1).reshape(-1, 3)
    poly = EMITTERS[stem][0]
    return point_form_factor(pts, np.array([0.0, 0.0, 1.0]), poly).reshape(n, n)


def test_closed_forms_and_point_factor():
    assert f_parallel_squares() == pytest.approx(0.19982, abs=1e-5)
    assert f_perpendicular_squares() == pytest.approx(0.20004, abs=1e-5)
    for stem, (_, closed) in EMITTERS.items():
        assert receiver_point_factors(stem, 400).mean() == pytest.approx(closed(), abs=2e-5)


# ------------------------------------------------------------------------------------------
# scenes


def add_quad_uv(obj, name="Lightmap"):
    """A UV layer mapping a single planar quad onto [0, 1]^2 (u along loop 0->1, v along 0->3)."""
    mesh = obj.data
    assert len(mesh.polygons) == 1 and len(mesh.loops) == 4
    co = np.empty(len(mesh.vertices) * 3, np.float64)
    mesh.vertices.foreach_get("co", co)
    loops = np.empty(len(mesh.loops), np.int64)
    mesh.loops.foreach_get("vertex_index", loops)
    p = co.reshape(-1, 3)[loops]
    e0, e1 = p[1] - p[0], p[3] - p[0]
    uv = np.stack([(p - p[0]) @ e0 / (e0 @ e0), (p - p[0]) @ e1 / (e1 @ e1)], axis=1)
    layer = mesh.uv_layers.get(name) or mesh.uv_layers.new(name=name)
    layer.data.foreach_set("uv", uv.astype(np.float32).ravel())


def open_sample(stem: str) -> None:
    path = REPO / "sample_blends" / f"{stem}.blend"
    if path.exists():
        bpy.ops.wm.open_mainfile(filepath=str(path))
    else:  # not generated yet: build it the same way
        make_samples = load_script("make_samples", REPO / "sample_blends" / "make_samples.py")
        make_samples.SCENES[stem]()
    for obj in bpy.data.objects:
        add_quad_uv(obj)


@pytest.fixture(scope="module", params=sorted(EMITTERS))
def bakes(request):
    """Five independent Cycles bakes (seeds 1..5) of both squares at RES x RES."""
    stem = request.param
    open_sample(stem)
    res = {o.name: (RES, RES) for o in bpy.data.objects}
    out = []
    for seed in range(1, 6):
        images, seconds = cycles_ref.bake_cycles(list(bpy.data.objects), SAMPLES, seed, res)
        assert seconds > 0.0
        out.append(images)
    return stem, out


def test_emitter_bakes_to_exact_radiance(bakes):
    _, runs = bakes
    for images in runs:
        em = images["Emitter"]
        assert em.shape == (RES, RES, 4) and em.dtype == np.float32
        assert np.all(em[..., 3] == 1.0)  # the unit-square UV covers every texel
        assert np.all(em[..., :3] == 1.0)  # L_e = 1 exactly: linear, no view transform


# Cycles jitters a texel's samples around its centre (s.d. ~0.14 texel) but keeps them inside the
# triangle the centre was assigned to (a barycentric mirror): a texel whose centre lies exactly on
# the quad's diagonal (u = v here) is sampled one-sidedly, ~0.1 texel off-centre, which is up to
# +8 % off the point value where the field is steep (perpendicular squares, next to the shared
# edge). Those texels are left out of the per-texel comparisons.
OFF_DIAGONAL = ~np.eye(RES, dtype=bool)


def test_receiver_mean_matches_form_factor(bakes):
    stem, runs = bakes
    a, b = runs[0]["Receiver"][..., :3], runs[1]["Receiver"][..., :3]
    assert np.all(runs[0]["Receiver"][..., 3] == 1.0)
    assert np.all(a[..., 0] == a[..., 1]) and np.all(a[..., 0] == a[..., 2])  # grey
    ref = 0.5 * (a + b)[OFF_DIAGONAL, 0]
    # noise of the mean over texels, from the per-texel variance of a single bake
    var_texel = np.mean(0.5 * (a - b)[OFF_DIAGONAL, 0] ** 2)
    sigma = math.sqrt(var_texel / 2.0 / ref.size)
    closed = 0.5 * EMITTERS[stem][1]()
    # the map samples texel centres: Cycles' mean must match the same quadrature of the exact
    # point values within its noise, and that quadrature is this close to the closed form
    discrete = 0.5 * receiver_point_factors(stem, RES)[OFF_DIAGONAL].mean()
    mean = float(ref.mean())
    assert abs(mean - discrete) <= 3.0 * sigma + 1e-4 * discrete, (mean, discrete, sigma)
    quadrature = abs(discrete - closed)
    assert quadrature < 0.002 * closed
    assert abs(mean - closed) <= 3.0 * sigma + 1e-4 * closed + quadrature, (mean, closed, sigma)


def test_noise_corrected_error_of_exact_solution_is_zero(bakes):
    stem, runs = bakes
    exact = 0.5 * receiver_point_factors(stem, RES)
    ours = np.concatenate([np.repeat(exact[..., None], 3, -1), np.ones((RES, RES, 1))], -1)
    r = cycles_ref.relative_rmse(ours, runs[0]["Receiver"], runs[1]["Receiver"],
                                 mask=OFF_DIAGONAL)
    assert r["n_texels"] == RES * RES - RES
    assert r["raw_rmse"] > 0.5 * r["ref_noise"]  # the raw error is the reference noise ...
    assert abs(r["err2"]) <= 4.0 * r["err2_stderr"]  # ... which the correction removes
    # (sqrt of an estimate that is 0 +- stderr is only resolved to ~ noise * (2 / n)**0.25)
    assert r["relative_rmse"] < r["ref_noise_relative"]


def test_noise_corrected_error_is_unbiased(bakes):
    """For a noisy 'ours' (another seed), err2 estimates its own variance, no more, no less."""
    _, runs = bakes
    rec = [r["Receiver"] for r in runs]
    r = cycles_ref.relative_rmse(rec[2], rec[0], rec[1])
    # the variance of one bake, estimated independently from seeds 4 and 5
    v = (0.5 * (rec[3] - rec[4])[..., :3] ** 2).mean(axis=-1).reshape(-1)
    var_one, var_se = v.mean(), v.std(ddof=1) / math.sqrt(v.size)
    assert abs(r["err2"] - var_one) <= 4.0 * math.hypot(r["err2_stderr"], var_se)
    # mapping inputs pool the objects' texels; the emitter has zero noise and zero error
    both = cycles_ref.relative_rmse(runs[2], runs[0], runs[1])
    assert both["n_texels"] == 2 * RES * RES
    assert both["err2"] == pytest.approx(r["err2"] / 2.0, rel=1e-9)


def test_user_state_is_restored():
    open_sample("parallel_squares")
    scene = bpy.context.scene
    scene.cycles.samples = 7
    scene.cycles.sample_clamp_indirect = 10.0
    scene.cycles.blur_glossy = 0.5  # the reference turns Filter Glossy off
    scene.render.engine = "BLENDER_EEVEE"
    # two objects sharing one material, plus an object with no material at all
    rec = bpy.data.objects["Receiver"]
    twin = rec.copy()
    twin.data = rec.data.copy()
    twin.location = (3.0, 0.0, 0.0)  # far from the emitter: much darker
    scene.collection.objects.link(twin)
    bare = rec.copy()
    bare.data = rec.data.copy()
    bare.data.materials.clear()
    bare.location = (0.0, 0.0, -0.5)
    scene.collection.objects.link(bare)
    mat = rec.active_material
    nodes_before = [n.name for n in mat.node_tree.nodes]
    active_before = mat.node_tree.nodes.active.name
    select_before = [n.select for n in mat.node_tree.nodes]
    n_images, n_materials = len(bpy.data.images), len(bpy.data.materials)
    for o in bpy.context.view_layer.objects:
        o.select_set(o.name == "Emitter")
    bpy.context.view_layer.objects.active = bpy.data.objects["Emitter"]

    objs = [rec, twin, bare]
    images, _ = cycles_ref.bake_cycles(objs, 16, 1, {o.name: (8, 8) for o in objs})

    assert images[rec.name][..., 0].mean() > 5.0 * images[twin.name][..., 0].mean()
    assert images[bare.name][..., 3].min() == 1.0  # baked with a stand-in material
    assert [n.name for n in mat.node_tree.nodes] == nodes_before
    assert mat.node_tree.nodes.active.name == active_before
    assert [n.select for n in mat.node_tree.nodes] == select_before
    assert len(bare.data.materials) == 0
    assert (len(bpy.data.images), len(bpy.data.materials)) == (n_images, n_materials)
    assert scene.cycles.samples == 7 and scene.cycles.sample_clamp_indirect == 10.0
    assert scene.cycles.blur_glossy == 0.5
    assert scene.render.engine == "BLENDER_EEVEE"
    assert [o.name for o in bpy.context.view_layer.objects if o.select_get()] == ["Emitter"]
    assert bpy.context.view_layer.objects.active.name == "Emitter"
