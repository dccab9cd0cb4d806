"""The occupancy grid and its free-cell graph.

A :class:`GridMap` is the searchable part of a map: a boolean ``free`` mask (rows x columns,
``True`` = passable) holding only the largest connected free component, with a cell size
in metres. Cells are addressed as ``(row, col)`` or by their *free index*, the position of
the cell among the free cells in row-major order; every per-cell array of the world
(belief, region ids, distances) is indexed that way.

Movement is 4-connected (unit steps) or 8-connected (octile: straight 1, diagonal sqrt 2,
a diagonal only when both side cells are free, so no corner of a blocked cell is cut).
The move table :data:`MOVES` and :func:`step_is_legal` are the one definition of a legal
step, used by the graph here and by the simulator.
"""

from __future__ import annotations

import dataclasses
import math
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from hmars_rl.errors import MapError

#: Moves as (d_row, d_col): index 0 is "stay", 1-4 the 4-connected moves (N, E, S, W),
#: 5-8 the diagonals (NE, SE, SW, NW). A 4-connected agent uses the first 5 entries.
MOVES = np.array(
    [(0, 0), (-1, 0), (0, 1), (1, 0), (0, -1), (-1, 1), (1, 1), (1, -1), (-1, -1)], dtype=np.int64
)
MOVE_NAMES = ("stay", "N", "E", "S", "W", "NE", "SE", "SW", "NW")


def n_moves(connectivity: int) -> int:
    """Number of move actions (stay included) for a connectivity of 4 or 8."""
    if connectivity not in (4, 8):
        raise MapError(f"connectivity: must be 4 or 8, got {connectivity!r}")
    return 5 if connectivity == 4 else 9


def move_cost(move: int) -> float:
    """Cost of move ``move``: 0 for stay, 1 straight, sqrt(2) diagonal."""
    return 0.0 if move == 0 else (1.0 if move <= 4 else math.sqrt(2.0))


def step_is_legal(free: np.ndarray, row: np.ndarray, col: np.ndarray, move: int) -> np.ndarray:
    """Whether move ``move`` from cells (row, col) lands on a free cell without cutting a corner.

    Works on numpy arrays of any shape; ``free`` is the (H, W) mask.
    """
    dr, dc = MOVES[move]
    h, w = free.shape
    r2, c2 = row + dr, col + dc
    inside = (r2 >= 0) & (r2 < h) & (c2 >= 0) & (c2 < w)
    ok = inside.copy()
    ok[inside] = free[r2[inside], c2[inside]]
    if dr != 0 and dc != 0:  # diagonal: both side cells must be free (no corner cutting)
        ok[ok] &= free[row[ok] + dr, col[ok]] & free[row[ok], col[ok] + dc]
    return ok


def grid_graph(free: np.ndarray, connectivity: int = 4) -> sp.csr_matrix:
    """Sparse symmetric adjacency of the free cells (free-index order), weighted by step cost."""
    n_moves(connectivity)
    h, w = free.shape
    index = np.full((h, w), -1, dtype=np.int64)
    rows, cols = np.nonzero(free)
    index[rows, cols] = np.arange(rows.size)
    src, dst, cost = [], [], []
    # Each undirected edge once (moves E, S, SE, SW), mirrored below.
    for move in ((2, 3) if connectivity == 4 else (2, 3, 6, 7)):
        legal = step_is_legal(free, rows, cols, move)
        dr, dc = MOVES[move]
        src.append(index[rows[legal], cols[legal]])
        dst.append(index[rows[legal] + dr, cols[legal] + dc])
        cost.append(np.full(int(legal.sum()), move_cost(move)))
    s, d, c = np.concatenate(src), np.concatenate(dst), np.concatenate(cost)
    n = rows.size
    graph = sp.csr_matrix((np.concatenate([c, c]), (np.concatenate([s, d]), np.concatenate([d, s]))), shape=(n, n))
    graph.sort_indices()
    return graph


