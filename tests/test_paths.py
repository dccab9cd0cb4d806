"""Distances and paths, checked against the Moving AI scenarios and against closed forms."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.sparse.csgraph import dijkstra

from hmars_rl.errors import MapError
from hmars_rl.world.generators import city_blocks
from hmars_rl.world.grid import GridMap
from hmars_rl.world.maps import load_map, parse_movingai
from hmars_rl.world.paths import (
    _bfs_distances,
    descend,
    distance_field,
    distance_grid,
    load_scenarios,
    pair_distances,
    path_length,
    scenario_distances,
    shortest_path,
)
from tests.conftest import map_file

SQRT2 = math.sqrt(2.0)

# scenario file -> (map, lines, scenarios whose start/goal lie outside the largest component)
SCENARIOS = {
    "Berlin_0_256.map.scen": ("Berlin_0_256", 930, 2),
    "Boston_0_256.map.scen": ("Boston_0_256", 950, 0),
    "den312d.map.scen": ("den312d", 290, 0),
    "maze-32-32-2-random-1.scen": ("maze-32-32-2", 333, 0),
}


@pytest.fixture(scope="module")
def boston8() -> GridMap:
    return load_map("Boston_0_256", connectivity=8)


# ----------------------------------------------------------------------------- real scenarios


@pytest.mark.parametrize("scen_file", sorted(SCENARIOS))
def test_every_movingai_scenario_matches(scen_file: str) -> None:
    name, n_lines, n_outside = SCENARIOS[scen_file]
    grid = load_map(name, connectivity=8)
    scen = load_scenarios(map_file(scen_file))
    assert len(scen) == n_lines and set(scen["map"]) == {f"{name}.map"}
    dist = scenario_distances(grid, scen)
    outside = np.isnan(dist)
    # Berlin_0_256 has 2 problems (start and goal both) on an island the GridMap drops:
    # re-solve those on the raw mask, where every cell of the file is searchable.
    assert int(outside.sum()) == n_outside
    if n_outside:
        raw = GridMap(parse_movingai(map_file(f"{name}.map").read_text()), name=name, connectivity=8)
        dist[outside] = scenario_distances(raw, scen[outside])
    np.testing.assert_allclose(dist, scen["optimal_length"], rtol=0, atol=1e-6)


def test_unbounded_scenario_search_matches_too() -> None:
    grid = load_map("den312d", connectivity=8)
    scen = load_scenarios(map_file("den312d.map.scen"))
    np.testing.assert_allclose(scenario_distances(grid, scen, slack=None), scen["optimal_length"], atol=1e-6)


def test_bounded_pairs_are_exact_within_the_bound(boston8: GridMap) -> None:
    rng = np.random.default_rng(0)
    s, g = rng.integers(0, boston8.n_free, 40), rng.integers(0, boston8.n_free, 40)
    exact = pair_distances(boston8, s, g)
    assert np.isfinite(exact).all()
    np.testing.assert_allclose(pair_distances(boston8, s, g, bounds=exact + 1e-6), exact, atol=1e-9)
    loose = pair_distances(boston8, s, g, bounds=exact * 3 + 5)
    np.testing.assert_allclose(loose, exact, atol=1e-9)
    short = exact / 2  # bound too small: the answer is never below the true distance
    assert (pair_distances(boston8, s, g, bounds=short)[exact > 0] > short[exact > 0]).all()


def test_scenario_for_another_map_size(boston8: GridMap) -> None:
    scen = load_scenarios(map_file("den312d.map.scen"))
    with pytest.raises(MapError, match="81x65"):
        scenario_distances(boston8, scen)


def test_load_scenarios_columns() -> None:
    scen = load_scenarios(map_file("Berlin_0_256.map.scen"))
    first = scen[0]
    assert (first["bucket"], first["map"], first["width"], first["height"]) == (0, "Berlin_0_256.map", 256, 256)
    assert (first["start_x"], first["start_y"], first["goal_x"], first["goal_y"]) == (248, 165, 249, 164)
    assert first["optimal_length"] == 2.0


@pytest.mark.parametrize(
    ("line", "why"),
    [
        ("0\tm.map\t4\t4\t0\t0\t1", "expected 9 fields"),
        ("0\tm.map\t4\t4\t0\tzero\t1\t1\t1.0", "malformed"),
        ("0\tm.map\t4\t4\t0\t0\t9\t1\t1.0", "outside"),
        ("0\tm.map\t0\t4\t0\t0\t0\t0\t1.0", "positive"),
        ("0\tm.map\t4\t4\t0\t0\t1\t1\tnan", "optimal_length"),
    ],
)
def test_malformed_scenario_line_names_file_and_line(tmp_path: Path, line: str, why: str) -> None:
    good = "0\tm.map\t4\t4\t0\t0\t1\t1\t1.41421356"
    path = tmp_path / "bad.scen"
    path.write_bytes(("\r\n".join(["version 1", good, line, good]) + "\r\n").encode())
    with pytest.raises(MapError) as err:
        load_scenarios(path)
    assert f"{path}:3" in str(err.value) and why in str(err.value)


def test_empty_scenario_file(tmp_path: Path) -> None:
    (tmp_path / "empty.scen").write_text("version 1\n")
    with pytest.raises(MapError, match="empty.scen: no scenario lines"):
        load_scenarios(tmp_path / "empty.scen")


# ----------------------------------------------------------------------------- closed forms


@pytest.mark.parametrize("shape", [(7, 12), (50, 90)], ids=["dijkstra", "bfs"])  # 4500 cells takes the BFS
def test_4_connected_empty_grid_is_manhattan(shape: tuple[int, int]) -> None:
    grid = GridMap(np.ones(shape, bool), connectivity=4)
    r0, c0 = 3, 5
    want = np.abs(np.arange(shape[0])[:, None] - r0) + np.abs(np.arange(shape[1])[None, :] - c0)
    np.testing.assert_array_equal(distance_grid(grid, grid.index_of(r0, c0)), want)


def test_8_connected_empty_grid_is_octile() -> None:
    grid = GridMap(np.ones((9, 14), bool), connectivity=8)
    dr = np.abs(np.arange(9)[:, None] - 2)
    dc = np.abs(np.arange(14)[None, :] - 11)
    want = np.maximum(dr, dc) + (SQRT2 - 1) * np.minimum(dr, dc)
    np.testing.assert_allclose(distance_grid(grid, grid.index_of(2, 11)), want, atol=1e-12)


def test_bfs_equals_dijkstra_on_a_street_map() -> None:
    grid = load_map("Boston_0_256", connectivity=4)
    for source in (0, grid.n_free // 3, grid.n_free - 1):
        np.testing.assert_array_equal(_bfs_distances(grid, source), dijkstra(grid.graph, indices=source))


def test_no_corner_cutting() -> None:
    free = np.ones((3, 3), bool)
    free[1, 1] = False
    grid = GridMap(free, connectivity=8)
    d = distance_grid(grid, grid.index_of(0, 1))
    assert d[1, 0] == 2.0 and d[1, 2] == 2.0  # not sqrt 2 around the blocked centre
    assert d[1, 1] == np.inf
    assert distance_grid(grid, grid.index_of(0, 0))[2, 2] == 4.0  # corner cutting would give 2 + sqrt 2
    with pytest.raises(MapError, match="step 0"):
        path_length(grid, [(0, 1), (1, 0)])
    assert path_length(grid, [(0, 0), (0, 1), (0, 2), (1, 2)]) == 3.0


def test_non_square_map_by_hand() -> None:
    rows = ["......", ".@@@@.", "......"]  # 3x6, a wall in the middle row
    grid = GridMap(np.array([[c == "." for c in r] for r in rows]), connectivity=4)
    d = distance_grid(grid, grid.index_of(1, 0))
    assert d.shape == (3, 6)
    np.testing.assert_array_equal(d[0], [1, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(d[1], [0, np.inf, np.inf, np.inf, np.inf, 7])
    np.testing.assert_array_equal(d[2], d[0])
    grid8 = GridMap(grid.free, connectivity=8)
    # Every diagonal past the wall's ends would cut its corner, so 8-connected is no shorter.
    assert distance_grid(grid8, grid8.index_of(1, 0))[1, 5] == 7.0


def test_multi_source_and_limit(boston8: GridMap) -> None:
    sources = np.array([10, 20_000, 40_000])
    fields = np.stack([distance_field(boston8, s) for s in sources])
    np.testing.assert_allclose(distance_field(boston8, sources), fields.min(axis=0))
    capped = distance_field(boston8, sources, limit=25.0)
    near = fields.min(axis=0) <= 25.0
    np.testing.assert_allclose(capped[near], fields.min(axis=0)[near])
    assert np.isinf(capped[~near]).all() and near.sum() > 100


def test_bad_sources(boston8: GridMap) -> None:
    for bad, word in [([], "no source"), (boston8.n_free, "outside"), (-1, "outside"), (1.5, "integers")]:
        with pytest.raises(MapError, match=word):
            distance_field(boston8, bad)
    with pytest.raises(MapError, match="limit"):
        distance_field(boston8, 0, limit=-1.0)


# ----------------------------------------------------------------------------- shortest paths


@pytest.mark.parametrize("connectivity", [4, 8])
def test_shortest_path_length_equals_distance(connectivity: int) -> None:
    grid = city_blocks(60, 90, seed=4, connectivity=connectivity)
    rng = np.random.default_rng(1)
    for start, goal in rng.integers(0, grid.n_free, (5, 2)):
        path = shortest_path(grid, int(start), int(goal))
        assert tuple(path[0]) == tuple(grid.cells[start]) and tuple(path[-1]) == tuple(grid.cells[goal])
        assert path_length(grid, path) == pytest.approx(distance_field(grid, int(start))[goal], abs=1e-9)


def test_shortest_path_on_a_real_map_by_row_col(boston8: GridMap) -> None:
    start, goal = tuple(boston8.cells[5]), tuple(boston8.cells[-5])
    path = shortest_path(boston8, start, goal)
    assert path_length(boston8, path) == pytest.approx(distance_field(boston8, 5)[boston8.n_free - 5])
    assert shortest_path(boston8, start, start).tolist() == [list(start)]


def test_descending_a_region_field_is_a_shortest_path_to_the_region(boston8: GridMap) -> None:
    rng = np.random.default_rng(2)
    region = rng.choice(boston8.n_free, 40, replace=False)  # any source set: here 40 scattered cells
    field = distance_field(boston8, region)
    for start in rng.choice(boston8.n_free, 10, replace=False):
        path = descend(boston8, field, int(start))
        end = boston8.index_of(*path[-1])
        assert end in set(region.tolist()) and tuple(path[0]) == tuple(boston8.cells[start])
        # As long as the best Dijkstra path from the start to any cell of the region.
        assert path_length(boston8, path) == pytest.approx(distance_field(boston8, int(start))[region].min(), abs=1e-9)


def test_descend_refuses_an_unreachable_start(boston8: GridMap) -> None:
    field = np.full(boston8.n_free, np.inf)
    field[0] = 0
    with pytest.raises(MapError, match="no source is reachable"):
        descend(boston8, field, 5)


def test_shortest_path_errors() -> None:
    free = np.array([[True, True, False, True]])
    grid = GridMap(free, name="split", connectivity=8)  # built directly: two components kept
    with pytest.raises(MapError, match="unreachable"):
        shortest_path(grid, (0, 0), (0, 3))
    with pytest.raises(MapError, match="obstacle"):
        shortest_path(grid, (0, 0), (0, 2))
    with pytest.raises(MapError, match="off the"):
        shortest_path(grid, (0, 0), (1, 0))
    with pytest.raises(MapError, match="free index or a"):
        shortest_path(grid, "a", 0)


def test_path_length_rejects_bad_steps() -> None:
    grid = GridMap(np.ones((4, 4), bool), connectivity=4)
    assert path_length(grid, [(0, 0), (0, 0), (1, 0)]) == 1.0  # a stay costs nothing
    for path in ([(0, 0), (1, 1)], [(0, 0), (0, 2)], [(0, 0), (0, -1)]):
        with pytest.raises(MapError, match="not a legal 4-connected move"):
            path_length(grid, path)
    with pytest.raises(MapError, match="non-empty"):
        path_length(grid, np.zeros((0, 2), int))
    blocked = GridMap(np.array([[True, False]]))
    with pytest.raises(MapError, match="not a free cell"):
        path_length(blocked, [(0, 1)])
