"""Operators: ``radiosity.bake`` (modal with progress and Esc, or synchronous), ``radiosity.clear``,
``radiosity.preview`` and ``radiosity.export_gltf``."""

from __future__ import annotations

import os

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

# Inside Blender this package is ``bl_ext.<repo>.radiosity_baker``: only relative imports work.
from ..core.model.errors import BakeCancelled, InputError, RadiosityError
from ..core.model.progress import Progress
from . import pipeline, preview
from .blender.clear import clear_bake

TIMER_STEP = 0.1
"""Seconds between the modal bake's progress updates."""


class WindowProgress(Progress):
    """Shows the bake's progress in the window manager's progress indicator."""

    def __init__(self, wm):
        self.wm = wm

    def update(self, stage: str, fraction: float) -> None:
        if self.wm is not None:
            self.wm.progress_update(max(0.0, min(1.0, fraction)))


def bake_request(context, selected_only: bool = False, report=None):
    """``(objects, out_dir)`` of a bake from the context and ``scene.radiosity``.

    ``objects`` is None (every included object) or, with ``selected_only``, the selected mesh
    objects. Raises :class:`InputError` if nothing is selected. ``report(level, text)``
    receives the warning about an unsaved file.
    """
    props = context.scene.radiosity
    out_dir = None
    if props.output_dir:
        if props.output_dir.startswith("//") and not bpy.data.filepath:
            if report is not None:
                report(
                    {"WARNING"},
                    "The blend file is not saved, so the relative output folder has no place: "
                    "images are kept in the blend file only",
                )
        else:
            out_dir = bpy.path.abspath(props.output_dir)
    objects = None
    if selected_only:
        objects = [o for o in (getattr(context, "selected_objects", None) or ())
                   if o.type == "MESH"]
        if not objects:
            raise InputError("Bake Selected: no mesh object is selected")
    return objects, out_dir


def _object_mode(context) -> None:
    if getattr(context, "mode", "OBJECT") != "OBJECT" and bpy.ops.object.mode_set.poll():
        bpy.ops.object.mode_set(mode="OBJECT")


def _format_eta(seconds) -> str:
    if seconds is None:
        return "estimating time"
    seconds = int(round(seconds))
    if seconds >= 60:
        return f"{seconds // 60} min {seconds % 60:02d} s left"
    return f"{seconds} s left"


def _report_done(report, result_images, rep) -> None:
    for warning in rep["warnings"]:
        report({"WARNING"}, warning)
    total = rep["timings"].get("pipeline", 0.0)
    report({"INFO"}, f"Baked {len(result_images)} lightmaps in {total:.1f} s")


