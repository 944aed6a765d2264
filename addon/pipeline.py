"""One bake of a Blender scene, shared by the operator and the command line.

A bake runs in three stages so the operator can keep Blender responsive:

1. :func:`prepare_bake` (main thread): checks, Lightmap UVs, the scene read into a core
   :class:`Scene` of plain arrays;
2. :func:`run_core` (any thread): the core bake, pure numpy, never touching bpy;
3. :func:`finish_bake` (main thread): images written, the report assembled.

:func:`rollback_bake` undoes stage 1 after a failure or a cancel. :func:`bake_scene` chains the
three synchronously; :class:`BakeJob` runs stage 2 on a worker thread for the modal operator.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field

import bpy

# Inside Blender this package is ``bl_ext.<repo>.radiosity_baker``: only relative imports work.
from ..core.model.errors import InputError
from ..core.model.progress import Progress, eta_seconds
from ..core.model.report import BakeResult
from ..core.model.settings import BakeSettings, preset
from . import paths, preview
from .blender.gltf import GLTF_ENCODING, LIGHTMAP_TEXCOORD, export_glb, gltf_lightmaps
from .blender.images import (
    SH_LAYERS,
    check_atlas,
    output_options,
    write_ao,
    write_directional,
    write_images,
)
from .blender.scene import default_bake_objects, linked_mesh_objects, read_scene
from .blender.uvs import (
    ensure_lightmap_uvs,
    lightmap_sizing,
    restore_lightmap_uvs,
    snapshot_lightmap_uvs,
)

SH_DECODE = ("E(n) / pi = 0.282095 L00 + 0.325735 (L1x n_x + L1y n_y + L1z n_z), n the unit "
             "normal in Blender's world axes (glTF: x, z, -y)")
"""The report's one-line decode of the directional lightmaps (core.texels.directional)."""


def settings_from_props(props):
    """:class:`BakeSettings` from ``scene.radiosity``."""
    # The property is float32: round so 1e-4 stays 1e-4 in reports.
    overrides = dict(mode=props.mode, tolerance=float(f"{props.tolerance:.6g}"))
    threads = int(getattr(props, "threads", 0) or 0)
    if threads > 0:  # 0: the core's default
        overrides["threads"] = threads
    overrides["seed"] = int(getattr(props, "seed", 0) or 0)
    budget = float(getattr(props, "memory_budget_gib", 0.0) or 0.0)
    if budget > 0:  # 0: the core's default, half of the free memory
        overrides["memory_budget"] = int(round(budget * 1024**3))
    overrides["solver"] = str(getattr(props, "solver", "AUTO")).lower()
    return preset(props.preset, **overrides)


_SESSION_CACHE = None

SESSION_CACHE_BYTES = 2 * 1024**3


def session_cache():
    """The add-on's in-memory geometry cache (one per Blender session): re-baking a scene
    whose geometry did not change re-shades it without casting rays. It keeps the last
    scene's terms up to SESSION_CACHE_BYTES (a 58k-triangle game level's: 1.2 GB)."""
    global _SESSION_CACHE
    if _SESSION_CACHE is None:
        from ..core.pipeline.cache import GeometryCache  # noqa: PLC0415 - the core on first use

        _SESSION_CACHE = GeometryCache(max_bytes=SESSION_CACHE_BYTES, max_entries=1)
    return _SESSION_CACHE


# --------------------------------------------------------------------------------------------
# the three stages


@dataclass
class PreparedBake:
    """What :func:`prepare_bake` did and read: everything the later stages need.

    Only ``scene`` and ``settings`` (plain values) may be used off the main thread.
    """

    context_scene: object
    depsgraph: object
    objects: list
    out_dir: str | None
    settings: BakeSettings
    scene: object = None
    info: object = None
    snapshot: list = field(default_factory=list)
    created: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    preview_was_on: bool = False
    timings: dict = field(default_factory=dict)
    rolled_back: bool = False
    sizing: object = None  # blender.uvs.LightmapSizing of the objects sized by area (None: fixed)


_CORE_LOCK = threading.Lock()
"""Held while the core bakes: one core bake at a time (the geometry cache is not thread-safe,
and a cancelled worker may still be on its way to its next progress check)."""

_ACTIVE = None
"""The :class:`BakeJob` between its start and its finish or cancel (one bake at a time)."""


def forget_active_job() -> None:
    """Forget the running bake (after cancelling it and waiting for it: a bake that failed
    to finish must not block the next one)."""
    global _ACTIVE
    _ACTIVE = None


