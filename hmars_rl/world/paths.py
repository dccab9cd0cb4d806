"""Distances and shortest paths on a :class:`~hmars_rl.world.grid.GridMap`, and Moving AI scenarios.

Every distance here is a shortest-path length over ``grid.graph``, the free-cell graph that
:mod:`hmars_rl.world.grid` builds from :data:`~hmars_rl.world.grid.MOVES` and
:func:`~hmars_rl.world.grid.step_is_legal`: unit steps when 4-connected, octile steps (1 and
sqrt 2, no corner cutting) when 8-connected. Cells are named by free index (row-major order
of the free cells) unless a function says it takes ``(row, col)``.

Moving AI ``.scen`` files (Sturtevant, "Benchmarks for Grid-Based Pathfinding", IEEE TCIAIG
4(2), 2012) give ``x`` = column and ``y`` = row; :func:`scenario_distances` re-solves them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np
from scipy.sparse.csgraph import breadth_first_order, dijkstra

from hmars_rl.errors import MapError
from hmars_rl.world.grid import MOVES, GridMap, n_moves, step_is_legal

#: Columns of a Moving AI ``.scen`` line, in file order.
SCEN_FIELDS = ("bucket", "map", "width", "height", "start_x", "start_y", "goal_x", "goal_y", "optimal_length")

#: Entries (float64) that one batch of Dijkstra rows may hold: about 64 MB.
_BATCH_ENTRIES = 8_000_000

#: Free cells from which a single-source 4-connected field uses BFS instead of Dijkstra.
_BFS_MIN_CELLS = 4096

# Move index of each (d_row, d_col) in {-1, 0, 1}^2, looked up as _MOVE_OF[d_row + 1, d_col + 1].
_MOVE_OF = np.full((3, 3), -1, dtype=np.int64)
_MOVE_OF[MOVES[:, 0] + 1, MOVES[:, 1] + 1] = np.arange(len(MOVES))

Cell = int | np.integer | tuple[int, int] | Sequence[int]


def _free_indices(grid: GridMap, sources: int | np.ndarray | Sequence[int], what: str = "source") -> np.ndarray:
    """``sources`` as a non-empty 1-D int64 array of valid free indices."""
    idx = np.atleast_1d(np.asarray(sources))
    if idx.size == 0:
        raise MapError(f"{grid.name}: no {what} cell given")
    if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
        raise MapError(f"{grid.name}: {what} cells must be free indices (integers), got {np.asarray(sources)!r}")
    bad = (idx < 0) | (idx >= grid.n_free)
    if bad.any():
        raise MapError(f"{grid.name}: {what} free index {int(idx[bad][0])} is outside 0..{grid.n_free - 1}")
    return idx.astype(np.int64, copy=False)


def _cell_index(grid: GridMap, cell: Cell, what: str) -> int:
    """Free index of ``cell``, given as a free index or a ``(row, col)`` pair."""
    if isinstance(cell, (int, np.integer)):
        return int(_free_indices(grid, cell, what)[0])
    try:
        row, col = (int(v) for v in cell)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise MapError(f"{grid.name}: {what} must be a free index or a (row, col) pair, got {cell!r}") from None
    return grid.index_of(row, col)


def _bfs_distances(grid: GridMap, source: int) -> np.ndarray:
    """Unit-step distances from one source by breadth-first search (4-connected maps only).

    scipy's BFS gives the visit order and parents but no depths. In BFS order the parent
    positions never decrease and each level is a contiguous run, so level k+2 starts at the
    first visit whose parent lies at or after the start of level k+1: a vectorised count,
    then one Python step per level (not per cell). Measured 1.7-2.4x faster than Dijkstra
    on the 4-connected 256x256 and 1024x1024 street maps, slower on maps of a few 1000 cells.
    """
    order, pred = breadth_first_order(grid.graph, source, directed=True, return_predecessors=True)
    pos = np.empty(grid.n_free, dtype=np.int64)
    pos[order] = np.arange(order.size)
    parent_pos = pos[pred[order[1:]]]  # of visits 1.., non-decreasing
    # first_child[j]: position of the first visit whose parent is at position >= j.
    first_child = np.ones(order.size + 1, dtype=np.int64)
    first_child[1:] += np.cumsum(np.bincount(parent_pos, minlength=order.size))
    starts = [0, 1]
    while starts[-1] < order.size:
        starts.append(int(first_child[starts[-1]]))
    dist = np.full(grid.n_free, np.inf)
    dist[order] = np.repeat(np.arange(len(starts) - 1, dtype=np.float64), np.diff(starts))
    return dist


def distance_field(
    grid: GridMap, sources: int | np.ndarray | Sequence[int], *, limit: float = np.inf
) -> np.ndarray:
    """Distance from the nearest of ``sources`` to every free cell.

    Dijkstra over ``grid.graph``; one source on a large 4-connected map takes a BFS instead.

    :param grid: the map; distances use its connectivity.
    :param sources: one free index or an array of them.
    :param limit: distances above ``limit`` are reported as ``inf`` (and not searched).
    :return: (N,) float64 in free-index order; ``inf`` beyond ``limit`` or unreachable.
    """
    idx = _free_indices(grid, sources)
    if not limit >= 0:
        raise MapError(f"{grid.name}: distance limit must be >= 0, got {limit!r}")
    if grid.connectivity == 4 and idx.size == 1 and np.isinf(limit) and grid.n_free >= _BFS_MIN_CELLS:
        return _bfs_distances(grid, int(idx[0]))
    # The graph is symmetric, so directed=True gives the same answer and skips symmetrising.
    return dijkstra(grid.graph, directed=True, indices=idx, min_only=True, limit=limit)


def distance_grid(grid: GridMap, sources: int | np.ndarray | Sequence[int], **kw: float) -> np.ndarray:
    """:func:`distance_field` painted on the (H, W) grid, ``inf`` on obstacles.

    :param kw: passed to :func:`distance_field` (``limit``).
    """
    out = np.full(grid.shape, np.inf)
    out[grid.free] = distance_field(grid, sources, **kw)
    return out


def shortest_path(grid: GridMap, start: Cell, goal: Cell) -> np.ndarray:
    """A shortest path from ``start`` to ``goal``, both included.

    :param start: a free index or a ``(row, col)`` pair.
    :param goal: a free index or a ``(row, col)`` pair.
    :return: (K, 2) int64 ``(row, col)`` cells; K = 1 when start == goal.
    :raises MapError: a cell is off the map or not searchable, or the goal is unreachable.
    """
    s, g = _cell_index(grid, start, "start"), _cell_index(grid, goal, "goal")
    _, pred = dijkstra(grid.graph, directed=True, indices=s, return_predecessors=True)
    if s != g and pred[g] < 0:
        r, c = grid.cells[g]
        raise MapError(f"{grid.name}: goal (row={r}, col={c}) is unreachable from the start")
    chain = [g]
    while chain[-1] != s:
        chain.append(int(pred[chain[-1]]))
    return grid.cells[np.array(chain[::-1], dtype=np.int64)].copy()


def descend(grid: GridMap, field: np.ndarray, start: Cell) -> np.ndarray:
    """A shortest path from ``start`` to the sources of a :func:`distance_field`, both ends included.

    Each step goes to a neighbour ``n`` with ``field[n] + cost(here, n) == field[here]``, so no
    search is needed once the field is known (one field serves every start).

    :param field: (N,) distances in free-index order, 0 at the sources.
    :raises MapError: ``start`` cannot reach a source (``inf`` in the field).
    """
    here = _cell_index(grid, start, "start")
    if not np.isfinite(field[here]):
        r, c = grid.cells[here]
        raise MapError(f"{grid.name}: no source is reachable from (row={r}, col={c})")
    g = grid.graph
    chain = [here]
    while field[here] > 0:
        lo, hi = g.indptr[here], g.indptr[here + 1]
        nbr, cost = g.indices[lo:hi], g.data[lo:hi]
        here = int(nbr[np.argmin(field[nbr] + cost)])
        chain.append(here)
    return grid.cells[np.array(chain, dtype=np.int64)].copy()


_SQRT2 = float(np.sqrt(2.0))


def path_cost(path: np.ndarray | Sequence[Sequence[int]]) -> float:
    """Length in cells of a path of adjacent cells: 1 per straight step, sqrt 2 per diagonal one,
    0 for a repeated cell (a "stay"). Geometry only, nothing is checked (a flyer's path may cross
    obstacles): :func:`path_length` is the checked form.

    Counted as ``straight + sqrt(2) * diagonal``, one rounding whatever the path's length.
    """
    cells = np.asarray(path, dtype=np.int64).reshape(-1, 2)
    if len(cells) < 2:
        return 0.0
    d = np.abs(np.diff(cells, axis=0))
    diag = (d[:, 0] > 0) & (d[:, 1] > 0)
    straight = (d[:, 0] > 0) != (d[:, 1] > 0)
    return float(straight.sum() + _SQRT2 * diag.sum())


def path_length(grid: GridMap, path: np.ndarray | Sequence[Sequence[int]]) -> float:
    """:func:`path_cost` of ``path``, each step checked with :func:`step_is_legal`.

    A repeated cell (a "stay") costs 0.

    :param path: (K, 2) ``(row, col)`` cells, K >= 1.
    :raises MapError: a cell is not free, or a step is not one legal move of this map.
    """
    cells = np.asarray(path, dtype=np.int64)
    if cells.ndim != 2 or cells.shape[1] != 2 or len(cells) == 0:
        raise MapError(f"{grid.name}: a path must be a non-empty (K, 2) array of (row, col), got shape {cells.shape}")
    row, col = cells[:1, 0], cells[:1, 1]
    if not step_is_legal(grid.free, row, col, 0)[0]:
        raise MapError(f"{grid.name}: path starts on (row={row[0]}, col={col[0]}), not a free cell")
    delta = np.diff(cells, axis=0)
    within = (np.abs(delta) <= 1).all(axis=1)
    moves = np.full(len(delta), -1, dtype=np.int64)
    moves[within] = _MOVE_OF[delta[within, 0] + 1, delta[within, 1] + 1]
    moves[moves >= n_moves(grid.connectivity)] = -1  # a diagonal is no move of a 4-connected map
    legal = moves >= 0
    for move in np.unique(moves[legal]):
        at = np.flatnonzero(moves == move)
        legal[at] = step_is_legal(grid.free, cells[at, 0], cells[at, 1], int(move))
    if not legal.all():
        k = int(np.flatnonzero(~legal)[0])
        raise MapError(
            f"{grid.name}: path step {k} from {tuple(cells[k].tolist())} to {tuple(cells[k + 1].tolist())} "
            f"is not a legal {grid.connectivity}-connected move"
        )
    return path_cost(cells)


def pair_distances(
    grid: GridMap,
    starts: np.ndarray | Sequence[int],
    goals: np.ndarray | Sequence[int],
    *,
    bounds: np.ndarray | Sequence[float] | None = None,
) -> np.ndarray:
    """Distance from ``starts[i]`` to ``goals[i]`` for many pairs, batched.

    Without ``bounds``: one Dijkstra per distinct start, in batches of rows.

    With ``bounds``: pairs are sorted by bound and each batch searches from both ends only to
    half its largest bound (plus one step), then takes the best meeting cell (a shortest path
    has a cell within half its length, plus one step, of both ends). That halves the searched
    area (measured 2.3-2.4x faster than without bounds on the Boston street maps). The answer
    is exact whenever the true distance is <= its bound; otherwise it is > the bound (or
    ``inf``), never smaller than the true distance.

    :param starts: (P,) free indices.
    :param goals: (P,) free indices.
    :param bounds: (P,) upper bounds expected to hold, e.g. a claimed optimal length.
    :return: (P,) float64 distances, ``inf`` where unreachable.
    """
    s = _free_indices(grid, starts, "start")
    g = _free_indices(grid, goals, "goal")
    if s.shape != g.shape:
        raise MapError(f"{grid.name}: {s.size} starts but {g.size} goals")
    rows = max(1, _BATCH_ENTRIES // grid.n_free)
    out = np.full(s.size, np.inf)
    if bounds is None:
        uniq, inverse = np.unique(s, return_inverse=True)
        for lo in range(0, uniq.size, rows):
            d = dijkstra(grid.graph, directed=True, indices=uniq[lo : lo + rows])
            pick = (inverse >= lo) & (inverse < lo + rows)
            out[pick] = d[inverse[pick] - lo, g[pick]]
        return out
    b = np.asarray(bounds, dtype=np.float64)
    if b.shape != s.shape:
        raise MapError(f"{grid.name}: {b.size} bounds for {s.size} pairs")
    step = float(grid.graph.data.max()) if grid.graph.nnz else 0.0
    order = np.argsort(b, kind="stable")
    per_batch = max(1, rows // 2)  # start rows and goal rows share the budget
    for lo in range(0, order.size, per_batch):
        at = order[lo : lo + per_batch]
        limit = max(float(b[at].max()), 0.0) / 2 + step
        ds = dijkstra(grid.graph, directed=True, indices=s[at], limit=limit)
        dg = dijkstra(grid.graph, directed=True, indices=g[at], limit=limit)
        out[at] = np.min(ds + dg, axis=1)
    return out


def load_scenarios(path: str | Path) -> np.ndarray:
    """Read a Moving AI ``.scen`` file (``version 1``, then one tab-separated problem a line).

    :return: structured array with fields :data:`SCEN_FIELDS`: ``bucket``, ``width``,
        ``height``, ``start_x``, ``start_y``, ``goal_x``, ``goal_y`` int64 (x = column,
        y = row), ``map`` str, ``optimal_length`` float64.
    :raises MapError: unreadable file, or a malformed line (named by file and line number).
    """
    path = Path(path)
    try:
        lines = path.read_text().replace("\r\n", "\n").split("\n")
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(f"{path}: cannot read scenario file ({exc})") from None
    first = 1 if lines and lines[0].split()[:1] == ["version"] else 0
    records = []
    for number, line in enumerate(lines[first:], start=first + 1):
        if line.strip():
            records.append(_parse_scen_line(line, f"{path}:{number}"))
    if not records:
        raise MapError(f"{path}: no scenario lines")
    name_len = max(len(r[1]) for r in records)
    dtype = [(f, f"U{name_len}" if f == "map" else np.float64 if f == "optimal_length" else np.int64) for f in SCEN_FIELDS]
    return np.array(records, dtype=dtype)


def _parse_scen_line(line: str, where: str) -> tuple:
    """One ``.scen`` line as a tuple in :data:`SCEN_FIELDS` order."""
    parts = line.rstrip().split("\t")
    if len(parts) != len(SCEN_FIELDS):
        parts = line.split()
    if len(parts) != len(SCEN_FIELDS):
        raise MapError(f"{where}: expected {len(SCEN_FIELDS)} fields ({' '.join(SCEN_FIELDS)}), got {len(parts)}")
    try:
        ints = [int(parts[0])] + [int(p) for p in parts[2:8]]
        length = float(parts[8])
    except ValueError as exc:
        raise MapError(f"{where}: malformed scenario line ({exc})") from None
    bucket, width, height, sx, sy, gx, gy = ints
    if width <= 0 or height <= 0:
        raise MapError(f"{where}: map size must be positive, got {width}x{height}")
    if not (0 <= sx < width and 0 <= gx < width and 0 <= sy < height and 0 <= gy < height):
        raise MapError(f"{where}: start ({sx}, {sy}) or goal ({gx}, {gy}) is outside the {width}x{height} map")
    if not (np.isfinite(length) and length >= 0):
        raise MapError(f"{where}: optimal_length must be a finite number >= 0, got {parts[8]!r}")
    return (bucket, parts[1], width, height, sx, sy, gx, gy, length)


def scenario_distances(grid: GridMap, scenarios: np.ndarray, *, slack: float | None = 1e-3) -> np.ndarray:
    """Re-solve Moving AI scenarios on ``grid`` (load the map with ``connectivity=8``).

    :param scenarios: from :func:`load_scenarios`, all for this map.
    :param slack: search each pair only up to ``optimal_length + slack`` (see
        :func:`pair_distances`): exact wherever the file's length is not too short; ``None``
        searches without bounds.
    :return: (S,) float64 distances; ``nan`` where the start or goal is not a searchable cell
        of ``grid`` (e.g. outside its largest component), ``inf`` where unreachable.
    :raises MapError: the scenarios are for a map of another size.
    """
    sizes = set(zip(scenarios["height"].tolist(), scenarios["width"].tolist()))
    if sizes - {grid.shape}:
        h, w = sorted(sizes - {grid.shape})[0]
        raise MapError(f"{grid.name}: scenarios are for a {h}x{w} map, this map is {grid.height}x{grid.width}")
    s = grid.cell_index[scenarios["start_y"], scenarios["start_x"]]
    g = grid.cell_index[scenarios["goal_y"], scenarios["goal_x"]]
    ok = (s >= 0) & (g >= 0)
    out = np.full(len(scenarios), np.nan)
    if ok.any():
        bounds = None if slack is None else scenarios["optimal_length"][ok] + slack
        out[ok] = pair_distances(grid, s[ok], g[ok], bounds=bounds)
    return out


def is_one_move(grid: GridMap, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether cell ``b`` is one legal move (or no move) from cell ``a`` on ``grid``."""
    d = np.asarray(b, dtype=np.int64) - np.asarray(a, dtype=np.int64)
    if np.abs(d).max() > 1:
        return False
    m = int(np.flatnonzero((MOVES == d).all(1))[0])
    a = np.asarray(a, dtype=np.int64)
    return m < n_moves(grid.connectivity) and bool(step_is_legal(grid.free, a[:1], a[1:2], m)[0])


def advance_path(grid: GridMap, path: np.ndarray, pos: tuple[int, int]) -> Optional[np.ndarray]:
    """The rest of ``path`` from an agent at ``pos``: trimmed when ``pos`` lies on it, joined by
    one move when ``pos`` is next to it (to the farthest such cell), else a fresh shortest path
    to its last cell; ``None`` when the target cannot be reached."""
    p = np.asarray(pos, dtype=np.int64)
    if len(path) == 0:
        return None
    on = np.flatnonzero((path == p).all(1))
    if on.size:
        return path[on[-1]:]
    close = np.flatnonzero(np.abs(path - p).max(1) <= 1)
    for j in close[::-1]:
        if is_one_move(grid, p, path[j]):
            return np.vstack([p[None], path[j:]])
    try:
        return shortest_path(grid, (int(p[0]), int(p[1])), (int(path[-1, 0]), int(path[-1, 1])))
    except MapError:
        return None
