"""MARS: the flat baseline (Tabrez et al., AAMAS 2022; H-MARS paper section 2).

No public code of MARS exists; this is our reconstruction from the two papers and DESIGN.md
section 5. The choices:

- **Two MDPs over all free cells.** ``M_R`` (drones) rewards a cell with the expected entropy
  reduction of one sensor reading of its footprint; ``M_H`` (humans) with the expected number
  of targets a visit finds, the sum of ``p`` over the confirm footprint. Both come from
  :func:`hmars_rl.planning.rewards.group_reward`, the one reward implementation. States are
  free cells, actions stay or move to a graph neighbour (the map's connectivity, no corner
  cutting), the reward is received at every step spent in a cell (see
  :mod:`hmars_rl.planning.valueiter`).
- **Solved online**: every call to :meth:`MARS.plan` re-solves each agent's MDP by exact value
  iteration over all N free cells (vectorised over a neighbour table), to ``tol`` or
  ``max_iter`` sweeps. The belief changes every step, so nothing is reused between calls: MARS
  is the slow baseline H-MARS is measured against.
- **Target and action**: the greedy policy of ``V`` is followed from the agent's cell to the
  cell where staying is optimal (a local maximum of ``V``): the target, which best trades the
  reward of a cell against the discount of the way there. The action is the first move of that
  path.
- **Agents in turn, with claims.** Agents are planned in the view's order, drones first (the
  MARS loop solves ``M_R`` before ``M_H``). After an agent is planned, its target's reward
  footprint (sensor radius for drones, confirm radius for humans) is *claimed*: in a working
  copy of the belief for that agent's group, ``p`` of those cells is multiplied by
  ``claim_discount`` (0 by default), so the agents after it do not chase the same cells.
  Claims are per group: a drone sensing an area does not make it less worth a human's visit.
  The team's mine (below) is never claimed away from the humans: with dyadic defusing all
  of them must come.
- **Defusing**: with single defusing, a human who can defuse a confirmed mine from where it
  stands (:func:`~hmars_rl.planning.base.can_defuse_now`) defuses (``values["defuse"] = 1``).
  With dyadic (team) defusing that rule deadlocks when two humans stand at two different
  mines, so the defusers pick one *team mine* (:func:`team_mine`: the open mine whose
  ``team_size``-th nearest defuser is nearest); only it is defused (a human there keeps
  defusing while it waits), and the other confirmed mines are hidden (``p = 0``) from the
  humans' working belief until it is done, so every human heads for the same mine.
- **Flying drones plan over the free-cell graph** like walkers (their paths are legal for a
  walker too). A drone that stands over an obstacle first heads, in straight steps through
  the air, to the nearest free cell (Euclidean) and plans from there; only the cells of that
  prefix may be obstacles. A flyer of speed > 1 moves several cells a step in one direction
  and cannot follow a path that turns (it would overshoot into a building and oscillate): it
  takes the move whose landing cell is nearest the target instead
  (:func:`choose_action`, ``values["flight"] = 1``). That move may pass over or land on
  obstacles, which flying allows; walkers and speed-1 agents always take the path's first
  move, a legal step on the free-cell graph.
- **Nothing to find**: when every reward is zero (e.g. an all-zero belief) the agent stays
  (``values["no_reward"] = 1``). When the greedy path ends on a cell without reward (rewards
  lie beyond the distance the converged values reach), it walks the shortest path to the
  nearest cell of positive reward (``values["fallback_nearest"] = 1``); if none is reachable
  (a map with several components) it stays (``no_reward``).

``Decision.values`` holds ``reward`` (of the target cell), ``value`` (``V`` at the agent's cell),
``target_value``, ``distance`` (path cost in cells), ``iterations`` and ``gamma``;
``alternatives`` are the next best distinct targets: cells where staying is optimal (local
maxima of ``V``) outside the chosen target's footprint and each other's, valued from the agent
as ``gamma^distance * V`` (a lower bound of heading there), best first.

The helpers below (claims, entry cells, alternatives) are shared with
:mod:`hmars_rl.planning.hmars`.
"""

