"""The world: maps, connectivity and distances, the METIS hierarchy, belief math (numpy/scipy)."""

from __future__ import annotations

import dataclasses

from hmars_rl.world.grid import GridMap


@dataclasses.dataclass(frozen=True, eq=False)
class World:
    """A map with its region hierarchy: what the simulator and the planners share."""

    grid: GridMap
    hierarchy: "object"  # hmars_rl.world.hierarchy.Hierarchy (kept loose to avoid an import cycle)

    @property
    def finest(self):
        """The finest region level (the one directly above cells)."""
        return self.hierarchy.levels[-1]


__all__ = ["GridMap", "World"]
