"""H-MARS: the hierarchical planner of the paper's section 3.1, as a tabular solver.

Each call plans every agent in turn (drones first, as MARS; claims as MARS, see
:mod:`hmars_rl.planning.mars`), each through the three phases:

1. **Local window** (``phase=1``): the free cells within ``window_radius`` *moves* of the agent
   (breadth-first inside the ``(2r+1)^2`` box around it, so only cells reachable inside the
   window count: a diamond on 4-connected maps, a square on 8-connected ones). The agent's own
   reward (:func:`~hmars_rl.planning.rewards.group_reward`) is evaluated there; if its best
   value reaches the group's ``local_threshold``, the cell MDP of MARS restricted to the
   window is solved by value iteration and the agent heads for its target. ``window_radius``
   defaults to the simulator's ``observation.window_radius`` (the local window of the
   learned cell policy); radius 0 is the agent's own cell only.
2. **Inter-regional** (``phase=2``): regions as states. The value of region ``k`` seen from
   the agent's region ``c`` is ``S[k] - travel_penalty * travel[c, k]``, with ``travel`` the
   level's region-to-region distance in cells and ``S[k]`` the group's reward mass of the
   region on the working (claimed) belief: the expected number of targets, ``sum p``, for
   humans (the paper's formula, as :meth:`Level.expected_targets`), and for drones the sum over
   the region's cells of the expected entropy reduction of one reading of each cell (their
   ``M_R`` objective: a region already searched holds little to learn even when its ``p`` is
   high, e.g. a confirmed mine). The best region wins; if it is another region, the agent
   paths to that region's nearest boundary cell (``target_region`` set). Only regions that are
   not *exhausted* compete: a region is exhausted when ``S[k] <= exhausted_fraction *
   median(S)`` over the candidates (``S[k] <= 0`` when the median is 0). An exhausted current
   region therefore never keeps the agent (it would search nothing while travelling looks
   expensive), and an exhausted region is never a destination (no hopping between empty
   regions). With more levels the phase recurses: the top level first; if the agent stays,
   the children of its top region at the next level compete (with that level's ``travel``),
   and so on down to the finest regions.
3. **Intra-regional** (``phase=3``): MARS's cell MDP (same states, actions and reward)
   restricted to the cells of the agent's finest region, solved by value iteration.

Defusing comes first, as in MARS (``phase=1``, ``values["defuse"] = 1``). Claims: a target
cell's reward footprint is claimed in the working belief of the agent's group (and the region
sums follow); a phase-2 destination region is claimed at its level (its ``S`` scaled by
``claim_discount``, the team's mine kept). With nothing left to find (every ``S`` zero, e.g. an
all-zero belief) and no local reward, the agent stays (``phase=3``, ``values["no_reward"] =
1``).

**Team defusing** (``defuse.team_size > 1``, the dyadic task). A mine needs the whole team,
so a lone defuser at a confirmed mine only waits. Hence:

- The ``team_size`` defusers nearest the team's mine (:func:`mine_helpers`) *help*: each
  plans, through the same three phases, on a belief that holds only that mine (``p = 1``
  there), so its window, region choice and region search all lead to the mine and nothing on
  the way pulls it off (``values["assist"] = 1``; its decision claims nothing and lists no
  alternatives: the cells beside the mine are the same goal). Without this
  the partner weighed the mine as one expected target among others and often searched a
  richer region while the first defuser held the defuse action for tens of steps.
- With ``team_regions`` (default) the defusers do not claim phase-2 regions from each
  other: the team travels to one region and searches it together (their cell targets are
  still claimed, so they split the region's cells), and whoever confirms a mine there has its
  partner a few cells away instead of a map away.

**Held destinations** (``commit``, off by default). With ``commit`` a phase-2 destination is
an *option*, as the learned region policy's (DESIGN.md section 6): the agent keeps travelling
to it (``values["held"] = 1``) until it arrives, or the region becomes exhausted (e.g. a drone
searched it, or a teammate planned earlier claimed it) or unreachable, instead of re-choosing
among the regions at every call. Phase 1 still comes first on the way. The planner keeps the
held regions between calls, so one instance serves one environment (as the teacher uses it);
they are forgotten when ``t`` is 0 or goes back or the world changes. On the procedural maps
re-choosing at every call did better (docs/TUNING.md): the region sums change as the drones
search, and a held region can turn stale during a long walk.

**Paths between regions** are searched only over the cells of the finest regions on a
region-level route: the shortest path on the finest level's region adjacency graph (edges
weighted by medoid distance, as ``travel``; cached per source region) from the agent's finest
region to the finest region of the destination nearest it by ``travel`` (the destination
itself on the finest level). A breadth-first search over those cells from the agent finds the
nearest cell of the destination (a boundary cell of it) in moves, i.e. in steps of time. The regions are
connected and consecutive route regions adjacent, so the search always succeeds on a
connected map; should it fail (an inconsistent hierarchy) a search over the whole map is
tried, and a region still unreachable is skipped for the next best one (if none is left, the
agent stays in its region: phase 3). The found path is the shortest *within the route*, not
always the shortest on the map. A fast flyer (speed ``s > 1``) only lands on cells ``s``
cells apart in each axis from where it is (:func:`landing_lattice`): its path ends at the
nearest cell of the destination it can land on (where one exists), since
:func:`~hmars_rl.planning.mars.choose_action` stops a flyer that cannot get strictly nearer
its goal, and aiming at a cell off its lattice left it hovering beside the region for good.

**Cost**: the region sums ``S`` are kept incrementally per world: each call compares the belief
with the copy of the last call (one O(H W) pass), recomputes the per-cell densities of the
changed cells only and adds the differences to the sums of every level. Everything else an
agent does touches its window, one region, or the cells of one route, never all N cells.
Fast flyers choose their move as in MARS (:func:`~hmars_rl.planning.mars.choose_action`).
"""

