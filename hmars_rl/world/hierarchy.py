"""The region hierarchy of a map (H-MARS, paper section 3.1; DESIGN.md section 3).

The free-cell graph of a :class:`~hmars_rl.world.grid.GridMap` is partitioned with METIS into
contiguous regions; for an L-level hierarchy there are L-1 region levels above the cells, the
top one the coarsest. The default region count follows the paper: with N free cells, level l
(1 = top) holds about ``N**(l/L)`` regions, so every planning phase sees about ``N**(1/L)``
states. Levels below the top are built recursively: each region's induced subgraph is
partitioned again, so every fine region lies inside exactly one coarse region.

Every region is connected and nonempty: METIS is asked for contiguous parts, and any fragment
it still leaves is merged into the neighbouring region it shares the most edges with. The same
map and parameters (seed included) give the same regions, and a built hierarchy can be cached
on disk, keyed by the map's fingerprint and the parameters.

METIS runs in a helper process (:mod:`~hmars_rl.world.metis_process`): the bundled METIS draws
from libc's process-wide ``rand()``, and in the caller's process a native thread that calls
``rand()`` during a build (gRPC's, after an in-process Ray) would change its regions
(docs/BENCHMARKS.md, "METIS hierarchy").
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, shortest_path

from hmars_rl.errors import ConfigError, MapError
from hmars_rl.world import metis_process
from hmars_rl.world.grid import GridMap

log = logging.getLogger(__name__)

#: Bump when the arrays or their meaning change: old cache files are then ignored.
CACHE_FORMAT_VERSION = 1

#: Sources per shortest-path call: bounds the float64 scratch of a large travel matrix.
_TRAVEL_CHUNK = 1024


# --------------------------------------------------------------------------------------
# Data


@dataclasses.dataclass(frozen=True, eq=False)
class Level:
    """One level of regions. Region ids are ``0..K-1``; every region is connected and nonempty.

    :param region_of_cell: (N,) int32 region of each free cell (free-index order).
    :param n_regions: K, the number of regions.
    :param parent: (K,) int32 id of the enclosing region on the level above, or ``None`` for
        the top level.
    :param adjacency: (K, K) symmetric bool CSR: regions joined by at least one edge of the
        free-cell graph (no self loops).
    :param medoid: (K,) int64 free index of each region's medoid: the region cell nearest the
        region's centroid (ties to the lowest free index). Since
        ``sum_j |x - y_j|^2 = n |x - mean|^2 + const``, this is the exact medoid under the
        *squared* Euclidean distance (not under the plain or geodesic distance).
    :param travel: (K, K) float32 travel distance between regions, in cells (times
        ``cell_size_m`` for metres): the shortest path on the region adjacency graph whose edge
        weights are the Euclidean distances between the medoids of adjacent regions. An
        approximation of the geodesic medoid-to-medoid distance (exact neither way: it ignores
        obstacles along an edge and may detour through medoids); never below the straight-line
        distance between the medoids. Symmetric, zero diagonal.
    :param boundary_indptr: (K+1,) int64 CSR row pointers into ``boundary_cells``.
    :param boundary_cells: int64 free indices of the boundary cells, region by region, each
        region's in increasing free index: the cells with a graph neighbour in another region.
    :param sizes: (K,) int64 cell count of each region.
    :param cut: edge cut, the number of free-cell graph edges between different regions.
    """

    region_of_cell: np.ndarray
    n_regions: int
    parent: np.ndarray | None
    adjacency: sp.csr_matrix
    medoid: np.ndarray
    travel: np.ndarray
    boundary_indptr: np.ndarray
    boundary_cells: np.ndarray
    sizes: np.ndarray
    cut: int

    def boundary(self, k: int) -> np.ndarray:
        """Free indices of the boundary cells of region ``k`` (increasing)."""
        if not 0 <= k < self.n_regions:
            raise IndexError(f"region {k} out of range for a level of {self.n_regions} regions")
        return self.boundary_cells[self.boundary_indptr[k] : self.boundary_indptr[k + 1]]

    def expected_targets(self, p: np.ndarray) -> np.ndarray:
        """(K,) expected number of targets per region: the sum of the per-cell ``p`` by region."""
        p = np.asarray(p, dtype=np.float64)
        if p.shape != self.region_of_cell.shape:
            raise ValueError(f"p must have shape {self.region_of_cell.shape} (one value per free cell), got {p.shape}")
        return np.bincount(self.region_of_cell, weights=p, minlength=self.n_regions)

    def region_grid(self, grid: GridMap) -> np.ndarray:
        """(H, W) int32 region id of every cell of ``grid``, -1 on cells that are not free."""
        if grid.n_free != self.region_of_cell.size:
            raise MapError(
                f"{grid.name}: map has {grid.n_free} free cells, this hierarchy level has {self.region_of_cell.size}"
            )
        out = np.full(grid.shape, -1, dtype=np.int32)
        out[grid.free] = self.region_of_cell
        return out

    def neighbours(self, k: int) -> np.ndarray:
        """Ids of the regions adjacent to region ``k`` (increasing)."""
        return self.adjacency.indices[self.adjacency.indptr[k] : self.adjacency.indptr[k + 1]]


@dataclasses.dataclass(frozen=True, eq=False)
class Hierarchy:
    """Region levels of one map, top (coarsest) first; cells are the implicit bottom level.

    :param grid_fingerprint: :meth:`GridMap.fingerprint` of the map it was built for.
    :param levels: the region levels, coarsest first; ``levels[-1]`` holds the regions
        directly above the cells.
    :param seed: the METIS seed.
    :param build_seconds: wall time of the original build (also when loaded from the cache).
    :param stage_seconds: that build's time by stage (``metis``, ``connectivity``, ``levels``,
        ``travel``).
    :param from_cache: whether this object was read from the disk cache.
    """

    grid_fingerprint: str
    levels: tuple[Level, ...]
    seed: int
    build_seconds: float
    stage_seconds: Mapping[str, float] = dataclasses.field(default_factory=dict)
    from_cache: bool = False

    @property
    def n_levels(self) -> int:
        """Number of levels, cells included: an L-level hierarchy has L-1 region levels."""
        return len(self.levels) + 1

    @property
    def top(self) -> Level:
        return self.levels[0]

    @property
    def finest(self) -> Level:
        return self.levels[-1]

    def regions_of(self, cell: int) -> tuple[int, ...]:
        """The region ids of free cell ``cell`` on every level, top first."""
        return tuple(int(lv.region_of_cell[cell]) for lv in self.levels)


# --------------------------------------------------------------------------------------
# Arguments


def _check_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{name}: must be an integer, got {value!r}")
    return int(value)


def default_region_counts(n_cells: int, levels: int) -> list[int]:
    """Default total region count of each region level, top first: ``round(N**(l/L))``.

    Clamped to ``[1, N]`` and made non-decreasing down the levels.
    """
    counts: list[int] = []
    for lv in range(1, levels):
        k = int(round(n_cells ** (lv / levels)))
        counts.append(min(max(k, counts[-1] if counts else 1), n_cells))
    return counts


def resolve_region_counts(n_cells: int, levels: int, n_regions: int | Sequence[int] | None) -> list[int]:
    """The total region count per region level (top first), validated against N cells."""
    levels = _check_int("levels", levels)
    if levels < 2:
        raise ConfigError(f"levels: a hierarchy needs at least 2 levels (regions + cells), got {levels}")
    if n_regions is None:
        return default_region_counts(n_cells, levels)
    if isinstance(n_regions, (int, np.integer)) and not isinstance(n_regions, bool):
        if levels != 2:
            raise ConfigError(
                f"n_regions: give a list of {levels - 1} counts (one per region level) for levels={levels}, "
                f"got the single value {int(n_regions)}"
            )
        counts = [int(n_regions)]
    elif isinstance(n_regions, Sequence) and not isinstance(n_regions, str):
        counts = [_check_int("n_regions", k) for k in n_regions]
        if len(counts) != levels - 1:
            raise ConfigError(
                f"n_regions: levels={levels} needs {levels - 1} counts (one per region level), got {list(n_regions)}"
            )
    else:
        raise ConfigError(f"n_regions: must be an integer or a list of integers, got {n_regions!r}")
    for k in counts:
        if not 1 <= k <= n_cells:
            raise ConfigError(f"n_regions: each count must be between 1 and the map's {n_cells} free cells, got {k}")
    if any(b < a for a, b in zip(counts, counts[1:])):
        raise ConfigError(f"n_regions: counts must not decrease from the top level down, got {counts}")
    return counts


# --------------------------------------------------------------------------------------
# Partitioning


class _Edges:
    """The free-cell graph as directed edge arrays (both directions), computed once per build."""

    def __init__(self, graph: sp.csr_matrix) -> None:
        self.n = graph.shape[0]
        self.indptr = graph.indptr.astype(np.int64)
        self.src = np.repeat(np.arange(self.n, dtype=np.int64), np.diff(self.indptr))
        self.dst = graph.indices.astype(np.int64)

    def subgraph(self, keep: np.ndarray) -> sp.csr_matrix:
        """The graph holding only the edges where ``keep`` (built as CSR directly: no sort)."""
        counts = np.bincount(self.src[keep], minlength=self.n)
        indptr = np.concatenate([[0], np.cumsum(counts)])
        data = np.ones(int(indptr[-1]), dtype=np.int8)
        return sp.csr_matrix((data, self.dst[keep], indptr), shape=(self.n, self.n))


def _metis(graphs: Sequence[tuple[sp.csr_matrix, int]], seed: int) -> list[np.ndarray]:
    """METIS part id per vertex of each connected graph, ``k`` contiguous parts each (some may be
    empty). The partitions run in the METIS helper process (:mod:`~hmars_rl.world.metis_process`),
    one batch for all of them: there, no other thread can change METIS's draws."""
    out: list[np.ndarray | None] = []
    jobs, slots = [], []
    for graph, k in graphs:
        n = graph.shape[0]
        if k <= 1:
            out.append(np.zeros(n, dtype=np.int64))
        elif k >= n:
            out.append(np.arange(n, dtype=np.int64))
        else:
            slots.append(len(out))
            out.append(None)
            jobs.append((graph.indptr, graph.indices, int(k), seed))
    for slot, part in zip(slots, metis_process.parts(jobs) if jobs else []):
        out[slot] = part
    return out