def largest_component(free: np.ndarray, connectivity: int = 4) -> tuple[np.ndarray, int]:
    """The mask of the largest connected free component, and how many free cells were dropped."""
    free = np.asarray(free, dtype=bool)
    n_free = int(free.sum())
    if n_free == 0:
        raise MapError("map has no free cell")
    graph = grid_graph(free, connectivity)
    n_comp, labels = connected_components(graph, directed=False)
    if n_comp == 1:
        return free.copy(), 0
    keep = labels == np.argmax(np.bincount(labels))
    out = np.zeros_like(free)
    rows, cols = np.nonzero(free)
    out[rows[keep], cols[keep]] = True
    return out, n_free - int(keep.sum())


@dataclasses.dataclass(frozen=True, eq=False)
class GridMap:
    """The searchable cells of a map.

    :param free: (H, W) bool mask of the largest connected free component.
    :param cell_size_m: edge length of one cell in metres (the paper's study map: 3 m).
    :param name: a short name (the file stem for loaded maps).
    :param connectivity: 4 or 8; the graph that defines "connected" and the distances.
    :param dropped: free cells of the source outside the largest component (removed).
    """

    free: np.ndarray
    cell_size_m: float = 3.0
    name: str = "map"
    connectivity: int = 4
    dropped: int = 0

    def __post_init__(self) -> None:
        free = np.ascontiguousarray(self.free, dtype=bool)
        if free.ndim != 2:
            raise MapError(f"{self.name}: occupancy must be 2-D, got shape {free.shape}")
        if not free.any():
            raise MapError(f"{self.name}: map has no free cell")
        if not self.cell_size_m > 0:
            raise MapError(f"{self.name}: cell_size_m must be positive, got {self.cell_size_m!r}")
        n_moves(self.connectivity)
        free.setflags(write=False)
        object.__setattr__(self, "free", free)

    @classmethod
    def from_occupancy(
        cls, free: np.ndarray, *, cell_size_m: float = 3.0, name: str = "map", connectivity: int = 4
    ) -> "GridMap":
        """Keep the largest connected component of ``free`` (True = passable)."""
        try:
            kept, dropped = largest_component(free, connectivity)
        except MapError as exc:
            raise MapError(f"{name}: {exc}") from None
        return cls(kept, cell_size_m=cell_size_m, name=name, connectivity=connectivity, dropped=dropped)

    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape  # type: ignore[return-value]

    @property
    def height(self) -> int:
        return self.free.shape[0]

    @property
    def width(self) -> int:
        return self.free.shape[1]

    @cached_property
    def n_free(self) -> int:
        return int(self.free.sum())

    @cached_property
    def cells(self) -> np.ndarray:
        """(N, 2) int64 (row, col) of the free cells in free-index order."""
        out = np.argwhere(self.free)
        out.setflags(write=False)
        return out

    @cached_property
    def cell_index(self) -> np.ndarray:
        """(H, W) int64 free index of each cell, -1 where blocked."""
        idx = np.full(self.shape, -1, dtype=np.int64)
        idx[self.free] = np.arange(self.n_free)
        idx.setflags(write=False)
        return idx

    @cached_property
    def graph(self) -> sp.csr_matrix:
        """Adjacency of the free cells under this map's connectivity (weights = step costs)."""
        return grid_graph(self.free, self.connectivity)

    def index_of(self, row: int, col: int) -> int:
        """Free index of cell (row, col); MapError if it is off the map or not searchable."""
        if not (0 <= row < self.height and 0 <= col < self.width):
            raise MapError(f"{self.name}: cell (row={row}, col={col}) is off the {self.height}x{self.width} map")
        i = int(self.cell_index[row, col])
        if i < 0:
            raise MapError(f"{self.name}: cell (row={row}, col={col}) is an obstacle or outside the searchable area")
        return i

    def fingerprint(self) -> str:
        """A hash of the grid and its parameters: the key of on-disk caches."""
        import hashlib

        h = hashlib.sha256()
        h.update(np.packbits(self.free).tobytes())
        h.update(f"{self.shape}|{self.connectivity}".encode())
        return h.hexdigest()[:16]
