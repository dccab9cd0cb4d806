"""Tests of the METIS region hierarchy (hmars_rl.world.hierarchy)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from hmars_rl.errors import ConfigError, MapError
from hmars_rl.world.grid import GridMap
from hmars_rl.world.hierarchy import (
    Hierarchy,
    Level,
    _Edges,
    _merge_fragments,
    build_hierarchy,
    resolve_region_counts,
)
from hmars_rl.world.maps import load_map
from tests.conftest import requires_map

STREET_MAPS_256 = ("Berlin_0_256", "Berlin_1_256", "Boston_0_256", "NewYork_0_256", "Paris_0_256", "Paris_1_256")


@pytest.fixture(scope="module")
def small() -> GridMap:
    """A small map with obstacles (3270 free cells): loop references stay fast."""
    return load_map("random-64-64-20")


@pytest.fixture(scope="module")
def small_h(small: GridMap) -> Hierarchy:
    return build_hierarchy(small, levels=2)


@pytest.fixture(scope="module")
def boston() -> GridMap:
    return load_map("Boston_0_256")


def grid_edges(grid: GridMap) -> list[tuple[int, int]]:
    """Every directed free-cell graph edge, by a Python loop over the adjacency rows."""
    g = grid.graph
    return [(i, int(j)) for i in range(grid.n_free) for j in g.indices[g.indptr[i] : g.indptr[i + 1]]]


def region_components(grid: GridMap, level: Level) -> np.ndarray:
    """Number of connected components of each region (its within-region edges only)."""
    g = grid.graph.tocoo()
    r = level.region_of_cell
    keep = r[g.row] == r[g.col]
    within = grid.graph.copy().tocoo()
    within.data = keep.astype(np.int8)
    within = within.tocsr()
    within.eliminate_zeros()
    _, labels = connected_components(within, directed=False)
    n_comp = np.zeros(level.n_regions, dtype=np.int64)
    for region, comp in set(zip(r.tolist(), labels.tolist())):
        n_comp[region] += 1
    return n_comp


def assert_valid_level(grid: GridMap, level: Level) -> None:
    """Every region nonempty and connected, ids consecutive."""
    r = level.region_of_cell
    assert r.shape == (grid.n_free,)
    assert r.min() == 0 and r.max() == level.n_regions - 1
    sizes = np.bincount(r, minlength=level.n_regions)
    assert (sizes > 0).all(), "empty region"
    np.testing.assert_array_equal(sizes, level.sizes)
    comps = region_components(grid, level)
    assert (comps == 1).all(), f"regions {np.flatnonzero(comps != 1)[:10]} are not connected"


def assert_parents(coarse: Level, fine: Level) -> None:
    """Every fine region lies inside exactly one coarse region, the one its parent names."""
    assert fine.parent is not None and fine.parent.shape == (fine.n_regions,)
    pairs = set(zip(fine.region_of_cell.tolist(), coarse.region_of_cell.tolist()))
    assert len(pairs) == fine.n_regions, "a fine region straddles two coarse regions"
    for f, c in pairs:
        assert fine.parent[f] == c


# --------------------------------------------------------------------------------------
# Determinism and counts


_DIGESTS = """
import hashlib
from hmars_rl.world.maps import load_map
from hmars_rl.world.hierarchy import build_hierarchy
grid = load_map("Boston_0_256")
for _ in range(2):
    h = build_hierarchy(grid, levels=3, seed=0)
    assert h.grid_fingerprint == grid.fingerprint() and h.seed == 0
    print(" ".join(hashlib.sha256(a.tobytes()).hexdigest()[:16]
                   for level in h.levels for a in (level.region_of_cell, level.medoid, level.travel)))