def _merge_fragments(part: np.ndarray, edges: _Edges, allowed: np.ndarray) -> np.ndarray:
    """Make every region connected: merge each fragment into a neighbouring region.

    ``allowed`` masks the edges a region may use (for a recursive level, edges inside one
    parent, so a fragment never moves to another parent). A fragment, any component of a
    region but its largest, joins the region whose largest component it shares the most edges
    with (ties to the lowest id). Only merging into largest components guarantees progress:
    two fragments that only touch each other would otherwise swap regions for ever.
    """
    part = part.copy()
    while True:
        same = allowed & (part[edges.src] == part[edges.dst])
        n_comp, comp = connected_components(edges.subgraph(same), directed=False)
        comp_region = np.zeros(n_comp, dtype=np.int64)
        comp_region[comp] = part
        comp_size = np.bincount(comp, minlength=n_comp)
        # Largest component of each region (ties to the lowest component id).
        order = np.lexsort((np.arange(n_comp), -comp_size, comp_region))
        first = np.ones(n_comp, dtype=bool)
        first[1:] = comp_region[order[1:]] != comp_region[order[:-1]]
        is_main = np.zeros(n_comp, dtype=bool)
        is_main[order[first]] = True
        if is_main.all():
            return part
        cross = allowed & ~same
        cs, cd = comp[edges.src[cross]], comp[edges.dst[cross]]
        hit = ~is_main[cs] & is_main[cd]
        frag, target = cs[hit], comp_region[cd[hit]]
        if frag.size == 0:  # impossible on a connected graph; never loop for ever
            raise RuntimeError("region fragments touch no other region's main component")
        pairs, count = np.unique(np.stack([frag, target]), axis=1, return_counts=True)
        best = np.lexsort((pairs[1], -count, pairs[0]))
        keep = np.ones(best.size, dtype=bool)
        keep[1:] = pairs[0, best[1:]] != pairs[0, best[:-1]]
        new_region = comp_region.copy()
        new_region[pairs[0, best[keep]]] = pairs[1, best[keep]]
        part = new_region[comp]


