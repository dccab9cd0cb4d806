"""Exact value iteration on deterministic move graphs, and the greedy path it defines.

The MDPs of MARS and H-MARS (DESIGN.md section 5) share one shape:

- states: a set of cells (all free cells, one region, a local window, ...), numbered 0..S-1;
- actions: stay, or move to a graph neighbour; moves are deterministic;
- reward ``r[s]`` is received at every step spent in ``s`` (on entering it and while staying),
  so the reward of a cell is static while the belief is: planning is redone when it changes.

Bellman's equation is ``V(s) = r(s) + gamma * max(V(s), max_{n in N(s)} V(n))``. The optimal
policy walks to some cell and stays there for ever; the value of a start is the discounted
sum of the rewards along the way plus ``gamma^K r(target) / (1 - gamma)``: the trade-off
between how good a target is and how far it lies.

Neighbours are given as a *neighbour table*: an (S, D+1) int array whose column 0 is the state
itself (the stay action) and whose other columns list the neighbours, padded with the state
itself. One iteration is then ``V_new = r + gamma * V[table].max(1)``: one gather and one
reduction for all states (as fast as ``np.maximum.reduceat`` over the CSR arrays and simpler
for sub-graphs). :func:`neighbour_table` builds it from a scipy CSR graph or ``(indptr,
indices)``; :func:`sub_table` restricts it to a subset of states (a window, a region).

Iteration starts from the value of staying for ever, ``r / (1 - gamma)``: a lower bound of
``V*`` that the Bellman operator can only raise, so the iterates increase monotonically and
``V_k(s)`` is exactly the best value over plans of at most ``k`` moves. Far from any reward
nothing changes, and on a graph of diameter ``D`` the iteration is exact after at most
``D + 1`` sweeps when the best plans are shortest paths; it stops when the largest change is at
most ``tol`` or after ``max_iter`` sweeps.
"""

from __future__ import annotations

from typing import Optional, Union

import numpy as np
import scipy.sparse as sp

from hmars_rl.errors import ConfigError

try:
    import numba
except ImportError:  # optional (the ``fast`` extra): the numpy sweep gives the same values, slower
    numba = None

#: Whether :func:`value_iteration` sweeps with the compiled kernel (numba installed). Both sweeps
#: do the same float operations in the same order per state (gather, max, times gamma, plus r),
#: so their values are bit for bit equal (tests/test_valueiter.py); set it False to time the
#: numpy sweep (benchmarks/bench_mars.py).
COMPILED = numba is not None


def _compiled_sweeps(columns: np.ndarray, v: np.ndarray, r: np.ndarray, gamma: float, tol: float,
                     max_iter: int, new: np.ndarray) -> tuple[np.ndarray, int]:
    """The loop of :func:`value_iteration` state by state: one pass over the table per sweep
    instead of a dozen array passes (numpy's), the same values."""
    n_cols, n = columns.shape
    for sweep in range(1, max_iter + 1):
        delta = 0.0
        for s in range(n):
            m = v[columns[0, s]]
            for d in range(1, n_cols):
                x = v[columns[d, s]]
                if x > m:  # noqa: PLR1730 (numpy's maximum, spelled out: the same value on a tie)
                    m = x
            m = m * gamma
            m = m + r[s]
            delta = max(delta, abs(m - v[s]))
            new[s] = m
        v, new = new, v
        if delta <= tol:
            return v, sweep
    return v, max_iter


if numba is not None:
    _compiled_sweeps = numba.njit(cache=True, nogil=True)(_compiled_sweeps)

Neighbours = Union[sp.spmatrix, sp.sparray, tuple[np.ndarray, np.ndarray], np.ndarray]


