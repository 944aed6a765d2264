"""The ambient-occlusion maps (``--ao``) against Cycles' own AO bake on the same UVs."""

from __future__ import annotations

import json
import os

import bpy
import numpy as np
from radiosity_baker.addon import cli

from ..support.cycles_ref import bake_cycles, relative_rmse
from .conftest import REPO, load_script

CORNELL = str(REPO / "sample_blends" / "cornell_box.blend")


def _png(path):
    img = bpy.data.images.load(path, check_existing=False)
    w, h = img.size
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)  # the stored bytes / 255 (8-bit, no colour conversion)
    bpy.data.images.remove(img)
    return px.reshape(h, w, 4)


def test_cornell_ao_matches_cycles_ao_bake(addon, tmp_path):
    """Cycles' AO bake (distance: the world's AO distance, set to 0.5 m) twice on the
    output copy's Lightmap UVs against ``--ao --ao-distance 0.5``: noise-corrected relative
    RMSE per object, texels inside geometry (under the blocks) left out."""
    res = 32
    assert cli.main(["bake", CORNELL, "--out", str(tmp_path), "--ao", "--ao-distance", "0.5",
                     "--resolution", str(res), "-q"]) == 0
    d = tmp_path / "cornell_box"
    report = json.loads((d / "report.json").read_text())
    assert report["ambient_occlusion"]["distance"] == 0.5
    bpy.ops.wm.open_mainfile(filepath=str(d / "cornell_box.blend"))
    scene = bpy.context.scene
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
    scene.world.light_settings.distance = 0.5
    names = sorted(report["objects"])
    res_of = {n: (res, res) for n in names}
    speed = load_script("speed_for_ao", REPO / "bench" / "speed.py")
    emitting, hidden, _ = speed.baker_masks(names, res_of)
    a, _ = bake_cycles(names, 256, 1, res_of, bake_type="AO")
    b, _ = bake_cycles(names, 256, 2, res_of, bake_type="AO")
    errors = {}
    for n in names:
        ours = _png(os.path.join(d, report["objects"][n]["ao"]))
        ours[..., 3] = (ours[..., 3] > 0.5).astype(np.float32)
        keep = ~hidden[n] & ~emitting[n]
        err = relative_rmse(ours, a[n], b[n], mask=keep)
        errors[n] = (err["relative_rmse"], err["ref_noise_relative"])
    print({k: tuple(round(100 * x, 2) for x in v) for k, v in errors.items()})
    # measured (576 rays, interleaved over the footprint): 0.8-1.9 % per object, 1.3 % on
    # average (the centre alone with 128 rays: 2.0-5.4 %: Cycles jitters over the texel)
    for n, (e, noise) in errors.items():
        assert e < 0.025, (n, e, noise)
    assert np.mean([e for e, _ in errors.values()]) < 0.016