from __future__ import annotations

import collections
import dataclasses
import threading
import weakref
from typing import Any, Mapping, Optional, Union

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, dijkstra

from hmars_rl.envs import rules
from hmars_rl.envs.config import EnvConfig, GroupConfig
from hmars_rl.envs.rules import GROUPS, group_config
from hmars_rl.envs.view import PlannerView
from hmars_rl.errors import ConfigError
from hmars_rl.planning.base import Alternative, Decision, Planner, per_world_cache, register
from hmars_rl.planning.mars import (
    WorldTables,
    cell_density,
    check_common_params,
    choose_action,
    defuse_decision,
    defuse_target,
    distinct_alternatives,
    entry_cell,
    is_number,
    join_path,
    later_in_group,
    prepare_claims,
    stay_decision,
    world_tables,
)
from hmars_rl.planning.rewards import group_reward, reward_radius
from hmars_rl.planning.valueiter import bfs_steps, greedy_path, sub_table, value_iteration
from hmars_rl.world import World
from hmars_rl.world.paths import path_cost

#: Defaults of the per-group parameters (reward units: nats for drones, targets for humans),
#: tuned on procedural maps (benchmarks/tune_hmars.py, docs/TUNING.md).
DEFAULT_LOCAL_THRESHOLD = {"drones": 0.125, "humans": 0.5}
DEFAULT_TRAVEL_PENALTY = {"drones": 0.008, "humans": 0.01}
DEFAULT_EXHAUSTED_FRACTION = 0.1

PerGroup = Union[float, Mapping[str, float]]


def _per_group(name: str, value: Optional[PerGroup], default: Mapping[str, float]) -> dict[str, float]:
    """A per-group parameter: one number for both groups, or a mapping drones/humans -> number."""
    if value is None:
        return dict(default)
    if is_number(value):
        out = {g: float(value) for g in GROUPS}
    elif isinstance(value, Mapping):
        unknown = set(value) - set(GROUPS)
        if unknown:
            raise ConfigError(f"planner.{name}: unknown group(s) {sorted(unknown)} (known: drones, humans)")
        out = dict(default)
        for g, v in value.items():
            if not is_number(v):
                raise ConfigError(f"planner.{name}.{g}: must be a number, got {v!r}")
            out[g] = float(v)
    else:
        raise ConfigError(f"planner.{name}: must be a number or a mapping drones/humans -> number, got {value!r}")
    for g, v in out.items():
        if not (v >= 0 and np.isfinite(v)):
            raise ConfigError(f"planner.{name}.{g}: must be a finite number >= 0, got {v!r}")
    return out


# --------------------------------------------------------------------------- per-world tables


