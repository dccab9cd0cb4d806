"""Building worlds and environments from a config."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Optional, Sequence

from hmars_rl.envs.config import EnvConfig, HierarchyConfig, MapConfig
from hmars_rl.envs.core import SearchCore
from hmars_rl.errors import ConfigError
from hmars_rl.world import World
from hmars_rl.world.generators import generate
from hmars_rl.world.grid import GridMap
from hmars_rl.world.hierarchy import build_hierarchy
from hmars_rl.world.maps import load_map
from hmars_rl.world.memory import MAP_BYTES_PER_CELL, check_memory


def default_cache_dir() -> Path:
    """Where hierarchies are cached when the config names no folder."""
    root = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(root) / "hmars_rl" / "hierarchy"


def build_grid(cfg: MapConfig, *, seed_offset: int = 0) -> GridMap:
    """The map a config names: a seeded procedural map or a file found on the maps search path."""
    if cfg.source == "file":
        return load_map(cfg.name, maps_dir=cfg.maps_dir, cell_size_m=cfg.cell_size_m, connectivity=cfg.connectivity)

    check_memory(f"a {cfg.height}x{cfg.width} map", cfg.height * cfg.width * MAP_BYTES_PER_CELL)
    return generate(cfg.generator, cfg.height, cfg.width, seed=cfg.seed + seed_offset, cell_size_m=cfg.cell_size_m,
                    connectivity=cfg.connectivity, **cfg.params)


def build_world(grid: GridMap, cfg: HierarchyConfig) -> World:
    """The map with its METIS hierarchy (from the disk cache when enabled)."""

    cache = (Path(cfg.cache_dir) if cfg.cache_dir else default_cache_dir()) if cfg.cache else None
    return World(grid, build_hierarchy(grid, levels=cfg.levels, n_regions=cfg.n_regions, seed=cfg.seed, cache_dir=cache))


def check_start_cells(config: EnvConfig, worlds: Sequence[World]) -> None:
    """A fixed start cell must lie on the map, and on a searchable cell for walking agents."""
    if config.start_cells is None:
        return
    n_drones = config.drones.count
    for i, (r, c) in enumerate(config.start_cells):
        flies = (config.drones if i < n_drones else config.humans).fly_over_obstacles
        for w in worlds:
            h, wd = w.grid.shape
            if not (0 <= r < h and 0 <= c < wd):
                raise ConfigError(f"env.start_cells[{i}]: [{r}, {c}] is off the {h}x{wd} map {w.grid.name}")
            if not flies and not w.grid.free[r, c]:
                raise ConfigError(f"env.start_cells[{i}]: [{r}, {c}] (a walking agent) is inside an obstacle of map {w.grid.name}")


def make_worlds(config: EnvConfig, n_maps: int = 1, *, grid: Optional[GridMap] = None) -> list[World]:
    """``n_maps`` worlds (procedural maps with seeds map.seed, map.seed + 1, ...) or the one given."""
    if grid is not None:
        grids = [grid]
    else:
        if config.map.source == "file" and n_maps != 1:
            raise ConfigError(f"n_maps: a file map gives one world, asked for {n_maps}")
        grids = [build_grid(config.map, seed_offset=i) for i in range(n_maps)]
    worlds = [build_world(g, config.hierarchy) for g in grids]
    check_start_cells(config, worlds)
    return worlds


#: The street maps a team may be trained on: the study map and three others. Every other street map
#: is kept unseen, for zero-shot tests (``NewYork_0_256`` first), so a config naming one is refused.
TRAINING_STREET_MAPS = ("Berlin_0_256", "Berlin_1_256", "Boston_0_256", "Paris_1_256")


def check_training_street_maps(names: Sequence[str], field: str = "train.street_maps") -> None:
    """Refuse a street map outside :data:`TRAINING_STREET_MAPS`, or one named twice."""
    for name in names:
        if name not in TRAINING_STREET_MAPS:
            raise ConfigError(f"{field}: {name!r} is not a training street map (choose from "
                              f"{', '.join(TRAINING_STREET_MAPS)}); the others are kept for zero-shot tests")
    twice = sorted({n for n in names if list(names).count(n) > 1})
    if twice:
        raise ConfigError(f"{field}: {twice[0]!r} is named twice")


@dataclasses.dataclass(frozen=True)
class MapPool:
    """The training maps of a run: ``procedural`` seeded maps of ``env.map`` (seeds map.seed ..
    map.seed + procedural - 1), then the street maps ``streets``. Position ``i`` in the pool is the
    world index of the run's cores, rollouts and teacher samples. Picklable: it travels to workers."""

    procedural: int
    streets: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        check_training_street_maps(self.streets)
        if self.procedural < 0 or len(self) < 1:
            raise ConfigError(f"training maps: need procedural >= 0 and at least one map, got {self.procedural} "
                              f"procedural and {len(self.streets)} street maps")

    def __len__(self) -> int:
        return self.procedural + len(self.streets)

    def grid(self, config: EnvConfig, i: int) -> GridMap:
        """The map at position ``i`` of the pool."""
        if i < self.procedural:
            return build_grid(config.map, seed_offset=i)
        m = config.map
        return load_map(self.streets[i - self.procedural], maps_dir=m.maps_dir, cell_size_m=m.cell_size_m,
                        connectivity=m.connectivity)

    def worlds(self, config: EnvConfig, positions: Optional[Sequence[int]] = None) -> list[World]:
        """The worlds at ``positions`` (all, in pool order, by default); they must share one shape."""
        positions = range(len(self)) if positions is None else positions
        grids = [self.grid(config, i) for i in positions]
        shape = (config.map.height, config.map.width)
        for g in grids:
            if g.shape != shape and g.name in self.streets:
                raise ConfigError(f"train.street_maps: {g.name} is {g.shape[0]}x{g.shape[1]}, the procedural maps "
                                  f"of env.map are {shape[0]}x{shape[1]}; a run's maps share one shape (set "
                                  f"env.map.height and env.map.width to {g.shape[0]} and {g.shape[1]})")
        worlds = [build_world(g, config.hierarchy) for g in grids]
        check_start_cells(config, worlds)
        return worlds


def make_core(config: EnvConfig, batch_size: int = 1, *, worlds: Optional[Sequence[World]] = None,
              device: str = "cpu"):
    """The batched :class:`~hmars_rl.envs.core.SearchCore` for a config."""

    worlds = list(worlds) if worlds is not None else make_worlds(config)
    check_start_cells(config, worlds)
    return SearchCore(config, worlds, batch_size, device)
