"""Cycles reference bakes and a noise-aware image comparison (used by tests and the benchmark).

:func:`bake_cycles` bakes Cycles' COMBINED pass of the given objects on a UV layer into new float
images and returns them as numpy arrays, with every scene / material / selection change undone
afterwards. In the bpy 5.0.1 Cycles, a texel of a Lambertian surface holds its outgoing radiance
L = L_e + rho * H / pi, linear, with no view transform: an emitter of L_e = Color x Strength
bakes to exactly L_e (see docs/units.md).

:func:`relative_rmse` compares a lightmap against two Cycles bakes made with different seeds and
removes the reference's own Monte Carlo noise from the error estimate.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping

import numpy as np

#: Pass filter of the COMBINED bake used by default: all light (direct and indirect) reflected
#: diffusely, plus emission -- the radiance a diffuse lightmap holds.
DEFAULT_PASSES = frozenset({"DIRECT", "INDIRECT", "DIFFUSE", "EMIT"})


class _Restore:
    """Remembers attribute values so they can be put back in reverse order."""

    def __init__(self) -> None:
        self._saved: list[tuple[object, str, object]] = []

    def set(self, owner, attr: str, value) -> None:
        self._saved.append((owner, attr, getattr(owner, attr)))
        setattr(owner, attr, value)

    def restore(self) -> None:
        for owner, attr, value in reversed(self._saved):
            try:
                setattr(owner, attr, value)
            except (AttributeError, TypeError, ReferenceError):  # pragma: no cover
                pass
        self._saved.clear()


# version of the reference settings below, part of every cache key of a Cycles bake (2: Filter
# Glossy off)
REFERENCE_VERSION = 2


def _reference_settings(rs: _Restore, scene, samples: int, seed: int, max_bounces: int) -> None:
    """Reference-grade, unbiased Cycles settings (all reverted by ``rs.restore()``)."""
    rs.set(scene.render, "engine", "CYCLES")
    cy = scene.cycles
    rs.set(cy, "device", "CPU")
    rs.set(cy, "samples", int(samples))
    rs.set(cy, "seed", int(seed))
    rs.set(cy, "use_animated_seed", False)
    rs.set(cy, "use_denoising", False)
    rs.set(cy, "use_adaptive_sampling", False)
    rs.set(cy, "sample_clamp_direct", 0.0)
    rs.set(cy, "sample_clamp_indirect", 0.0)
    rs.set(cy, "max_bounces", int(max_bounces))
    rs.set(cy, "diffuse_bounces", int(max_bounces))
    rs.set(cy, "glossy_bounces", int(max_bounces))
    rs.set(cy, "transmission_bounces", int(max_bounces))
    rs.set(cy, "transparent_max_bounces", int(max_bounces))
    rs.set(cy, "light_sampling_threshold", 0.0)
    # Filter Glossy (default 1) blurs glossy closures after a diffuse bounce: a rougher lobe
    # reflects less (its grazing Fresnel gain falls), so light a Principled wall passes on
    # by its specular layer was lost (a closed room of roughness 0.3: 11 % darker)
    rs.set(cy, "blur_glossy", 0.0)
    # "Classic" Owen-scrambled Sobol: independent per-texel noise (blue noise would correlate
    # neighbouring texels, which the per-texel variance estimate of relative_rmse assumes not).
    rs.set(cy, "sampling_pattern", "TABULATED_SOBOL")
    if hasattr(cy, "use_guiding"):
        rs.set(cy, "use_guiding", False)


def _find_object(bpy, obj):
    if isinstance(obj, str):
        found = bpy.data.objects.get(obj)
        if found is None:
            raise KeyError(f"no object named {obj!r}")
        return found
    return obj


def bake_cycles(objects: Iterable, samples: int, seed: int,
                resolution_of: Mapping[str, tuple[int, int]], uv_layer: str = "Lightmap",
                max_bounces: int = 128, margin: int = 4,
                passes: Iterable[str] = DEFAULT_PASSES, bake_type: str = "COMBINED"):
    """Bake Cycles' COMBINED pass of each object into a new float image and return the pixels.

    Parameters
    ----------
    objects : iterable of bpy.types.Object or str
        Mesh objects to bake (each is baked on its own, selected alone and active).
    samples : int
        Cycles samples per texel (no adaptive sampling, no denoising, no clamping).
    seed : int
        Cycles seed; two bakes with different seeds have independent noise.
    resolution_of : mapping str -> (int, int)
        Image ``(width, height)`` per object name.
    uv_layer : str
        UV layer to bake on (must exist on every mesh).
    max_bounces : int
        Total, diffuse, glossy, transmission and transparent bounce limits.
    margin : int
        Bake margin in pixels ("Extend" margin).
    passes : iterable of str
        COMBINED pass filter; default direct + indirect + diffuse + emission (the diffuse
        radiance a lightmap holds; add "GLOSSY" / "TRANSMISSION" for the full Combined).
        Do not drop "INDIRECT" to get direct light only: Cycles then loses the BSDF-sampled
        (MIS) share of the direct light too (measured 4 % low on the parallel squares, far more
        near a contact edge); use ``max_bounces=0`` with the default passes instead.
    bake_type : str
        ``"COMBINED"`` (with ``passes``), or another Cycles bake type such as ``"AO"`` (the
        world's ``light_settings.distance``; ``passes`` unused).

    Returns
    -------
    images : dict str -> (h, w, 4) float32
        Linear RGBA, indexed ``[y, x]`` with ``y = 0`` the bottom row (Blender pixel order).
        RGB includes the margin; alpha is 1 on the texels covered by the object's triangles
        (texel centre inside a triangle in UV space, Cycles' own rasterisation) and 0 on margin
        and empty texels (Cycles itself would write alpha 1 into the margin too).
    seconds : float
        Wall time of the ``bpy.ops.object.bake`` calls alone (scene sync included, set-up and
        read-back excluded).

    Notes
    -----
    Where Cycles samples a texel (measured in bpy 5.0.1): sample 0 at the texel centre, the others
    jittered around it with a standard deviation of ~0.14 texel (the render filter width has no
    effect), folded back by a barycentric mirror into the triangle the centre belongs to. So a
    texel value is close to the point value at its centre, except for texels whose centre lies
    on or within ~0.3 texel of a triangle edge, which are sampled one-sidedly (up to several
    percent off where the radiance is steep, e.g. next to a contact edge).

    The user's state is restored exactly afterwards: render settings, materials (the temporary
    Image Texture nodes are removed and the previously active node is made active again; empty
    material slots get a temporary grey diffuse material that is removed again), selection,
    active object. The temporary images are deleted. Shared materials are fine: objects are
    baked one at a time, so each gets its own image.
    """
    import bpy

    objs = [_find_object(bpy, o) for o in objects]
    for obj in objs:
        if obj.type != "MESH":
            raise ValueError(f"{obj.name!r} is not a mesh object")
        if obj.data.uv_layers.get(uv_layer) is None:
            raise ValueError(f"{obj.name!r} has no UV layer {uv_layer!r}")
        if obj.name not in resolution_of:
            raise KeyError(f"no resolution given for {obj.name!r}")

    context = bpy.context
    scene = context.scene
    view_layer = context.view_layer
    if context.mode != "OBJECT" and view_layer.objects.active is not None:
        bpy.ops.object.mode_set(mode="OBJECT")

    selected = [o for o in view_layer.objects if o.select_get()]
    active = view_layer.objects.active
    rs = _Restore()
    images: dict[str, np.ndarray] = {}
    seconds = 0.0
    pass_filter = set(passes)
    try:
        _reference_settings(rs, scene, samples, seed, max_bounces)
        bake = scene.render.bake
        rs.set(bake, "margin", int(margin))
        rs.set(bake, "margin_type", "EXTEND")
        rs.set(bake, "use_clear", True)
        rs.set(bake, "target", "IMAGE_TEXTURES")
        rs.set(bake, "use_selected_to_active", False)
        for obj in objs:
            w, h = (int(v) for v in resolution_of[obj.name])
            pixels, dt = _bake_one(bpy, view_layer, obj, w, h, uv_layer, margin, pass_filter,
                                   bake_type)
            images[obj.name] = pixels
            seconds += dt
    finally:
        rs.restore()
        for o in view_layer.objects:
            o.select_set(o in selected)
        view_layer.objects.active = active
    return images, seconds


def _bake_one(bpy, view_layer, obj, w, h, uv_layer, margin, pass_filter, bake_type="COMBINED"):
    """Bake one object into a temporary float image; returns ((h, w, 4) float32, seconds)."""
    image = bpy.data.images.new(f"cycles_ref_{obj.name}", width=w, height=h, alpha=True,
                                float_buffer=True, is_data=True)
    added_nodes = []  # (node_tree, node, previously active node, [(node, selected)])
    temp_slots = []  # slot indices that were empty and got the temporary material
    temp_mat = None
    added_slot = False
    try:
        if len(obj.material_slots) == 0:
            obj.data.materials.append(None)
            added_slot = True
        for i, slot in enumerate(obj.material_slots):
            if slot.material is None:
                if temp_mat is None:
                    temp_mat = _default_material(bpy)
                slot.material = temp_mat
                temp_slots.append(i)
        seen = set()
        for slot in obj.material_slots:
            mat = slot.material
            if mat.name in seen:
                continue
            seen.add(mat.name)
            tree = mat.node_tree
            if tree is None:
                raise ValueError(f"material {mat.name!r} of {obj.name!r} has no node tree")
            prev_active = tree.nodes.active
            prev_select = [(nd, nd.select) for nd in tree.nodes]
            node = tree.nodes.new("ShaderNodeTexImage")
            added_nodes.append((tree, node, prev_active, prev_select))
            node.name = node.label = "cycles_ref_bake_target"
            node.image = image
            node.select = True  # Cycles bakes into the active node only if it is also selected
            tree.nodes.active = node

        for o in view_layer.objects:
            o.select_set(o is obj)
        view_layer.objects.active = obj
        t0 = time.perf_counter()
        kind = {"pass_filter": pass_filter} if bake_type == "COMBINED" else {}
        result = bpy.ops.object.bake(
            type=bake_type, **kind, margin=int(margin), margin_type="EXTEND",
            use_clear=True, target="IMAGE_TEXTURES", use_selected_to_active=False,
            save_mode="INTERNAL", uv_layer=uv_layer)
        dt = time.perf_counter() - t0
        if "FINISHED" not in result:
            raise RuntimeError(f"Cycles bake of {obj.name!r} did not finish: {result}")
        buf = np.empty(w * h * 4, dtype=np.float32)
        image.pixels.foreach_get(buf)
        pixels = buf.reshape(h, w, 4)
        # The margin copies alpha = 1 into margin texels; find the covered texels (texel centre
        # inside a triangle) with a 1-sample diffuse-colour bake without margin (not timed; an
        # EMIT bake would not do: it writes alpha = 1 everywhere).
        cycles = bpy.context.scene.cycles
        samples = cycles.samples
        cycles.samples = 1
        try:
            result = bpy.ops.object.bake(
                type="DIFFUSE", pass_filter={"COLOR"}, margin=0, use_clear=True,
                target="IMAGE_TEXTURES", use_selected_to_active=False, save_mode="INTERNAL",
                uv_layer=uv_layer)
        finally:
            cycles.samples = samples
        if "FINISHED" not in result:
            raise RuntimeError(f"coverage bake of {obj.name!r} did not finish: {result}")
        cover = np.empty(w * h * 4, dtype=np.float32)
        image.pixels.foreach_get(cover)
        pixels[..., 3] = cover.reshape(h, w, 4)[..., 3]
        return pixels, dt
    finally:
        for tree, node, prev_active, prev_select in reversed(added_nodes):
            tree.nodes.remove(node)
            tree.nodes.active = prev_active
            for nd, sel in prev_select:
                nd.select = sel
        for i in temp_slots:
            obj.material_slots[i].material = None
        if added_slot:
            obj.data.materials.pop(index=len(obj.data.materials) - 1)
        if temp_mat is not None:
            bpy.data.materials.remove(temp_mat)
        bpy.data.images.remove(image)


def _default_material(bpy):
    """Stand-in for an empty slot: Cycles' default surface (grey 0.8 diffuse)."""
    mat = bpy.data.materials.new("cycles_ref_default")
    tree = mat.node_tree
    for node in list(tree.nodes):
        tree.nodes.remove(node)
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    diffuse = tree.nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (0.8, 0.8, 0.8, 1.0)
    tree.links.new(diffuse.outputs["BSDF"], out.inputs["Surface"])
    return mat


def _stack(x) -> np.ndarray:
    """An (..., 4) array, or a mapping of them, as one (n, 4) float64 array."""
    if isinstance(x, Mapping):
        return np.concatenate([_stack(x[k]) for k in sorted(x)], axis=0)
    a = np.asarray(x, dtype=np.float64)
    if a.shape[-1] not in (3, 4):
        raise ValueError(f"last axis must be RGB or RGBA, got shape {a.shape}")
    if a.shape[-1] == 3:
        a = np.concatenate([a, np.ones(a.shape[:-1] + (1,))], axis=-1)
    return a.reshape(-1, 4)


def relative_rmse(ours, ref_a, ref_b, mask=None) -> dict:
    """Noise-aware relative RMSE of ``ours`` against two independent Cycles bakes.

    With ``ref = (a + b) / 2`` (a, b: the two bakes, different seeds) the per-texel noise
    variance of ``ref`` is estimated without bias by ``v = (a - b)**2 / 4`` (E[v] = Var(ref) when
    a and b are independent with equal variance). Over the N covered texels (alpha == 1 in
    ``ours``, ``a`` and ``b``, and ``mask`` if given) and the 3 RGB channels::

        err2          = mean((ours - ref)**2 - v)          (unbiased for mean((ours - truth)**2))
        rmse          = sqrt(max(err2, 0))
        relative_rmse = rmse / sqrt(mean(ref**2))

    (``truth`` = the noise-free Cycles result.) When ``ours`` is itself noisy, ``err2`` estimates
    its bias**2 + its own variance. ``err2_stderr`` tells how well ``err2`` itself is known: the
    correction resolves errors well below the reference noise only given many texels.

    Pooled over objects, bright texels dominate both sums: on the Cornell box the light's texels
    (L ~ 17 against ~0.1 elsewhere) decide the pooled result. Compare per object, or pass a
    ``mask`` that leaves the emitters out.

    Parameters
    ----------
    ours, ref_a, ref_b : (..., 4) or (..., 3) float, or mapping name -> such arrays
        Same shapes; mappings (e.g. one image per object) are pooled over their common keys'
        texels (sorted by key). RGB-only inputs count as covered everywhere.
    mask : (...) bool or mapping, optional
        Extra texel mask (True = compare).

    Returns
    -------
    dict with
        ``relative_rmse`` : noise-corrected relative RMSE (the statistic above);
        ``rmse`` : noise-corrected RMSE, sqrt(max(err2, 0));
        ``err2`` : the unclipped estimate; ``err2_stderr`` : its standard error (from the
        spread of the per-texel, channel-averaged terms; texels treated as independent);
        ``raw_rmse`` / ``raw_relative_rmse`` : sqrt(mean((ours - ref)**2)), uncorrected;
        ``ref_noise`` : sqrt(mean(v)), the RMS noise of the averaged reference;
        ``ref_noise_relative`` : ref_noise / sqrt(mean(ref**2));
        ``ref_rms`` : sqrt(mean(ref**2)); ``n_texels`` : number of covered texels compared.
    """
    if isinstance(ours, Mapping):
        keys = sorted(set(ours) & set(ref_a) & set(ref_b))
        ours = {k: ours[k] for k in keys}
        ref_a = {k: ref_a[k] for k in keys}
        ref_b = {k: ref_b[k] for k in keys}
        if mask is not None:
            mask = {k: mask[k] for k in keys}
    o, a, b = _stack(ours), _stack(ref_a), _stack(ref_b)
    if not (o.shape == a.shape == b.shape):
        raise ValueError(f"shapes differ: {o.shape}, {a.shape}, {b.shape}")
    covered = (o[:, 3] >= 1.0 - 1e-6) & (a[:, 3] >= 1.0 - 1e-6) & (b[:, 3] >= 1.0 - 1e-6)
    if mask is not None:
        if isinstance(mask, Mapping):
            m = np.concatenate([np.asarray(mask[k], bool).reshape(-1) for k in sorted(mask)])
        else:
            m = np.asarray(mask, bool).reshape(-1)
        covered &= m
    n = int(covered.sum())
    if n == 0:
        raise ValueError("no covered texels to compare")
    o, a, b = o[covered, :3], a[covered, :3], b[covered, :3]
    ref = 0.5 * (a + b)
    var = 0.25 * (a - b) ** 2
    d2 = (o - ref) ** 2
    # per texel (channels averaged: RGB noise is correlated, grey surfaces have R = G = B)
    per = (d2 - var).mean(axis=1)
    err2 = float(per.mean())
    err2_stderr = float(per.std(ddof=1) / np.sqrt(n)) if n > 1 else float("inf")
    ref_rms = float(np.sqrt(np.mean(ref**2)))
    rmse = float(np.sqrt(max(err2, 0.0)))
    raw = float(np.sqrt(d2.mean()))
    noise = float(np.sqrt(var.mean()))
    inv = 1.0 / ref_rms if ref_rms > 0 else float("inf")
    return {
        "relative_rmse": rmse * inv,
        "rmse": rmse,
        "err2": err2,
        "err2_stderr": err2_stderr,
        "raw_rmse": raw,
        "raw_relative_rmse": raw * inv,
        "ref_noise": noise,
        "ref_noise_relative": noise * inv,
        "ref_rms": ref_rms,
        "n_texels": n,
    }