class HierarchyTables:
    """Per-world region arrays built once: cells by region, children, route graphs.

    :ivar cells_order: per level, (N,) free indices sorted by region (stable).
    :ivar cells_indptr: per level, (K+1,) offsets of each region's cells in ``cells_order``.
    :ivar children: per level l >= 1, ``(order, indptr)``: the level-l regions of each level-(l-1)
        region; ``None`` at the top.
    """

    #: Route cell graphs kept (:meth:`route_graph`), the most recently used; one of a few thousand
    #: cells is some 100 kB.
    ROUTE_GRAPHS = 256

    def __init__(self, world: World):
        levels = world.hierarchy.levels
        cells = world.grid.cells.astype(np.float64)
        self.levels = levels
        self.cells_order, self.cells_indptr, self.children, self._graphs = [], [], [], []
        self._pred: list[dict[int, np.ndarray]] = []
        self._route_graphs: collections.OrderedDict[tuple[int, int], tuple] = collections.OrderedDict()
        self._route_lock = threading.Lock()  # sessions of the service share a world's tables across threads
        self._ancestor: list[Optional[np.ndarray]] = [None] * len(levels)
        for l, lv in enumerate(levels):
            order = np.argsort(lv.region_of_cell, kind="stable").astype(np.int64)
            indptr = np.concatenate([[0], np.cumsum(np.bincount(lv.region_of_cell, minlength=lv.n_regions))]).astype(np.int64)
            self.cells_order.append(order)
            self.cells_indptr.append(indptr)
            if l == 0 or lv.parent is None:
                self.children.append(None)
            else:
                par = np.asarray(lv.parent, dtype=np.int64)
                corder = np.argsort(par, kind="stable").astype(np.int64)
                cptr = np.concatenate([[0], np.cumsum(np.bincount(par, minlength=levels[l - 1].n_regions))]).astype(np.int64)
                self.children.append((corder, cptr))
            adj = sp.coo_matrix(lv.adjacency)
            med = cells[np.asarray(lv.medoid, dtype=np.int64)]
            wgt = np.sqrt(((med[adj.row] - med[adj.col]) ** 2).sum(1))
            wgt = np.maximum(wgt, 1e-6)  # csgraph treats explicit zeros as missing edges
            self._graphs.append(sp.csr_matrix((wgt, (adj.row, adj.col)), shape=(lv.n_regions, lv.n_regions)))
            self._pred.append({})

    def descendants(self, l: int, k: int) -> np.ndarray:
        """The finest regions inside region ``k`` of level ``l``."""
        if self._ancestor[l] is None:
            fl = len(self.levels) - 1
            first = self.cells_order[fl][self.cells_indptr[fl][:-1]]  # one cell of each finest region
            self._ancestor[l] = np.asarray(self.levels[l].region_of_cell, dtype=np.int64)[first]
        return np.flatnonzero(self._ancestor[l] == k)

    def region_cells(self, l: int, k: int) -> np.ndarray:
        return self.cells_order[l][self.cells_indptr[l][k] : self.cells_indptr[l][k + 1]]

    def candidates(self, l: int, parent: Optional[int]) -> np.ndarray:
        """The regions of level ``l`` that compete: all at the top, else the children of ``parent``."""
        if self.children[l] is None or parent is None:
            return np.arange(self.levels[l].n_regions, dtype=np.int64)
        order, ptr = self.children[l]
        return order[ptr[parent] : ptr[parent + 1]]

    def route(self, l: int, src: int, dst: int) -> Optional[list[int]]:
        """Regions of level ``l`` on the shortest region-graph route src -> dst (both included)."""
        pred = self._pred[l].get(src)
        if pred is None:
            _, pred = dijkstra(self._graphs[l], directed=True, indices=src, return_predecessors=True)
            self._pred[l][src] = pred
        chain = [dst]
        while chain[-1] != src:
            p = int(pred[chain[-1]])
            if p < 0:
                return None
            chain.append(p)
        return chain[::-1]

    def route_graph(self, src: int, dst: int, table: np.ndarray,
                    scratch: np.ndarray | None) -> tuple[np.ndarray, sp.csr_matrix] | None:
        """The free indices of the finest regions on the route ``src -> dst`` (:meth:`route`, in
        route order) and the directed graph of moves among them (local ids), or ``None`` without a
        route. Built once per pair: H-MARS asks for the same few routes step after step."""
        key = (src, dst)
        with self._route_lock:
            if key in self._route_graphs:
                self._route_graphs.move_to_end(key)
                return self._route_graphs[key]
        fl = len(self.levels) - 1
        route = self.route(fl, src, dst)
        if route is None:
            found = None
        else:
            ids = np.concatenate([self.region_cells(fl, k) for k in route])
            nb = sub_table(table, ids, scratch)[:, 1:]
            valid = nb != np.arange(ids.size, dtype=np.int64)[:, None]
            indptr = np.concatenate([[0], np.cumsum(valid.sum(1))])
            indices = nb[valid]
            found = (ids, sp.csr_matrix((np.ones(indices.size), indices, indptr), shape=(ids.size, ids.size)))
        with self._route_lock:
            self._route_graphs[key] = found
            while len(self._route_graphs) > self.ROUTE_GRAPHS:
                self._route_graphs.popitem(last=False)
        return found


#: The cached :class:`HierarchyTables` of a world.
hierarchy_tables = per_world_cache(HierarchyTables)


def mine_helpers(view: PlannerView, env_config: EnvConfig, team: Optional[tuple[int, int]]) -> frozenset[int]:
    """The defusers who go to the team mine: the ``defuse.team_size`` nearest to it (Euclidean,
    as :func:`~hmars_rl.planning.mars.team_mine` measures), none without a team mine."""
    if team is None:
        return frozenset()
    who = rules.defusers(view.agent_groups, env_config)
    d2 = ((view.positions[who] - np.asarray(team)) ** 2).sum(1)
    return frozenset(who[i] for i in rules.nearest_defusers(d2, env_config.defuse.team_size))


def landing_lattice(pos: np.ndarray, cfg: GroupConfig) -> Optional[tuple[np.ndarray, int]]:
    """``(pos, speed)`` for a fast flyer, whose moves only land on cells ``pos + speed * (i, j)``;
    ``None`` for agents that can step onto any neighbouring cell."""
    if cfg.fly_over_obstacles and cfg.speed > 1:
        return np.asarray(pos, dtype=np.int64), int(cfg.speed)
    return None


