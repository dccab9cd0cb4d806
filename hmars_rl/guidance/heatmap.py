"""The four descriptive guidance types of paper section 4.2, and what each costs to read.

1. **state PMF, whole map**: every free cell with its probability ``p``;
2. **regional, whole map**: every region (of one hierarchy level) with its expected number
   of targets, ``Level.expected_targets(p)``;
3. **state PMF, limited horizon**: the free cells within ``horizon_cells`` (Euclidean) of the
   human, with their ``p``;
4. **dynamic**: type 2 while the recommendation is phase 2 (inter-regional), type 3 in phases
   1 and 3. A flat decision (a planner without phases) counts as phase 1/3 when its target lies
   within the horizon and as phase 2 otherwise.

**Visual load** of a heatmap: ``items``, the cells or regions a human must read, and
``entropy_bits``, the Shannon entropy of the shown values normalised to a distribution,
``-sum q log2 q`` with ``q = v / sum(v)`` (``log2(items)`` when all are equal, 0 when one item
holds everything): how spread out what must be scanned is.

**What the heatmap shows of the recommended target**: the target's *mass* is the belief that
makes it worth going to: for a cell target, ``p`` over the human's confirm footprint around it
(the human reward of DESIGN.md section 3); for a region target (phase 2), ``p`` over the region.
``coverage`` is the share of that mass lying on shown items (a region item shows all of its
cells' mass, at the region's resolution); ``salience`` is the value of the hottest shown item
that covers the target divided by the largest shown value (1: the target is where the map is
brightest). Both are NaN when the target has no mass.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from hmars_rl.world import World
from hmars_rl.world.belief import footprint_cells

#: Phases treated as cell-level (types 3 / 4 show the local PMF).
CELL_PHASES = (1, 3)


@dataclasses.dataclass(frozen=True, eq=False)
class Heatmap:
    """One descriptive heatmap as shown to one human at one step.

    :ivar type: the configured type, 1-4.
    :ivar shown: what is drawn: 1, 2 or 3 (type 4 resolves to 2 or 3).
    :ivar kind: ``"cells"`` (types 1, 3) or ``"regions"`` (type 2).
    :ivar items: (K,) int64 free-cell indices (cells) or region ids (regions), increasing.
    :ivar values: (K,) float64 ``p`` per cell or expected targets per region.
    :ivar level: non-negative hierarchy level of the regions (``None`` for cells).
    :ivar centre: (row, col) of the horizon's centre (type 3), else ``None``.
    :ivar horizon_cells: radius of the horizon (type 3), else ``None``.
    """

    type: int
    shown: int
    kind: str
    items: np.ndarray
    values: np.ndarray
    level: Optional[int] = None
    centre: Optional[tuple[int, int]] = None
    horizon_cells: Optional[float] = None

    @property
    def n_items(self) -> int:
        return int(self.items.size)

    @property
    def max(self) -> float:
        return float(self.values.max()) if self.values.size else 0.0

    @property
    def entropy_bits(self) -> float:
        return shown_entropy_bits(self.values)


def shown_entropy_bits(values: np.ndarray) -> float:
    """Shannon entropy (bits) of ``values`` normalised to sum 1; 0 for an empty or zero map."""
    v = np.asarray(values, dtype=np.float64)
    total = float(v.sum())
    if not total > 0:
        return 0.0
    q = v[v > 0] / total
    return float(-(q * np.log2(q)).sum())


def level_index(world: World, level: int) -> int:
    """``level`` (negative counts from the finest) as a non-negative index; IndexError if absent."""
    n = len(world.hierarchy.levels)
    if not -n <= level < n:
        raise IndexError(f"level {level} out of range for a hierarchy of {n} region level(s)")
    return level % n


def disc_cells(world: World, centre: tuple[int, int], radius: float) -> np.ndarray:
    """Free indices (increasing) of the free cells within Euclidean ``radius`` of ``centre``."""
    grid = world.grid
    idx = grid.cell_index[footprint_cells(centre, float(radius), grid.shape)]
    return np.sort(idx[idx >= 0]).astype(np.int64)


def resolve_type(heatmap_type: int, phase, *, position: tuple[int, int], target_cell: Optional[tuple[int, int]],
                 horizon_cells: float) -> int:
    """The type drawn (1, 2 or 3) for configured type ``heatmap_type`` and the recommendation's phase."""
    if heatmap_type != 4:
        return int(heatmap_type)
    if phase == 2:
        return 2
    if phase in CELL_PHASES or target_cell is None:
        return 3
    d2 = (target_cell[0] - position[0]) ** 2 + (target_cell[1] - position[1]) ** 2
    return 3 if d2 <= horizon_cells**2 else 2


