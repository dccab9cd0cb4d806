"""Baseline planners (greedy, lawnmower, random) and the helpers every flat planner shares.

All planners here, LH-MOA* (:mod:`~hmars_rl.planning.lhmoa`) and the oracle
(:mod:`~hmars_rl.planning.oracle`) share these rules:

- **Legal moves only.** An agent moves as the simulator moves it: walkers (humans) on the free
  cells of ``world.grid`` (no corner cutting), fliers (``fly_over_obstacles``) anywhere on the
  map; ``speed`` sub-steps per action in one direction, stopping at the first illegal sub-step.
  Legality comes from :func:`~hmars_rl.world.grid.step_is_legal`, the simulator's own rule,
  through :func:`legal_table`; a planner never returns a move whose first sub-step is illegal
  (the simulator's action mask).
- **Planning belief.** Rewards come from :mod:`~hmars_rl.planning.rewards` on a copy of the
  belief in which confirmed, not yet defused mines are set to 0: they are found already, so they
  are no longer a reason to go somewhere (going there to defuse is the defuse rule's job).
- **Defuse rule** (:func:`defuse_decisions`): an agent that can defuse and has a confirmed open
  mine within ``defuse.radius`` defuses (``can_defuse_now``). With dyadic defusing and
  ``assist=True``, the ``team_size`` defusers nearest to one confirmed mine (the one with the
  smallest sum of their walking distances) are sent to it and defuse there; without that, a
  lone human would hold the defuse action forever while its partner searches elsewhere.
- **All-zero belief** (nothing left to find): every agent that is not defusing stays (action 0)
  with value 0 and ``values["idle"] = 1``.
- **Unreachable cells** (a walker's distance is ``inf``; possible on a hand-built multi-component
  :class:`~hmars_rl.world.grid.GridMap` or a world pool) are never chosen as targets.

Distances are in cells along the agent's own graph: :func:`~hmars_rl.world.paths.distance_grid`
for walkers, the open-sky Manhattan (4-connected) or octile (8-connected) distance for fliers.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Optional, Sequence, TypeVar

import numpy as np

from hmars_rl.config import check, fld, from_dict
from hmars_rl.envs import rules
from hmars_rl.envs.config import EnvConfig, GroupConfig
from hmars_rl.envs.rules import group_config
from hmars_rl.envs.view import PlannerView
from hmars_rl.errors import ConfigError
from hmars_rl.planning.base import Alternative, Decision, Planner, can_defuse_now, defuse_action, path_action, register
from hmars_rl.planning.rewards import footprint_values, group_reward, reward_radius
from hmars_rl.world import belief as bel
from hmars_rl.world.grid import MOVES, GridMap, move_cost, n_moves, step_is_legal
from hmars_rl.world.paths import distance_grid

Cell = tuple[int, int]
T = TypeVar("T")

#: Distances closer than this are equal (sums of 1 and sqrt 2 steps).
_DIST_EPS = 1e-6


def parse_params(cls: type[T], name: str, params: dict[str, Any]) -> T:
    """A planner's parameters as the config dataclass ``cls``; unknown keys and bad values raise
    ConfigError naming ``planner.<name>.<field>``."""
    return from_dict(cls, dict(params), f"planner.{name}")


@functools.lru_cache(maxsize=32)
def legal_table(grid: GridMap, flies: bool, n_mv: int) -> np.ndarray:
    """(n_mv, H, W) bool: move ``m`` from each cell is legal, built like the simulator's table
    (``step_is_legal`` on the free mask, or on an open sky for fliers; stay always legal)."""
    free = np.ones(grid.shape, dtype=bool) if flies else grid.free
    rows, cols = np.indices(grid.shape)
    out = np.stack([step_is_legal(free, rows, cols, m) for m in range(n_mv)])
    out[0] = True
    out.setflags(write=False)
    return out


def region_of(view: PlannerView, cell: Optional[Cell]) -> Optional[int]:
    """Finest-level region of a free cell; None off the free cells or without a hierarchy."""
    if cell is None:
        return None
    grid = view.world.grid
    idx = int(grid.cell_index[cell[0], cell[1]])
    try:
        return int(view.world.finest.region_of_cell[idx]) if idx >= 0 else None
    except (AttributeError, IndexError, TypeError):
        return None


class Mover:
    """How one agent moves on a map: legal moves, landing cells, distances and paths.

    :param grid: the map.
    :param gcfg: the agent's group (``speed``, ``fly_over_obstacles``).
    :param connectivity: 4 or 8, the simulator's move set.
    """

    def __init__(self, grid: GridMap, gcfg: GroupConfig, connectivity: int):
        self.grid = grid
        self.flies = bool(gcfg.fly_over_obstacles)
        self.speed = int(gcfg.speed)
        self.n_moves = n_moves(connectivity)
        self.connectivity = connectivity
        self.legal = legal_table(grid, self.flies, self.n_moves)
        self.standable = np.ones(grid.shape, dtype=bool) if self.flies else grid.free
        self._costs = [move_cost(m) for m in range(self.n_moves)]

    def landing(self, cell: Cell, move: int) -> tuple[Cell, int]:
        """Where ``move`` takes an agent on ``cell`` (the simulator's sub-steps) and how many
        cells it moved."""
        r, c = int(cell[0]), int(cell[1])
        dr, dc = int(MOVES[move][0]), int(MOVES[move][1])
        done = 0
        if move == 0:
            return (r, c), 0
        for _ in range(self.speed):
            if not self.legal[move, r, c]:
                break
            r, c, done = r + dr, c + dc, done + 1
        return (r, c), done

    def moves(self, cell: Cell) -> list[tuple[int, Cell, float]]:
        """(move, landing cell, cost in cells) of every legal move other than stay."""
        out = []
        for m in range(1, self.n_moves):
            land, done = self.landing(cell, m)
            if done:
                out.append((m, land, done * self._costs[m]))
        return out

    def distances(self, cell: Cell) -> np.ndarray:
        """(H, W) distance in cells from ``cell`` along this agent's graph; ``inf`` where it
        cannot stand or cannot reach."""
        h, w = self.grid.shape
        if self.flies:
            rows, cols = np.indices((h, w))
            dr, dc = np.abs(rows - cell[0]), np.abs(cols - cell[1])
            if self.connectivity == 4:
                return (dr + dc).astype(np.float64)
            return np.maximum(dr, dc) + (math.sqrt(2.0) - 1.0) * np.minimum(dr, dc)
        if self.grid.connectivity != self.connectivity:
            raise ConfigError(f"map.connectivity: the config says {self.connectivity}, the map "
                              f"{self.grid.name} is {self.grid.connectivity}-connected")
        return distance_grid(self.grid, self.grid.index_of(int(cell[0]), int(cell[1])))

    def path(self, dist: np.ndarray, src: Cell, dst: Cell) -> Optional[np.ndarray]:
        """A shortest (K, 2) path of single-cell moves from ``src`` to ``dst`` (both included),
        read back from ``dist`` = :meth:`distances` of ``src``; None if ``dst`` is unreachable."""
        if not np.isfinite(dist[dst[0], dst[1]]):
            return None
        h, w = dist.shape
        chain = [(int(dst[0]), int(dst[1]))]
        cur = chain[0]
        src = (int(src[0]), int(src[1]))
        for _ in range(h * w):
            if cur == src:
                break
            d = dist[cur]
            for m in range(1, self.n_moves):
                u = (cur[0] - int(MOVES[m][0]), cur[1] - int(MOVES[m][1]))
                if (0 <= u[0] < h and 0 <= u[1] < w and self.legal[m, u[0], u[1]]
                        and abs(dist[u] + self._costs[m] - d) < _DIST_EPS):
                    cur = u
                    break
            else:
                return None  # not a distance field of src: refuse rather than guess
            chain.append(cur)
        return np.array(chain[::-1], dtype=np.int64)


class PlanContext:
    """What one ``plan`` call shares between agents: movers, planning belief, cached distances."""

    def __init__(self, view: PlannerView, cfg: EnvConfig):
        self.view, self.cfg = view, cfg
        self.grid = view.world.grid
        self.A = len(view.agent_names)
        self.belief = planning_belief(view)
        movers: dict[tuple[bool, int], Mover] = {}
        self.movers = []
        for g in view.agent_groups:
            gcfg = group_config(cfg, g)
            key = (gcfg.fly_over_obstacles, gcfg.speed)
            if key not in movers:
                movers[key] = Mover(self.grid, gcfg, cfg.map.connectivity)
            self.movers.append(movers[key])
        self._dist: dict[int, np.ndarray] = {}

    def pos(self, a: int) -> Cell:
        p = self.view.positions[a]
        return int(p[0]), int(p[1])

    def gcfg(self, a: int) -> GroupConfig:
        return group_config(self.cfg, self.view.agent_groups[a])

    def dist(self, a: int) -> np.ndarray:
        """(H, W) distances from agent ``a`` (cached for this call)."""
        if a not in self._dist:
            self._dist[a] = self.movers[a].distances(self.pos(a))
        return self._dist[a]

    def go_to(self, a: int, target: Cell) -> tuple[int, np.ndarray]:
        """The next action toward ``target`` and the cell path there ((1, 2) if unreachable).

        Speed 1: the first move of a shortest path. Faster agents: the legal move whose landing
        cell is nearest to the target, staying unless a move gets strictly closer (no
        overshooting back and forth around a target it cannot land on).
        """
        mover, pos = self.movers[a], self.pos(a)
        path = mover.path(self.dist(a), pos, target)
        if path is None:
            return 0, np.array([pos], dtype=np.int64)
        if mover.speed == 1 or len(path) < 2:
            return path_action(path), path
        to_target = mover.distances(target)
        first = path_action(path)
        options = [(float(to_target[land]), m) for m, land, _ in mover.moves(pos)]
        d_min = min((d for d, _ in options), default=np.inf)
        if not d_min < to_target[pos] - _DIST_EPS:
            return 0, path
        near = [m for d, m in options if d <= d_min + _DIST_EPS]
        return (first if first in near else near[0]), path

    def decision(self, a: int, action: int, target: Optional[Cell], path: np.ndarray, value: float,
                 values: Optional[dict[str, float]] = None, alternatives: Sequence[Alternative] = ()) -> Decision:
        return Decision(
            agent=self.view.agent_names[a], group=self.view.agent_groups[a], action=int(action), phase="flat",
            target_cell=None if target is None else (int(target[0]), int(target[1])),
            target_region=region_of(self.view, target), path=np.asarray(path, dtype=np.int64).reshape(-1, 2),
            value=float(value), values=dict(values or {}), alternatives=tuple(alternatives))

    def stay(self, a: int, values: Optional[dict[str, float]] = None) -> Decision:
        """Stay where it is (nothing worth going for)."""
        pos = self.pos(a)
        return self.decision(a, 0, pos, np.array([pos]), 0.0, {"idle": 1.0, **(values or {})})

    def move_to(self, a: int, target: Cell, value: float, values: dict[str, float],
                alternatives: Sequence[Alternative] = ()) -> Decision:
        action, path = self.go_to(a, target)
        return self.decision(a, action, target, path, value, values, alternatives)

    def free_rewards(self, group: str, belief: Optional[np.ndarray] = None) -> np.ndarray:
        """(N,) ``group``'s reward at every free cell (free-index order), clipped at 0.

        Equal to :func:`~hmars_rl.planning.rewards.group_reward` at all free cells (tested).
        For drones the per-cell expected entropy reduction is evaluated once per map cell and
        then summed over each footprint with ``rewards.footprint_values``, instead of once per
        (cell, footprint cell) pair: ~F times fewer log evaluations (F = 29 cells at radius 3).
        """
        cells = self.grid.cells
        b = self.belief if belief is None else belief
        gcfg = group_config(self.cfg, group)
        if group == "drones":
            per_cell = bel.expected_entropy_reduction(b.astype(np.float64), gcfg.pd, gcfg.pfa)
            r = footprint_values(per_cell, cells[:, 0], cells[:, 1], gcfg.sensor_radius).sum(1)
        else:
            r = group_reward(group, b, cells[:, 0], cells[:, 1], gcfg)
        return np.maximum(r, 0.0)


def planning_belief(view: PlannerView) -> np.ndarray:
    """A float64 copy of the belief with confirmed open mines set to 0 (found already)."""
    b = np.array(view.belief, dtype=np.float64)
    mines = view.confirmed_open_mines
    if len(mines):
        b[mines[:, 0], mines[:, 1]] = 0.0
    return b


def defuse_decisions(ctx: PlanContext, assist: bool) -> dict[int, Decision]:
    """Decisions for the agents the defuse rule takes over (see the module docstring)."""
    view, cfg = ctx.view, ctx.cfg
    out: dict[int, Decision] = {}
    defusers = rules.defusers(view.agent_groups, cfg)
    mines = view.confirmed_open_mines
    if not defusers or len(mines) == 0:
        return out
    k = cfg.defuse.team_size

    def in_range(a: int, m: np.ndarray) -> bool:
        return in_defuse_range(view, a, m, cfg)

    def defuse(a: int, m: Cell, values: dict[str, float]) -> Decision:
        pos = ctx.pos(a)
        return ctx.decision(a, defuse_action(cfg), m, np.array([pos]), 1.0, {"defusing": 1.0, **values})

    if assist and k > 1 and len(defusers) >= k:
        dist = np.array([[0.0 if in_range(a, m) else float(ctx.dist(a)[m[0], m[1]]) for m in mines] for a in defusers])
        best = rules.team_mine(dist, k, score="sum_nearest")
        if best is not None:
            m = (int(mines[best[0]][0]), int(mines[best[0]][1]))
            for a in (defusers[i] for i in best[1]):
                if in_range(a, mines[best[0]]):
                    out[a] = defuse(a, m, {"assist": 1.0})
                else:
                    out[a] = ctx.move_to(a, m, 1.0, {"assist": 1.0, "distance": float(ctx.dist(a)[m])})
    for a in defusers:
        if a not in out:
            m = can_defuse_now(view, a, cfg)
            if m is not None:
                out[a] = defuse(a, m, {})
    return out


def in_defuse_range(view: PlannerView, a: int, mine, cfg: EnvConfig) -> bool:
    """Whether agent ``a`` stands within ``defuse.radius`` of ``mine`` (:func:`hmars_rl.envs.rules.in_defuse_range`)."""
    p = view.positions[a]
    return bool(rules.in_defuse_range(int(p[0]) - int(mine[0]), int(p[1]) - int(mine[1]), cfg.defuse.radius))


def move_cells(cell: Cell, move: int, land: Cell) -> np.ndarray:
    """(K, 2) the cells one move passes through, from ``cell`` to its landing cell ``land``."""
    n = max(abs(land[0] - cell[0]), abs(land[1] - cell[1]))
    steps = np.arange(n + 1)[:, None] * MOVES[move][None, :]
    return np.asarray(cell, dtype=np.int64)[None, :] + steps


def finish(view: PlannerView, out: dict[int, Decision]) -> dict[str, Decision]:
    return {view.agent_names[a]: out[a] for a in range(len(view.agent_names))}


# ------------------------------------------------------------------------------ greedy


@dataclasses.dataclass
class GreedyParams:
    """Parameters of the greedy planner."""

    claim: bool = fld(True, "plan agents in turn; each zeroes the belief of its target's footprint for its group's later agents")
    assist: bool = fld(True, "dyadic defusing: send the nearest humans to a confirmed mine together")
    n_alternatives: int = fld(3, "best other target cells reported per decision")

    def validate(self) -> None:
        check(self.n_alternatives >= 0, f"n_alternatives: must be >= 0, got {self.n_alternatives}")


@register("greedy")
class GreedyPlanner(Planner):
    """Best reward per distance: every agent heads for ``argmax reward / (1 + distance)`` over the
    free cells it can reach (one distance field per agent), its group's reward from rewards.py.

    Agents are planned in view order (drones first); with ``claim`` each chosen target's reward
    footprint is zeroed in its group's planning belief, so teammates spread out. Ties go to the
    lowest free index. No positive score (e.g. an all-zero belief): stay.
    """

    def __init__(self, env_config: EnvConfig, **params: Any):
        super().__init__(env_config)
        self.p = parse_params(GreedyParams, "greedy", params)

    def plan(self, view: PlannerView) -> dict[str, Decision]:
        ctx = PlanContext(view, self.env_config)
        out = defuse_decisions(ctx, self.p.assist)
        cells = ctx.grid.cells
        beliefs: dict[str, np.ndarray] = {}
        rewards: dict[str, np.ndarray] = {}
        for a in range(ctx.A):
            if a in out:
                continue
            g = view.agent_groups[a]
            if g not in rewards:
                beliefs[g] = ctx.belief.copy()
                rewards[g] = ctx.free_rewards(g, beliefs[g])
            d = ctx.dist(a)[cells[:, 0], cells[:, 1]]
            score = np.where(np.isfinite(d), rewards[g] / (1.0 + d), 0.0)
            i = int(np.argmax(score))
            if not score[i] > 0:
                out[a] = ctx.stay(a)
                continue
            alts = []
            if self.p.n_alternatives:
                n = min(len(score), self.p.n_alternatives + 1)
                top = np.argpartition(-score, n - 1)[:n]
                for j in sorted(top.tolist(), key=lambda j: (-score[j], j)):
                    if j != i and score[j] > 0 and len(alts) < self.p.n_alternatives:
                        cj = (int(cells[j, 0]), int(cells[j, 1]))
                        alts.append(Alternative(float(score[j]), cj, region_of(view, cj),
                                                {"reward": float(rewards[g][j]), "distance": float(d[j])}))
            target = (int(cells[i, 0]), int(cells[i, 1]))
            out[a] = ctx.move_to(a, target, float(score[i]),
                                 {"score": float(score[i]), "reward": float(rewards[g][i]), "distance": float(d[i])},
                                 alts)
            if self.p.claim:
                self._claim(ctx, g, target, beliefs[g], rewards[g])
        return finish(view, out)

    def _claim(self, ctx: PlanContext, group: str, target: Cell, belief: np.ndarray, rewards: np.ndarray) -> None:
        """Zero the belief of ``target``'s footprint and recompute the rewards it changes."""
        radius = reward_radius(group, group_config(ctx.cfg, group))
        rr, cc = bel.footprint_cells(target, radius, belief.shape)
        belief[rr, cc] = 0.0
        reach = 2 * int(math.floor(radius))
        cells = ctx.grid.cells
        near = np.flatnonzero((np.abs(cells[:, 0] - target[0]) <= reach) & (np.abs(cells[:, 1] - target[1]) <= reach))
        gcfg = group_config(ctx.cfg, group)
        rewards[near] = np.maximum(group_reward(group, belief, cells[near, 0], cells[near, 1], gcfg), 0.0)


# ------------------------------------------------------------------------------ lawnmower


@dataclasses.dataclass
class LawnmowerParams:
    """Parameters of the lawnmower planner."""

    lane_spacing: Optional[int] = fld(None, "rows between sweep lanes; null = 2 floor(r) + 1 for the group's reward radius r")
    assist: bool = fld(True, "dyadic defusing: send the nearest humans to a confirmed mine together")

    def validate(self) -> None:
        check(self.lane_spacing is None or self.lane_spacing >= 1,
              f"lane_spacing: must be >= 1, got {self.lane_spacing}")


@register("lawnmower")
class LawnmowerPlanner(Planner):
    """Boustrophedon coverage, one strip of rows per agent of a group.

    The rows are cut into *lanes* of ``lane_spacing`` rows (a footprint of radius r swept along a
    lane's centre row covers all 2 floor(r) + 1 rows of the lane). Each group's lanes are split
    into contiguous strips, one per agent, holding about equal numbers of free cells, so agents
    of a group never sweep the same rows. An agent's sweep visits its lanes top to bottom,
    alternating left-to-right and right-to-left; within a lane, centre-row cells first. Its
    target is the next free cell of its sweep that the group has not yet covered; *covered*
    means inside the reward footprint (drones: sensor radius, humans: confirm radius) of a cell
    where one of the group's agents stood at a ``plan`` call. At its first plan of an episode an
    agent runs its sweep backwards if the sweep's end is nearer than its start. A finished strip:
    help with the nearest uncovered free cell; everything covered: start a new pass (``passes``
    counts them per group).

    The planner keeps this coverage record between calls, so one instance serves one
    environment; it resets itself when ``view.t`` is 0 or goes back, or the world changes
    (or call :meth:`reset`).
    """

    def __init__(self, env_config: EnvConfig, **params: Any):
        super().__init__(env_config)
        self.p = parse_params(LawnmowerParams, "lawnmower", params)
        self._sweeps: dict[tuple[GridMap, str, int], list[np.ndarray]] = {}
        self.reset()

    def reset(self) -> None:
        """Forget the coverage record and sweep progress (a new episode)."""
        self._covered: dict[str, np.ndarray] = {}
        self.passes: dict[str, int] = {}
        self._pointer: dict[int, int] = {}
        self._order: dict[int, np.ndarray] = {}
        self._last_t: Optional[int] = None
        self._world: Any = None

    def spacing(self, group: str) -> int:
        if self.p.lane_spacing is not None:
            return self.p.lane_spacing
        return 2 * int(math.floor(reward_radius(group, group_config(self.env_config, group)))) + 1

    def sweeps(self, grid: GridMap, group: str, n_agents: int) -> list[np.ndarray]:
        """The sweep (free indices in visiting order) of each of ``n_agents`` agents of ``group``."""
        key = (grid, group, n_agents)  # GridMap hashes by identity
        if key not in self._sweeps:
            self._sweeps[key] = self._build_sweeps(grid, self.spacing(group), n_agents)
        return self._sweeps[key]

    @staticmethod
    def _build_sweeps(grid: GridMap, spacing: int, n_agents: int) -> list[np.ndarray]:
        cells = grid.cells
        lane = cells[:, 0] // spacing
        n_lanes = int(lane.max()) + 1
        count = np.bincount(lane, minlength=n_lanes)
        before = np.cumsum(count) - count
        # Lane j goes to the agent whose share of the free cells holds the lane's middle cell.
        owner = np.minimum((n_agents * (before + count / 2.0) / max(1, len(cells))).astype(np.int64), n_agents - 1)
        centre = lane * spacing + spacing // 2
        out = []
        for i in range(n_agents):
            mine = np.flatnonzero(owner[lane] == i)
            if mine.size == 0:
                out.append(mine)
                continue
            lanes = np.unique(lane[mine])
            q = np.searchsorted(lanes, lane[mine])  # position of the lane within the strip
            col = np.where(q % 2 == 0, cells[mine, 1], -cells[mine, 1])
            order = np.lexsort((cells[mine, 0], np.abs(cells[mine, 0] - centre[mine]), col, q))
            out.append(mine[order])
        return out

    def plan(self, view: PlannerView) -> dict[str, Decision]:
        t = int(view.t[0])
        if t == 0 or self._last_t is None or t < self._last_t or view.world is not self._world:
            self.reset()
            self._world = view.world
        self._last_t = t
        ctx = PlanContext(view, self.env_config)
        grid = ctx.grid
        groups = {g: [a for a in range(ctx.A) if view.agent_groups[a] == g] for g in dict.fromkeys(view.agent_groups)}
        for g, members in groups.items():
            self._covered.setdefault(g, np.zeros(grid.shape, dtype=bool))
            self.passes.setdefault(g, 0)
            self._mark(ctx, g, members)
        out = defuse_decisions(ctx, self.p.assist)
        cells = grid.cells
        for g, members in groups.items():
            sweeps = self.sweeps(grid, g, len(members))
            cov = self._covered[g]
            for rank, a in enumerate(members):
                if a in out:
                    continue
                dist = ctx.dist(a)
                if a not in self._order:
                    order = sweeps[rank]
                    if len(order) > 1:
                        first, last = cells[order[0]], cells[order[-1]]
                        if dist[last[0], last[1]] < dist[first[0], first[1]]:
                            order = order[::-1]
                    self._order[a], self._pointer[a] = order, 0
                target, values = self._next_target(a, cov, dist, cells)
                if target is None:  # everything reachable is covered: start a new pass
                    cov[:] = False
                    self._mark(ctx, g, members)
                    self._pointer.update({b: 0 for b in members})
                    self.passes[g] += 1
                    target, values = self._next_target(a, cov, dist, cells)
                if target is None:
                    out[a] = ctx.stay(a)
                    continue
                values["pass"] = float(self.passes[g])
                values["distance"] = float(dist[target])
                out[a] = ctx.move_to(a, target, -values["distance"], values)
        return finish(view, out)

    def _mark(self, ctx: PlanContext, group: str, members: list[int]) -> None:
        """Add the reward footprints around ``members`` to ``group``'s coverage record."""
        cov = self._covered[group]
        radius = reward_radius(group, group_config(self.env_config, group))
        for a in members:
            rr, cc = bel.footprint_cells(ctx.pos(a), radius, cov.shape)
            cov[rr, cc] = True

    def _next_target(self, a: int, cov: np.ndarray, dist: np.ndarray, cells: np.ndarray
                     ) -> tuple[Optional[Cell], dict[str, float]]:
        """The next uncovered reachable cell of ``a``'s sweep, else the nearest uncovered one."""
        order, i = self._order[a], self._pointer[a]
        while i < len(order):
            r, c = cells[order[i]]
            if not cov[r, c] and np.isfinite(dist[r, c]):
                break
            i += 1
        self._pointer[a] = i
        if i < len(order):
            target = (int(cells[order[i], 0]), int(cells[order[i], 1]))
            return target, {"sweep_index": float(i), "sweep_left": float(len(order) - i), "help": 0.0}
        target = self._nearest_uncovered(dist, cov, cells)
        return target, {"sweep_index": float(i), "sweep_left": 0.0, "help": 1.0}

    @staticmethod
    def _nearest_uncovered(dist: np.ndarray, cov: np.ndarray, cells: np.ndarray) -> Optional[Cell]:
        d = dist[cells[:, 0], cells[:, 1]]
        d = np.where(cov[cells[:, 0], cells[:, 1]], np.inf, d)
        i = int(np.argmin(d))
        return (int(cells[i, 0]), int(cells[i, 1])) if np.isfinite(d[i]) else None


# ------------------------------------------------------------------------------ random


@dataclasses.dataclass
class RandomParams:
    """Parameters of the random planner."""

    seed: int = fld(0, "seed of the planner's own numpy Generator (no global RNG)")
    include_stay: bool = fld(False, "whether 'stay' is one of the moves drawn from (it always is when no move is legal)")
    assist: bool = fld(False, "dyadic defusing: send the nearest humans to a confirmed mine together")


@register("random")
class RandomPlanner(Planner):
    """Uniformly random legal moves from the planner's seeded ``np.random.Generator``.

    Defusing follows the shared defuse rule (a human defuses whenever it can). The generator
    is created once; :meth:`seed` restarts it.
    """

    def __init__(self, env_config: EnvConfig, **params: Any):
        super().__init__(env_config)
        self.p = parse_params(RandomParams, "random", params)
        self.seed(self.p.seed)

    def seed(self, seed: int) -> None:
        self.rng = np.random.default_rng(int(seed))

    def plan(self, view: PlannerView) -> dict[str, Decision]:
        ctx = PlanContext(view, self.env_config)
        out = defuse_decisions(ctx, self.p.assist)
        for a in range(ctx.A):
            if a in out:
                continue
            pos = ctx.pos(a)
            options = [(m, land) for m, land, _ in ctx.movers[a].moves(pos)]
            if self.p.include_stay or not options:
                options.insert(0, (0, pos))
            m, land = options[int(self.rng.integers(len(options)))]
            path = move_cells(pos, m, land)
            out[a] = ctx.decision(a, m, land, path, 0.0, {"n_options": float(len(options))})
        return finish(view, out)
