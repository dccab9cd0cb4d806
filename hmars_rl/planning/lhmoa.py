"""LH-MOA*: Limited-Horizon Multi-Objective A* (a reconstruction; see docs/LHMOA.md).

The paper cites LH-MOA* ([12], Luebbers et al., RSS 2023) by name only. Reconstructed here as
a multi-objective best-first search, per agent, over the paths of at most ``horizon``
simulator steps from the agent's cell:

- **states**: (cell, steps used); one step is one simulator action (``speed`` sub-steps in one
  direction, stopping at an illegal sub-step, exactly as the simulator moves the agent);
- **objectives** of a path: *reward* (maximise) = the sum of the group's reward
  (:func:`~hmars_rl.planning.rewards.group_reward`: expected entropy reduction for drones,
  expected targets found for humans) over the distinct cells the path lands on, each counted
  once, the start cell not at all (it was sensed on arrival); *cost* (minimise) = cells
  travelled (1 per straight sub-step, sqrt 2 per diagonal);
- **labels**: every partial path is a label ``(reward, cost, steps, cell, collected)``, where
  *collected* is the set of positive-reward cells it landed on (rewards below 1e-12 count as
  0); every label is also a complete path (the agent may stop anywhere), so the answer is the
  Pareto front of all labels, the zero-length path (0, 0) included;
- **dominance at a cell** (exact): label ``a`` prunes label ``b`` at the same cell when
  ``a.steps <= b.steps``, ``a.cost <= b.cost`` and ``b.collected`` is a subset of
  ``a.collected``. Then for any continuation ``s``, ``reward(a + s) >= reward(b + s)`` (whatever
  ``s`` adds to ``b`` it adds to ``a`` unless ``a`` holds it already) and ``cost(a + s) <=
  cost(b + s)``, so no Pareto value is lost. A plain ``(reward, cost)`` comparison is not a
  valid dominance here, because each cell counts once: if ``a`` collected x (0.5) and ``b``
  collected y (0.2), a continuation through x gives ``b`` 0.7 and ``a`` still 0.5;
- **heuristic** (admissible, for reward; 0 for cost): with ``m`` steps left from cell ``x``,
  ``h = min(sum of the m largest rewards in the window, sum_{j=1..m} max reward within j*speed
  cells of x)``; the j-th next landing lies within ``j * speed`` cells (L1 when 4-connected,
  Chebyshev when 8-connected) and obstacles only lengthen paths;
- **A* order and filtering**: labels are expanded by decreasing ``reward + h`` (ties: lower
  cost); a label is dropped when the front already holds a path with cost <= its cost and
  reward >= its reward + h (no continuation can add a front member);
- **choice**: among the front, maximise ``w * reward / max_reward - (1 - w) * cost / max_cost``
  (normalised by the front's extremes; ties to the cheaper path). ``w = 1`` takes the
  largest reward, ``w = 0`` the cheapest path. By default (``allow_stay = False``) the
  zero-length path does not compete while the front has another member: on a front below the
  diagonal (reward only far away, or growing linearly with cost) it would win every replan and
  the agent would stand still for good. With ``allow_stay = True`` it competes, and ``w = 0``
  means stay.

Bounds: the search works in the window of ``horizon * speed`` cells around the agent, keeps at
most ``max_labels_per_cell`` open labels per cell (evicting the lowest ``reward + h``) and stops
after ``max_expansions`` expansions; a bound that bites is reported in ``values`` (``capped``).
Without bounds biting the front is exact (tested against brute-force enumeration).

Agents are planned in view order; with ``claim`` the landing cells of each chosen path earn no
reward for the later agents of the same group. With nothing to gain inside the horizon and
``beyond_horizon``, an agent heads for the greedy target (best reward / (1 + distance)) of the
whole map. The defuse rule and the all-zero-belief behaviour (stay) are those of
:mod:`~hmars_rl.planning.baselines`. ``horizon = 0`` is a ConfigError (``planner.lhmoa.horizon:
must be >= 1``): a zero-step search has only the stay path and would silently freeze the team.
"""

from __future__ import annotations

import bisect
import dataclasses
import heapq
import math
from typing import Any, Callable, Optional, Union

import numpy as np
from scipy.ndimage import maximum_filter

