"""Build the real-scene corpus (.blend files) from fetched snapshots of public repositories.

Usage::

    .venv/bin/python bench/real_scenes.py --snapshots DIR [--out bench/real_scenes]
        [--scenes zdm2 truck_town]

``DIR`` holds the bare git directories of the source repositories as the workplace's fetch
brings them (``DIR/<owner>+<name>/repo``, e.g. ``/work/.mirror``); a plain clone of the
repository works as well (``--snapshots`` then points at a folder with ``<owner>+<name>``
holding the clone's ``.git``). Nothing of the scenes is committed: the files are read from the
snapshot at the commit given in :data:`SCENES`, copied into ``<out>/src/<scene>/`` and
imported with Blender's own importers (``bpy.ops.wm.obj_import``,
``bpy.ops.import_scene.gltf``). Nothing in the data is edited by hand. What the builder does
on top, the same for every scene:

* **Scale**: the importer's scale factor :data:`SCENES` gives, so the scene is in metres as a
  user would have it (Cube 2 maps: 1 unit = 0.125 m, the engine's player eye height of 14
  units being 1.75 m), applied to the mesh data. A source of unknown units (``scale=None``:
  Sponza, whose OBJ copies come in centimetres or metres) is taken as centimetres if its
  longest horizontal extent is over 300 units, else as metres (:func:`auto_scale`); the
  manifest records the scale used.
* **Missing textures**: an Image Texture node whose file the snapshot does not hold (the
  Cube 2 maps reference the game's texture packages, which are not in the repository) is
  removed, so the surface shows the material's own base colour (what the MTL ``Kd`` gave,
  else the importer's default) instead of Cycles' magenta "missing image" colour. Each
  removed texture is listed in the manifest. Images that exist are packed into the .blend.
* A camera above a corner looking at the middle (for preview pictures only).
* Two variants per scene, ``<scene>_sun.blend`` and ``<scene>_emissive.blend``:

  - **sun + sky**: one Sun light (strength :data:`SUN_STRENGTH` W/m^2, angle 0.53 deg,
    elevation 50 deg, azimuth 30 deg) and a uniform world colour :data:`SKY_COLOUR`;
  - **emissive-only**: black world, no lights, and up to 9 emissive panels (1 m x 1 m,
    facing down, Emission strength :data:`PANEL_STRENGTH`): on a 3 x 3 grid over the middle
    60 % of the ground plan of where the triangles are (2nd to 98th percentile of their
    centroids, so a huge ground plane around a level does not spread the grid), a ray
    straight down from above the scene finds the surface below; the panel hangs
    ``min(2.5 m, half the free height above it)`` over it (skipped where that is under
    0.8 m or the surface is not facing up).

Writes ``<out>/<scene>_sun.blend``, ``<out>/<scene>_emissive.blend`` and
``<out>/manifest.json`` (source repository, commit, paths, licence, and per .blend the
triangles, meshes, materials, images, surface area in m^2 and the removed textures).
``<out>`` is git-ignored.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import urllib.parse
from dataclasses import asdict, dataclass, field

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "real_scenes")

SUN_STRENGTH = 3.0
SUN_ELEVATION, SUN_AZIMUTH = 50.0, 30.0
SKY_COLOUR = (0.35, 0.45, 0.60)
PANEL_STRENGTH = 20.0
PANEL_COLOUR = (1.0, 0.9, 0.8)
PANEL_SIZE = 1.0
VARIANTS = ("sun", "emissive")


@dataclass(frozen=True)
class Source:
    """Where a corpus scene comes from and how it is imported."""

    repo: str  # owner/name on GitHub
    commit: str
    path: str  # the model file inside the repository
    licence: str
    kind: str  # "obj" or "gltf"
    scale: float | None  # importer scale to metres; None: 0.01 if over 300 units long, else 1
    note: str = ""
    extra: tuple = field(default_factory=tuple)  # further files to copy (licence texts)


SCENES = {
    "zdm2": Source(
        repo="Calinou/game-maps-obj",
        commit="7f91695db71f109a29f83c8d09ae018bebb79e2f",
        path="sauerbraten/zdm2.obj",
        licence="CC BY 4.0 (sauerbraten/zdm2.txt: map by the Cube 2: Sauerbraten mappers, "
                "lights by Chaseter)",
        kind="obj",
        scale=0.125,
        note="Cube 2: Sauerbraten deathmatch map, exported with /writeobj; its textures "
             "are the game's and not in the repository",
        extra=("sauerbraten/zdm2.txt", "README.md"),
    ),
    "sponza": Source(
        repo="keijiro/DabrovicSponza",
        commit="366f16584d3e5c6a84d94dfa4c9ac19673030388",
        path="Packages/jp.keijiro.dabrovic-sponza/DabrovicSponza/sponza.obj",
        licence="no explicit licence from the author (Marko Dabrovic, 2002); free for "
                "non-commercial use with attribution, McGuire's refined model CC BY-NC "
                "(the repository's README and copyright.txt)",
        kind="obj",
        scale=None,
        note="Dabrovic's Sponza atrium (McGuire's refined OBJ, 18 textured materials); "
             "sponza.obj is 4 MiB or more, so a fetched snapshot lacks it: this scene "
             "needs a full clone of the repository",
        extra=("LICENSE", "Packages/jp.keijiro.dabrovic-sponza/DabrovicSponza/copyright.txt",
               "Packages/jp.keijiro.dabrovic-sponza/README.md"),
    ),
    "truck_town": Source(
        repo="godotengine/godot-demo-projects",
        commit="cae8dc567a56d3e7936f171bcb85f0ccb9634ad0",
        path="3d/truck_town/town/model/town_model.gltf",
        licence="MIT (LICENSE.md of godotengine/godot-demo-projects)",
        kind="gltf",
        scale=1.0,
        note="the Truck Town demo's town (roads, buildings, terrain), textured (cement, "
             "grass; WebP)",
        extra=("LICENSE.md", "3d/truck_town/README.md"),
    ),
}


class BuildError(Exception):
    """A scene could not be built; the message says why."""


# --------------------------------------------------------------------------------------------
# snapshot access (no bpy)


def git_dir(snapshots: str, repo: str) -> str:
    """The git directory of ``repo`` under ``snapshots`` (a fetched bare one or a clone)."""
    base = os.path.join(snapshots, repo.replace("/", "+"))
    for cand in (os.path.join(base, "repo"), os.path.join(base, ".git"), base):
        if os.path.isfile(os.path.join(cand, "HEAD")):
            return cand
    raise BuildError(f"no snapshot of {repo} under {snapshots} (looked for {base}/repo)")


def git_blob(gdir: str, commit: str, path: str) -> bytes | None:
    """The file ``path`` at ``commit``, or None if the snapshot does not hold it."""
    proc = subprocess.run(["git", "--git-dir", gdir, "cat-file", "blob", f"{commit}:{path}"],
                          capture_output=True)
    return proc.stdout if proc.returncode == 0 else None


def referenced_files(kind: str, text: bytes, base: str, gdir: str, commit: str) -> list[str]:
    """Repository paths the model file refers to (MTL libraries and their maps, glTF buffers
    and images), relative to the model's folder ``base``."""
    out = []

    def add(rel):
        rel = rel.replace("\\", "/")
        out.append(os.path.normpath(os.path.join(base, rel)).replace(os.sep, "/"))

    if kind == "obj":
        for line in text.decode("utf-8", "replace").splitlines():
            if line.startswith("mtllib "):
                lib = line.split(None, 1)[1].strip()
                add(lib)
                data = git_blob(gdir, commit, out[-1]) or b""
                for ml in data.decode("utf-8", "replace").splitlines():
                    parts = ml.split()
                    if parts and parts[0].lower().startswith("map_") and len(parts) > 1:
                        add(parts[-1])
    elif kind == "gltf":
        doc = json.loads(text)
        for item in doc.get("buffers", []) + doc.get("images", []):
            uri = item.get("uri")
            if uri and not uri.startswith("data:"):
                add(urllib.parse.unquote(uri))
    else:
        raise BuildError(f"unknown kind {kind!r}")
    return out


