"""Headless radiosity core: numpy, scipy, embreex and xatlas only (never bpy)."""

from .model.errors import BakeCancelled, InputError, MemoryBudgetError, RadiosityError
from .model.progress import Progress
from .model.report import BakeReport, BakeResult
from .model.scene import Lights, ObjectInfo, Scene
from .model.settings import BakeSettings, Tolerances, preset

__all__ = [
    "BakeCancelled",
    "BakeReport",
    "BakeResult",
    "BakeSettings",
    "InputError",
    "Lights",
    "MemoryBudgetError",
    "ObjectInfo",
    "Progress",
    "RadiosityError",
    "Scene",
    "Tolerances",
    "preset",
]