from hmars_rl.config import check, check_probability, fld
from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.view import PlannerView
from hmars_rl.planning.base import Alternative, Decision, Planner, register
from hmars_rl.planning.baselines import (
    Cell,
    Mover,
    PlanContext,
    defuse_decisions,
    finish,
    group_config,
    move_cells,
    parse_params,
    region_of,
)
from hmars_rl.planning.rewards import group_reward
from hmars_rl.world.grid import MOVES, move_cost

#: Rewards and costs closer than this are equal.
TOL = 1e-12

#: Cell rewards below this count as 0 (nothing to collect there).
ZERO = 1e-12

RewardSource = Union[np.ndarray, Callable[[np.ndarray, np.ndarray], np.ndarray]]


@dataclasses.dataclass
class LHMOAParams:
    """Parameters of LH-MOA*."""

    horizon: int = fld(12, "simulator steps a searched path may take (>= 1)")
    weight: float = fld(0.7, "w of the weighted sum: w * reward - (1 - w) * cost, both normalised by the front's maxima")
    max_labels_per_cell: int = fld(6, "open labels kept per cell (the lowest reward + heuristic is evicted)")
    max_expansions: int = fld(4000, "label expansions per agent and plan, then the front found so far is used")
    prune: bool = fld(True, "dominance pruning at cells and filtering by the front (off: plain enumeration, for tests)")
    allow_stay: bool = fld(False, "let the zero-length path compete in the weighted choice (then w = 0 means stay); "
                                  "false: the best path that moves, whenever one collects anything")
    claim: bool = fld(True, "a chosen path's cells earn nothing for later agents of the same group")
    assist: bool = fld(True, "dyadic defusing: send the nearest humans to a confirmed mine together")
    beyond_horizon: bool = fld(True, "nothing to gain within the horizon: head for the greedy target of the whole map")
    n_alternatives: int = fld(5, "other Pareto-front members reported per decision")

    def validate(self) -> None:
        check(self.horizon >= 1, f"horizon: must be >= 1, got {self.horizon} (a 0-step search can only stay)")
        check_probability(self.weight, "weight")
        check(self.max_labels_per_cell >= 1, f"max_labels_per_cell: must be >= 1, got {self.max_labels_per_cell}")
        check(self.max_expansions >= 1, f"max_expansions: must be >= 1, got {self.max_expansions}")
        check(self.n_alternatives >= 0, f"n_alternatives: must be >= 0, got {self.n_alternatives}")


@dataclasses.dataclass(frozen=True)
class ParetoPath:
    """One member of the Pareto front.

    :ivar reward: the reward objective (sum over distinct landing cells, start excluded).
    :ivar cost: cells travelled.
    :ivar moves: the action of each step.
    :ivar cells: (steps + 1, 2) the cell after each step, the start first.
    """

    reward: float
    cost: float
    moves: tuple[int, ...]
    cells: np.ndarray

    @property
    def steps(self) -> int:
        return len(self.moves)

    @property
    def end(self) -> Cell:
        return int(self.cells[-1, 0]), int(self.cells[-1, 1])


@dataclasses.dataclass
class SearchStats:
    """What one search did: expansions, labels generated, pruned (dominance / front filter),
    evicted by the per-cell cap, and whether the expansion cap stopped it."""

    expansions: int = 0
    generated: int = 0
    pruned_dominance: int = 0
    pruned_filter: int = 0
    evicted: int = 0
    stopped: bool = False

    @property
    def capped(self) -> bool:
        """Whether a bound bit (the front may then be inexact)."""
        return self.stopped or self.evicted > 0


class _Label:
    """A partial path: reward R, cost C, steps k, its cell, the positive-reward cells it
    collected (``got``), and its parent for reading the path back."""

    __slots__ = ("R", "C", "k", "cell", "got", "parent", "move", "alive", "f")

    def __init__(self, R: float, C: float, k: int, cell: int, got: frozenset, parent: Optional["_Label"],
                 move: int, f: float = 0.0):
        self.R, self.C, self.k, self.cell, self.got = R, C, k, cell, got
        self.parent, self.move, self.alive, self.f = parent, move, True, f