class RegionSums:
    """Per-group reward mass of every region on every level, kept up to date incrementally.

    :meth:`update` diffs the belief against the copy kept from the last call and only
    recomputes the changed cells (a full pass when more than an eighth of the cells changed).
    """

    def __init__(self, world: World, env_config: EnvConfig, groups: tuple[str, ...]):
        self.world = world
        self.cfg = {g: group_config(env_config, g) for g in groups}
        self.groups = groups
        self.flat = world_tables(world).flat
        self.cell_index = world.grid.cell_index.reshape(-1)
        self.regions = [np.asarray(lv.region_of_cell, dtype=np.int64) for lv in world.hierarchy.levels]
        self.n_regions = [lv.n_regions for lv in world.hierarchy.levels]
        self.saved: Optional[np.ndarray] = None
        self.dens: dict[str, np.ndarray] = {}
        self.sums: dict[str, list[np.ndarray]] = {}

    def _full(self, belief: np.ndarray) -> None:
        self.saved = np.array(belief, dtype=belief.dtype, copy=True)
        p = belief.reshape(-1)[self.flat]
        for g in self.groups:
            self.dens[g] = cell_density(g, p, self.cfg[g])
            self.sums[g] = [np.bincount(reg, weights=self.dens[g], minlength=k) for reg, k in zip(self.regions, self.n_regions)]

    def update(self, belief: np.ndarray) -> None:
        if self.saved is None or self.saved.shape != belief.shape or self.saved.dtype != belief.dtype:
            self._full(belief)
            return
        now, then = belief.reshape(-1), self.saved.reshape(-1)
        changed = np.flatnonzero(now != then)
        if changed.size == 0:
            return
        if changed.size > self.flat.size // 8:
            self._full(belief)
            return
        fresh = now[changed]
        then[changed] = fresh
        idx = self.cell_index[changed]
        keep = idx >= 0
        idx, fresh = idx[keep], fresh[keep]
        for g in self.groups:
            new = cell_density(g, fresh, self.cfg[g])
            delta = new - self.dens[g][idx]
            self.dens[g][idx] = new
            for sums, reg in zip(self.sums[g], self.regions):
                np.add.at(sums, reg[idx], delta)


# ------------------------------------------------------------------------------------ H-MARS


@register("hmars")
class HMARS(Planner):
    """Hierarchical MARS: local window, then regions (recursively over the levels), then cells.

    :param window_radius: phase-1 window, in moves (default: ``observation.window_radius``, the
        learned cell policy's window; 3 to 8 scored the same in the tuning).
    :param local_threshold: phase-1 threshold on the best reward in the window, in the group's
        reward units; a number or ``{"drones": x, "humans": y}`` (default 0.125 nats / 0.5
        targets: drones that search what lies near them rather than fly to the richest region
        found most mines in the tuning; the humans' threshold mattered little in 0.25-1).
    :param travel_penalty: phase-2 penalty per cell of region travel distance, in the group's
        reward units; a number or per group (default 0.008 / 0.01: on a 200 x 200 map the old
        0.003 let humans walk 200 cells, a whole episode, towards a rich region). Tuned on the
        procedural maps random100 and city200, seeds 100-109 (docs/TUNING.md).
    :param exhausted_fraction: a region with ``S <= exhausted_fraction * median(S)`` is exhausted
        (default 0.1).
    :param commit: hold a phase-2 destination until arrival (default False; see the module docstring).
    :param team_regions: with team defusing, the defusers do not claim phase-2 regions from each
        other (default True; see the module docstring).
    :param gamma, tol, max_iter: value iteration of phases 1 and 3 (as MARS).
    :param claim_discount: as MARS (default 0).
    :param n_alternatives: alternatives kept per decision (default 3).
    """

    def __init__(self, env_config: EnvConfig, *, window_radius: Optional[int] = None,
                 local_threshold: Optional[PerGroup] = None, travel_penalty: Optional[PerGroup] = None,
                 exhausted_fraction: float = DEFAULT_EXHAUSTED_FRACTION, commit: bool = False,
                 team_regions: bool = True, gamma: float = 0.95, tol: float = 1e-6, max_iter: int = 1000,
                 claim_discount: float = 0.0, n_alternatives: int = 3, **params: Any):
        if params:
            raise ConfigError(
                f"planner.hmars: unknown parameter(s) {sorted(params)} (known: window_radius, local_threshold, "
                "travel_penalty, exhausted_fraction, commit, team_regions, gamma, tol, max_iter, claim_discount, "
                "n_alternatives)"
            )
        check_common_params(gamma, tol, max_iter, claim_discount, n_alternatives)
        if window_radius is None:
            window_radius = env_config.observation.window_radius
        if isinstance(window_radius, bool) or not isinstance(window_radius, (int, np.integer)) or window_radius < 0:
            raise ConfigError(f"planner.window_radius: must be an integer >= 0, got {window_radius!r}")
        if not (is_number(exhausted_fraction) and 0.0 <= exhausted_fraction < 1.0):
            raise ConfigError(f"planner.exhausted_fraction: must lie in [0, 1), got {exhausted_fraction!r}")
        for flag, v in (("commit", commit), ("team_regions", team_regions)):
            if not isinstance(v, (bool, np.bool_)):
                raise ConfigError(f"planner.{flag}: must be true or false, got {v!r}")
        self.window_radius = int(window_radius)
        self.local_threshold = _per_group("local_threshold", local_threshold, DEFAULT_LOCAL_THRESHOLD)
        self.travel_penalty = _per_group("travel_penalty", travel_penalty, DEFAULT_TRAVEL_PENALTY)
        self.exhausted_fraction = float(exhausted_fraction)
        self.commit, self.team_regions = bool(commit), bool(team_regions)
        self.gamma, self.tol, self.max_iter = float(gamma), float(tol), int(max_iter)
        self.claim_discount, self.n_alternatives = float(claim_discount), int(n_alternatives)
        super().__init__(env_config)
        self._sums: "weakref.WeakKeyDictionary[World, RegionSums]" = weakref.WeakKeyDictionary()
        self._options: dict[str, tuple[int, int]] = {}  # agent -> (level, region) it travels to
        self._clock: tuple[Any, int] = (None, -1)  # (world, t) of the last call

    # ------------------------------------------------------------------ the call

    def plan(self, view: PlannerView) -> dict[str, Decision]:
        world, cfg = view.world, self.env_config
        groups = tuple(g for g in GROUPS if g in view.agent_groups)
        stats = self._sums.get(world)
        if stats is None or stats.groups != groups:
            stats = self._sums[world] = RegionSums(world, cfg, groups)
        stats.update(view.belief)
        self._restart_if_new_episode(view)
        ctx = _Call(self, view, world_tables(world), hierarchy_tables(world), stats)
        more = later_in_group(view)
        out: dict[str, Decision] = {}
        for a, name in enumerate(view.agent_names):
            decision = ctx.plan_agent(a, name)
            out[name] = decision
            if more[a]:
                ctx.claim(decision)
        return out

    def take_held(self, agent: str) -> Optional[tuple[int, int]]:
        """Forget and return the ``(level, region)`` destination agent ``agent`` holds (``commit``), if any."""
        return self._options.pop(agent, None)

    def hold(self, agent: str, option: tuple[int, int]) -> None:
        """Hold ``(level, region)`` as agent ``agent``'s destination until it is reached (``commit``)."""
        self._options[agent] = option

    def _restart_if_new_episode(self, view: PlannerView) -> None:
        """Forget the held destinations when a new episode starts (``t`` is 0 or went back, or
        the world changed): one instance serves one environment, as the teacher uses it."""
        t = int(view.t[0])
        if t == 0 or view.world is not self._clock[0] or t < self._clock[1]:
            self._options.clear()
        self._clock = (view.world, t)