def active_job():
    """The running :class:`BakeJob`, or None."""
    return _ACTIVE


def prepare_bake(context_scene, depsgraph, objects=None, out_dir: str | None = None,
                 step=None, keep_irradiance: bool = True, directional: bool = False,
                 ao: bool = False, ao_distance: float | None = None):
    """Stage 1 (main thread): check, unwrap and read the scene.

    Parameters are those of :func:`bake_scene`; ``step(fraction)`` (optional) gets the share
    of this stage done: the unwrap mesh by mesh up to 0.5, the scene read (object by object,
    then its texture means) up to 1. Raises :class:`InputError` (and leaves the file as it
    was) if the bake cannot start.

    Returns
    -------
    PreparedBake
    """
    if _ACTIVE is not None:
        raise InputError("a bake is already running: wait for it, or press Esc to cancel it")
    props = context_scene.radiosity
    warnings: list[str] = []
    if objects is None:
        objects = default_bake_objects(depsgraph.view_layer)
        linked = linked_mesh_objects(depsgraph.view_layer)
        if linked:
            names = ", ".join(f"'{o.name}'" for o in linked[:3])
            more = f" and {len(linked) - 3} more" if len(linked) > 3 else ""
            warnings.append(
                f"{len(linked)} objects linked from a library ({names}{more}) get no lightmap "
                "(they occlude and reflect): make them local to bake them"
            )
    objects = list(objects)
    if not objects:
        raise InputError("nothing to bake: no visible mesh object has 'Bake Lightmap' enabled")
    settings = settings_from_props(props)
    settings.keep_irradiance = bool(keep_irradiance)
    directional = bool(directional or getattr(props, "directional", False))
    ao = bool(ao or getattr(props, "ambient_occlusion", False))
    if (directional or ao) and out_dir is None:
        warnings.append("directional lightmaps and ambient occlusion are written as files: "
                        "set an output folder to get them")
        directional = ao = False
    settings.directional = directional
    if ao:
        settings.ambient_occlusion = True
        world = context_scene.world
        settings.ao_distance = float(ao_distance if ao_distance is not None else (
            world.light_settings.distance if world is not None else settings.ao_distance))
    # Imported here (main thread, first use) so that registering the add-on does not load
    # embreex and scipy, and the worker thread never imports.
    from ..core.pipeline import bake as _core_bake  # noqa: F401, PLC0415

    prep = PreparedBake(context_scene, depsgraph, objects, out_dir, settings, warnings=warnings)
    # Before anything changes: the output folder must be writable.
    prep.created = paths.ensure_writable_dir(out_dir) if out_dir is not None else []
    # A failure or a cancel anywhere below leaves the blend file as it was: the Lightmap UV
    # layers are put back, and write_images changes no image unless every file was written.
    prep.snapshot = snapshot_lightmap_uvs(objects)
    try:
        # the bake reads the user's materials, not the lightmap preview
        prep.preview_was_on = preview.is_on()
        if prep.preview_was_on:
            preview.disable()
        t0 = time.perf_counter()
        prep.sizing = lightmap_sizing(objects, props, depsgraph)
        prep.warnings += ensure_lightmap_uvs(
            objects, props, depsgraph, prep.sizing,
            check=None if step is None else (lambda f: step(0.5 * f)))
        depsgraph.update()
        t1 = time.perf_counter()
        prep.scene, prep.info = read_scene(
            depsgraph, objects, props, prep.sizing, threads=settings.threads,
            check=None if step is None else (lambda f: step(0.5 + 0.5 * f)))
        if step is not None:
            step(1.0)
        if output_options(props)["atlas"]:
            # refuse what the atlas cannot do before the long core bake, not after it
            check_atlas(prep.info)
        t2 = time.perf_counter()
    except BaseException:
        rollback_bake(prep)
        raise
    prep.timings = {"t0": t0, "unwrap": t1 - t0, "read_scene": t2 - t1}
    return prep


def run_core(prep: PreparedBake, progress: Progress | None = None, cache=None) -> BakeResult:
    """Stage 2 (any thread): the core bake of ``prep.scene``. Touches no bpy data."""
    from ..core.pipeline.bake import bake  # (already imported by prepare_bake)  # noqa: PLC0415 - the core on first use

    with _CORE_LOCK:
        return bake(prep.scene, prep.settings, progress, cache=cache)