def dominates(a: _Label, b: _Label) -> bool:
    """Whether every continuation of ``a`` weakly dominates the same continuation of ``b``
    (both at one cell): ``a`` used no more steps and cost, and collected every positive-reward
    cell ``b`` collected (so whatever ``b`` may still collect, ``a`` may too, and ``a`` holds
    the reward of ``b``'s cells already)."""
    return a.k <= b.k and a.C <= b.C + TOL and b.got <= a.got


class _Front:
    """Non-dominated (cost, reward) labels, cost and reward both strictly increasing."""

    def __init__(self) -> None:
        self.C: list[float] = []
        self.R: list[float] = []
        self.L: list[_Label] = []

    def best_reward(self, cost: float) -> float:
        """The largest reward of a member costing at most ``cost``."""
        i = bisect.bisect_right(self.C, cost + TOL) - 1
        return self.R[i] if i >= 0 else -math.inf

    def add(self, lab: _Label) -> bool:
        if self.best_reward(lab.C) >= lab.R - TOL:
            return False
        i = bisect.bisect_left(self.C, lab.C - TOL)
        j = i
        while j < len(self.C) and self.R[j] <= lab.R + TOL:
            j += 1
        self.C[i:j], self.R[i:j], self.L[i:j] = [lab.C], [lab.R], [lab]
        return True


def _f_of(lab: _Label) -> float:
    return lab.f


def _search(reward: list[float], neighbours: Callable[[int], list[tuple[int, int, float]]], start: int,
            horizon: int, heuristic: Callable[[int, int], float], *, max_labels_per_cell: Optional[int],
            max_expansions: Optional[int], prune: bool) -> tuple[list[_Label], SearchStats]:
    """The multi-objective search on an abstract graph of integer cells (see the module docstring).

    :param reward: reward of each cell (>= 0; the start's must be 0).
    :param neighbours: ``cell -> [(move, next cell, cost)]``, stay excluded.
    :param heuristic: ``(cell, steps left) -> upper bound of the reward still to collect``.
    :return: the front's labels by increasing cost, and the statistics.
    """
    st = SearchStats()
    root = _Label(0.0, 0.0, 0, start, frozenset(), None, 0)
    front = _Front()
    front.add(root)
    store: dict[int, list[_Label]] = {start: [root]}
    heap: list[tuple[float, float, int, _Label]] = []
    root.f = heuristic(start, horizon)
    if horizon > 0 and root.f > TOL:
        heapq.heappush(heap, (-root.f, 0.0, 0, root))
    tie = 1
    keep_store = prune or max_labels_per_cell is not None
    cap = max_labels_per_cell
    while heap:
        _, _, _, lab = heapq.heappop(heap)
        if not lab.alive:
            continue
        if prune and front.best_reward(lab.C) >= lab.f - TOL:
            st.pruned_filter += 1
            continue
        if max_expansions is not None and st.expansions >= max_expansions:
            st.stopped = True
            break
        st.expansions += 1
        k2 = lab.k + 1
        for move, n, c in neighbours(lab.cell):
            r = reward[n]
            if r > 0.0 and n not in lab.got:
                R2, got = lab.R + r, lab.got | {n}
            else:
                R2, got = lab.R, lab.got
            C2 = lab.C + c
            st.generated += 1
            bucket = store.get(n) if keep_store else None
            if bucket is None:
                bucket = []
                if keep_store:
                    store[n] = bucket
            if prune and bucket:
                # Dominance both ways (see dominates(), inlined: this is the inner loop).
                if any(b.k <= k2 and b.C <= C2 + TOL and got <= b.got for b in bucket):
                    st.pruned_dominance += 1
                    continue
                kept = [b for b in bucket if not (k2 <= b.k and C2 <= b.C + TOL and b.got <= got)]
                if len(kept) < len(bucket):
                    for b in bucket:
                        if k2 <= b.k and C2 <= b.C + TOL and b.got <= got:
                            b.alive = False
                    st.pruned_dominance += len(bucket) - len(kept)
                    bucket[:] = kept
            child = _Label(R2, C2, k2, n, got, lab, move)
            front.add(child)
            if k2 >= horizon:
                continue
            hc = heuristic(n, horizon - k2)
            if hc <= TOL:
                continue  # nothing left to gain: continuations only add cost
            child.f = R2 + hc
            if prune and front.best_reward(C2) >= child.f - TOL:
                st.pruned_filter += 1
                continue
            if cap is not None and len(bucket) >= cap:
                worst = min(bucket, key=_f_of)
                st.evicted += 1
                if worst.f >= child.f:
                    continue
                worst.alive = False
                bucket.remove(worst)
            if keep_store:
                bucket.append(child)
            heapq.heappush(heap, (-child.f, C2, tie, child))
            tie += 1
    return front.L, st