def extract(name: str, src: Source, snapshots: str, dest: str) -> dict:
    """Copy the model and every file it refers to from the snapshot into ``dest`` (keeping
    the repository's relative layout); returns the local model path and the missing files."""
    gdir = git_dir(snapshots, src.repo)
    model = git_blob(gdir, src.commit, src.path)
    if model is None:
        raise BuildError(f"{src.repo}@{src.commit[:10]} has no {src.path} (files of 4 MiB and "
                         "more are not in fetched snapshots)")
    files = {src.path: model}
    missing = []
    for rel in referenced_files(src.kind, model, os.path.dirname(src.path), gdir, src.commit):
        data = git_blob(gdir, src.commit, rel)
        if data is None:
            missing.append(rel)
        else:
            files[rel] = data
    for rel in src.extra:
        data = git_blob(gdir, src.commit, rel)
        if data is not None:
            files[rel] = data
    for rel, data in files.items():
        path = os.path.join(dest, rel)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "wb") as f:
            f.write(data)
    return {"model": os.path.join(dest, src.path), "missing": sorted(set(missing)),
            "copied": sorted(files)}


# --------------------------------------------------------------------------------------------
# building (bpy; one child process per .blend)


def auto_scale(lo, hi) -> float:
    """Units to metres for a model of unknown units: centimetres (0.01) if its longest
    horizontal extent is over 300 units, else metres (1)."""
    return 0.01 if max(hi[0] - lo[0], hi[1] - lo[1]) > 300.0 else 1.0