class ModalBake:
    """The modal bake's logic, kept apart from the operator so it can be driven without a
    window: :meth:`invoke` and :meth:`modal` take any context with ``scene``,
    ``window_manager``, ``window``, ``workspace`` (optional), ``screen`` (optional),
    ``evaluated_depsgraph_get()`` and ``selected_objects``, and any event with ``type`` and
    ``value``; results are the operator's return sets, messages go to ``report``.
    """

    CANCEL_EVENTS = frozenset({"ESC"})

    def __init__(self, report, selected_only: bool = False, operator=None):
        self.report = report
        self.selected_only = selected_only
        self.operator = operator
        self.job: pipeline.BakeJob | None = None
        self._timer = None
        self._wm = None
        self._workspace = None
        self._status = None
        self.history: list[float] = []
        """Every fraction shown, in order (for tests and the panel)."""

    # -- start and stop -----------------------------------------------------------------------

    def invoke(self, context, event=None) -> set:
        if pipeline.active_job() is not None:
            self.report({"ERROR"}, "a bake is already running: wait for it, or press Esc to "
                                   "cancel it")
            return {"CANCELLED"}
        try:
            objects, out_dir = bake_request(context, self.selected_only, self.report)
            _object_mode(context)
            self.job = pipeline.BakeJob(
                context.scene, context.evaluated_depsgraph_get(), objects, out_dir,
                cache=pipeline.session_cache(),
            ).start()
        except RadiosityError as e:
            self.report({"ERROR"}, pipeline.error_line(e))
            return {"CANCELLED"}
        wm = context.window_manager
        self._wm = wm
        self._workspace = getattr(context, "workspace", None)
        self._status = getattr(wm, "radiosity", None)
        if self._status is not None:
            self._status.running = True
            self._status.progress = 0.0
            self._status.stage = "starting"
            self._status.eta = -1.0
        window = getattr(context, "window", None)
        self._timer = wm.event_timer_add(TIMER_STEP, window=window)
        wm.modal_handler_add(self.operator if self.operator is not None else self)
        wm.progress_begin(0.0, 1.0)
        self._show(context)
        return {"RUNNING_MODAL"}

    def _cleanup(self, context) -> None:
        wm = self._wm
        if wm is None:
            return
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if self._workspace is not None and hasattr(self._workspace, "status_text_set"):
            self._workspace.status_text_set(None)
        if self._status is not None:
            self._status.running = False
            self._status.stage = ""
            self._status.eta = -1.0
        self._redraw(context)
        self._wm = None

    def cancel(self, context) -> set:
        """Stop the bake now: the file is restored, the worker ends at its next check."""
        if self.job is not None:
            self.job.cancel()
        self._cleanup(context)
        self.report({"WARNING"}, "Bake cancelled: the file is as it was before the bake")
        return {"CANCELLED"}

    # -- the event handler --------------------------------------------------------------------

    def modal(self, context, event) -> set:
        if event.type in self.CANCEL_EVENTS and event.value == "PRESS":
            return self.cancel(context)
        if event.type != "TIMER":
            return {"PASS_THROUGH"}  # the rest of the UI stays usable
        return self.step(context)

    def step(self, context) -> set:
        """One timer tick: show the progress; finish once the worker has ended."""
        job = self.job
        if not job.done:
            self._show(context)
            return {"PASS_THROUGH"}
        try:
            result, images, rep = job.finish()
        except BakeCancelled as e:  # cancelled by someone else than our Esc
            self._cleanup(context)
            self.report({"WARNING"}, pipeline.error_line(e))
            return {"CANCELLED"}
        except RadiosityError as e:
            self._cleanup(context)
            self.report({"ERROR"}, pipeline.error_line(e))
            return {"CANCELLED"}
        except ReferenceError:  # objects removed meanwhile (the UI stays usable: undo, delete)
            self._cleanup(context)
            self.report({"ERROR"}, "objects of the bake were removed while it ran (undo, "
                                   "delete or file load): nothing was written, bake again")
            return {"CANCELLED"}
        except BaseException:
            self._cleanup(context)
            raise
        self._show(context)
        self._cleanup(context)
        _report_done(self.report, images, rep)
        return {"FINISHED"}

    # -- display ------------------------------------------------------------------------------

    def text(self) -> str:
        stage, fraction, eta = self.job.progress.read()
        return (f"Radiosity bake: {stage} {100.0 * fraction:.0f}%, {_format_eta(eta)} "
                "(Esc to cancel)")

    def _show(self, context) -> None:
        stage, fraction, eta = self.job.progress.read()
        if self.job.state == "FINISHED":
            stage, fraction, eta = "done", 1.0, 0.0
        self.history.append(fraction)
        if self._wm is not None:
            self._wm.progress_update(fraction)
        if self._status is not None:
            self._status.progress = fraction
            self._status.stage = stage
            self._status.eta = -1.0 if eta is None else float(eta)
        if self._workspace is not None and hasattr(self._workspace, "status_text_set"):
            self._workspace.status_text_set(self.text())
        self._redraw(context)

    @staticmethod
    def _redraw(context) -> None:
        screen = getattr(context, "screen", None)
        for area in getattr(screen, "areas", ()) or ():
            if area.type in {"PROPERTIES", "VIEW_3D"}:
                area.tag_redraw()


class RADIOSITY_OT_bake(bpy.types.Operator):
    """Bake diffuse global illumination (emitters, lights, world) into a lightmap per object"""

    bl_idname = "radiosity.bake"
    bl_label = "Bake Radiosity"
    bl_options = {"REGISTER"}

    selected_only: BoolProperty(
        name="Selected Only",
        description="Bake only the selected mesh objects (whatever their 'Bake Lightmap' "
        "setting); all others still occlude and reflect",
        default=False,
        options={"SKIP_SAVE"},
    )

    @classmethod
    def poll(cls, context):
        return context.scene is not None and hasattr(context.scene, "radiosity")

    @classmethod
    def description(cls, context, properties):
        if properties.selected_only:
            return ("Bake lightmaps for the selected mesh objects only (the others still "
                    "occlude and reflect)")
        return None

    def invoke(self, context, event):
        self._modal = ModalBake(self.report, self.selected_only, operator=self)
        return self._modal.invoke(context, event)

    def modal(self, context, event):
        return self._modal.modal(context, event)

    def cancel(self, context):
        # Blender ends the operator (file loaded, window closed): stop and restore
        modal = getattr(self, "_modal", None)
        if modal is not None and modal.job is not None and modal.job.state == "RUNNING":
            modal.cancel(context)

    def execute(self, context):
        scene = context.scene
        try:
            objects, out_dir = bake_request(context, self.selected_only, self.report)
        except RadiosityError as e:
            self.report({"ERROR"}, pipeline.error_line(e))
            return {"CANCELLED"}
        _object_mode(context)
        wm = context.window_manager
        progress = WindowProgress(wm if context.window is not None else None)
        if progress.wm is not None:
            wm.progress_begin(0.0, 1.0)
        try:
            result, images, report = pipeline.bake_scene(
                scene, context.evaluated_depsgraph_get(), objects, out_dir, progress,
                cache=pipeline.session_cache(),
            )
        except RadiosityError as e:
            self.report({"ERROR"}, pipeline.error_line(e))
            return {"CANCELLED"}
        finally:
            if progress.wm is not None:
                wm.progress_end()
        _report_done(self.report, images, report)
        return {"FINISHED"}


