"""Tests of the partition and belief pictures (hmars_rl.guidance.render)."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from PIL import Image

from hmars_rl.envs.view import PlannerView
from hmars_rl.world import World
from hmars_rl.world.grid import GridMap
from hmars_rl.world.hierarchy import build_hierarchy
from hmars_rl.world.maps import load_map
from hmars_rl.guidance.render import (
    MIN_NEIGHBOUR_DELTA_E,
    OBSTACLE_RGB,
    belief_figure,
    belief_grid,
    boundary_segments,
    colour_distance,
    partition_figure,
    partition_image,
    region_colours,
    render_belief,
    render_belief_from_view,
    render_partition,
)


@pytest.fixture(scope="module")
def small() -> World:
    """A random 20 x 30 map (non-square: rows = y)."""
    grid = GridMap.from_occupancy(np.random.default_rng(0).random((20, 30)) > 0.2, name="random-20x30")
    return World(grid, build_hierarchy(grid, n_regions=12))


@pytest.fixture(scope="module")
def block() -> World:
    """A 40 x 60 map with a 10 x 16 obstacle block at rows 15-24, columns 22-37."""
    free = np.ones((40, 60), dtype=bool)
    free[15:25, 22:38] = False
    grid = GridMap.from_occupancy(free, name="block")
    return World(grid, build_hierarchy(grid, n_regions=9))


@pytest.fixture(scope="module")
def boston() -> World:
    grid = load_map("Boston_0_256")
    return World(grid, build_hierarchy(grid))


def random_belief(world: World, seed: int = 0) -> np.ndarray:
    b = np.random.default_rng(seed).random(world.grid.shape) * 0.05
    b[~world.grid.free] = 0.0
    return b


def agents(world: World, n: int = 6, seed: int = 0) -> tuple[np.ndarray, list[str]]:
    cells = world.grid.cells
    pos = cells[np.random.default_rng(seed).choice(len(cells), n, replace=False)]
    return pos, ["drones"] * (n // 2) + ["humans"] * (n - n // 2)


def png_size(path) -> tuple[int, int]:
    with Image.open(path) as im:
        im.load()
        assert im.format == "PNG"
        return im.size


def adjacent_pairs(level) -> tuple[np.ndarray, np.ndarray]:
    a = level.adjacency.tocoo()
    return a.row, a.col


# --------------------------------------------------------------------------------------
# Colouring


@pytest.mark.parametrize("name", ["small", "block", "boston"])
def test_region_colours_differ_between_neighbours(name, request):
    world = request.getfixturevalue(name)
    level = world.finest
    c = region_colours(level)
    assert c.shape == (level.n_regions, 3)
    assert np.all((c >= 0) & (c <= 1))
    i, j = adjacent_pairs(level)
    assert i.size > 0
    assert not np.any(np.all(c[i] == c[j], axis=1)), "two adjacent regions share a colour"
    assert colour_distance(c[i], c[j]).min() >= MIN_NEIGHBOUR_DELTA_E
    # No region colour is (near) white: obstacles are white.
    assert colour_distance(c, np.array(OBSTACLE_RGB)).min() > 10


def test_region_colours_against_an_explicit_adjacency(small):
    """The adjacency the colouring respects is the real one of the free-cell grid."""
    grid, level = small.grid, small.finest
    regions = level.region_grid(grid)
    c = region_colours(level)
    for a, b in ((regions[:, :-1], regions[:, 1:]), (regions[:-1, :], regions[1:, :])):
        touch = (a >= 0) & (b >= 0) & (a != b)
        assert touch.any()
        assert np.all(np.any(c[a[touch]] != c[b[touch]], axis=1))


def test_region_colours_deterministic_and_seeded(boston):
    lv = boston.finest
    assert np.array_equal(region_colours(lv), region_colours(lv))
    assert np.array_equal(region_colours(lv, seed=3), region_colours(lv, seed=3))
    assert not np.array_equal(region_colours(lv, seed=0), region_colours(lv, seed=3))


def test_region_colours_every_level_of_a_three_level_hierarchy(boston):
    h = build_hierarchy(boston.grid, levels=3)
    for lv in h.levels:
        c = region_colours(lv)
        i, j = adjacent_pairs(lv)
        assert colour_distance(c[i], c[j]).min() >= MIN_NEIGHBOUR_DELTA_E


# --------------------------------------------------------------------------------------
# Partition picture


def test_partition_image_obstacles_white_and_regions_coloured(block):
    grid, level = block.grid, block.finest
    img = partition_image(block)
    assert img.shape == grid.shape + (3,)
    assert np.array_equal(img[20, 30], np.array(OBSTACLE_RGB))  # centre of the block
    assert np.all(img[~grid.free] == 1.0)
    colours = region_colours(level)
    regions = level.region_grid(grid)
    assert np.array_equal(img[grid.free], colours[regions[grid.free]])
    assert not np.any(np.all(img[grid.free] == 1.0, axis=1))


def test_partition_png_obstacle_pixel_is_white(block, tmp_path):
    """In the saved PNG, the pixel at the centre of the obstacle block is white."""
    fig = partition_figure(block)
    ax = fig.axes[0]
    path = tmp_path / "block.png"
    fig.savefig(path, dpi=100)
    s = block.grid.cell_size_m
    # Centre of the block (col 30, row 20) in data coordinates (metres) -> display pixels.
    x, y = ax.transData.transform((30.0 * s, 20.0 * s))
    with Image.open(path) as im:
        rgb = np.asarray(im.convert("RGB"))
    h = rgb.shape[0]
    assert tuple(rgb[int(round(h - y)), int(round(x))]) == (255, 255, 255)
    # A free cell near the corner is a region colour, not white.
    x, y = ax.transData.transform((3.5 * s, 3.5 * s))
    assert tuple(rgb[int(round(h - y)), int(round(x))]) != (255, 255, 255)


def test_boundary_segments_on_a_known_split():
    regions = np.array([[0, 0, 1], [0, 0, 1], [2, 2, -1]])
    segs = boundary_segments(regions)
    as_set = {tuple(map(tuple, s)) for s in segs}
    # Vertical border between regions 0 and 1 at x = 2 over rows 0-1 (merged into one segment);
    # horizontal border between 0 and 2 at y = 2 over columns 0-1; nothing along the -1 cell.
    assert as_set == {((2.0, 0.0), (2.0, 2.0)), ((0.0, 2.0), (2.0, 2.0))}
    assert boundary_segments(np.zeros((3, 3), dtype=int)).shape == (0, 2, 2)


@pytest.mark.parametrize("name", ["small", "boston"])
def test_render_partition_writes_a_png(name, request, tmp_path):
    world = request.getfixturevalue(name)
    path = render_partition(world, tmp_path / "sub" / f"{name}.png", dpi=100)
    assert path.is_file()
    w, h = png_size(path)
    assert 300 <= w <= 2000 and 300 <= h <= 2000


def test_render_partition_title_and_axes(boston):
    fig = partition_figure(boston)
    ax = fig.axes[0]
    title = ax.get_title()
    assert "47,651 cells" in title and f"{boston.finest.n_regions} regions" in title and "3 m" in title
    assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"
    assert ax.get_xlim() == (0.0, 768.0) and ax.get_ylim() == (768.0, 0.0)  # row 0 at the top


def test_non_square_map_extent(small):
    fig = partition_figure(small)
    ax = fig.axes[0]
    s = small.grid.cell_size_m
    assert ax.get_xlim() == (0.0, 30 * s) and ax.get_ylim() == (20 * s, 0.0)
    w, h = fig.get_size_inches()
    assert w > h  # 30 columns wide, 20 rows high


def test_render_partition_levels_and_custom_title(boston, tmp_path):
    world = World(boston.grid, build_hierarchy(boston.grid, levels=3))
    top = render_partition(world, tmp_path / "top.png", level=0, title="top level", dpi=60)
    assert top.is_file()
    assert partition_figure(world, level=0).axes[0].get_title() == f"{world.grid.name}: {world.grid.n_free:,} cells " \
        f"(3 m x 3 m) in {world.hierarchy.levels[0].n_regions} regions, level 1/2\n768 m x 768 m, obstacles in white"
    with pytest.raises(IndexError):
        partition_image(world, level=2)


# --------------------------------------------------------------------------------------
# Belief picture


def test_belief_grid_shapes(small):
    grid = small.grid
    b = random_belief(small)
    g1 = belief_grid(small, b)
    g2 = belief_grid(small, b[grid.free])
    g3 = belief_grid(small, b.reshape(-1))
    for g in (g2, g3):
        assert np.array_equal(np.isnan(g), np.isnan(g1)) and np.allclose(g[grid.free], g1[grid.free])
    assert np.isnan(g1[~grid.free]).all()
    with pytest.raises(ValueError):
        belief_grid(small, np.zeros((3, 3)))


@pytest.mark.parametrize("name", ["small", "boston"])
def test_render_belief_writes_a_png(name, request, tmp_path):
    world = request.getfixturevalue(name)
    pos, groups = agents(world)
    cells = world.grid.cells
    path = render_belief(
        world, random_belief(world), tmp_path / f"{name}_belief.png",
        positions=pos, groups=groups, mines=cells[:2], defused=cells[-1:], title="t", dpi=80,
    )
    w, h = png_size(path)
    assert 600 <= w <= 3000 and 250 <= h <= 1500 and w > h  # two panels side by side


def test_belief_figure_panels(boston):
    grid, level = boston.grid, boston.finest
    b = random_belief(boston, 1)
    pos, groups = agents(boston)
    fig = belief_figure(boston, b, positions=pos, groups=groups, mines=grid.cells[:3])
    assert len(fig.axes) == 2
    left, right = fig.axes
    labels = [cax.get_ylabel() for ax in (left, right) for cax in ax.child_axes]  # the colour bars
    assert labels == ["P(target in cell)", "expected number of targets in region"]
    # The right panel's image holds each region's expected targets on its cells.
    right_img = right.get_images()[0].get_array()
    expect = level.expected_targets(b[grid.free])
    regions = level.region_grid(grid)
    assert np.allclose(right_img.data[grid.free], expect[regions[grid.free]])
    assert right_img.mask[~grid.free].all() and not right_img.mask[grid.free].any()
    left_img = left.get_images()[0].get_array()
    assert np.allclose(left_img.data[grid.free], b[grid.free]) and left_img.mask[~grid.free].all()
    # Viridis, obstacles (masked) light grey, distinct from the lowest probability colour.
    cmap = left.get_images()[0].get_cmap()
    assert cmap.name.startswith("viridis")
    bad, low = np.array(cmap.get_bad())[:3], np.array(cmap(0.0))[:3]
    assert colour_distance(bad, low) > 50
    # Agents on both panels: one scatter per group, plus the mines.
    for ax in (left, right):
        markers = {c.get_label() for c in ax.collections if c.get_label()}
        assert {"drone (3)", "human (3)", "confirmed mine (3)"} <= markers
    legend_labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend_labels == ["drone (3)", "human (3)", "confirmed mine (3)"]


def test_belief_flat_mines_and_log_scale(small, tmp_path):
    grid = small.grid
    b = random_belief(small)
    b[grid.free] += 1e-4
    flat = grid.cells[:2, 0] * grid.width + grid.cells[:2, 1]
    fig = belief_figure(small, b, mines=flat, log_pmf=True)
    offsets = fig.axes[0].collections[0].get_offsets()
    s = grid.cell_size_m
    assert np.allclose(offsets, (grid.cells[:2, ::-1] + 0.5) * s)
    assert not fig.legends[0].get_texts()[0].get_text().startswith("drone")
    with pytest.raises(ValueError):
        belief_figure(small, b, positions=[[0, 0]], groups=["drones", "humans"])
    with pytest.raises(ValueError):
        belief_figure(small, b, positions=[[100, 0]], groups=["drones"])


def test_render_belief_from_view(boston, tmp_path):
    grid = boston.grid
    h, w = grid.shape
    belief = random_belief(boston).astype(np.float32)
    pos, groups = agents(boston, 4)
    mine_rc = grid.cells[[10, 20, 30]]
    view = PlannerView(
        world=boston,
        agent_names=("drone_0", "drone_1", "human_0", "human_1"),
        agent_groups=tuple(groups),
        belief=belief,
        searched=np.zeros((h, w), dtype=bool),
        positions=pos.astype(np.int64),
        mine_cells=(mine_rc[:, 0] * w + mine_rc[:, 1]).astype(np.int64),
        mine_confirmed=np.array([True, True, False]),
        mine_defused=np.array([False, True, False]),
        goal_region=np.full(4, -1, dtype=np.int64),
        t=np.array([17], dtype=np.int64),
    )
    path = render_belief_from_view(view, tmp_path / "view.png", dpi=60)
    assert path.is_file() and png_size(path)[0] > 300


def test_no_pyplot_state(small, tmp_path):
    """Rendering never goes through pyplot (no global figures, no interactive backend)."""
    before = "matplotlib.pyplot" in sys.modules
    render_partition(small, tmp_path / "a.png", dpi=50)
    render_belief(small, random_belief(small), tmp_path / "b.png")
    if not before:
        assert "matplotlib.pyplot" not in sys.modules
