"""The transport's memory model and the choice of solver.

Dense form factors while they fit in the memory budget, the large path (``rays`` or
``hierarchical``) past them.
"""

from __future__ import annotations

import os

from ..model.errors import InputError, MemoryBudgetError
from ..model.report import BakeReport
from ..model.settings import SOLVERS, BakeSettings

# the transport past the dense path unless the hierarchical one is asked for
LARGE_SOLVER = "rays"
BYTES_PER_PAIR = 8 + 4 + 8 + 8  # F, V, A*F (solver), one temporary
# hierarchical solver, per patch: 2 tree nodes (ranges, centre, radius, tables, 6 sigma
# points, bounding box), the 7-channel basis and the push-pull temporaries of 4 channels,
# solver vectors
HIER_BYTES_PER_PATCH = (2 * (5 * 8 + 4 * 8 + 6 * 8 + 18 * 8 + 6 * 8) + 7 * 8 + 3 * 7 * 4 * 8
                        + 20 * 24)


def available_memory() -> int:
    """Bytes of memory free now (Linux: MemAvailable; elsewhere the free physical pages)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 8 * 1024**3


def memory_budget(settings: BakeSettings) -> int:
    """The bake's budget in bytes: ``settings.memory_budget``, or half of the free memory."""
    if settings.memory_budget and settings.memory_budget > 0:
        return int(settings.memory_budget)
    return max(1, available_memory() // 2)


def check_memory(m: int, settings: BakeSettings, report: BakeReport) -> bool:
    """Choose the solver for ``m`` patches and refuse, before allocating, a bake over the
    budget. Returns True for the hierarchical solver."""
    budget = memory_budget(settings)
    need = estimate_memory(m)
    dense = settings.solver == "dense" or (
        settings.solver == "auto" and m <= settings.hierarchy_patches and need <= budget
    )
    if settings.solver not in SOLVERS:
        raise InputError(f"unknown solver {settings.solver!r}; choose {', '.join(SOLVERS)}")
    if dense:
        report.memory = {"solver": "dense", "form_factor_bytes": need, "budget_bytes": budget}
        if need > budget:
            raise MemoryBudgetError(
                f"{m} patches need {need / 2**30:.1f} GiB of form factors, over the "
                f"{budget / 2**30:.1f} GiB budget: use a coarser preset "
                "(--preset draft), a larger patch size or the hierarchical solver"
            )
        return False
    need = HIER_BYTES_PER_PATCH * m
    solver = large_solver(settings)
    report.memory = {"solver": solver, "node_bytes": need, "budget_bytes": budget}
    if need > budget:
        what = ("the hierarchical solver's nodes" if solver == "hierarchical"
                else "the ray transport's patches and entries")
        raise MemoryBudgetError(
            f"{m} patches need at least {need / 2**30:.2f} GiB for {what}, over the "
            f"{budget / 2**30:.2f} GiB budget: use a coarser preset (--preset draft) or a "
            "larger patch size"
        )
    return True


def large_solver(settings: BakeSettings) -> str:
    """The transport of a bake past the dense path: ``rays`` (:mod:`core.transport.ray_transport`)
    or
    ``hierarchical`` (:mod:`core.transport.hr`)."""
    return settings.solver if settings.solver in ("hierarchical", "rays") else LARGE_SOLVER


def estimate_memory(n_patches: int) -> int:
    """Bytes of dense form-factor storage (and solver copies) for ``n_patches`` patches."""
    return int(BYTES_PER_PAIR) * int(n_patches) ** 2