def _import(model: str, kind: str, scale: float | None):
    """Import ``model``; returns its mesh objects and the scale used."""
    import bpy

    before = set(bpy.data.objects)
    if kind == "obj":
        bpy.ops.wm.obj_import(filepath=model, global_scale=1.0 if scale is None else scale)
    else:
        bpy.ops.import_scene.gltf(filepath=model)
    new = [ob for ob in bpy.data.objects if ob not in before]
    meshes = [ob for ob in new if ob.type == "MESH"]
    if not meshes:
        raise BuildError(f"{model}: the importer made no mesh")
    # keep meshes only (glTF may bring cameras / empties; the parents' transforms are applied)
    bpy.ops.object.select_all(action="DESELECT")
    for ob in meshes:
        ob.select_set(True)
    bpy.context.view_layer.objects.active = meshes[0]
    bpy.ops.object.parent_clear(type="CLEAR_KEEP_TRANSFORM")
    for ob in new:
        if ob.type != "MESH":
            bpy.data.objects.remove(ob)
    applied = 1.0 if kind == "obj" else scale  # OBJ: the importer applied it
    if scale is None:
        bpy.context.view_layer.update()
        lo, hi = _world_bounds(meshes)
        scale = applied = auto_scale(lo, hi)
    if applied is not None and applied != 1.0:
        for ob in meshes:
            ob.scale = [s * applied for s in ob.scale]
            ob.location = [c * applied for c in ob.location]
    # make multi-user meshes (glTF instancing) single-user so transforms can be applied
    bpy.ops.object.make_single_user(object=True, obdata=True)
    bpy.ops.object.transform_apply(location=False, rotation=True, scale=True)
    return meshes, scale


def _world_bounds(meshes):
    import numpy as np

    pts = []
    for ob in meshes:
        m = np.array(ob.matrix_world)
        for corner in ob.bound_box:
            pts.append((m @ np.array([*corner, 1.0]))[:3])
    pts = np.array(pts)
    return pts.min(axis=0), pts.max(axis=0)


def _drop_missing_textures() -> list[str]:
    """Remove Image Texture nodes whose image file is missing; returns the image paths."""
    import bpy

    removed = set()
    for mat in bpy.data.materials:
        if not mat.use_nodes:
            continue
        nodes = mat.node_tree.nodes
        for node in list(nodes):
            if node.type != "TEX_IMAGE" or node.image is None:
                continue
            img = node.image
            path = bpy.path.abspath(img.filepath)
            if img.packed_file is None and not os.path.isfile(path):
                removed.add(img.filepath)
                nodes.remove(node)
    for img in list(bpy.data.images):
        if img.users == 0:
            bpy.data.images.remove(img)
    return sorted(removed)


def _world(colour):
    import bpy

    world = bpy.data.worlds.new("World")
    world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
    bg.inputs["Color"].default_value = (*colour, 1.0)
    bg.inputs["Strength"].default_value = 1.0
    world.color = colour
    bpy.context.scene.world = world


def _add_sun():
    import bpy

    data = bpy.data.lights.new("Sun", "SUN")
    data.energy = SUN_STRENGTH
    data.angle = math.radians(0.53)
    ob = bpy.data.objects.new("Sun", data)
    ob.rotation_euler = (math.radians(90.0 - SUN_ELEVATION), 0.0, math.radians(SUN_AZIMUTH))
    bpy.context.scene.collection.objects.link(ob)