def build_heatmap(world: World, p_free: np.ndarray, heatmap_type: int, *, phase, position: tuple[int, int],
                  target_cell: Optional[tuple[int, int]] = None, horizon_cells: float = 10.0,
                  level: int = -1) -> Heatmap:
    """The heatmap of ``heatmap_type`` (1-4) for a human at ``position``.

    :param p_free: (N,) belief of the free cells (free-index order).
    :param phase: the phase of the recommendation shown (1, 2, 3 or ``"flat"``), for type 4.
    """
    shown = resolve_type(heatmap_type, phase, position=position, target_cell=target_cell, horizon_cells=horizon_cells)
    if shown == 1:
        items = np.arange(p_free.size, dtype=np.int64)
        return Heatmap(heatmap_type, 1, "cells", items, np.asarray(p_free, dtype=np.float64))
    if shown == 2:
        li = level_index(world, level)
        lv = world.hierarchy.levels[li]
        values = lv.expected_targets(p_free)
        return Heatmap(heatmap_type, 2, "regions", np.arange(lv.n_regions, dtype=np.int64), values, level=li)
    items = disc_cells(world, position, horizon_cells)
    return Heatmap(heatmap_type, 3, "cells", items, np.asarray(p_free[items], dtype=np.float64),
                   centre=(int(position[0]), int(position[1])), horizon_cells=float(horizon_cells))


def target_cells(world: World, *, target_cell: Optional[tuple[int, int]], region: Optional[tuple[int, int]],
                 confirm_radius: float) -> np.ndarray:
    """Free indices whose belief makes the target worth going to (see the module docstring).

    :param region: ``(level, region id)`` for a region target (phase 2), else ``None``.
    """
    if region is not None:
        lv = world.hierarchy.levels[region[0]]
        return np.flatnonzero(lv.region_of_cell == region[1]).astype(np.int64)
    if target_cell is None:
        return np.zeros(0, dtype=np.int64)
    return disc_cells(world, target_cell, confirm_radius)


def shows_target(world: World, heatmap: Heatmap, p_free: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """``(coverage, salience)`` of the target cells ``target`` (free indices) on ``heatmap``."""
    mass = p_free[target]
    total = float(mass.sum())
    if not total > 0:
        return float("nan"), float("nan")
    if heatmap.kind == "regions":
        regions = world.hierarchy.levels[heatmap.level].region_of_cell[target]
        on = np.isin(regions, heatmap.items)
        covering = np.unique(regions[on])
        best = float(heatmap.values[np.searchsorted(heatmap.items, covering)].max()) if covering.size else 0.0
    else:
        on = np.isin(target, heatmap.items, assume_unique=True)
        best = float(mass[on].max()) if on.any() else 0.0
    top = heatmap.max
    coverage = float(mass[on].sum() / total)
    salience = best / top if top > 0 else float("nan")
    return coverage, salience


def visual_load(world: World, heatmap: Heatmap, p_free: np.ndarray, target: np.ndarray) -> dict[str, float]:
    """The per-step numbers of the guidance comparison: items, entropy_bits, coverage, salience."""
    coverage, salience = shows_target(world, heatmap, p_free, target)
    return {"items": float(heatmap.n_items), "entropy_bits": heatmap.entropy_bits, "coverage": coverage,
            "salience": salience}
