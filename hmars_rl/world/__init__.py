"""The world: maps, connectivity and distances, the METIS hierarchy, belief math (numpy/scipy)."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from hmars_rl.world.grid import GridMap
from hmars_rl.world.memory import DISTANCE_BYTES, check_memory
from hmars_rl.world.paths import distance_field


@dataclasses.dataclass(frozen=True, eq=False)
class World:
    """A map with its region hierarchy: what the simulator and the planners share."""

    grid: GridMap
    hierarchy: "object"  # hmars_rl.world.hierarchy.Hierarchy (kept loose to avoid an import cycle)

    @property
    def finest(self):
        """The finest region level (the one directly above cells)."""
        return self.hierarchy.levels[-1]

    @functools.cached_property
    def region_distances(self) -> np.ndarray:
        """(n finest regions, n free cells) float32: path distance of every cell to each region.

        One multi-source Dijkstra per region, computed once per world (every simulator built on
        this world, e.g. one per evaluation episode, reuses it).
        """

        reg = self.finest.region_of_cell
        check_memory(f"the region distances of map {self.grid.name} ({self.finest.n_regions} regions, "
                     f"{self.grid.n_free} cells)", self.finest.n_regions * self.grid.n_free * DISTANCE_BYTES)
        return np.stack([distance_field(self.grid, np.flatnonzero(reg == k))
                         for k in range(self.finest.n_regions)]).astype(np.float32)


__all__ = ["GridMap", "World"]