def rollback_bake(prep: PreparedBake) -> None:
    """Undo :func:`prepare_bake` (main thread): Lightmap UVs back, folders it made removed,
    the lightmap preview back on if it was. Safe to call twice."""
    if prep.rolled_back:
        return
    prep.rolled_back = True
    # meshes removed since stage 1 (the UI stays usable during a modal bake) have no UVs left
    restore_lightmap_uvs([st for st in prep.snapshot if _alive(st.mesh)])
    if _alive(prep.depsgraph):
        prep.depsgraph.update()
    paths.remove_empty_dirs(prep.created)
    if prep.preview_was_on:
        preview.enable()


def _alive(struct) -> bool:
    """False if the Blender data behind ``struct`` was removed (undo, delete, file load)."""
    try:
        struct.as_pointer()
        getattr(struct, "name", None)
    except ReferenceError:
        return False
    return True


def finish_bake(prep: PreparedBake, result: BakeResult) -> tuple[BakeResult, dict, dict]:
    """Stage 3 (main thread): write the images and assemble the report (see
    :func:`bake_scene`). Rolls back and re-raises if the images cannot be written."""
    t3 = time.perf_counter()
    try:
        gone = [o for o in prep.objects if not _alive(o)]
        gone += [e.object for e in prep.info.baked().values()
                 if e.object is not None and not _alive(e.object)]
        if gone:
            raise InputError("objects of the bake were removed while it ran (undo, delete or "
                             "file load): nothing was written, bake again")
        images = write_images(result, prep.info, prep.out_dir,
                              **output_options(prep.context_scene.radiosity))
    except BaseException:
        rollback_bake(prep)
        raise
    t4 = time.perf_counter()
    if prep.preview_was_on:  # refreshed with the new images
        preview.enable()
    out_dir = prep.out_dir
    report = result.report.to_dict()
    # the core's stages plus the add-on's own (the core's "total" covers the core only)
    report["timings"].update(
        {"unwrap": prep.timings["unwrap"], "read_scene": prep.timings["read_scene"],
         "write_images": t4 - t3, "pipeline": t4 - prep.timings["t0"]}
    )
    baked = prep.info.baked()
    entries = {}
    for oi in sorted(result.images):
        entry = baked.get(oi)
        if entry is None:
            continue
        img = images[entry.name]
        path = None
        if out_dir is not None:
            path = os.path.relpath(bpy.path.abspath(img.filepath_raw), os.path.abspath(out_dir))
            path = path.replace(os.sep, "/")
        h, w = result.images[oi].shape[:2]
        entries[entry.name] = {"image": path, "resolution": [int(w), int(h)],
                               "triangles": int(entry.triangles)}
    report["objects"] = entries
    if result.directional and out_dir is not None:
        files = write_directional(result, prep.info, out_dir,
                                  taken=[e["image"] for e in entries.values() if e["image"]])
        for name, names in files.items():
            entries[name]["directional"] = names
        report["directional"] = {"layers": list(SH_LAYERS), "decode": SH_DECODE}
    if result.ao and out_dir is not None:
        taken = [e["image"] for e in entries.values() if e["image"]]
        taken += [f for e in entries.values() for f in e.get("directional", [])]
        for name, file in write_ao(result, prep.info, out_dir, taken).items():
            entries[name]["ao"] = file
        report["ambient_occlusion"] = {"distance": prep.settings.ao_distance,
                                       "rays": prep.settings.ao_rays}
    props = prep.context_scene.radiosity
    report["lightmap_size"] = {
        "mode": str(props.resolution_mode).lower(),
        "texels_per_meter": None if prep.sizing is None else round(prep.sizing.density, 4),
        "texel_budget": int(props.texel_budget) if props.resolution_mode == "AUTO" else None,
        "object_cap": None if prep.sizing is None else prep.sizing.cap,
        "texels": int(sum(e["resolution"][0] * e["resolution"][1] for e in entries.values())),
    }
    report["settings"] = prep.settings.to_dict()
    merged = []
    for w in prep.warnings + list(report.get("warnings", [])):
        if w not in merged:
            merged.append(w)
    report["warnings"] = merged
    _remember(prep, result, images)
    return result, images, report


@dataclass
class LastBake:
    """The irradiance layer of the last bake that kept one (the glTF export's lightmaps)."""

    scene_name: str
    blend: str  # bpy.data.filepath when it finished
    irradiance: dict  # object name -> (h, w, 4) float32 irradiance / pi
    images: dict  # object name -> bpy.types.Image, as write_images returned them
    directional: dict = field(default_factory=dict)  # object name -> (4, h, w, 4) L1


_LAST_BAKE: LastBake | None = None