def scene_bounds(meshes):
    import numpy as np

    pts = []
    for ob in meshes:
        n = len(ob.data.vertices)
        co = np.empty(3 * n)
        ob.data.vertices.foreach_get("co", co)
        pts.append(co.reshape(-1, 3))
    pts = np.concatenate(pts)
    return pts.min(axis=0), pts.max(axis=0)


def content_bounds(meshes, q: float = 2.0):
    """The ``q``-th and ``100 - q``-th percentiles of the triangle centroids (x, y, z): the
    extent of where the geometry is, not of a few huge ground triangles around it."""
    import numpy as np

    cents = []
    for ob in meshes:
        me = ob.data
        me.calc_loop_triangles()
        n = len(me.loop_triangles)
        if not n:
            continue
        tv = np.empty(3 * n, dtype=np.int64)
        me.loop_triangles.foreach_get("vertices", tv)
        co = np.empty(3 * len(me.vertices))
        me.vertices.foreach_get("co", co)
        cents.append(co.reshape(-1, 3)[tv.reshape(-1, 3)].mean(axis=1))
    cents = np.concatenate(cents)
    return np.percentile(cents, q, axis=0), np.percentile(cents, 100.0 - q, axis=0)


def panel_positions(ray_cast, lo, hi, top: float | None = None) -> list[tuple]:
    """Centres of the emissive panels: 3 x 3 grid over the middle 60 % of the box ``lo`` -
    ``hi``'s ground plan, each over the surface a ray down from ``top`` finds.

    ``ray_cast(origin, direction)`` -> (hit, location, normal) as ``scene.ray_cast`` gives.
    """
    out = []
    top = hi[2] + 1.0 if top is None else top
    for fx in (0.2, 0.5, 0.8):
        for fy in (0.2, 0.5, 0.8):
            x = lo[0] + fx * (hi[0] - lo[0])
            y = lo[1] + fy * (hi[1] - lo[1])
            hit, loc, nor = ray_cast((x, y, top), (0.0, 0.0, -1.0))
            if not hit or nor[2] < 0.5:
                continue
            up_hit, up_loc, _ = ray_cast((x, y, loc[2] + 1e-3), (0.0, 0.0, 1.0))
            free = (up_loc[2] - loc[2]) if up_hit else math.inf
            h = min(2.5, 0.5 * free)
            if h < 0.8:
                continue
            out.append((x, y, loc[2] + h))
    return out


def _add_panels(meshes) -> int:
    import bpy

    lo, hi = content_bounds(meshes)
    top = scene_bounds(meshes)[1][2] + 1.0
    deps = bpy.context.evaluated_depsgraph_get()
    scene = bpy.context.scene

    def cast(origin, direction):
        hit, loc, nor, *_ = scene.ray_cast(deps, origin, direction)
        return hit, tuple(loc), tuple(nor)

    centres = panel_positions(cast, lo, hi, top)
    if len(centres) < 3:
        raise BuildError(f"only {len(centres)} emissive panels found room (need 3)")
    mat = bpy.data.materials.new("Panel Emission")
    mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*PANEL_COLOUR, 1.0)
    em.inputs["Strength"].default_value = PANEL_STRENGTH
    outn = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(em.outputs["Emission"], outn.inputs["Surface"])
    s = 0.5 * PANEL_SIZE
    for i, (x, y, z) in enumerate(centres):
        me = bpy.data.meshes.new(f"Panel_{i}")
        # counter-clockwise seen from below: the normal points down
        me.from_pydata([(x - s, y - s, z), (x - s, y + s, z), (x + s, y + s, z),
                        (x + s, y - s, z)], [], [(0, 1, 2, 3)])
        me.materials.append(mat)
        ob = bpy.data.objects.new(f"Panel_{i}", me)
        scene.collection.objects.link(ob)
    return len(centres)


def _add_camera(meshes):
    """A camera above one corner of the scene looking at its middle (for preview pictures;
    it does not change a bake)."""
    import bpy
    from mathutils import Vector

    lo, hi = scene_bounds(meshes)
    lo, hi = Vector(lo), Vector(hi)
    centre = 0.5 * (lo + hi)
    size = hi - lo
    eye = centre + Vector((0.45 * size.x, -0.55 * size.y, 0.9 * size.z + 0.1 * size.length))
    data = bpy.data.cameras.new("Camera")
    data.lens = 28.0
    data.clip_end = 10.0 * size.length
    ob = bpy.data.objects.new("Camera", data)
    ob.location = eye
    ob.rotation_euler = (centre - eye).to_track_quat("-Z", "Y").to_euler()
    bpy.context.scene.collection.objects.link(ob)
    bpy.context.scene.camera = ob


