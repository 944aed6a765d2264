"""Headless radiosity core: numpy, scipy, embreex and xatlas only (never bpy)."""

from .model.types import (
    BakeCancelled,
    BakeReport,
    BakeResult,
    BakeSettings,
    InputError,
    Lights,
    MemoryBudgetError,
    ObjectInfo,
    Progress,
    RadiosityError,
    Scene,
    Tolerances,
    preset,
)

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