@dataclasses.dataclass
class LHMOAResult:
    """The Pareto front (by increasing cost) of one agent's search, and its statistics."""

    front: list[ParetoPath]
    stats: SearchStats


@dataclasses.dataclass
class SearchProblem:
    """One agent's search, on the window of ``horizon * speed`` cells around its start.

    Window cells are local flat indices ``(row - origin[0]) * width + (col - origin[1])``.

    :ivar reward: reward per window cell (>= 0, 0 at the start and where it cannot stand).
    :ivar neighbours: ``cell -> [(move, landing cell, cost)]``, stay excluded.
    :ivar heuristic: ``(cell, steps left) -> upper bound of the reward still to collect``.
    """

    reward: list[float]
    neighbours: Callable[[int], list[tuple[int, int, float]]]
    heuristic: Callable[[int, int], float]
    start: int
    origin: tuple[int, int]
    width: int
    horizon: int

    def local(self, cell: Cell) -> int:
        return (cell[0] - self.origin[0]) * self.width + (cell[1] - self.origin[1])

    def cell(self, local: int) -> Cell:
        r, c = divmod(local, self.width)
        return r + self.origin[0], c + self.origin[1]


def search_problem(reward: RewardSource, mover: Mover, start: Cell, horizon: int) -> SearchProblem:
    """The window, landing tables and heuristic of one agent's search (see :func:`pareto_front`)."""
    h, w = mover.grid.shape
    sr, sc = int(start[0]), int(start[1])
    reach = horizon * mover.speed
    r0, r1, c0, c1 = max(0, sr - reach), min(h, sr + reach + 1), max(0, sc - reach), min(w, sc + reach + 1)
    hw, ww = r1 - r0, c1 - c0
    rows, cols = np.indices((hw, ww))
    rows, cols = rows + r0, cols + c0
    stand = mover.standable[r0:r1, c0:c1]
    if callable(reward):
        local = np.zeros((hw, ww))
        local[stand] = reward(rows[stand], cols[stand])
    else:
        local = np.where(stand, np.asarray(reward, dtype=np.float64)[r0:r1, c0:c1], 0.0)
    local = np.nan_to_num(local, nan=0.0)
    local[local < ZERO] = 0.0  # negative rounding noise and dust: exactly 0 (not "collected")
    local[sr - r0, sc - c0] = 0.0
    # Landing cell (local flat index, -1: no move) and cost of every move from every window cell,
    # sub-step by sub-step as the simulator moves. Moves from cells reached within the horizon
    # never leave the window; the window test only guards the unreachable rim.
    lands, costs = [], []
    for m in range(1, mover.n_moves):
        dr, dc = int(MOVES[m][0]), int(MOVES[m][1])
        cr, cc = rows.copy(), cols.copy()
        going = np.ones((hw, ww), dtype=bool)
        done = np.zeros((hw, ww), dtype=np.int64)
        for _ in range(mover.speed):
            ok = going & mover.legal[m, cr, cc]
            ok &= (cr + dr >= r0) & (cr + dr < r1) & (cc + dc >= c0) & (cc + dc < c1)
            cr, cc = cr + dr * ok, cc + dc * ok
            done += ok
            going &= ok
        land = np.where(done > 0, (cr - r0) * ww + (cc - c0), -1)
        lands.append(land.reshape(-1).tolist())
        costs.append((done * move_cost(m)).reshape(-1).tolist())
    nbr_cache: dict[int, list[tuple[int, int, float]]] = {}

    def neighbours(cell: int) -> list[tuple[int, int, float]]:
        if cell not in nbr_cache:
            nbr_cache[cell] = [(m + 1, lands[m][cell], costs[m][cell]) for m in range(len(lands)) if lands[m][cell] >= 0]
        return nbr_cache[cell]

    # Heuristic: S[j] = sum over the next j steps of the best reward within reach of that step
    # (a max filter per sub-step: L1 balls when 4-connected, Chebyshev when 8-connected), capped
    # by T[j] = the sum of the j largest rewards of the window.
    unit = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], dtype=bool) if mover.connectivity == 4 else np.ones((3, 3), bool)
    top = np.concatenate([[0.0], np.cumsum(np.sort(local.reshape(-1))[::-1])])
    best = local
    S = np.zeros((horizon + 1, hw * ww))
    for j in range(1, horizon + 1):
        for _ in range(mover.speed):
            best = maximum_filter(best, footprint=unit, mode="constant", cval=0.0)
        S[j] = S[j - 1] + best.reshape(-1)
    T = top[np.minimum(np.arange(horizon + 1), len(top) - 1)]
    h_cache: dict[int, list[float]] = {}

    def heuristic(cell: int, left: int) -> float:
        if cell not in h_cache:
            h_cache[cell] = np.minimum(S[:, cell], T).tolist()
        return h_cache[cell][left]

    return SearchProblem(local.reshape(-1).tolist(), neighbours, heuristic, (sr - r0) * ww + (sc - c0),
                         (r0, c0), ww, horizon)