def _allocate(total: int, sizes: np.ndarray) -> np.ndarray:
    """Split ``total`` parts among groups of ``sizes`` cells, proportionally (largest remainder).

    Every group gets at least 1 and at most its size.
    """
    quota = total * sizes / sizes.sum()
    share = np.floor(quota).astype(np.int64)
    short = total - int(share.sum())
    if short > 0:
        # Largest fractional part first, ties to the lower index (stable sort).
        share[np.argsort(-(quota - share), kind="stable")[:short]] += 1
    return np.clip(share, 1, sizes)


def _partition_within(
    graph: sp.csr_matrix, parent_of_cell: np.ndarray, n_parents: int, total: int, seed: int
) -> np.ndarray:
    """Partition each parent region's induced subgraph; child ids numbered parent by parent."""
    sizes = np.bincount(parent_of_cell, minlength=n_parents)
    share = _allocate(total, sizes)
    order = np.argsort(parent_of_cell, kind="stable")
    starts = np.concatenate([[0], np.cumsum(sizes)])
    offsets = np.concatenate([[0], np.cumsum(share)])
    part = np.empty(graph.shape[0], dtype=np.int64)
    cells = [order[starts[k] : starts[k + 1]] for k in range(n_parents)]
    local = _metis([(graph[c][:, c].tocsr(), int(share[k])) for k, c in enumerate(cells)], seed)
    for k in range(n_parents):
        part[cells[k]] = offsets[k] + local[k]
    return part