def _remember(prep: PreparedBake, result: BakeResult, images: dict) -> None:
    global _LAST_BAKE
    baked = prep.info.baked()
    irr = {baked[oi].name: a for oi, a in result.irradiance.items() if oi in baked}
    _LAST_BAKE = None if not irr else LastBake(
        scene_name=prep.context_scene.name, blend=bpy.data.filepath, irradiance=irr,
        images=dict(images),
        directional={baked[oi].name: a for oi, a in result.directional.items() if oi in baked})


def last_bake(context_scene) -> LastBake | None:
    """The last bake of ``context_scene`` in this file (this session) that kept its
    irradiance, else None (a bake of another scene or file came after it, or none)."""
    last = _LAST_BAKE
    if last is None or last.scene_name != context_scene.name or last.blend != bpy.data.filepath:
        return None
    return last


def export_gltf(context_scene, path: str) -> dict:
    """Write the open file's scene to the ``.glb`` ``path`` with the lightmaps of
    :func:`last_bake` (:mod:`blender.gltf`); returns the report's ``gltf`` entry
    ``{"file", "lightmaps", "objects", "encoding", "texcoord", "warnings"}``. Raises
    :class:`InputError` when this scene has no kept bake or the export fails."""
    last = last_bake(context_scene)
    if last is None:
        raise InputError("no lightmaps to export: bake this scene first (in this session)")
    gone = [n for n in last.irradiance if n not in bpy.data.objects]
    if gone:
        raise InputError(f"objects of the last bake are gone ({', '.join(map(repr, gone[:3]))}):"
                         " bake again")
    lightmaps = gltf_lightmaps(last.irradiance, last.images, last.directional)
    done, warnings = export_glb(path, lightmaps)
    return {"file": os.path.basename(path), "objects": done,
            "lightmaps": len({id(v) for v in lightmaps.values()}),
            "encoding": GLTF_ENCODING, "texcoord": LIGHTMAP_TEXCOORD, "warnings": warnings,
            "directional": any(v.sh is not None for v in lightmaps.values())}


def forget_last_bake() -> None:
    """Drop :func:`last_bake`'s arrays (a file load, unregistering)."""
    global _LAST_BAKE
    _LAST_BAKE = None


def bake_scene(
    context_scene, depsgraph, objects=None, out_dir: str | None = None,
    progress: Progress | None = None, cache=None, prepare_step=None,
    keep_irradiance: bool = True, directional: bool = False, ao: bool = False,
    ao_distance: float | None = None,
) -> tuple[BakeResult, dict, dict]:
    """Unwrap, read, bake and write the lightmaps of ``objects`` in ``context_scene``.

    Parameters
    ----------
    context_scene : bpy.types.Scene
        The scene whose ``radiosity`` settings are used.
    depsgraph : bpy.types.Depsgraph
        The scene's evaluated depsgraph (``context.evaluated_depsgraph_get()``).
    objects : list of bpy.types.Object, optional
        Objects to bake; default every visible mesh with ``radiosity.include``.
    out_dir : str, optional
        Folder for one EXR per object; None keeps the images in the blend file only.
    progress : Progress, optional
    cache : core.pipeline.cache.GeometryCache, optional
        Geometry terms of earlier bakes (:func:`session_cache` in Blender, a folder with
        ``--cache`` on the command line); None bakes from scratch.
    prepare_step : callable, optional
        Progress of the unwrap and scene read before the core bake (:func:`prepare_bake`).
    keep_irradiance : bool
        Keep each object's irradiance / pi beside its image (``settings.keep_irradiance``) as
        :func:`last_bake`, for the glTF export; the images are the same either way.
    directional : bool
        Also bake and save the directional lightmaps (``settings.directional``; needs
        ``out_dir``): ``<object>_sh_l0/l1x/l1y/l1z.exr``, listed per object in the report.
    ao, ao_distance : bool, float
        Also bake and save an ambient-occlusion map per object (needs ``out_dir``):
        ``<object>_ao.png``, occluded within ``ao_distance`` (default: the world's AO
        distance, as Cycles' AO bake; 10 without a world).

    Returns
    -------
    result : BakeResult
    images : dict of str -> bpy.types.Image
        Object name -> image.
    report : dict
        ``{"objects": {name: {"image", "resolution", "triangles"}}, "timings", "rays",
        "patches", "solver", "energy", "memory", "triangles", "settings", "warnings"}``;
        ``image`` is the EXR path relative to ``out_dir`` (None without ``out_dir``).
    """
    prep = prepare_bake(context_scene, depsgraph, objects, out_dir, prepare_step,
                        keep_irradiance, directional, ao, ao_distance)
    try:
        result = run_core(prep, progress, cache)
    except BaseException:
        rollback_bake(prep)
        raise
    return finish_bake(prep, result)