def stats() -> dict:
    """Triangles, meshes, materials, images and surface area (m^2) of the open file's meshes."""
    import bpy
    import numpy as np

    tris, area, meshes = 0, 0.0, 0
    mats = set()
    for ob in bpy.context.scene.objects:
        if ob.type != "MESH":
            continue
        meshes += 1
        me = ob.data
        me.calc_loop_triangles()
        n = len(me.loop_triangles)
        tris += n
        if n:
            a = np.empty(n)
            me.loop_triangles.foreach_get("area", a)
            area += float(a.sum())  # transforms are applied (panels: identity)
        mats.update(m.name for m in me.materials if m is not None)
    return {"triangles": tris, "meshes": meshes, "materials": len(mats),
            "images": len([i for i in bpy.data.images if i.source == "FILE"]),
            "area_m2": area}


def build_blend(model: str, kind: str, scale: float, variant: str, path: str) -> dict:
    """Import ``model`` into an empty file, add the ``variant``'s light, save ``path``."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    meshes, scale = _import(model, kind, scale)
    removed = _drop_missing_textures()
    base = stats()
    _add_camera(meshes)
    if variant == "sun":
        _world(SKY_COLOUR)
        _add_sun()
        panels = 0
    elif variant == "emissive":
        _world((0.0, 0.0, 0.0))
        panels = _add_panels(meshes)
    else:
        raise BuildError(f"unknown variant {variant!r}")
    if bpy.data.images:
        bpy.ops.file.pack_all()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    if os.path.exists(path):
        os.remove(path)  # no .blend1 backup
    bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(path), compress=True)
    return {"variant": variant, "blend": os.path.basename(path), "panels": panels,
            "scale": scale,
            "removed_textures": removed, **base}


def _build_worker(argv) -> int:
    model, kind, scale, variant, path = argv
    info = build_blend(model, kind, None if scale == "None" else float(scale), variant, path)
    print("RESULT " + json.dumps(info), flush=True)
    return 0


def build_scene(name: str, src: Source, snapshots: str, out: str, timeout: float = 900) -> dict:
    """Extract ``name`` from its snapshot and build both variants (a child process each)."""
    local = extract(name, src, snapshots, os.path.join(out, "src", name))
    entry = {"source": asdict(src), "missing_files": local["missing"],
             "copied_files": local["copied"], "variants": {}}
    for variant in VARIANTS:
        path = os.path.join(out, f"{name}_{variant}.blend")
        cmd = [sys.executable, os.path.abspath(__file__), "_build", local["model"], src.kind,
               repr(src.scale), variant, path]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        lines = [ln[7:] for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
        if proc.returncode != 0 or not lines:
            tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
            raise BuildError(f"{name} {variant}: build failed: {tail}")
        entry["variants"][variant] = json.loads(lines[-1])
    return entry


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "_build":
        return _build_worker(argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--snapshots", required=True,
                    help="folder of fetched snapshots (<owner>+<name>/repo), e.g. /work/.mirror")
    ap.add_argument("--out", default=OUT)
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    manifest_path = os.path.join(args.out, "manifest.json")
    manifest = {}
    if os.path.exists(manifest_path):
        with open(manifest_path) as f:
            manifest = json.load(f)
    status = 0
    for name in args.scenes:
        try:
            manifest[name] = build_scene(name, SCENES[name], args.snapshots, args.out)
        except (BuildError, subprocess.TimeoutExpired) as e:
            print(f"{name}: {e}", file=sys.stderr)
            manifest[name] = {"source": asdict(SCENES[name]), "error": str(e)}
            with open(manifest_path, "w") as f:
                json.dump(manifest, f, indent=1)
            status = 1
            continue
        for v, info in manifest[name]["variants"].items():
            print(f"{name} {v}: {info['triangles']:,} triangles, {info['meshes']} meshes, "
                  f"{info['materials']} materials, {info['images']} images, "
                  f"{info['area_m2']:,.0f} m^2, {info['panels']} panels, "
                  f"{len(info['removed_textures'])} missing textures removed -> {info['blend']}")
        with open(manifest_path, "w") as f:
            json.dump(manifest, f, indent=1)
    return status


if __name__ == "__main__":
    sys.exit(main())
