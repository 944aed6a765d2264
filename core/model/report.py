"""What a bake returns: its images and its report (timings, rays, solver figures, what it
skipped)."""

from __future__ import annotations

import dataclasses
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np


@dataclass
class BakeReport:
    """What a bake did: timings per stage (s), rays cast, solver figures, energy balance, and
    ``skipped``: the work a scene did not need, counted per kind (patch pairs facing away,
    pairs proven clear by shaft culling, pairs needing no second visibility pass, texel-source
    ray weight proven clear, light-point pairs out of reach, texels filled by interpolation)."""

    timings: dict[str, float] = field(default_factory=dict)
    rays: dict[str, int] = field(default_factory=dict)
    patches: int = 0
    patches_partly_hidden: int = 0
    patches_probed: int = 0
    patches_refined: int = 0
    triangles: int = 0
    solver: dict = field(default_factory=dict)
    energy: dict = field(default_factory=dict)
    memory: dict = field(default_factory=dict)
    seams: dict = field(default_factory=dict)
    hidden_texels: dict = field(default_factory=dict)
    coincident_texels: dict = field(default_factory=dict)
    texels: dict = field(default_factory=dict)
    cache: dict = field(default_factory=dict)
    skipped: dict = field(default_factory=dict)
    hierarchy: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @contextmanager
    def stage(self, name: str):
        """Time the ``with`` block into ``timings[name]`` (added to what is there)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0


@dataclass
class BakeResult:
    """Baked images and the report.

    Attributes
    ----------
    images : dict of int -> (h, w, 4) float32
        Linear RGBA per baked object index; alpha = 1 on texels covered by the object's
        triangles, 0 elsewhere (dilated texels keep alpha 0).
    report : BakeReport
    hidden : dict of int -> (h, w) bool
        Texels found inside other geometry (never visible; filled from their visible
        neighbours when ``fix_hidden`` is set).
    emitting : dict of int -> (h, w) bool
        Texels sampled on an emissive triangle.
    coincident : dict of int -> (h, w) bool
        Texels on a face that lies on another face facing the same way (z-fighting,
        :mod:`core.texels.coincident`); baked as lit from outside.
    object_names : list of str
        ``scene.objects[i].name`` for the indices above.
    irradiance : dict of int -> (h, w, 4) float32
        With ``settings.keep_irradiance``: per object its irradiance / pi, laid out like
        ``images`` (the same arrays in ``irradiance`` mode); empty otherwise.
    directional : dict of int -> (4, h, w, 4) float32
        With ``settings.directional``: per object the L1 coefficients ``L00, L1x, L1y,
        L1z`` (world axes; RGB per colour, alpha coverage) of
        :mod:`core.texels.directional`, laid out like ``images``; empty otherwise.
    ao : dict of int -> (h, w, 4) float32
        With ``settings.ambient_occlusion``: per object its ambient occlusion (RGB the
        unoccluded share, alpha coverage), laid out like ``images``; empty otherwise.
    """

    images: dict[int, np.ndarray]
    report: BakeReport
    hidden: dict[int, np.ndarray] = field(default_factory=dict)
    emitting: dict[int, np.ndarray] = field(default_factory=dict)
    coincident: dict[int, np.ndarray] = field(default_factory=dict)
    object_names: list[str] = field(default_factory=list)
    irradiance: dict[int, np.ndarray] = field(default_factory=dict)
    directional: dict[int, np.ndarray] = field(default_factory=dict)
    ao: dict[int, np.ndarray] = field(default_factory=dict)
