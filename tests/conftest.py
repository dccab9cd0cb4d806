"""Shared fixtures: small worlds built once per session."""

from __future__ import annotations

import numpy as np
import pytest

from hmars_rl.world import World
from hmars_rl.world.grid import GridMap
from hmars_rl.world.hierarchy import build_hierarchy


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