def _renumber(part: np.ndarray) -> tuple[np.ndarray, int]:
    """Consecutive ids 0..K-1 keeping the order of the old ids (drops empty regions)."""
    used, new = np.unique(part, return_inverse=True)
    return new.astype(np.int32), int(used.size)


# --------------------------------------------------------------------------------------
# Level arrays


def _medoids(region: np.ndarray, k: int, cells: np.ndarray) -> np.ndarray:
    """Free index of the cell nearest each region's centroid (ties to the lowest index)."""
    sizes = np.bincount(region, minlength=k)
    r, c = cells[:, 0].astype(np.float64), cells[:, 1].astype(np.float64)
    cr = np.bincount(region, weights=r, minlength=k) / sizes
    cc = np.bincount(region, weights=c, minlength=k) / sizes
    d = (r - cr[region]) ** 2 + (c - cc[region]) ** 2
    # Group cells by region (stable: increasing free index inside a group), take each
    # group's minimum, then the first cell reaching it.
    order = np.argsort(region, kind="stable")
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    d_sorted = d[order]
    best = np.minimum.reduceat(d_sorted, starts)
    hit = np.flatnonzero(d_sorted == np.repeat(best, sizes))
    first = hit[np.searchsorted(hit, starts)]
    return order[first].astype(np.int64)


