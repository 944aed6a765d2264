"""The errors a bake raises: bad input (one line for the user), a scene over the memory
budget, a cancelled bake."""

from __future__ import annotations


class RadiosityError(Exception):
    """Base class of every domain error the core raises (the add-on catches exactly these)."""


class InputError(RadiosityError):
    """The scene or the settings cannot be baked as given."""


class MemoryBudgetError(RadiosityError):
    """The bake would need more memory than the budget allows."""


class BakeCancelled(RadiosityError):
    """The progress callback asked to stop."""