def pareto_front(reward: RewardSource, mover: Mover, start: Cell, horizon: int, *,
                 max_labels_per_cell: Optional[int] = None, max_expansions: Optional[int] = None,
                 prune: bool = True) -> LHMOAResult:
    """The Pareto front of (reward, cost) over the paths of at most ``horizon`` steps from ``start``.

    :param reward: (H, W) reward per cell, or ``f(rows, cols) -> (K,)`` evaluated on the window
        only; clipped at 0, ignored where the agent cannot stand and at ``start``.
    :param mover: how the agent moves (:class:`~hmars_rl.planning.baselines.Mover`).
    :param horizon: steps, >= 0 (0: the front is the stay path alone).
    :param max_labels_per_cell: open labels kept per cell; None = no bound (exact).
    :param max_expansions: expansions before the search stops; None = no bound (exact).
    :param prune: dominance pruning and front filtering (off: exhaustive, for tests).
    :return: the front by increasing cost (the stay path first) and the search statistics.
    """
    prob = search_problem(reward, mover, start, horizon)
    labels, stats = _search(prob.reward, prob.neighbours, prob.start, horizon, prob.heuristic,
                            max_labels_per_cell=max_labels_per_cell, max_expansions=max_expansions, prune=prune)
    front = []
    for lab in labels:
        moves, cells = [], []
        node: Optional[_Label] = lab
        while node is not None:
            cells.append(prob.cell(node.cell))
            if node.parent is not None:
                moves.append(node.move)
            node = node.parent
        front.append(ParetoPath(float(lab.R), float(lab.C), tuple(moves[::-1]), np.array(cells[::-1], dtype=np.int64)))
    return LHMOAResult(front, stats)


def weighted_choice(front: list[ParetoPath], weight: float, allow_stay: bool = True) -> tuple[int, np.ndarray]:
    """Index of the front member maximising ``w * reward / max reward - (1 - w) * cost / max cost``
    (ties to the cheaper member), and every member's score.

    :param allow_stay: whether the zero-length path (``front[0]``) may be chosen while the front
        has other members; False: the best *moving* member is chosen.
    """
    R = np.array([p.reward for p in front])
    C = np.array([p.cost for p in front])
    rn = R / R.max() if R.max() > TOL else np.zeros_like(R)
    cn = C / C.max() if C.max() > TOL else np.zeros_like(C)
    score = weight * rn - (1.0 - weight) * cn
    best = 0 if allow_stay or len(front) == 1 else 1
    for i in range(best + 1, len(front)):
        if score[i] > score[best] + TOL:
            best = i
    return best, score


def expand_path(mover: Mover, path: ParetoPath) -> np.ndarray:
    """(K, 2) every cell a front member passes through (its landing cells and those between)."""
    out = [path.cells[:1]]
    for i, m in enumerate(path.moves):
        a, b = path.cells[i], path.cells[i + 1]
        out.append(move_cells((int(a[0]), int(a[1])), m, (int(b[0]), int(b[1])))[1:])
    return np.concatenate(out)