from __future__ import annotations

import threading
from typing import Any, Optional

import numpy as np

from hmars_rl.envs import rules
from hmars_rl.envs.config import EnvConfig, GroupConfig
from hmars_rl.envs.rules import group_config
from hmars_rl.envs.view import PlannerView
from hmars_rl.errors import ConfigError, MapError
from hmars_rl.planning.base import (
    Alternative,
    Decision,
    Planner,
    can_defuse_now,
    defuse_action,
    path_action,
    per_world_cache,
    register,
)
from hmars_rl.planning.rewards import group_reward, reward_radius
from hmars_rl.planning.valueiter import greedy_path, neighbour_table, value_iteration
from hmars_rl.world import World
from hmars_rl.world import belief as bel
from hmars_rl.world.grid import MOVES, n_moves
from hmars_rl.world.paths import distance_field, path_cost, shortest_path

# ------------------------------------------------------------------------- shared helpers


class WorldTables:
    """Per-world arrays every planner call needs, built once: the neighbour table and scratch.

    :ivar table: (N, D+1) neighbour table of the free-cell graph (column 0 = stay).
    :ivar scratch: (N,) int64 filled with -1 (global-to-local maps of sub-graphs), one per thread.
    :ivar flat: (N,) flat index ``row * W + col`` of each free cell.
    """

    def __init__(self, world: World):
        grid = world.grid
        self.table = neighbour_table(grid.graph)
        self.flat = (grid.cells[:, 0] * grid.width + grid.cells[:, 1]).astype(np.int64)
        self._n = grid.n_free
        self._threads = threading.local()

    @property
    def scratch(self) -> np.ndarray:
        # Planners of several sessions on one world plan in parallel threads (hmars serve): a
        # shared scratch would mix their sub-graphs' index maps.
        s = getattr(self._threads, "scratch", None)
        if s is None:
            s = self._threads.scratch = np.full(self._n, -1, dtype=np.int64)
        return s


#: The cached :class:`WorldTables` of a world.
world_tables = per_world_cache(WorldTables)


def cell_density(group: str, p: np.ndarray, cfg: GroupConfig) -> np.ndarray:
    """Per-cell share of a group's reward: ``p`` (humans) or, for drones, the expected entropy
    reduction of one reading in nats, clamped at 0 (:func:`hmars_rl.envs.rules.cell_information`)."""
    p = np.asarray(p, dtype=np.float64)
    if group == "drones":
        return rules.cell_information(p, cfg.pd, cfg.pfa)
    return p


def later_in_group(view: PlannerView) -> list[bool]:
    """For each agent, whether an agent of the same group is planned after it."""
    groups = list(view.agent_groups)
    return [g in groups[i + 1 :] for i, g in enumerate(groups)]


