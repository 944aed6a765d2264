"""A .blend baked with Radiosity Baker and with Cycles on the same Lightmap UVs, and the
error (:func:`compare`; the command line: ``bench/compare_cycles.py``).

Our bake goes through the add-on pipeline (``addon.pipeline.bake_scene``) inside this process;
Cycles then bakes the COMBINED pass twice (seeds 1 and 2) onto the same ``Lightmap`` UV layer,
and :func:`cycles_ref.relative_rmse` gives the noise-corrected relative RMSE per object and
pooled over all objects with the emitting texels left out (the light's texels are ~100x
brighter than the rest and would decide a pooled figure on their own), and so are texels
our baker found enclosed by geometry (never visible; ours fills them from their visible
neighbours so filtering does not darken contact edges).
"""

from __future__ import annotations

import hashlib
import os
import time

import bpy
import numpy as np
import radiosity_baker
from radiosity_baker.addon import pipeline

from . import cycles_ref


def image_array(image) -> np.ndarray:
    """(h, w, 4) float32 pixels of a Blender image, y = 0 the bottom row."""
    w, h = image.size
    buf = np.empty(w * h * 4, dtype=np.float32)
    image.pixels.foreach_get(buf)
    return buf.reshape(h, w, 4)


# the Cycles bakes, by UVs, samples and seed (bench/out is not committed)
CACHE = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(
    __file__)))), "bench", "out", "cycles_cache")


def _uv_hash(names) -> str:
    """Hash of the Lightmap UVs and world matrices of the named objects (the cache key)."""
    h = hashlib.sha256()
    for name in sorted(names):
        ob = bpy.data.objects[name]
        h.update(name.encode())
        h.update(np.array(ob.matrix_world, dtype=np.float64).tobytes())
        layer = ob.data.uv_layers["Lightmap"]
        buf = np.empty(2 * len(layer.uv), dtype=np.float32)
        layer.uv.foreach_get("vector", buf)
        h.update(buf.tobytes())
    return h.hexdigest()[:16]


def cached_cycles(names, samples, seed, res_of, scene_key: str = ""):
    """:func:`cycles_ref.bake_cycles`, cached on disk.

    The key covers the UVs and object matrices, resolution, samples, seed and ``scene_key``
    (pass a hash of everything else that changes the picture: the .blend file's bytes).
    """
    key = (f"v{cycles_ref.REFERENCE_VERSION}_{scene_key}{_uv_hash(names)}_{samples}_{seed}_"
           + "_".join(f"{w}x{h}" for _, (w, h) in sorted(res_of.items())))
    path = os.path.join(CACHE, key + ".npz")
    if os.path.exists(path):
        data = np.load(path)
        return {n: data[n] for n in names}, float(data["__seconds__"])
    imgs, secs = cycles_ref.bake_cycles(names, samples, seed, res_of)
    os.makedirs(CACHE, exist_ok=True)
    np.savez_compressed(path, __seconds__=secs, **imgs)
    return imgs, secs


def relative_rmse_or_empty(ours, ref_a, ref_b, mask=None) -> dict:
    """:func:`cycles_ref.relative_rmse`, but an object with no texel left to compare (an
    object that is all emission: the emissive sphere, the line emitter) gets ``n_texels = 0``
    and NaN figures instead of an error."""
    try:
        return cycles_ref.relative_rmse(ours, ref_a, ref_b, mask)
    except ValueError as exc:
        if "no covered texels" not in str(exc):
            raise
        keys = ("relative_rmse", "rmse", "err2", "err2_stderr", "raw_rmse",
                "raw_relative_rmse", "ref_noise", "ref_noise_relative", "ref_rms")
        return {k: float("nan") for k in keys} | {"n_texels": 0}


def compare(
    blend: str, resolution: int, preset: str, samples: int, seeds=(1, 2), cache: bool = True
) -> dict:
    """Bake ``blend`` both ways; return per-object and pooled error figures and timings."""
    with open(blend, "rb") as f:
        scene_key = hashlib.sha256(f.read()).hexdigest()[:12] + "_"
    bpy.ops.wm.open_mainfile(filepath=os.path.abspath(blend))
    if not hasattr(bpy.types.Scene, "radiosity"):
        radiosity_baker.register()
    scene = bpy.context.scene
    scene.radiosity.preset = preset
    scene.radiosity.resolution_mode = "FIXED"
    scene.radiosity.resolution = resolution
    t0 = time.perf_counter()
    result, images, report = pipeline.bake_scene(scene, bpy.context.evaluated_depsgraph_get())
    ours_time = time.perf_counter() - t0
    ours = {name: image_array(img) for name, img in images.items()}
    hidden = {result.object_names[i]: m for i, m in result.hidden.items()}
    emitting = {result.object_names[i]: m for i, m in result.emitting.items()}
    coincident = {result.object_names[i]: m for i, m in result.coincident.items()}
    res_of = {name: (a.shape[1], a.shape[0]) for name, a in ours.items()}
    refs, cycles_time = [], []
    for seed in seeds:
        if cache:
            imgs, secs = cached_cycles(list(ours), samples, seed, res_of, scene_key)
        else:
            imgs, secs = cycles_ref.bake_cycles(list(ours), samples, seed, res_of)
        refs.append(imgs)
        cycles_time.append(secs)
    a, b = refs
    # leave out emitting texels (sampled on an emissive triangle: the emission is copied, not
    # computed) and texels enclosed by geometry (the floor under a block: never visible; ours
    # fills them from their visible neighbours on purpose) and texels on coincident faces
    # (z-fighting: Cycles' value is its ray tie-break)
    emit_mask = {}
    for name in ours:
        emit_mask[name] = ~emitting.get(name, False) & ~hidden.get(name, False)
        if name in coincident:
            emit_mask[name] = emit_mask[name] & ~coincident[name]
    per_object = {
        name: relative_rmse_or_empty(ours[name], a[name], b[name], emit_mask[name])
        for name in sorted(ours)
    }
    pooled = cycles_ref.relative_rmse(ours, a, b, emit_mask)
    mean_ratio = {}
    for name in sorted(ours):
        cov = (ours[name][..., 3] == 1) & (a[name][..., 3] == 1) & (b[name][..., 3] == 1)
        cov &= emit_mask[name]
        if not cov.any():  # an emitter: nothing computed to compare
            mean_ratio[name] = [float("nan")] * 3
            continue
        ref = 0.5 * (a[name][cov, :3] + b[name][cov, :3])
        mean_ratio[name] = (ours[name][cov, :3].mean(axis=0) / ref.mean(axis=0)).tolist()
    return {
        "blend": blend,
        "resolution": resolution,
        "preset": preset,
        "cycles_samples": samples,
        "ours_seconds": ours_time,
        "cycles_seconds_per_bake": cycles_time,
        "pooled": pooled,
        "per_object": per_object,
        "mean_ratio": mean_ratio,
        "masks": emit_mask,
        "report": {
            k: report.get(k) for k in ("timings", "rays", "patches", "solver", "energy", "texels")
        },
    }