@register("lhmoa")
class LHMOAStar(Planner):
    """Limited-Horizon Multi-Objective A* (see the module docstring and docs/LHMOA.md).

    :param env_config: the simulator's config.
    :param params: :class:`LHMOAParams` fields (``horizon``, ``weight``, ...); ``horizon < 1``
        raises ConfigError.
    """

    def __init__(self, env_config: EnvConfig, **params: Any):
        super().__init__(env_config)
        self.p = parse_params(LHMOAParams, "lhmoa", params)
        self.last_results: dict[str, LHMOAResult] = {}

    def plan(self, view: PlannerView) -> dict[str, Decision]:
        ctx = PlanContext(view, self.env_config)
        out = defuse_decisions(ctx, self.p.assist)
        claimed: dict[str, set[Cell]] = {}
        self.last_results = {}
        for a in range(ctx.A):
            if a not in out:
                out[a] = self._plan_agent(ctx, a, claimed.setdefault(view.agent_groups[a], set()))
        return finish(view, out)

    def search(self, ctx: PlanContext, a: int, claimed: set[Cell] = frozenset()) -> LHMOAResult:
        """Agent ``a``'s Pareto front, with ``claimed`` cells worth nothing."""
        g = ctx.view.agent_groups[a]
        gcfg = group_config(ctx.cfg, g)

        def reward(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
            r = group_reward(g, ctx.belief, rows, cols, gcfg)
            if claimed:
                r[[(int(x), int(y)) in claimed for x, y in zip(rows, cols)]] = 0.0
            return r

        return pareto_front(reward, ctx.movers[a], ctx.pos(a), self.p.horizon,
                            max_labels_per_cell=self.p.max_labels_per_cell,
                            max_expansions=self.p.max_expansions, prune=self.p.prune)

    def _plan_agent(self, ctx: PlanContext, a: int, claimed: set[Cell]) -> Decision:
        res = self.search(ctx, a, claimed)
        self.last_results[ctx.view.agent_names[a]] = res
        front, st = res.front, res.stats
        stats = {"front_size": float(len(front)), "expansions": float(st.expansions),
                 "labels": float(st.generated), "evicted": float(st.evicted), "stopped": float(st.stopped),
                 "capped": float(st.capped), "weight": self.p.weight}
        if front[-1].reward <= TOL:
            return self._beyond_horizon(ctx, a, claimed, stats)
        i, score = weighted_choice(front, self.p.weight, self.p.allow_stay)
        chosen = front[i]
        order = sorted((j for j in range(len(front)) if j != i), key=lambda j: (-score[j], front[j].cost))
        alts = tuple(Alternative(float(score[j]), front[j].end, region_of(ctx.view, front[j].end),
                                 {"reward": front[j].reward, "path_cost": front[j].cost, "steps": float(front[j].steps)})
                     for j in order[: self.p.n_alternatives])
        if self.p.claim:
            claimed.update((int(r), int(c)) for r, c in chosen.cells[1:])
        values = {"score": float(score[i]), "reward": chosen.reward, "path_cost": chosen.cost,
                  "steps": float(chosen.steps), **stats}
        action = chosen.moves[0] if chosen.moves else 0
        return ctx.decision(a, action, chosen.end, expand_path(ctx.movers[a], chosen), float(score[i]), values, alts)

    def _beyond_horizon(self, ctx: PlanContext, a: int, claimed: set[Cell], stats: dict[str, float]) -> Decision:
        if not self.p.beyond_horizon:
            return ctx.stay(a, stats)
        g = ctx.view.agent_groups[a]
        cells = ctx.grid.cells
        r = ctx.free_rewards(g)
        if claimed:
            r[[tuple(c) in claimed for c in cells.tolist()]] = 0.0
        d = ctx.dist(a)[cells[:, 0], cells[:, 1]]
        score = np.where(np.isfinite(d), r / (1.0 + d), 0.0)
        i = int(np.argmax(score))
        if not score[i] > 0:
            return ctx.stay(a, stats)
        target = (int(cells[i, 0]), int(cells[i, 1]))
        if self.p.claim:
            claimed.add(target)
        return ctx.move_to(a, target, float(score[i]), {"beyond_horizon": 1.0, "score": float(score[i]),
                                                         "reward": float(r[i]), "distance": float(d[i]), **stats})