class Claims:
    """Per-group working beliefs: the view's belief with claimed footprints discounted.

    The first claim of a group copies the (H, W) belief (copy on write); until then the group
    reads the view's own array. Cells listed in ``protected`` (flat indices) are never
    discounted for the humans.
    """

    def __init__(self, view: PlannerView, discount: float, protected: np.ndarray = np.zeros(0, dtype=np.int64)):
        self.view = view
        self.discount = float(discount)
        self.work: dict[str, np.ndarray] = {}
        self.protected_flat = np.asarray(protected, dtype=np.int64)

    def belief(self, group: str) -> np.ndarray:
        return self.work.get(group, self.view.belief)

    def footprint_flat(self, cell: tuple[int, int], radius: float) -> np.ndarray:
        """Flat indices of the free cells within ``radius`` of ``cell``."""
        free = self.view.world.grid.free
        r, c = bel.footprint_cells(cell, radius, free.shape)
        keep = free[r, c]
        return r[keep] * free.shape[1] + c[keep]

    def claim(self, group: str, flat: np.ndarray, factor: Optional[float] = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Multiply ``p`` at flat cells ``flat`` by ``factor`` (default: the claim discount) for ``group``.

        :return: (cells, old p, new p) of the cells changed, float64.
        """
        flat = np.asarray(flat, dtype=np.int64)
        if group == "humans" and self.protected_flat.size:
            flat = flat[~np.isin(flat, self.protected_flat)]
        if group not in self.work:
            self.work[group] = np.array(self.view.belief, copy=True)
        work = self.work[group].reshape(-1)
        old = work[flat].astype(np.float64)
        new = (old * (self.discount if factor is None else float(factor))).astype(work.dtype)
        work[flat] = new
        return flat, old, new.astype(np.float64)


def team_mine(view: PlannerView, env_config: EnvConfig) -> Optional[tuple[int, int]]:
    """The confirmed open mine the defusers work on together when defusing needs several of them.

    ``None`` for single defusing, with fewer defusers than the team needs, or no open mine.
    Otherwise the mine whose ``team_size``-th nearest defuser (Euclidean) is nearest: the one
    the team can gather at first (a mine with the team already on it scores its distance);
    :func:`hmars_rl.envs.rules.team_mine` with ``score="kth_nearest"``.
    """
    need = env_config.defuse.team_size
    if need <= 1:
        return None
    mines = view.confirmed_open_mines
    who = rules.defusers(view.agent_groups, env_config)
    if len(mines) == 0 or len(who) < need:
        return None
    pos = view.positions[who].astype(np.float64)
    d = np.sqrt(((pos[:, None, :] - mines[None, :, :]) ** 2).sum(-1))  # (defusers, mines)
    k, _ = rules.team_mine(d, need, score="kth_nearest")
    return int(mines[k, 0]), int(mines[k, 1])


def prepare_claims(view: PlannerView, env_config: EnvConfig, discount: float) -> tuple[Claims, Optional[tuple[int, int]], list]:
    """The per-call working beliefs: with dyadic defusing the humans see only the team's mine.

    :return: ``(claims, team mine, changes)``: the changes are ``(group, cells, old, new)`` of the
        mines hidden from the humans, for callers that keep sums of the working belief.
    """
    team = team_mine(view, env_config)
    w = view.belief.shape[1]
    protected = np.zeros(0, dtype=np.int64) if team is None else np.array([team[0] * w + team[1]], dtype=np.int64)
    claims = Claims(view, discount, protected)
    changes = []
    if team is not None:
        mines = view.confirmed_open_mines
        others = (mines[:, 0] * w + mines[:, 1]).astype(np.int64)
        others = others[others != protected[0]]
        if others.size:
            changes.append(("humans",) + claims.claim("humans", others, factor=0.0))
    return claims, team, changes


def defuse_target(view: PlannerView, a: int, env_config: EnvConfig, team: Optional[tuple[int, int]]) -> Optional[tuple[int, int]]:
    """The mine agent ``a`` should defuse now, if any.

    Single defusing: :func:`~hmars_rl.planning.base.can_defuse_now`. Team defusing: only the
    team's mine (:func:`team_mine`), so that defusers wait there for each other instead of
    each working alone on a different mine (which never completes).
    """
    if env_config.defuse.team_size <= 1:
        return can_defuse_now(view, a, env_config)
    if team is None or not group_config(env_config, view.agent_groups[a]).can_defuse:
        return None
    d = view.positions[a] - np.asarray(team)
    return team if rules.in_defuse_range(d[0], d[1], env_config.defuse.radius) else None


def choose_action(grid, pos: np.ndarray, path: np.ndarray, cfg: GroupConfig) -> tuple[int, bool]:
    """The move to make now, and whether it leaves the planned path (fast flyers only).

    Walkers and agents of speed 1 take the path's first move. A flyer of speed ``s > 1`` moves
    ``s`` cells a step through the air and, on a grid, cannot follow a path that turns: it takes
    the move whose landing cell (``s`` cells on, stopped at the map's edge) is nearest the
    target (Manhattan on 4-connected maps, Chebyshev on 8-connected ones), a free landing
    before an obstacle, then the nearer in Euclidean distance, and stays when no move gets
    strictly nearer. The distance to a fixed target only decreases, so a flyer never
    oscillates between cells.
    """
    if not (cfg.fly_over_obstacles and cfg.speed > 1) or len(path) < 2:
        return path_action(path), False

    h, w = grid.shape
    target = np.asarray(path[-1], dtype=np.int64)
    deltas = MOVES[: n_moves(grid.connectivity)]
    land = np.asarray(pos, dtype=np.int64)[None, :] + deltas * cfg.speed
    land[:, 0] = np.clip(land[:, 0], 0, h - 1)
    land[:, 1] = np.clip(land[:, 1], 0, w - 1)
    off = np.abs(land - target)
    dist = off.sum(1) if grid.connectivity == 4 else off.max(1)
    blocked = ~grid.free[land[:, 0], land[:, 1]]
    eu = (off**2).sum(1)
    better = np.flatnonzero(dist < dist[0])
    if better.size == 0:
        return 0, path_action(path) != 0
    best = int(better[np.lexsort((eu[better], blocked[better], dist[better]))[0]])
    return best, best != path_action(path)


def entry_cell(world: World, pos: np.ndarray, flies: bool) -> tuple[int, np.ndarray]:
    """Free index the agent plans from, and the (K, 2) cells before it (empty on a free cell).

    An agent on a free cell plans from it. A flying agent over an obstacle heads for the nearest
    free cell (Euclidean; ties to the lowest row, then column) in straight steps through the air:
    the prefix holds its own cell and the cells on the way, excluding the free cell itself.

    :raises MapError: the agent is off the map, or walks and stands on an obstacle.
    """
    grid = world.grid
    r, c = int(pos[0]), int(pos[1])
    h, w = grid.shape
    if not (0 <= r < h and 0 <= c < w):
        raise MapError(f"{grid.name}: agent at (row={r}, col={c}) is off the {h}x{w} map")
    if grid.free[r, c]:
        return int(grid.cell_index[r, c]), np.zeros((0, 2), dtype=np.int64)
    if not flies:
        raise MapError(f"{grid.name}: walking agent at (row={r}, col={c}) stands on an obstacle")
    goal = None
    for rad in range(1, max(h, w) + 1):
        r0, r1, c0, c1 = max(0, r - rad), min(h, r + rad + 1), max(0, c - rad), min(w, c + rad + 1)
        rr, cc = np.nonzero(grid.free[r0:r1, c0:c1])
        if rr.size:
            d2 = (rr + r0 - r) ** 2 + (cc + c0 - c) ** 2
            if d2.min() <= rad * rad or (r0 == 0 and c0 == 0 and r1 == h and c1 == w):
                k = int(np.argmin(d2))  # nothing nearer can lie outside this box
                goal = (int(rr[k] + r0), int(cc[k] + c0))
                break
    if goal is None:  # pragma: no cover - a grid always has a free cell
        raise MapError(f"{grid.name}: no free cell")
    prefix = [(r, c)]
    diag = grid.connectivity == 8
    while True:
        dr, dc = goal[0] - prefix[-1][0], goal[1] - prefix[-1][1]
        if dr == 0 and dc == 0:
            break
        sr, sc = int(np.sign(dr)), int(np.sign(dc))
        if not diag and sr and sc:
            sc = 0  # 4-connected: rows first
        prefix.append((prefix[-1][0] + sr, prefix[-1][1] + sc))
    return int(grid.cell_index[goal]), np.array(prefix[:-1], dtype=np.int64).reshape(-1, 2)


def join_path(prefix: np.ndarray, cells: np.ndarray) -> np.ndarray:
    return cells if len(prefix) == 0 else np.concatenate([prefix, cells])


def distinct_alternatives(
    scores: np.ndarray,
    rc: np.ndarray,
    exclude: tuple[int, int],
    radius: float,
    k: int,
    details: dict[str, np.ndarray],
    regions: Optional[np.ndarray] = None,
) -> tuple[Alternative, ...]:
    """The ``k`` best cells by ``scores`` (> 0) farther than ``radius`` (at least 1) from
    ``exclude`` and from each other.

    :param rc: (S, 2) cells of the scored states.
    :param details: named (S,) arrays copied into each alternative's details.
    :param regions: (S,) region id of each state, for ``target_region``.
    """
    if k <= 0 or scores.size == 0:
        return ()
    lim = max(radius, 1.0) ** 2
    chosen = np.array([exclude], dtype=np.int64)
    order = np.argsort(-scores, kind="stable")
    out = []
    for i in order[: max(64, 16 * k)]:
        if not scores[i] > 0:
            break
        if (((chosen - rc[i]) ** 2).sum(1) <= lim).any():
            continue
        chosen = np.concatenate([chosen, rc[i][None]])
        out.append(
            Alternative(
                value=float(scores[i]),
                target_cell=(int(rc[i, 0]), int(rc[i, 1])),
                target_region=None if regions is None else int(regions[i]),
                details={n: float(a[i]) for n, a in details.items()},
            )
        )
        if len(out) == k:
            break
    return tuple(out)


def defuse_decision(name: str, group: str, pos: np.ndarray, mine: tuple[int, int], env_config: EnvConfig,
                    phase: Any, region: Optional[int]) -> Decision:
    here = np.array([[int(pos[0]), int(pos[1])]], dtype=np.int64)
    return Decision(agent=name, group=group, action=defuse_action(env_config), phase=phase, target_cell=mine,
                    target_region=region, path=here, value=1.0, values={"defuse": 1.0})


def stay_decision(name: str, group: str, pos: np.ndarray, phase: Any, region: Optional[int], **values: float) -> Decision:
    here = np.array([[int(pos[0]), int(pos[1])]], dtype=np.int64)
    return Decision(agent=name, group=group, action=0, phase=phase, target_cell=(int(pos[0]), int(pos[1])),
                    target_region=region, path=here, value=0.0, values={k: float(v) for k, v in values.items()})


def is_number(x: Any) -> bool:
    """A real number, not a bool (numpy scalars included)."""
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)


def check_common_params(gamma: Any, tol: Any, max_iter: Any, claim_discount: Any, n_alternatives: Any) -> None:
    """ConfigError naming the parameter when one of the shared planner parameters is out of range."""
    if not (is_number(gamma) and 0.0 <= gamma < 1.0):
        raise ConfigError(f"planner.gamma: must lie in [0, 1), got {gamma!r}")
    if not (is_number(tol) and tol > 0):
        raise ConfigError(f"planner.tol: must be > 0, got {tol!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ConfigError(f"planner.max_iter: must be an integer >= 1, got {max_iter!r}")
    if not (is_number(claim_discount) and 0.0 <= claim_discount <= 1.0):
        raise ConfigError(f"planner.claim_discount: must lie in [0, 1], got {claim_discount!r}")
    if isinstance(n_alternatives, bool) or not isinstance(n_alternatives, (int, np.integer)) or n_alternatives < 0:
        raise ConfigError(f"planner.n_alternatives: must be an integer >= 0, got {n_alternatives!r}")


# ----------------------------------------------------------------------------------- MARS


@register("mars")
class MARS(Planner):
    """Flat MARS: value iteration over all free cells for every agent, in turn, with claims.

    :param gamma: discount of the cell MDPs (default 0.95).
    :param tol: value-iteration tolerance, largest change of a sweep (default 1e-6).
    :param max_iter: value-iteration sweep cap (default 1000).
    :param claim_discount: factor applied to ``p`` of cells claimed by earlier agents of the
        same group (default 0: claimed cells are worth nothing to the agents after).
    :param n_alternatives: alternatives kept per decision (default 3).
    """

    def __init__(self, env_config: EnvConfig, *, gamma: float = 0.95, tol: float = 1e-6, max_iter: int = 1000,
                 claim_discount: float = 0.0, n_alternatives: int = 3, **params: Any):
        if params:
            raise ConfigError(f"planner.mars: unknown parameter(s) {sorted(params)} (known: gamma, tol, max_iter, "
                              "claim_discount, n_alternatives)")
        check_common_params(gamma, tol, max_iter, claim_discount, n_alternatives)
        super().__init__(env_config)
        self.gamma, self.tol, self.max_iter = float(gamma), float(tol), int(max_iter)
        self.claim_discount, self.n_alternatives = float(claim_discount), int(n_alternatives)

    def plan(self, view: PlannerView) -> dict[str, Decision]:
        world, cfg = view.world, self.env_config
        tables = world_tables(world)
        claims, team, _ = prepare_claims(view, cfg, self.claim_discount)
        more = later_in_group(view)
        out: dict[str, Decision] = {}
        for a, name in enumerate(view.agent_names):
            group = view.agent_groups[a]
            gcfg = group_config(cfg, group)
            decision = self._plan_agent(view, a, name, group, gcfg, tables, claims, team)
            out[name] = decision
            if more[a] and not decision.values.get("no_reward"):
                claims.claim(group, claims.footprint_flat(decision.target_cell, reward_radius(group, gcfg)))
        return out

    def _plan_agent(self, view: PlannerView, a: int, name: str, group: str, gcfg: GroupConfig,
                    tables: WorldTables, claims: Claims, team: Optional[tuple[int, int]]) -> Decision:
        grid = view.world.grid
        pos = view.positions[a]
        mine = defuse_target(view, a, self.env_config, team)
        if mine is not None:
            return defuse_decision(name, group, pos, mine, self.env_config, "flat", None)
        start, prefix = entry_cell(view.world, pos, gcfg.fly_over_obstacles)
        cells = grid.cells
        r = group_reward(group, claims.belief(group), cells[:, 0], cells[:, 1], gcfg)
        if not r.max() > 0:
            return stay_decision(name, group, pos, "flat", None, no_reward=1.0)
        v, sweeps = value_iteration(tables.table, r, self.gamma, self.tol, self.max_iter)
        states = greedy_path(v, start, tables.table)
        values = {"iterations": float(sweeps), "gamma": self.gamma, "value": float(v[start])}
        dist = None
        if not r[states[-1]] > 0:
            # The converged values do not reach this far: walk to the nearest rewarding cell.
            dist = distance_field(grid, start)
            near = np.where(r > 0, dist, np.inf)
            goal = int(np.argmin(near))
            if not np.isfinite(near[goal]):
                return stay_decision(name, group, pos, "flat", None, no_reward=1.0)
            path = join_path(prefix, shortest_path(grid, start, goal))
            values["fallback_nearest"] = 1.0
        else:
            goal = int(states[-1])
            path = join_path(prefix, cells[states])
        target = (int(cells[goal, 0]), int(cells[goal, 1]))
        action, flight = choose_action(grid, pos, path, gcfg)
        values.update(reward=float(r[goal]), target_value=float(v[goal]), distance=path_cost(path))
        if flight:
            values["flight"] = 1.0
        alts = ()
        if self.n_alternatives:
            # Other targets: cells where staying is optimal, valued from here as gamma^distance * V.
            sink_ids = np.flatnonzero((v >= v[tables.table].max(1) - 1e-12 * np.abs(v)) & (r > 0))
            if dist is None:
                dist = distance_field(grid, start)
            d = dist[sink_ids]
            score = np.where(np.isfinite(d), self.gamma ** np.minimum(d, 1e6) * v[sink_ids], 0.0)
            alts = distinct_alternatives(score, cells[sink_ids], target, reward_radius(group, gcfg),
                                         self.n_alternatives, {"reward": r[sink_ids], "distance": d},
                                         regions=view.world.finest.region_of_cell[sink_ids])
        return Decision(agent=name, group=group, action=action, phase="flat", target_cell=target,
                        target_region=int(view.world.finest.region_of_cell[goal]), path=path,
                        value=float(v[start]), values=values, alternatives=alts)
