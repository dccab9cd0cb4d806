"""Building worlds and environments from a config."""

from __future__ import annotations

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


def make_core(config: EnvConfig, batch_size: int = 1, *, worlds: Optional[Sequence[World]] = None,
              device: str = "cpu"):
    """The batched :class:`~hmars_rl.envs.core.SearchCore` for a config."""

    worlds = list(worlds) if worlds is not None else make_worlds(config)
    check_start_cells(config, worlds)
    return SearchCore(config, worlds, batch_size, device)
