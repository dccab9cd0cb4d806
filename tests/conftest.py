"""Shared fixtures: small worlds built once per session."""

from __future__ import annotations

import numpy as np
import pytest

from hmars_rl.world import World
from hmars_rl.world.grid import GridMap
from hmars_rl.world.hierarchy import build_hierarchy
from hmars_rl.world.maps import SHARED_MAPS, find_map_file


def map_file(name: str):
    """The file of map or scenario ``name`` on the search path (the shipped maps first, then
    ``../shared/maps/movingai``); the test skips with the reason when no folder has it."""
    path = find_map_file(name)
    if path is None:
        pytest.skip(f"map {name} not found ({SHARED_MAPS} absent or without it; the package ships only a few maps)")
    return path


def requires_map(*names: str):
    """Mark a test that needs maps or scenario files beyond those shipped: it skips, with the
    reason, when one is on no folder of the search path. ``pytest.param(..., marks=requires_map(n))``
    marks one case of a parametrized test."""
    missing = [n for n in names if find_map_file(n) is None]
    return pytest.mark.skipif(
        bool(missing),
        reason=f"map {', '.join(missing)} not found ({SHARED_MAPS} absent or without it; the package ships only a few maps)",
    )


def make_world(height: int = 20, width: int = 33, seed: int = 0, density: float = 0.2, connectivity: int = 4) -> World:
    free = np.random.default_rng(seed).random((height, width)) > density
    grid = GridMap.from_occupancy(free, name=f"rand{height}x{width}", connectivity=connectivity)
    return World(grid, build_hierarchy(grid))


@pytest.fixture(scope="session")
def small_world() -> World:
    """A non-square 20 x 33 random map: swapped axes fail loudly."""
    return make_world()


@pytest.fixture(scope="session")
def world8() -> World:
    return make_world(17, 24, seed=3, connectivity=8)
