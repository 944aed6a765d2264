"""Settings stored in the .blend file: ``scene.radiosity`` and ``object.radiosity``."""

from __future__ import annotations

import bpy
from bpy.props import (
    BoolProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..core.model.settings import DEFAULT_TEXEL_BUDGET, MIN_TEXEL_BUDGET, MODES, PRESETS, SOLVERS
from . import preview

# Blender 4.5+ warns when "//" is assigned to a path property without this flag; older
# versions (the manifest allows 4.2) do not know the flag and would refuse to register.
PATH_OPTIONS = {"PATH_SUPPORTS_BLEND_RELATIVE"} if bpy.app.version >= (4, 5, 0) else set()

# (the names come from core: a preset, mode or solver added there needs its label here)
_PRESET_LABELS = {
    "draft": ("Draft", "Coarse patches and few rays: quick previews"),
    "default": ("Default", "Balanced quality and time"),
    "high": ("High", "Fine patches and many rays: final bakes"),
}
PRESET_ITEMS = tuple((name, *_PRESET_LABELS[name]) for name in PRESETS)
RESOLUTION_MODE_ITEMS = (
    (
        "AUTO",
        "Automatic",
        "Size each lightmap from the object's surface area at Texels per Meter, lowered "
        "where needed so that all lightmaps together stay within the Texel Budget",
    ),
    ("FIXED", "Fixed", "Every baked object gets a Resolution x Resolution lightmap"),
    ("DENSITY", "Texel Density", "Size each lightmap from the object's world surface area"),
)
_MODE_LABELS = {
    "radiance": ("Radiance", "Store outgoing radiance L = emission + albedo x irradiance / pi "
                 "(like a Cycles Combined bake of a diffuse surface)"),
    "irradiance": ("Irradiance", "Store irradiance / pi only (light without albedo or "
                   "emission): multiply by albedo later"),
}
MODE_ITEMS = tuple((name, *_MODE_LABELS[name]) for name in MODES)
_SOLVER_LABELS = {
    "auto": ("Automatic", "Dense form factors for small scenes, the ray transport for large "
             "ones (over 12,000 patches or over the memory budget)"),
    "dense": ("Dense", "A form factor for every pair of patches: memory grows with the square "
              "of the patch count"),
    "hierarchical": ("Hierarchical", "Links between clusters of patches, refined by their "
                     "estimated error: memory and time grow about as N log N"),
    "rays": ("Rays", "Stratified rays from every patch into the others: memory and time grow "
             "about as N"),
}
SOLVER_ITEMS = tuple((name.upper(), *_SOLVER_LABELS[name]) for name in SOLVERS)

OUTPUT_FORMAT_ITEMS = (
    ("EXR", "OpenEXR Float", "32-bit float RGBA OpenEXR: exact linear values, alpha = coverage"),
    ("EXR_HALF", "OpenEXR Half", "16-bit half float RGBA OpenEXR: half the size, 3 significant "
     "digits, values up to 65504"),
    ("HDR", "Radiance HDR", "Radiance .hdr (RGBE, shared 8-bit exponent): linear RGB within "
     "0.4 %, no alpha"),
    ("PNG_RGBM", "PNG RGBM", "8-bit PNG with RGBM bytes (rgb = 8 x alpha x rgb, range 0..8, "
     "linear): decode in the shader"),
    ("PNG_LOGLUV", "PNG LogLuv", "8-bit PNG with LogLuv bytes (three.js LogLuvEncoding, "
     "luminance 1e-6..1e19 in 16 bits): decode in the shader"),
)


def _preview_on(_settings) -> bool:
    # a module function, not a lambda: Blender evaluates the (string) annotations without
    # this module's globals, which a lambda body would need
    return preview.is_on()


class RadiositySceneSettings(bpy.types.PropertyGroup):
    """Scene-wide bake settings (``scene.radiosity``)."""

    preset: EnumProperty(
        name="Preset",
        description="Quality preset: patch size and ray counts of the bake",
        items=PRESET_ITEMS,
        default="default",
    )
    resolution_mode: EnumProperty(
        name="Size",
        description="How the size of each object's lightmap is chosen",
        items=RESOLUTION_MODE_ITEMS,
        default="AUTO",
    )
    resolution: IntProperty(
        name="Resolution",
        description="Width and height in texels of every lightmap (Fixed size)",
        default=128,
        min=8,
        max=8192,
        soft_min=16,
        soft_max=4096,
    )
    texels_per_meter: FloatProperty(
        name="Texels per Meter",
        description="Lightmap texel density along a surface (Texel Density size); the "
        "resolution follows from the object's world surface area",
        default=32.0,
        min=0.01,
        soft_max=1024.0,
    )
    texel_budget: IntProperty(
        name="Texel Budget",
        description="Most lightmap texels of all baked objects together (Automatic size): "
        "large scenes get a lower texel density instead of tens of millions of texels",
        default=DEFAULT_TEXEL_BUDGET,
        min=MIN_TEXEL_BUDGET,
        soft_max=64_000_000,
    )
    mode: EnumProperty(
        name="Store",
        description="What the baked texels contain",
        items=MODE_ITEMS,
        default="radiance",
    )
    output_dir: StringProperty(
        name="Output Folder",
        description="Folder the lightmaps are saved to as OpenEXR files (relative to the "
        "blend file with //); empty keeps the images in the blend file only",
        default="//lightmaps/",
        subtype="DIR_PATH",
        options=PATH_OPTIONS,
    )
    output_format: EnumProperty(
        name="Format",
        description="File format of the lightmaps saved to the output folder",
        items=OUTPUT_FORMAT_ITEMS,
        default="EXR",
    )
    atlas: BoolProperty(
        name="Atlas",
        description="Pack all baked objects' lightmaps into one texture 'Lightmap_Atlas' "
        "(file atlas.<ext>); each object's 'Lightmap' UVs are moved to its place in it",
        default=False,
    )
    directional: BoolProperty(
        name="Directional",
        description="Also write directional lightmaps into the output folder: per object "
        "<name>_sh_l0/l1x/l1y/l1z.exr, the L1 spherical harmonics of the irradiance as a "
        "function of the normal (for normal-mapped surfaces; with an output folder only)",
        default=False,
    )
    ambient_occlusion: BoolProperty(
        name="Ambient Occlusion",
        description="Also write an ambient-occlusion map per object into the output folder "
        "(<name>_ao.png, occluded within the world's AO distance, as Cycles' AO bake; with "
        "an output folder only)",
        default=False,
    )
    tolerance: FloatProperty(
        name="Tolerance",
        description="Relative residual at which the radiosity solver stops",
        default=1e-4,
        min=1e-8,
        max=0.1,
        precision=6,
    )
    reuse_uv: BoolProperty(
        name="Reuse Existing Lightmap UVs",
        description="Use a UV layer named 'Lightmap' that Radiosity Baker did not create as "
        "it is, instead of refusing to overwrite it",
        default=False,
    )
    threads: IntProperty(
        name="Threads",
        description="Ray-casting threads of the bake; 0 uses the preset's default",
        default=0,
        min=0,
        max=256,
        soft_max=64,
    )
    seed: IntProperty(
        name="Seed",
        description="Seed of the bake's random sampling: the same seed gives the same "
        "lightmaps, another seed a different noise pattern",
        default=0,
        min=0,
    )
    solver: EnumProperty(
        name="Solver",
        description="How patches exchange light",
        items=SOLVER_ITEMS,
        default="AUTO",
    )
    memory_budget_gib: FloatProperty(
        name="Memory Budget",
        description="Memory in GiB the patch interactions may use (form factors or links); "
        "a bake that would need more is refused before it starts. 0: half of the free memory",
        default=0.0,
        min=0.0,
        soft_max=64.0,
        precision=2,
        unit="NONE",
    )
    preview: BoolProperty(
        name="Lightmap Preview",
        description="True while the baked lightmaps are shown in the viewport (Material "
        "Preview and Rendered) through a 'Radiosity Lightmap Preview' node group; toggle it "
        "with the Preview button",
        get=_preview_on,
    )


class RadiosityObjectSettings(bpy.types.PropertyGroup):
    """Per-object settings and result (``object.radiosity``)."""

    include: BoolProperty(
        name="Bake Lightmap",
        description="Give this object a lightmap when baking all objects; off, it is an "
        "occluder only: it still casts shadows and reflects light onto the others",
        default=True,
    )
    resolution: IntProperty(
        name="Resolution",
        description="Lightmap width and height in texels for this object; 0 uses the scene "
        "setting",
        default=0,
        min=0,
        max=8192,
        soft_max=4096,
    )
    image: PointerProperty(
        name="Lightmap",
        description="The image of the last bake of this object",
        type=bpy.types.Image,
    )


class RadiosityBakeStatus(bpy.types.PropertyGroup):
    """Progress of the running modal bake (``window_manager.radiosity``; not saved)."""

    running: BoolProperty(
        name="Baking",
        description="True while a modal bake runs (press Esc to cancel it)",
        default=False,
    )
    progress: FloatProperty(
        name="Progress",
        description="Share of the running bake that is done",
        default=0.0,
        min=0.0,
        max=1.0,
        subtype="FACTOR",
    )
    stage: StringProperty(
        name="Stage",
        description="The stage the running bake is in",
        default="",
    )
    eta: FloatProperty(
        name="Time Left",
        description="Estimated seconds until the running bake ends (from the time so far "
        "and the share done); negative while unknown",
        default=-1.0,
    )


CLASSES = (RadiositySceneSettings, RadiosityObjectSettings, RadiosityBakeStatus)

# (owner type, attribute, property group): the pointers register() adds and unregister() removes.
POINTERS = (
    (bpy.types.Scene, "radiosity", RadiositySceneSettings),
    (bpy.types.Object, "radiosity", RadiosityObjectSettings),
    (bpy.types.WindowManager, "radiosity", RadiosityBakeStatus),
)