def neighbour_table(graph: Neighbours) -> np.ndarray:
    """(S, D+1) int64 table: column 0 the state itself (stay), then its neighbours, padded with itself.

    :param graph: a square scipy sparse matrix (its nonzero pattern), ``(indptr, indices)`` CSR
        arrays, or an (S, D) int array of neighbour ids with ``-1`` for none (self columns are
        added).
    """
    if isinstance(graph, np.ndarray):
        table = np.asarray(graph)
        if table.ndim != 2 or not np.issubdtype(table.dtype, np.integer):
            raise ValueError(f"a neighbour table must be a 2-D int array, got {table.dtype} of shape {table.shape}")
        s = table.shape[0]
        if ((table < -1) | (table >= s)).any():
            raise ValueError(f"neighbour ids must lie in -1..{s - 1}")
        own = np.arange(s, dtype=np.int64)[:, None]
        table = np.where(table < 0, own, table.astype(np.int64))
        return np.ascontiguousarray(np.concatenate([own, table], 1))
    if isinstance(graph, tuple):
        indptr, indices = (np.asarray(a, dtype=np.int64) for a in graph)
    else:
        csr = sp.csr_matrix(graph)
        if csr.shape[0] != csr.shape[1]:
            raise ValueError(f"graph must be square, got shape {csr.shape}")
        indptr, indices = csr.indptr.astype(np.int64), csr.indices.astype(np.int64)
    s = indptr.size - 1
    deg = np.diff(indptr)
    width = int(deg.max()) if s and deg.size else 0
    table = np.repeat(np.arange(s, dtype=np.int64)[:, None], width + 1, axis=1)
    if indices.size:
        row = np.repeat(np.arange(s, dtype=np.int64), deg)
        col = np.arange(indices.size, dtype=np.int64) - indptr[row] + 1
        table[row, col] = indices
    return table


def sub_table(table: np.ndarray, states: np.ndarray, scratch: Optional[np.ndarray] = None) -> np.ndarray:
    """The neighbour table of the sub-graph induced by ``states`` (ids 0..len(states)-1 in order).

    Moves leaving the subset become stays. ``scratch``: an optional (S,) int64 array filled with
    -1, used as the global-to-local map and restored before returning (saves an allocation per
    call on large graphs).
    """
    states = np.asarray(states, dtype=np.int64)
    own = scratch is not None
    local = scratch if own else np.full(table.shape[0], -1, dtype=np.int64)
    local[states] = np.arange(states.size, dtype=np.int64)
    sub = local[table[states]]
    if own:
        local[states] = -1
    return np.where(sub < 0, np.arange(states.size, dtype=np.int64)[:, None], sub)