# --------------------------------------------------------------------------------------------
# the worker thread of the modal operator


class ThreadProgress(Progress):
    """Progress written by the worker thread and read by the main thread.

    The fraction never decreases; :meth:`cancel` makes the core stop at its next
    :meth:`Progress.check`.
    """

    def __init__(self, clock=time.perf_counter):
        self._lock = threading.Lock()
        self._cancel = threading.Event()
        self._clock = clock
        self.started = clock()
        self.stage = "starting"
        self.fraction = 0.0

    def update(self, stage: str, fraction: float) -> None:
        f = float(fraction)
        f = 0.0 if f != f else max(0.0, min(1.0, f))  # NaN -> 0
        with self._lock:
            self.stage = str(stage)
            self.fraction = max(self.fraction, f)

    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def cancel(self) -> None:
        self._cancel.set()

    def read(self) -> tuple[str, float, float | None]:
        """``(stage, fraction, eta)``: ETA in seconds from the elapsed time and the fraction
        (None until there is a fraction to extrapolate from)."""
        with self._lock:
            stage, f = self.stage, self.fraction
        return stage, f, eta_seconds(self._clock() - self.started, f)


class BakeJob:
    """One bake with its core stage on a worker thread (the modal operator's engine).

    :meth:`start` runs stage 1 and starts the thread; the caller polls :attr:`done` and
    :attr:`progress` from the main thread, then calls :meth:`finish` (stage 3, or the
    worker's error re-raised after a rollback) or, at any time, :meth:`cancel` (rollback
    at once; the worker stops at its next progress check and its result is dropped).
    """

    def __init__(self, context_scene, depsgraph, objects=None, out_dir=None, cache=None):
        self._args = (context_scene, depsgraph, objects, out_dir)
        self.cache = cache
        self.progress = ThreadProgress()
        self.prepared: PreparedBake | None = None
        self.result: BakeResult | None = None
        self.error: BaseException | None = None
        self.thread: threading.Thread | None = None
        self._done = threading.Event()
        self.state = "NEW"  # RUNNING, FINISHED, FAILED, CANCELLED

    def start(self) -> BakeJob:
        """Stage 1 on the calling (main) thread, then the worker. Raises what
        :func:`prepare_bake` raises (nothing changed then)."""
        global _ACTIVE
        self.prepared = prepare_bake(*self._args)
        self.progress.started = self.progress._clock()
        self.thread = threading.Thread(target=self._work, name="radiosity-bake", daemon=True)
        _ACTIVE = self
        self.state = "RUNNING"
        try:
            self.thread.start()
        except BaseException:
            self._release()
            rollback_bake(self.prepared)
            self.state = "FAILED"
            raise
        return self

    def _work(self) -> None:
        try:
            self.result = run_core(self.prepared, self.progress, self.cache)
        except BaseException as e:  # handed to the main thread by finish()
            self.error = e
        finally:
            self._done.set()

    @property
    def done(self) -> bool:
        """True once the worker has ended (result or error)."""
        return self._done.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the worker ends (tests and scripts); True if it did."""
        return self._done.wait(timeout)

    def _release(self) -> None:
        global _ACTIVE
        if _ACTIVE is self:
            _ACTIVE = None

    def finish(self) -> tuple[BakeResult, dict, dict]:
        """Stage 3 once :attr:`done`: the result of :func:`bake_scene`, or the worker's error
        re-raised after the rollback."""
        if not self.done:
            raise RuntimeError("BakeJob.finish() before the worker ended")
        self._release()
        if self.error is not None:
            self.state = "FAILED"
            rollback_bake(self.prepared)
            raise self.error
        try:
            out = finish_bake(self.prepared, self.result)
        except BaseException:
            self.state = "FAILED"
            raise
        self.progress.update("done", 1.0)
        self.state = "FINISHED"
        return out

    def cancel(self) -> None:
        """Stop: the file is restored now; the worker ends at its next progress check."""
        if self.state != "RUNNING":
            return
        self.progress.cancel()
        self._release()
        self.state = "CANCELLED"
        rollback_bake(self.prepared)


def error_line(error: BaseException) -> str:
    """A domain error as the one line the operator reports."""
    text = str(error).strip().splitlines()
    return text[0] if text else type(error).__name__