def _travel(adjacency: sp.csr_matrix, medoid: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """(K, K) float32 shortest paths over the region graph, edges = medoid-to-medoid distance."""
    k = adjacency.shape[0]
    coo = adjacency.tocoo()
    pos = cells[medoid].astype(np.float64)
    w = np.hypot(*(pos[coo.row] - pos[coo.col]).T)
    # Symmetric already, so "directed" skips scipy's per-call symmetrisation.
    weighted = sp.csr_matrix((w, (coo.row, coo.col)), shape=(k, k))
    out = np.empty((k, k), dtype=np.float32)
    for lo in range(0, k, _TRAVEL_CHUNK):
        idx = np.arange(lo, min(lo + _TRAVEL_CHUNK, k))
        out[idx] = shortest_path(weighted, method="D", directed=True, indices=idx)
    # Paths summed in different orders can differ in the last bit: make it exactly symmetric.
    np.minimum(out, out.T, out=out)
    np.fill_diagonal(out, 0.0)
    return out


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _make_level(
    region: np.ndarray, k: int, parent: np.ndarray | None, edges: _Edges, cells: np.ndarray, timing: dict[str, float]
) -> Level:
    """All per-level arrays of a partition (``region`` consecutive, every region connected)."""
    t0 = time.perf_counter()
    ru, rv = region[edges.src], region[edges.dst]
    cross = ru != rv
    adjacency = sp.csr_matrix(
        (np.ones(int(cross.sum()), dtype=bool), (ru[cross], rv[cross])), shape=(k, k), dtype=bool
    )
    adjacency.sum_duplicates()
    adjacency.sort_indices()
    on_boundary = np.zeros(region.size, dtype=bool)
    on_boundary[edges.src[cross]] = True
    bcells = np.flatnonzero(on_boundary)
    bcells = bcells[np.argsort(region[bcells], kind="stable")]
    bptr = np.concatenate([[0], np.cumsum(np.bincount(region[bcells], minlength=k))]).astype(np.int64)
    medoid = _medoids(region, k, cells)
    t1 = time.perf_counter()
    travel = _travel(adjacency, medoid, cells)
    timing["levels"] = timing.get("levels", 0.0) + t1 - t0
    timing["travel"] = timing.get("travel", 0.0) + time.perf_counter() - t1
    for a in (adjacency.data, adjacency.indices, adjacency.indptr):
        a.setflags(write=False)
    return Level(
        region_of_cell=_frozen(region),
        n_regions=k,
        parent=None if parent is None else _frozen(parent.astype(np.int32)),
        adjacency=adjacency,
        medoid=_frozen(medoid),
        travel=_frozen(travel),
        boundary_indptr=_frozen(bptr),
        boundary_cells=_frozen(bcells.astype(np.int64)),
        sizes=_frozen(np.bincount(region, minlength=k).astype(np.int64)),
        cut=int(cross.sum()) // 2,
    )


# --------------------------------------------------------------------------------------
# Build + cache


def _build(grid: GridMap, counts: list[int], seed: int) -> Hierarchy:
    t_start = time.perf_counter()
    timing: dict[str, float] = {"metis": 0.0, "connectivity": 0.0}
    graph = grid.graph
    n_comp, _ = connected_components(graph, directed=False)
    if n_comp != 1:
        raise MapError(
            f"{grid.name}: free cells form {n_comp} components; build the map with GridMap.from_occupancy "
            "(keeps the largest) before partitioning"
        )
    edges = _Edges(graph)
    cells = np.asarray(grid.cells)
    levels: list[Level] = []
    parent_of_cell: np.ndarray | None = None
    for total in counts:
        t0 = time.perf_counter()
        if parent_of_cell is None:
            (raw,) = _metis([(graph, total)], seed)
            allowed = np.ones(edges.src.size, dtype=bool)
        else:
            raw = _partition_within(graph, parent_of_cell, levels[-1].n_regions, total, seed)
            allowed = parent_of_cell[edges.src] == parent_of_cell[edges.dst]
        t1 = time.perf_counter()
        region, k = _renumber(_merge_fragments(raw, edges, allowed))
        parent = None
        if parent_of_cell is not None:
            parent = np.zeros(k, dtype=np.int32)
            parent[region] = parent_of_cell
        timing["metis"] += t1 - t0
        timing["connectivity"] += time.perf_counter() - t1
        levels.append(_make_level(region, k, parent, edges, cells, timing))
        parent_of_cell = region
    return Hierarchy(
        grid_fingerprint=grid.fingerprint(),
        levels=tuple(levels),
        seed=seed,
        build_seconds=time.perf_counter() - t_start,
        stage_seconds=dict(timing),
    )


def cache_key(grid: GridMap, counts: Sequence[int], seed: int, levels: int) -> str:
    """Hash of the map fingerprint, the hierarchy parameters and the cache format version."""
    text = f"v{CACHE_FORMAT_VERSION}|{grid.fingerprint()}|L{levels}|k{','.join(map(str, counts))}|s{seed}"
    return hashlib.sha256(text.encode()).hexdigest()[:24]


_LEVEL_ARRAYS = ("region_of_cell", "medoid", "travel", "boundary_indptr", "boundary_cells", "sizes")


def _save(h: Hierarchy, path: Path) -> None:
    arrays: dict[str, np.ndarray] = {
        "format": np.array(CACHE_FORMAT_VERSION),
        "fingerprint": np.array(h.grid_fingerprint),
        "seed": np.array(h.seed),
        "n_levels": np.array(len(h.levels)),
        "build_seconds": np.array(h.build_seconds),
        "stage_names": np.array(sorted(h.stage_seconds)),
        "stage_values": np.array([h.stage_seconds[s] for s in sorted(h.stage_seconds)]),
    }
    for i, lv in enumerate(h.levels):
        for name in _LEVEL_ARRAYS:
            arrays[f"l{i}_{name}"] = getattr(lv, name)
        arrays[f"l{i}_meta"] = np.array([lv.n_regions, lv.cut])
        arrays[f"l{i}_adj_indptr"] = lv.adjacency.indptr
        arrays[f"l{i}_adj_indices"] = lv.adjacency.indices
        if lv.parent is not None:
            arrays[f"l{i}_parent"] = lv.parent
    path.parent.mkdir(parents=True, exist_ok=True)
    # Write beside the target and rename: a reader never sees a half-written file.
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.stem, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _load(path: Path, grid: GridMap, n_levels: int, seed: int) -> Hierarchy:
    """Read a cached hierarchy; any inconsistency raises (the caller then rebuilds)."""
    with np.load(path, allow_pickle=False) as z:
        if int(z["format"]) != CACHE_FORMAT_VERSION or str(z["fingerprint"]) != grid.fingerprint():
            raise ValueError("cache file is for another format or map")
        if int(z["n_levels"]) != n_levels - 1 or int(z["seed"]) != seed:
            raise ValueError("cache file is for other parameters")
        n = grid.n_free
        levels = []
        for i in range(n_levels - 1):
            k, cut = (int(v) for v in z[f"l{i}_meta"])
            a = {name: z[f"l{i}_{name}"] for name in _LEVEL_ARRAYS}
            adj_indptr, adj_indices = z[f"l{i}_adj_indptr"], z[f"l{i}_adj_indices"]
            parent = z[f"l{i}_parent"] if i > 0 else None
            ok = (
                a["region_of_cell"].shape == (n,)
                and a["medoid"].shape == (k,)
                and a["sizes"].shape == (k,)
                and a["travel"].shape == (k, k)
                and a["boundary_indptr"].shape == (k + 1,)
                and a["boundary_cells"].shape == (int(a["boundary_indptr"][-1]),)
                and adj_indptr.shape == (k + 1,)
                and adj_indices.shape == (int(adj_indptr[-1]),)
                and (parent is None or parent.shape == (k,))
                and int(a["sizes"].sum()) == n
            )
            if not ok:
                raise ValueError(f"cache file level {i} arrays are inconsistent")
            data = np.ones(adj_indices.size, dtype=bool)
            adjacency = sp.csr_matrix((data, adj_indices, adj_indptr), shape=(k, k))
            for arr in (adjacency.data, adjacency.indices, adjacency.indptr):
                arr.setflags(write=False)
            levels.append(
                Level(
                    region_of_cell=_frozen(a["region_of_cell"]),
                    n_regions=k,
                    parent=None if parent is None else _frozen(parent),
                    adjacency=adjacency,
                    medoid=_frozen(a["medoid"]),
                    travel=_frozen(a["travel"]),
                    boundary_indptr=_frozen(a["boundary_indptr"]),
                    boundary_cells=_frozen(a["boundary_cells"]),
                    sizes=_frozen(a["sizes"]),
                    cut=cut,
                )
            )
        stages = dict(zip((str(s) for s in z["stage_names"]), (float(v) for v in z["stage_values"])))
        return Hierarchy(
            grid_fingerprint=grid.fingerprint(),
            levels=tuple(levels),
            seed=seed,
            build_seconds=float(z["build_seconds"]),
            stage_seconds=stages,
            from_cache=True,
        )


def build_hierarchy(
    grid: GridMap,
    *,
    levels: int = 2,
    n_regions: int | Sequence[int] | None = None,
    seed: int = 0,
    cache_dir: str | Path | None = None,
) -> Hierarchy:
    """Partition ``grid``'s free cells into an ``levels``-level hierarchy of connected regions.

    :param grid: the map; its free cells must be one connected component (as
        :meth:`GridMap.from_occupancy` and :func:`~hmars_rl.world.maps.load_map` guarantee).
    :param levels: L, levels counting the cells: 2 = one region level above the cells.
    :param n_regions: total region count per region level, top first (a plain int for L=2).
        Default ``round(N**(l/L))`` for level l, so each level branches by about ``N**(1/L)``.
        METIS may leave a part empty, so a level can hold slightly fewer regions than asked.
    :param seed: METIS seed; the same map and parameters give the same regions.
    :param cache_dir: folder of the on-disk cache (``None``: no cache). A corrupt or stale
        file is ignored and rewritten.
    :raises ConfigError: ``levels`` < 2, or a region count not in ``[1, N]``.
    :raises MapError: the free cells are not connected.
    """
    seed = _check_int("seed", seed)
    counts = resolve_region_counts(grid.n_free, levels, n_regions)
    path = None
    if cache_dir is not None:
        path = Path(cache_dir).expanduser() / f"{cache_key(grid, counts, seed, levels)}.npz"
        if path.is_file():
            try:
                return _load(path, grid, levels, seed)
            except Exception as exc:  # a corrupt file must never stop a run: rebuild it
                log.warning("ignoring unreadable hierarchy cache %s (%s); rebuilding", path, exc)
    hierarchy = _build(grid, counts, seed)
    if path is not None:
        try:
            _save(hierarchy, path)
        except OSError as exc:
            log.warning("could not write hierarchy cache %s (%s)", path, exc)
    return hierarchy