class RADIOSITY_OT_clear(bpy.types.Operator):
    """Remove the Lightmap UV layers and lightmap images the bakes added to this file, and the lightmap preview (the EXR files on disk stay)"""  # noqa: E501 - the first docstring line is the tooltip

    bl_idname = "radiosity.clear"
    bl_label = "Clear Bake"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return context.scene is not None and hasattr(context.scene, "radiosity")

    def execute(self, context):
        if pipeline.active_job() is not None:
            self.report({"ERROR"}, "a bake is running: wait for it, or press Esc to cancel it")
            return {"CANCELLED"}
        if context.mode != "OBJECT" and bpy.ops.object.mode_set.poll():
            bpy.ops.object.mode_set(mode="OBJECT")
        preview.disable()
        done = clear_bake()
        for name in done["kept"]:
            self.report({"WARNING"}, f"image '{name}' is still used elsewhere (e.g. by a "
                                     "material): kept")
        self.report({"INFO"}, f"Removed {done['uv_layers']} Lightmap UV layers and "
                              f"{done['images']} lightmap images")
        return {"FINISHED"}


class RADIOSITY_OT_preview(bpy.types.Operator):
    """Show or hide the baked lightmaps in the viewport (Material Preview and Rendered) through a removable node group; your materials come back exactly"""  # noqa: E501 - the first docstring line is the tooltip

    bl_idname = "radiosity.preview"
    bl_label = "Lightmap Preview"
    bl_options = {"REGISTER", "UNDO"}

    action: EnumProperty(
        name="Action",
        description="Turn the lightmap preview on, off, or switch it",
        items=(
            ("TOGGLE", "Toggle", "Switch the preview on if it is off, off if it is on"),
            ("ENABLE", "On", "Show the lightmaps (refreshes a preview that is on)"),
            ("DISABLE", "Off", "Give the materials back as they were"),
        ),
        default="TOGGLE",
        options={"SKIP_SAVE"},
    )

    @classmethod
    def poll(cls, context):
        return context.scene is not None and hasattr(context.scene, "radiosity")

    def execute(self, context):
        if pipeline.active_job() is not None:
            self.report({"ERROR"}, "a bake is running: wait for it, or press Esc to cancel it")
            return {"CANCELLED"}
        on = preview.is_on()
        turn_on = {"TOGGLE": not on, "ENABLE": True, "DISABLE": False}[self.action]
        if not turn_on:
            n = preview.disable()
            self.report({"INFO"}, f"Lightmap preview off ({n} objects)")
            return {"FINISHED"}
        try:
            n = preview.enable()
        except RadiosityError as e:
            self.report({"ERROR"}, pipeline.error_line(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Lightmap preview on: {n} objects show their lightmap")
        return {"FINISHED"}


class RADIOSITY_OT_export_gltf(bpy.types.Operator, ExportHelper):
    """Export the scene as a binary glTF (.glb) with the last bake's lightmaps: the Lightmap UVs as TEXCOORD_1 and MOZ_lightmap on each baked object's own materials (three.js, Hubs, Godot, Unity, Unreal read the second UV set)"""  # noqa: E501 - the first docstring line is the tooltip

    bl_idname = "radiosity.export_gltf"
    bl_label = "Export glTF"
    bl_options = {"REGISTER"}

    filename_ext = ".glb"
    filter_glob: StringProperty(default="*.glb", options={"HIDDEN"},
                                description="Files the file browser shows")

    @classmethod
    def poll(cls, context):
        if context.scene is None or not hasattr(context.scene, "radiosity"):
            return False
        if pipeline.last_bake(context.scene) is None:
            cls.poll_message_set("Bake this scene first (the export takes its lightmaps)")
            return False
        return True

    def execute(self, context):
        if pipeline.active_job() is not None:
            self.report({"ERROR"}, "a bake is running: wait for it, or press Esc to cancel it")
            return {"CANCELLED"}
        path = bpy.path.ensure_ext(bpy.path.abspath(self.filepath), self.filename_ext)
        try:
            done = pipeline.export_gltf(context.scene, path)
        except RadiosityError as e:
            self.report({"ERROR"}, pipeline.error_line(e))
            return {"CANCELLED"}
        for w in done["warnings"]:
            self.report({"WARNING"}, f"glTF exporter: {w}")
        self.report({"INFO"}, f"Exported {os.path.basename(path)}: {len(done['objects'])} "
                              f"objects with lightmaps")
        return {"FINISHED"}


CLASSES = (RADIOSITY_OT_bake, RADIOSITY_OT_clear, RADIOSITY_OT_preview, RADIOSITY_OT_export_gltf)