"""


def test_same_seed_same_regions_in_one_process_and_across_processes() -> None:
    """Two builds in each of two fresh processes: equal regions, medoids and travel times.

    Fresh processes, so that nothing earlier tests left in this one (threads, RNG states) can
    make two builds agree or differ. Until 2026-12-17 METIS ran in the caller's process and this
    test, then building in the pytest process, failed in 2 of 3 fresh-clone CI runs: gRPC threads
    left by the Ray tests call libc's ``rand()``, which METIS draws from. METIS now runs in a
    helper process (``tests/test_metis_process.py`` shows a ``rand()`` thread no longer matters).
    """
    import subprocess
    import sys

    runs = [subprocess.run([sys.executable, "-c", _DIGESTS], capture_output=True, text=True, timeout=300)
            for _ in range(2)]
    for r in runs:
        assert r.returncode == 0, r.stderr
    digests = [d for r in runs for d in r.stdout.split()]
    # 2 processes x 2 builds x 2 levels x 3 arrays; equal builds repeat the same 6 digests
    assert len(digests) == 2 * 2 * 2 * 3 and len(set(digests)) == 2 * 3, digests


def test_default_count_two_levels(boston: GridMap) -> None:
    h = build_hierarchy(boston)
    assert h.n_levels == 2 and len(h.levels) == 1
    assert h.top.parent is None
    assert h.top.n_regions == round(math.sqrt(boston.n_free))


def test_default_counts_three_levels(boston: GridMap) -> None:
    n = boston.n_free
    h = build_hierarchy(boston, levels=3)
    assert h.n_levels == 3 and h.top is h.levels[0] and h.finest is h.levels[1]
    assert h.top.n_regions == round(n ** (1 / 3))
    assert abs(h.finest.n_regions - n ** (2 / 3)) <= 0.02 * n ** (2 / 3)
    assert h.top.parent is None
    assert_parents(h.top, h.finest)
    for level in h.levels:
        assert_valid_level(boston, level)
    # Fine ids are numbered parent by parent.
    assert (np.diff(h.finest.parent) >= 0).all()
    assert h.regions_of(0) == (int(h.top.region_of_cell[0]), int(h.finest.region_of_cell[0]))


def test_four_levels_explicit_counts(small: GridMap) -> None:
    h = build_hierarchy(small, levels=4, n_regions=[3, 20, 200])
    assert h.n_levels == 4 and [lv.n_regions for lv in h.levels][0] == 3
    for coarse, fine in zip(h.levels, h.levels[1:]):
        assert_parents(coarse, fine)
    for level in h.levels:
        assert_valid_level(small, level)


def test_resolve_region_counts() -> None:
    assert resolve_region_counts(10_000, 2, None) == [100]
    assert resolve_region_counts(1_000_000, 3, None) == [100, 10_000]
    assert resolve_region_counts(1, 3, None) == [1, 1]
    assert resolve_region_counts(50, 2, 7) == [7]
    assert resolve_region_counts(50, 3, (2, 9)) == [2, 9]


@pytest.mark.parametrize("name", STREET_MAPS_256)
def test_street_maps_regions_connected(name: str) -> None:
    grid = load_map(name)
    for levels in (2, 3):
        h = build_hierarchy(grid, levels=levels)
        for level in h.levels:
            assert_valid_level(grid, level)
        if levels == 3:
            assert_parents(h.top, h.finest)


def test_maze_three_levels_connected() -> None:
    # A maze where the recursive level needs the fragment merge (METIS alone leaves fragments).
    grid = load_map("maze-32-32-2")
    h = build_hierarchy(grid, levels=3)
    for level in h.levels:
        assert_valid_level(grid, level)
    assert_parents(h.top, h.finest)


# --------------------------------------------------------------------------------------
# Fragment merge


def line_map(n: int) -> GridMap:
    return GridMap(np.ones((1, n), dtype=bool))


def test_merge_fragment_into_only_neighbour() -> None:
    grid = line_map(7)
    edges = _Edges(grid.graph)
    part = np.array([0, 0, 1, 1, 0, 1, 1])
    out = _merge_fragments(part, edges, np.ones(edges.src.size, dtype=bool))
    np.testing.assert_array_equal(out, [0, 0, 1, 1, 1, 1, 1])


def test_merge_fragments_that_touch_each_other() -> None:
    # Fragments 2 (region 1) and 3 (region 0) touch each other: a naive merge swaps them forever.
    grid = line_map(6)
    edges = _Edges(grid.graph)
    out = _merge_fragments(np.array([0, 0, 1, 0, 1, 1]), edges, np.ones(edges.src.size, dtype=bool))
    np.testing.assert_array_equal(out, [0, 0, 0, 1, 1, 1])


def test_merge_fragment_prefers_most_shared_edges() -> None:
    # Region 2 = the bottom row plus the lone cell (1, 1), which has 2 edges to region 0
    # (up, left) and 1 each to regions 1 (right) and 3 (down).
    layout = np.array([[0, 0, 0, 1], [0, 2, 1, 1], [3, 3, 3, 1], [2, 2, 2, 2]])
    grid = GridMap(np.ones(layout.shape, dtype=bool))
    edges = _Edges(grid.graph)
    part = layout.ravel()
    expected = part.copy()
    expected[5] = 0
    out = _merge_fragments(part, edges, np.ones(edges.src.size, dtype=bool))
    np.testing.assert_array_equal(out, expected)
    # With region 0's edges forbidden (as a parent boundary would), a 1-1 tie: lowest id wins.
    crosses_zero = (part[edges.src] == 0) != (part[edges.dst] == 0)
    out = _merge_fragments(part, edges, ~crosses_zero)
    expected[5] = 1
    np.testing.assert_array_equal(out, expected)


# --------------------------------------------------------------------------------------
# Level arrays against loop references


def test_adjacency_matches_loop(small: GridMap, small_h: Hierarchy) -> None:
    level = small_h.top
    r = level.region_of_cell
    ref = np.zeros((level.n_regions, level.n_regions), dtype=bool)
    cut = 0
    for i, j in grid_edges(small):
        if r[i] != r[j]:
            ref[r[i], r[j]] = True
            cut += 1
    adj = level.adjacency.toarray().astype(bool)
    np.testing.assert_array_equal(adj, adj.T)
    np.testing.assert_array_equal(adj, ref)
    assert not adj.diagonal().any()
    assert level.cut == cut // 2
    for k in range(level.n_regions):
        np.testing.assert_array_equal(level.neighbours(k), np.flatnonzero(ref[k]))


def test_medoid_brute_force(small: GridMap, small_h: Hierarchy) -> None:
    level = small_h.top
    pos = small.cells.astype(np.float64)
    for k in range(level.n_regions):
        members = np.flatnonzero(level.region_of_cell == k)
        cost = ((pos[members, None, :] - pos[None, members, :]) ** 2).sum(axis=(1, 2))
        best = members[np.flatnonzero(np.isclose(cost, cost.min(), rtol=0, atol=1e-6))]
        assert level.region_of_cell[level.medoid[k]] == k
        assert level.medoid[k] == best.min()


def test_boundary_matches_loop(small: GridMap, small_h: Hierarchy) -> None:
    level = small_h.top
    r = level.region_of_cell
    ref: dict[int, set[int]] = {k: set() for k in range(level.n_regions)}
    for i, j in grid_edges(small):
        if r[i] != r[j]:
            ref[int(r[i])].add(i)
    assert level.boundary_indptr[-1] == level.boundary_cells.size
    for k in range(level.n_regions):
        assert level.boundary(k).tolist() == sorted(ref[k])
    with pytest.raises(IndexError):
        level.boundary(level.n_regions)


def test_expected_targets_matches_loop(small: GridMap, small_h: Hierarchy) -> None:
    level = small_h.top
    p = np.random.default_rng(0).random(small.n_free)
    ref = np.zeros(level.n_regions)
    for cell, k in enumerate(level.region_of_cell):
        ref[k] += p[cell]
    np.testing.assert_allclose(level.expected_targets(p), ref, rtol=1e-12)
    with pytest.raises(ValueError, match="shape"):
        level.expected_targets(p[:-1])


def test_travel_properties(small: GridMap, small_h: Hierarchy) -> None:
    level = small_h.top
    t = level.travel.astype(np.float64)
    k = level.n_regions
    assert level.travel.dtype == np.float32 and t.shape == (k, k)
    np.testing.assert_array_equal(t, t.T)
    assert (np.diag(t) == 0).all()
    assert (t[~np.eye(k, dtype=bool)] > 0).all() and np.isfinite(t).all()
    # Triangle inequality: t[i, j] <= t[i, m] + t[m, j] for every m.
    assert (t[:, None, :] <= t[:, :, None] + t[None, :, :] + 1e-3).all()
    pos = small.cells[level.medoid].astype(np.float64)
    euclid = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    assert (t >= euclid - 1e-3).all()
    # Floyd-Warshall reference on the medoid-weighted region graph.
    adj = level.adjacency.toarray().astype(bool)
    ref = np.where(adj, euclid, np.inf)
    np.fill_diagonal(ref, 0.0)
    for m in range(k):
        ref = np.minimum(ref, ref[:, m, None] + ref[None, m, :])
    np.testing.assert_allclose(t, ref, rtol=1e-5)


def test_region_grid(small: GridMap, small_h: Hierarchy) -> None:
    level = small_h.top
    img = level.region_grid(small)
    assert img.shape == small.shape and img.dtype == np.int32
    assert (img[~small.free] == -1).all()
    np.testing.assert_array_equal(img[small.free], level.region_of_cell)
    with pytest.raises(MapError, match="free cells"):
        level.region_grid(load_map("den312d"))


def test_level_arrays_read_only(small_h: Hierarchy) -> None:
    with pytest.raises(ValueError):
        small_h.top.region_of_cell[0] = 1


# --------------------------------------------------------------------------------------
# Cache


def assert_same(a: Hierarchy, b: Hierarchy) -> None:
    assert len(a.levels) == len(b.levels) and a.grid_fingerprint == b.grid_fingerprint
    for la, lb in zip(a.levels, b.levels):
        for name in ("region_of_cell", "medoid", "travel", "boundary_indptr", "boundary_cells", "sizes"):
            np.testing.assert_array_equal(getattr(la, name), getattr(lb, name))
            assert getattr(la, name).dtype == getattr(lb, name).dtype
        assert la.n_regions == lb.n_regions and la.cut == lb.cut
        assert (la.adjacency != lb.adjacency).nnz == 0
        if la.parent is None:
            assert lb.parent is None
        else:
            np.testing.assert_array_equal(la.parent, lb.parent)


def test_cache_hit(small: GridMap, tmp_path) -> None:
    first = build_hierarchy(small, levels=3, cache_dir=tmp_path)
    files = list(tmp_path.glob("*.npz"))
    assert len(files) == 1 and not first.from_cache
    second = build_hierarchy(small, levels=3, cache_dir=tmp_path)
    assert second.from_cache
    assert_same(first, second)
    assert second.build_seconds == pytest.approx(first.build_seconds)
    # Other parameters are another key.
    build_hierarchy(small, levels=3, seed=1, cache_dir=tmp_path)
    build_hierarchy(small, levels=2, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 3
    assert not list(tmp_path.glob("*.tmp"))


def test_corrupt_cache_rebuilt(small: GridMap, tmp_path) -> None:
    ref = build_hierarchy(small, cache_dir=tmp_path)
    (path,) = tmp_path.glob("*.npz")
    path.write_bytes(b"not a zip file")
    again = build_hierarchy(small, cache_dir=tmp_path)
    assert not again.from_cache
    assert_same(ref, again)
    assert build_hierarchy(small, cache_dir=tmp_path).from_cache  # the file was rewritten
    # A truncated file is ignored too.
    path.write_bytes(path.read_bytes()[:1000])
    assert not build_hierarchy(small, cache_dir=tmp_path).from_cache


# --------------------------------------------------------------------------------------
# Arguments and tiny maps


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(levels=1), "levels.*at least 2.*got 1"),
        (dict(levels=0), "got 0"),
        (dict(levels=True), "levels: must be an integer"),
        (dict(n_regions=0), "n_regions.*between 1 and.*got 0"),
        (dict(n_regions=-3), "got -3"),
        (dict(n_regions=3271), "3270 free cells, got 3271"),
        (dict(n_regions=2.5), "n_regions"),
        (dict(levels=3, n_regions=10), "list of 2 counts.*10"),
        (dict(levels=3, n_regions=[10]), r"needs 2 counts.*\[10\]"),
        (dict(levels=3, n_regions=[10, 5]), r"must not decrease.*\[10, 5\]"),
        (dict(seed="a"), "seed"),
    ],
)
def test_bad_args(small: GridMap, kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        build_hierarchy(small, **kwargs)


def test_disconnected_grid_rejected() -> None:
    free = np.ones((3, 5), dtype=bool)
    free[:, 2] = False
    with pytest.raises(MapError, match="2 components"):
        build_hierarchy(GridMap(free))


def test_tiny_map() -> None:
    free = np.ones((3, 5), dtype=bool)
    free[1, 1] = free[1, 3] = False
    grid = GridMap.from_occupancy(free)
    assert grid.n_free == 13
    h = build_hierarchy(grid)
    assert h.top.n_regions == round(math.sqrt(13))
    assert_valid_level(grid, h.top)
    h3 = build_hierarchy(grid, levels=3)
    for level in h3.levels:
        assert_valid_level(grid, level)
    assert_parents(h3.top, h3.finest)


def test_single_cell_map() -> None:
    grid = GridMap(np.ones((1, 1), dtype=bool))
    h = build_hierarchy(grid, levels=3)
    for level in h.levels:
        assert level.n_regions == 1 and level.cut == 0
        assert level.travel.shape == (1, 1) and level.travel[0, 0] == 0
        assert level.boundary(0).size == 0 and level.medoid[0] == 0


@pytest.mark.parametrize("k", [1, 13, 14, 15])
def test_region_count_up_to_n(k: int) -> None:
    free = np.ones((3, 5), dtype=bool)
    free[1, 2] = False
    grid = GridMap.from_occupancy(free)
    assert grid.n_free == 14
    if k > grid.n_free:
        with pytest.raises(ConfigError, match=f"{grid.n_free} free cells, got {k}"):
            build_hierarchy(grid, n_regions=k)
        return
    h = build_hierarchy(grid, n_regions=k)
    assert_valid_level(grid, h.top)
    assert h.top.n_regions <= k
    if k == grid.n_free:
        assert h.top.n_regions == k and (h.top.sizes == 1).all()


def test_map_smaller_than_default_levels() -> None:
    # A 2-cell map asked for 4 levels: default counts clamp to [1, N].
    grid = GridMap(np.ones((1, 2), dtype=bool))
    h = build_hierarchy(grid, levels=4)
    assert [lv.n_regions for lv in h.levels] == [1, 1, 2]
    for coarse, fine in itertools.pairwise(h.levels):
        assert_parents(coarse, fine)


STREET_MAPS_1024 = ("Berlin_0_1024", "Boston_0_1024", "NewYork_0_1024", "Paris_0_1024", "Paris_1_1024")


@pytest.mark.parametrize("name", [pytest.param(n, marks=requires_map(n)) for n in STREET_MAPS_1024])
def test_large_street_maps_regions_connected(name: str) -> None:
    """Every region of the 2-level hierarchy of each 1024 street map (~800k cells) is connected."""
    from scipy.sparse.csgraph import connected_components

    grid = load_map(name)
    level = build_hierarchy(grid, levels=2).finest
    assert level.n_regions == round(grid.n_free ** 0.5)
    coo = grid.graph.tocoo()
    same = level.region_of_cell[coo.row] == level.region_of_cell[coo.col]
    inside = sp.csr_matrix((np.ones(int(same.sum())), (coo.row[same], coo.col[same])), shape=grid.graph.shape)
    n_parts, labels = connected_components(inside, directed=False)
    assert n_parts == level.n_regions  # one component per region: each region connected, none empty
    assert np.bincount(level.region_of_cell, minlength=level.n_regions).min() > 0