@dataclasses.dataclass(frozen=True)
class _Agent:
    """The agent a :class:`_Call` plans through the phases: who, where, and what it plans on.

    :ivar start: the free index it plans from; ``prefix`` the (K, 2) cells before it
        (:func:`~hmars_rl.planning.mars.entry_cell`).
    :ivar belief: the (H, W) belief it plans on; ``sums`` the per-level region sums of it.
    """

    a: int
    name: str
    group: str
    gcfg: GroupConfig
    pos: np.ndarray
    start: int
    prefix: np.ndarray
    belief: np.ndarray
    sums: list[np.ndarray]


@dataclasses.dataclass(frozen=True)
class _CellMDP:
    """MARS's cell MDP solved on the sub-graph of free cells ``ids`` (local indices into ``ids``).

    :ivar local: its neighbour table; ``r``, ``v`` the rewards and values; ``sweeps`` the
        value-iteration sweeps; ``states`` the greedy path from ``start_local``.
    """

    ids: np.ndarray
    start_local: int
    local: np.ndarray
    r: np.ndarray
    v: np.ndarray
    sweeps: int
    states: np.ndarray


class _Call:
    """The state of one :meth:`HMARS.plan` call: working beliefs and working region sums."""

    def __init__(self, planner: HMARS, view: PlannerView, tables: WorldTables, ht: HierarchyTables, stats: RegionSums):
        self.p, self.view, self.tables, self.ht = planner, view, tables, ht
        self.cfg = planner.env_config
        self.grid = view.world.grid
        self.levels = view.world.hierarchy.levels
        self.cell_index = self.grid.cell_index.reshape(-1)
        self.regions = stats.regions
        self.sums = {g: [s.copy() for s in stats.sums[g]] for g in stats.groups}
        self.claims, self.team, changes = prepare_claims(view, self.cfg, planner.claim_discount)
        for g, flat, old, new in changes:
            self._apply(g, flat, old, new)
        self.helpers = mine_helpers(view, self.cfg, self.team)

    # ------------------------------------------------------------------ claims

    def _apply(self, group: str, flat: np.ndarray, old: np.ndarray, new: np.ndarray) -> None:
        if group not in self.sums or flat.size == 0:
            return
        gcfg = group_config(self.cfg, group)
        idx = self.cell_index[flat]
        keep = idx >= 0
        delta = cell_density(group, new[keep], gcfg) - cell_density(group, old[keep], gcfg)
        for sums, reg in zip(self.sums[group], self.regions):
            np.add.at(sums, reg[idx[keep]], delta)

    def claim(self, d: Decision) -> None:
        """Claim what decision ``d`` goes for, for the agents of its group planned after it."""
        if d.values.get("no_reward") or d.values.get("assist") or d.target_cell is None:
            return  # a helper heads for the team mine, it searches nothing on the way
        g = d.group
        gcfg = group_config(self.cfg, g)
        if d.phase == 2 and self.p.team_regions and self.cfg.defuse.team_size > 1 and gcfg.can_defuse:
            return  # the team searches one region together: a find there needs all of it
        if d.phase == 2:
            l, k = int(d.values["level"]), int(d.values["region"])
            sums = self.sums[g][l]
            keep = 0.0
            prot = self.claims.protected_flat
            if g == "humans" and prot.size:
                idx = self.cell_index[prot]
                idx = idx[idx >= 0]
                inside = idx[self.regions[l][idx] == k]
                p = self.claims.belief(g).reshape(-1)[self.tables.flat[inside]]
                keep = float(cell_density(g, p, gcfg).sum())
            sums[k] = keep + self.p.claim_discount * max(sums[k] - keep, 0.0)
            return
        flat = self.claims.footprint_flat(d.target_cell, reward_radius(g, gcfg))
        self._apply(g, *self.claims.claim(g, flat))

    # ------------------------------------------------------------------ one agent

    def plan_agent(self, a: int, name: str) -> Decision:
        view, group = self.view, self.view.agent_groups[a]
        gcfg = group_config(self.cfg, group)
        pos = view.positions[a]
        mine = defuse_target(view, a, self.cfg, self.team)
        if mine is not None:
            region = int(self.regions[-1][self.grid.cell_index[mine]]) if self.grid.free[mine] else None
            return defuse_decision(name, group, pos, mine, self.cfg, 1, region)
        decision = self._search(a, name, group, gcfg, pos)
        if a in self.helpers:  # its only goal is the mine: the cells beside it are no alternatives
            decision = dataclasses.replace(decision, values={**decision.values, "assist": 1.0}, alternatives=())
        return decision

    def _search(self, a: int, name: str, group: str, gcfg: GroupConfig, pos: np.ndarray) -> Decision:
        """The three phases for agent ``a``, on the belief and region sums it plans on."""
        start, prefix = entry_cell(self.view.world, pos, gcfg.fly_over_obstacles)
        belief, sums = self._reward_source(a, group)
        ag = _Agent(a, name, group, gcfg, pos, start, prefix, belief, sums)
        decision, best_local = self._phase1(ag)
        if decision is not None:
            return decision
        if not sums[0].sum() > 0:
            return stay_decision(name, group, pos, 3, int(self.regions[-1][start]), no_reward=1.0,
                                 best_local_reward=best_local)
        return self._phase2(ag, best_local)

    def _reward_source(self, a: int, group: str) -> tuple[np.ndarray, list[np.ndarray]]:
        """The belief and per-level region sums agent ``a`` plans on.

        Its group's working ones, except for a defuser who must help at the team mine: it plans
        on a belief holding only that mine (``p = 1`` there, 0 elsewhere), so that all three
        phases lead it to the mine and nothing on the way pulls it off.
        """
        if a not in self.helpers:
            return self.claims.belief(group), self.sums[group]
        belief = np.zeros_like(self.view.belief)
        belief[self.team] = 1.0
        idx = int(self.grid.cell_index[self.team])
        one = float(cell_density(group, np.ones(1), group_config(self.cfg, group))[0])
        sums = [np.zeros(n) for n in (lv.n_regions for lv in self.levels)]
        for s, reg in zip(sums, self.regions):
            s[reg[idx]] = one
        return belief, sums

    def _solve(self, ids: np.ndarray, start_local: int, ag: "_Agent", r: Optional[np.ndarray] = None) -> "_CellMDP":
        """MARS's cell MDP on the sub-graph of cells ``ids``: rewards, values, greedy path (local ids)."""
        cells = self.grid.cells
        local = sub_table(self.tables.table, ids, self.tables.scratch)
        if r is None:
            r = group_reward(ag.group, ag.belief, cells[ids, 0], cells[ids, 1], ag.gcfg)
        v, sweeps = value_iteration(local, r, self.p.gamma, self.p.tol, self.p.max_iter)
        states = greedy_path(v, start_local, local)
        return _CellMDP(ids, start_local, local, r, v, sweeps, states)

    def _cell_decision(self, ag: "_Agent", phase: int, mdp: "_CellMDP", values: dict[str, float],
                       steps: Optional[np.ndarray] = None) -> Decision:
        name, group, gcfg, pos, prefix = ag.name, ag.group, ag.gcfg, ag.pos, ag.prefix
        ids, start_local, local, r, v, sweeps, states = (mdp.ids, mdp.start_local, mdp.local, mdp.r, mdp.v,
                                                         mdp.sweeps, mdp.states)
        cells = self.grid.cells
        goal = int(ids[states[-1]])
        path = join_path(prefix, cells[ids[states]])
        target = (int(cells[goal, 0]), int(cells[goal, 1]))
        action, flight = choose_action(self.grid, pos, path, gcfg)
        values = dict(values)
        values.update(reward=float(r[states[-1]]), value=float(v[start_local]), target_value=float(v[states[-1]]),
                      distance=path_cost(path), iterations=float(sweeps), gamma=self.p.gamma, cells=float(ids.size))
        if flight:
            values["flight"] = 1.0
        alts: tuple[Alternative, ...] = ()
        if self.p.n_alternatives:
            sinks = np.flatnonzero((v >= v[local].max(1) - 1e-12 * np.abs(v)) & (r > 0))
            if steps is None:
                steps = bfs_steps(local, start_local)
            d = steps[sinks].astype(np.float64)
            score = np.where(d >= 0, self.p.gamma ** np.maximum(d, 0) * v[sinks], 0.0)
            alts = distinct_alternatives(score, cells[ids[sinks]], target, reward_radius(group, gcfg),
                                         self.p.n_alternatives, {"reward": r[sinks], "distance": d},
                                         regions=self.regions[-1][ids[sinks]])
        return Decision(agent=name, group=group, action=action, phase=phase, target_cell=target,
                        target_region=int(self.regions[-1][goal]), path=path, value=float(v[start_local]),
                        values=values, alternatives=alts)

    def _phase1(self, ag: "_Agent") -> tuple[Optional[Decision], float]:
        group, gcfg, start, belief = ag.group, ag.gcfg, ag.start, ag.belief
        rad = self.p.window_radius
        h, w = self.grid.shape
        r0, c0 = (int(x) for x in self.grid.cells[start])
        box = self.grid.cell_index[max(0, r0 - rad) : r0 + rad + 1, max(0, c0 - rad) : c0 + rad + 1].ravel()
        box = box[box >= 0]
        s_box = int(np.flatnonzero(box == start)[0])
        steps = bfs_steps(sub_table(self.tables.table, box, self.tables.scratch), s_box, max_steps=rad)
        keep = steps >= 0
        ids, steps = box[keep], steps[keep]
        s_loc = int(np.flatnonzero(ids == start)[0])
        cells = self.grid.cells
        r = group_reward(group, belief, cells[ids, 0], cells[ids, 1], gcfg)
        best = float(r.max())
        thr = self.p.local_threshold[group]
        if not (best >= thr and best > 0):
            return None, best
        mdp = self._solve(ids, s_loc, ag, r)
        return self._cell_decision(ag, 1, mdp, {"best_local_reward": best, "threshold": thr,
                                                "window_radius": float(rad)}, steps=steps), best

    def _phase2(self, ag: "_Agent", best_local: float) -> Decision:
        info = {"best_local_reward": best_local, "threshold": self.p.local_threshold[ag.group]}
        hold = self.p.commit and ag.a not in self.helpers  # a helper's trip ends with the defusing
        held = self.p.take_held(ag.name)
        if held is not None and hold:
            l, k = held
            parent = None if l == 0 else int(self.levels[l].parent[k])
            decision = self._choose(l, self.ht.candidates(l, parent), ag, info, first=k)
            if decision is not None:
                self.p.hold(ag.name, held)
                decision.values["held"] = 1.0
                return decision
        parent: Optional[int] = None
        for l in range(len(self.levels)):
            cand = self.ht.candidates(l, parent)
            parent = int(self.regions[l][ag.start])
            decision = self._choose(l, cand, ag, info)
            if decision is not None:
                if hold:
                    self.p.hold(ag.name, (l, int(decision.values["region"])))
                return decision
        return self._phase3(ag, info)

    def _choose(self, l: int, cand: np.ndarray, ag: "_Agent", info: dict[str, float],
                first: Optional[int] = None) -> Optional[Decision]:
        """The phase-2 choice among level-``l`` regions ``cand``: a decision to travel to the best
        live one, or ``None`` when staying in the current region is best (or nothing is reachable).

        ``first``: a region held from an earlier call, tried before the others while it is live
        and the agent is not in it yet (``None`` once it is exhausted or reached).
        """
        name, group, gcfg, pos, start, prefix, sums = ag.name, ag.group, ag.gcfg, ag.pos, ag.start, ag.prefix, ag.sums
        cur = int(self.regions[l][start])
        if cand.size <= 1:
            return None
        lv, lam = self.levels[l], self.p.travel_penalty[group]
        s = sums[l][cand]
        ok = self._live(s)
        travel = np.asarray(lv.travel[cur, cand], dtype=np.float64)
        val = s - lam * travel
        order = np.flatnonzero(ok)[np.argsort(-val[ok], kind="stable")]
        if first is not None:
            held = np.flatnonzero(cand[order] == first)
            if first == cur or held.size == 0:
                return None
            order = np.concatenate([order[held], np.delete(order, held)])
        at = np.flatnonzero(cand == cur)
        cur_i = int(at[0]) if at.size else -1
        for rank, i in enumerate(order):
            k = int(cand[i])
            if k == cur:
                return None  # staying in the current region beats every remaining option
            ids = self._route_path(l, cur, k, start, landing_lattice(pos, gcfg))
            if ids is None:
                continue
            path = join_path(prefix, self.grid.cells[ids])
            goal = int(ids[-1])
            action, flight = choose_action(self.grid, pos, path, gcfg)
            values = dict(info)
            values.update(level=float(l), region=float(k), region_value=float(s[i]), travel=float(travel[i]),
                          penalty=float(lam * travel[i]), value=float(val[i]),
                          current_region=float(cur), current_region_value=float(s[cur_i]) if cur_i >= 0 else 0.0,
                          current_exhausted=float(cur_i >= 0 and not ok[cur_i]), distance=path_cost(path))
            if flight:
                values["flight"] = 1.0
            alts = []
            for j in order[rank + 1 : rank + 1 + self.p.n_alternatives]:
                alts.append(Alternative(value=float(val[j]), target_region=int(cand[j]),
                                        details={"level": float(l), "region_value": float(s[j]),
                                                 "travel": float(travel[j]), "stay": float(cand[j] == cur)}))
            return Decision(agent=name, group=group, action=action, phase=2,
                            target_cell=(int(self.grid.cells[goal, 0]), int(self.grid.cells[goal, 1])),
                            target_region=int(self.regions[-1][goal]), path=path, value=float(val[i]),
                            values=values, alternatives=tuple(alts))
        return None

    def _live(self, s: np.ndarray) -> np.ndarray:
        """Which of the competing regions' sums ``s`` are not exhausted (see the module docstring)."""
        med = float(np.median(s))
        return s > (self.p.exhausted_fraction * med if med > 0 else 0.0)

    def _phase3(self, ag: "_Agent", info: dict[str, float]) -> Decision:
        cur = int(self.regions[-1][ag.start])
        ids = self.ht.region_cells(len(self.levels) - 1, cur)
        s_loc = int(np.flatnonzero(ids == ag.start)[0])
        mdp = self._solve(ids, s_loc, ag)
        if not mdp.r.max() > 0:
            return stay_decision(ag.name, ag.group, ag.pos, 3, cur, no_reward=1.0, **info)
        values = dict(info)
        values["region_value"] = float(ag.sums[-1][cur])
        return self._cell_decision(ag, 3, mdp, values)

    # ------------------------------------------------------------------ paths between regions

    def _route_path(self, l: int, cur: int, dst: int, start: int,
                    landing: Optional[tuple[np.ndarray, int]] = None) -> Optional[np.ndarray]:
        """Free indices of a path from ``start`` to the nearest cell of level-``l`` region ``dst``.

        Searched over the cells of the finest regions on the finest-level route from the agent's
        region to the finest region of ``dst`` nearest it (by ``travel``); over the whole map if
        that fails; ``None`` if ``dst`` is unreachable. With ``landing`` (a fast flyer's
        :func:`landing_lattice`) the path ends at the nearest cell of ``dst`` the flyer can land
        on, where one exists: it could never reach any other cell, and would hover beside it.
        """
        fl = len(self.levels) - 1
        here = int(self.regions[fl][start])
        if l == fl:
            goal = dst
        else:
            kids = self.ht.descendants(l, dst)
            goal = int(kids[np.argmin(self.levels[fl].travel[here, kids])])
        routed = self.ht.route_graph(here, goal, self.tables.table, self.tables.scratch)
        if routed is not None:
            ids, graph = routed
            found = self._bfs_to_region(ids, graph, int(np.flatnonzero(ids == start)[0]), l, dst, landing)
            if found is not None:
                return found
        return self._bfs_to_region(None, self.grid.graph, start, l, dst, landing)

    def _bfs_to_region(self, ids: np.ndarray | None, graph: sp.csr_matrix, s: int, l: int, dst: int,
                       landing: tuple[np.ndarray, int] | None = None) -> np.ndarray | None:
        """The path from local cell ``s`` of ``graph`` (over the free cells ``ids``; ``None``: the
        whole map) to the first cell of level-``l`` region ``dst`` breadth-first search reaches."""
        in_dst = self.regions[l] == dst if ids is None else self.regions[l][ids] == dst
        order, pred = breadth_first_order(graph, s, directed=True, return_predecessors=True)
        hit = order[in_dst[order]]
        if landing is not None and hit.size:
            at = self.grid.cells[hit if ids is None else ids[hit]]
            lands = ((at - landing[0]) % landing[1] == 0).all(1)
            if lands.any():
                hit = hit[lands]
        if hit.size == 0:
            return None
        chain = [int(hit[0])]
        while chain[-1] != s:
            chain.append(int(pred[chain[-1]]))
        chain = np.array(chain[::-1], dtype=np.int64)
        return chain if ids is None else ids[chain]