def _check(reward: np.ndarray, table: np.ndarray, gamma: float, tol: float, max_iter: int) -> None:
    if not (isinstance(gamma, (int, float, np.floating)) and 0.0 <= gamma < 1.0):
        raise ConfigError(f"gamma: must lie in [0, 1), got {gamma!r}")
    if not (isinstance(tol, (int, float, np.floating)) and tol > 0):
        raise ConfigError(f"tol: must be > 0, got {tol!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ConfigError(f"max_iter: must be an integer >= 1, got {max_iter!r}")
    if reward.ndim != 1 or reward.shape[0] != table.shape[0]:
        raise ValueError(f"reward must have shape ({table.shape[0]},), got {reward.shape}")
    if not np.isfinite(reward).all():
        raise ValueError("reward must be finite")


def value_iteration(
    graph: Neighbours,
    reward: np.ndarray,
    gamma: float,
    tol: float = 1e-6,
    max_iter: int = 1000,
    *,
    init: Optional[np.ndarray] = None,
) -> tuple[np.ndarray, int]:
    """Solve ``V(s) = r(s) + gamma * max(V(s), max_n V(n))`` by value iteration.

    :param graph: a neighbour table from :func:`neighbour_table` (an (S, D+1) int array whose
        column 0 is the state itself), or anything :func:`neighbour_table` accepts (a sparse
        graph or ``(indptr, indices)``); a 2-D int array without the self column is *not*
        accepted here: pass it through :func:`neighbour_table` first.
    :param reward: (S,) reward per step spent in each state.
    :param gamma: discount in [0, 1).
    :param tol: stop when the largest change of a sweep is at most ``tol``.
    :param max_iter: at most this many sweeps.
    :param init: start values (default ``reward / (1 - gamma)``, the stay-for-ever lower bound
        that makes the iterates monotone).
    :return: ``(V, sweeps)``: (S,) float64 values and the number of sweeps done.
    """
    table = graph if isinstance(graph, np.ndarray) else neighbour_table(graph)
    r = np.asarray(reward, dtype=np.float64)
    _check(r, table, gamma, tol, max_iter)
    if table.ndim != 2 or table.shape[1] < 1:
        raise ValueError(f"neighbour table must be 2-D with a self column, got shape {table.shape}")
    v = r / (1.0 - gamma) if init is None else np.array(init, dtype=np.float64)
    if v.shape != r.shape:
        raise ValueError(f"init must have shape {r.shape}, got {v.shape}")
    if r.size == 0:
        return v, 0
    # Column by column with preallocated buffers: one gather per action instead of an (S, D+1)
    # temporary, about 4x faster on the 48k-state street maps (MARS's whole cost).
    columns = np.ascontiguousarray(table.T, dtype=np.int64)
    if COMPILED:
        return _compiled_sweeps(columns, v, r, float(gamma), float(tol), int(max_iter), np.empty_like(v))
    new, buf = np.empty_like(v), np.empty_like(v)
    for sweep in range(1, int(max_iter) + 1):
        np.take(v, columns[0], out=new)
        for col in columns[1:]:
            np.take(v, col, out=buf)
            np.maximum(new, buf, out=new)
        new *= gamma
        new += r
        np.subtract(new, v, out=buf)
        delta = float(np.abs(buf, out=buf).max())
        v, new = new, v
        if delta <= tol:
            return v, sweep
    return v, int(max_iter)


def greedy_path(V: np.ndarray, start: int, graph: Neighbours, max_len: Optional[int] = None) -> np.ndarray:
    """States visited by the greedy policy of ``V`` from ``start``, ``start`` first.

    Each step moves to the neighbour of highest value while it is strictly higher than the
    current state's (ties stay: staying is then optimal), so the values strictly increase and
    the walk never cycles. It ends at a local maximum of ``V``, the policy's target.

    :param max_len: at most this many moves (default: the number of states).
    :return: (K,) int64 state ids, K >= 1.
    """
    table = graph if isinstance(graph, np.ndarray) else neighbour_table(graph)
    v = np.asarray(V, dtype=np.float64)
    if not 0 <= int(start) < v.size:
        raise IndexError(f"start state {start} outside 0..{v.size - 1}")
    limit = v.size if max_len is None else int(max_len)
    path = [int(start)]
    s = int(start)
    for _ in range(limit):
        nb = table[s]
        n = int(nb[int(np.argmax(v[nb]))])
        if not v[n] > v[s] + 1e-12 * abs(v[s]):
            break
        path.append(n)
        s = n
    return np.array(path, dtype=np.int64)


def bfs_steps(table: np.ndarray, start: int | np.ndarray, max_steps: Optional[int] = None) -> np.ndarray:
    """(S,) number of moves from ``start`` (one or several states) to every state; -1 if not reached.

    A frontier-by-frontier breadth-first search over the neighbour table, at most ``max_steps``
    levels (all when None): the local windows of H-MARS are the states with
    ``0 <= steps <= radius``.
    """
    steps = np.full(table.shape[0], -1, dtype=np.int64)
    frontier = np.unique(np.atleast_1d(np.asarray(start, dtype=np.int64)))
    steps[frontier] = 0
    level = 0
    while frontier.size and (max_steps is None or level < max_steps):
        level += 1
        nb = table[frontier].ravel()
        nb = nb[steps[nb] < 0]
        if nb.size == 0:
            break
        frontier = np.unique(nb)
        steps[frontier] = level
    return steps
