"""Value iteration (hand-solved MDPs, loop reference, convergence) and the flat MARS planner."""

from __future__ import annotations

import dataclasses
import types

import numpy as np
import pytest
import scipy.sparse as sp
import torch

import hmars_rl.planning.hmars  # noqa: F401  (registers "hmars")
import hmars_rl.planning.mars  # noqa: F401  (registers "mars")
from hmars_rl.envs.config import DefuseConfig, EnvConfig, GroupConfig
from hmars_rl.envs.core import sample_legal_actions
from hmars_rl.envs.factory import make_core
from hmars_rl.envs.view import PlannerView, planner_view
from hmars_rl.errors import ConfigError, MapError
from hmars_rl.planning.base import defuse_action, make_planner, move_action
from hmars_rl.planning.mars import choose_action, entry_cell, team_mine
from hmars_rl.planning.valueiter import bfs_steps, greedy_path, neighbour_table, sub_table, value_iteration
from hmars_rl.world import World
from hmars_rl.world.grid import GridMap, step_is_legal
from hmars_rl.world.hierarchy import build_hierarchy
from hmars_rl.world.paths import path_length

# ------------------------------------------------------------------------------ helpers


def chain_graph(n: int) -> sp.csr_matrix:
    i = np.arange(n - 1)
    a = sp.coo_matrix((np.ones(n - 1), (i, i + 1)), shape=(n, n))
    return (a + a.T).tocsr()


def planner_config(drones: int = 2, humans: int = 2, mode: str = "single", connectivity: int = 4, **kw) -> EnvConfig:
    cfg = EnvConfig()
    cfg.map.connectivity = connectivity
    cfg.drones = dataclasses.replace(cfg.drones, count=drones, **kw.pop("drone_kw", {}))
    cfg.humans = dataclasses.replace(cfg.humans, count=humans, **kw.pop("human_kw", {}))
    cfg.defuse = DefuseConfig(mode=mode)
    return cfg


def make_view(world: World, positions, groups, belief=None, confirmed=()) -> PlannerView:
    """A planner view built by hand: agents at ``positions``, confirmed open mines at ``confirmed``."""
    grid = world.grid
    if belief is None:
        belief = np.zeros(grid.shape, dtype=np.float32)
    belief = np.asarray(belief, dtype=np.float32) * grid.free
    names, counts = [], {"drones": 0, "humans": 0}
    for g in groups:
        names.append(f"{g[:-1]}_{counts[g]}")
        counts[g] += 1
    mines = np.array([r * grid.width + c for r, c in confirmed] or [0], dtype=np.int64)
    for r, c in confirmed:
        belief[r, c] = 1.0
    n = len(confirmed)
    return PlannerView(
        world=world, agent_names=tuple(names), agent_groups=tuple(groups), belief=belief,
        searched=np.zeros(grid.shape, dtype=bool), positions=np.asarray(positions, dtype=np.int64).reshape(-1, 2),
        mine_cells=mines, mine_confirmed=np.array([True] * n or [False]), mine_defused=np.array([False] * max(n, 1)),
        goal_region=np.full(len(groups), -1, dtype=np.int64), t=np.zeros(1, dtype=np.int64),
    )


def open_world(h: int = 12, w: int = 16, connectivity: int = 4) -> World:
    """An obstacle-free map with its METIS hierarchy."""
    grid = GridMap(np.ones((h, w), dtype=bool), name="open", connectivity=connectivity)
    return World(grid, build_hierarchy(grid))


def assert_legal(world: World, decision, pos, flies: bool = False) -> None:
    grid = world.grid
    path = decision.path
    assert tuple(path[0]) == tuple(int(x) for x in pos)
    free_part = path if grid.free[tuple(pos)] else path[np.argmax(grid.free[path[:, 0], path[:, 1]]):]
    path_length(grid, free_part)  # raises on a blocked cell or an illegal step
    if decision.action == defuse_action(planner_config(connectivity=grid.connectivity)):
        return
    if decision.values.get("flight"):  # a fast flyer leaving the path: the move stays on the map
        assert step_is_legal(np.ones_like(grid.free), np.array([pos[0]]), np.array([pos[1]]), decision.action)[0]
    elif not flies:
        assert decision.action == (0 if len(path) < 2 else move_action(path[0], path[1]))
        assert step_is_legal(grid.free, np.array([pos[0]]), np.array([pos[1]]), decision.action)[0]


# ------------------------------------------------------------------------------ value iteration


def test_value_iteration_hand_solved_chain():
    # Chain 0 - 1 - 2, rewards (0, 0, 1), gamma 0.9: stay at 2 for ever: V2 = 1 / 0.1 = 10,
    # V1 = 0.9 * 10 = 9, V0 = 0.9 * 9 = 8.1.
    v, it = value_iteration(chain_graph(3), np.array([0.0, 0.0, 1.0]), 0.9, tol=1e-12)
    np.testing.assert_allclose(v, [8.1, 9.0, 10.0], atol=1e-9)
    assert it <= 4  # exact after the wave crossed the chain
    # Rewards (1, 0, 2): from 0, staying gives 1/0.1 = 10; going gives 1 + 0.9 * 0 + 0.81 * 20 = 17.2.
    v, _ = value_iteration(chain_graph(3), np.array([1.0, 0.0, 2.0]), 0.9, tol=1e-12)
    np.testing.assert_allclose(v, [17.2, 18.0, 20.0], atol=1e-9)
    assert greedy_path(v, 0, chain_graph(3)).tolist() == [0, 1, 2]
    # A closer small reward beats a far big one when the discount is steep: rewards (1, 0, 0, 0, 3), gamma 0.5.
    # Staying at 0: 2. Going to 4: 0.5^4 * 3 / 0.5 = 0.375 (+ 1 now) = 1.375 < 2.
    v, _ = value_iteration(chain_graph(5), np.array([1.0, 0, 0, 0, 3.0]), 0.5, tol=1e-12)
    assert v[0] == pytest.approx(2.0)
    assert v[4] == pytest.approx(6.0)
    assert greedy_path(v, 0, chain_graph(5)).tolist() == [0]
    assert greedy_path(v, 2, chain_graph(5)).tolist() == [2, 3, 4]


def loop_reference(adj: list[list[int]], r: np.ndarray, gamma: float, tol: float = 1e-13) -> np.ndarray:
    v = [float(x) / (1 - gamma) for x in r]
    while True:
        new = [float(r[s]) + gamma * max([v[s]] + [v[n] for n in adj[s]]) for s in range(len(r))]
        if max(abs(a - b) for a, b in zip(new, v)) <= tol:
            return np.array(new)
        v = new


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_value_iteration_matches_plain_loop(seed):
    rng = np.random.default_rng(seed)
    n = 25
    a = sp.random(n, n, density=0.12, random_state=seed, format="csr")
    a = ((a + a.T) > 0).astype(float).tocsr()
    a.setdiag(0)
    a.eliminate_zeros()
    r = rng.random(n) * (rng.random(n) < 0.4)
    adj = [list(a.indices[a.indptr[i] : a.indptr[i + 1]]) for i in range(n)]
    ref = loop_reference(adj, r, 0.8)
    for graph in (a, (a.indptr, a.indices), neighbour_table(a)):
        v, _ = value_iteration(graph, r, 0.8, tol=1e-12)
        np.testing.assert_allclose(v, ref, atol=1e-9)
    # Greedy path: values strictly increase and it ends where staying is optimal.
    table = neighbour_table(a)
    v, _ = value_iteration(table, r, 0.8, tol=1e-12)
    for s in range(n):
        path = greedy_path(v, s, table)
        assert (np.diff(v[path]) > 0).all()
        assert v[path[-1]] == pytest.approx(r[path[-1]] / 0.2, rel=1e-9) or r[path[-1]] == 0


def test_value_iteration_convergence_properties():
    rng = np.random.default_rng(5)
    g = GridMap.from_occupancy(rng.random((15, 18)) > 0.25)
    table = neighbour_table(g.graph)
    r = rng.random(g.n_free) ** 4
    prev = None
    for k in (1, 2, 5, 10, 40):  # iterates from the stay lower bound only rise
        v, it = value_iteration(table, r, 0.9, tol=1e-300, max_iter=k)
        assert it <= k
        if it < k:  # stopped early: the values are an exact fixed point (finitely many sweeps)
            np.testing.assert_array_equal(r + 0.9 * v[table].max(1), v)
        assert (v >= r / 0.1 - 1e-12).all()
        if prev is not None:
            assert (v >= prev - 1e-12).all()
        prev = v
    v, it = value_iteration(table, r, 0.9, tol=1e-8, max_iter=10_000)
    assert it < 10_000
    bellman = r + 0.9 * v[table].max(1)
    assert np.abs(bellman - v).max() <= 1e-8  # the residual of the last sweep
    # Zero rewards: nothing to do, values zero, converged at once.
    v, it = value_iteration(table, np.zeros(g.n_free), 0.9)
    assert it == 1 and not v.any()
    with pytest.raises(ConfigError, match="gamma"):
        value_iteration(table, r, 1.0)
    with pytest.raises(ConfigError, match="max_iter"):
        value_iteration(table, r, 0.9, max_iter=0)
    with pytest.raises(ValueError, match="shape"):
        value_iteration(table, r[:-1], 0.9)


def test_neighbour_tables_and_subgraphs():
    a = chain_graph(4)
    a = sp.csr_matrix(sp.block_diag([a, sp.csr_matrix((1, 1))]))  # state 4 is isolated
    t = neighbour_table(a)
    assert t.shape == (5, 3)
    assert t[:, 0].tolist() == list(range(5)) and t[4].tolist() == [4, 4, 4]
    assert sorted(set(t[1].tolist())) == [0, 1, 2]
    np.testing.assert_array_equal(neighbour_table((a.indptr, a.indices)), t)
    sub = sub_table(t, np.array([1, 2, 3]))
    assert sub[0].tolist().count(0) == 2  # state 1 lost its neighbour 0: that move is a stay
    assert bfs_steps(t, 0).tolist() == [0, 1, 2, 3, -1]
    assert bfs_steps(t, 0, max_steps=1).tolist() == [0, 1, -1, -1, -1]


# ------------------------------------------------------------------------------ MARS


def two_spot_belief(world: World, spots, p: float = 0.6) -> np.ndarray:
    b = np.zeros(world.grid.shape, dtype=np.float32)
    for r, c in spots:
        b[max(0, r - 1) : r + 2, max(0, c - 1) : c + 2] = p
    return b


def test_mars_decisions_are_legal_and_explained(small_world):
    cfg = planner_config()
    rng = np.random.default_rng(0)
    g = small_world.grid
    belief = (rng.random(g.shape) * 0.3).astype(np.float32)
    pos = g.cells[rng.choice(g.n_free, 4)]
    view = make_view(small_world, pos, ["drones", "drones", "humans", "humans"], belief)
    out = make_planner("mars", cfg).plan(view)
    assert list(out) == list(view.agent_names)
    for a, name in enumerate(view.agent_names):
        d = out[name]
        assert d.phase == "flat" and d.group == view.agent_groups[a]
        assert tuple(d.path[-1]) == d.target_cell
        assert {"reward", "value", "distance", "iterations"} <= set(d.values)
        assert d.values["distance"] == pytest.approx(path_length(g, d.path))
        assert all(alt.value <= d.value + 1e-9 for alt in d.alternatives)
        assert_legal(small_world, d, pos[a])


def test_mars_claims_send_two_drones_to_different_targets():
    world = open_world(12, 20)
    cfg = planner_config(drones=2, humans=0, drone_kw={"speed": 1})
    belief = two_spot_belief(world, [(6, 3), (6, 16)])
    view = make_view(world, [(6, 10), (6, 10)], ["drones", "drones"], belief)
    out = make_planner("mars", cfg).plan(view)
    t0, t1 = out["drone_0"].target_cell, out["drone_1"].target_cell
    assert abs(t0[1] - t1[1]) > 6  # one goes west, the other east
    assert {out["drone_0"].action, out["drone_1"].action} == {2, 4}
    same = make_planner("mars", cfg, claim_discount=1.0).plan(view)  # no claims: both chase one spot
    assert same["drone_0"].target_cell == same["drone_1"].target_cell


def test_mars_all_zero_belief_stays():
    world = open_world()
    view = make_view(world, [(2, 2), (5, 5)], ["drones", "humans"])
    for name in ("mars", "hmars"):
        out = make_planner(name, planner_config(1, 1)).plan(view)
        for a, d in enumerate(out.values()):
            assert d.action == 0 and d.values["no_reward"] == 1.0
            assert d.target_cell == tuple(view.positions[a])


def test_mars_unreachable_reward_stays_and_far_reward_is_found():
    # Two components: the reward lies only in the other one.
    free = np.ones((6, 11), dtype=bool)
    free[:, 5] = False
    grid = GridMap(free, name="split")  # both components kept; MARS needs only the finest ids
    level = types.SimpleNamespace(region_of_cell=np.zeros(grid.n_free, dtype=np.int32), n_regions=1)
    world = World(grid, types.SimpleNamespace(levels=(level,)))
    belief = np.zeros(free.shape, dtype=np.float32)
    belief[3, 9] = 0.5
    cfg = planner_config(0, 1)
    d = make_planner("mars", cfg).plan(make_view(world, [(2, 1)], ["humans"], belief))["human_0"]
    assert d.action == 0 and d.values["no_reward"] == 1.0
    # Reachable but beyond what a loose tolerance lets the values reach: the nearest-reward fallback.
    world = open_world(3, 40)
    belief = np.zeros((3, 40), dtype=np.float32)
    belief[1, 38] = 0.5
    d = make_planner("mars", cfg, tol=1e3).plan(make_view(world, [(1, 0)], ["humans"], belief))["human_0"]
    assert d.values["fallback_nearest"] == 1.0
    assert d.target_cell[1] >= 37 and d.action == 2  # east
    assert_legal(world, d, (1, 0))


def test_defusing_single_and_dyadic(small_world):
    g = small_world.grid
    a, b = (int(x) for x in g.cells[10]), (int(x) for x in g.cells[g.n_free - 10])
    a, b = tuple(a), tuple(b)
    # Single defusing: a human on a confirmed mine defuses it.
    cfg = planner_config(0, 1, mode="single")
    for name in ("mars", "hmars"):
        d = make_planner(name, cfg).plan(make_view(small_world, [a], ["humans"], confirmed=[a]))["human_0"]
        assert d.action == defuse_action(cfg) and d.values["defuse"] == 1.0 and d.target_cell == a
    # Dyadic: two humans on two different mines; only the team's mine is worked on, the other
    # human heads for it (instead of both waiting for ever).
    cfg = planner_config(0, 2, mode="dyadic")
    view = make_view(small_world, [a, b], ["humans", "humans"], confirmed=[a, b])
    team = team_mine(view, cfg)
    assert team in (a, b)
    for name in ("mars", "hmars"):
        out = make_planner(name, cfg).plan(view)
        at_team = 0 if team == a else 1
        assert out[f"human_{at_team}"].action == defuse_action(cfg)
        other = out[f"human_{1 - at_team}"]
        assert other.action != defuse_action(cfg) and other.action != 0
        team_region = int(small_world.finest.region_of_cell[g.index_of(*team)])
        assert np.hypot(*(np.array(other.target_cell) - team)) <= 1.5 or other.target_region == team_region


def test_flying_drone_over_an_obstacle_heads_for_free_cells(small_world):
    g = small_world.grid
    blocked = np.argwhere(~g.free)
    cell = tuple(int(x) for x in blocked[len(blocked) // 2])
    start, prefix = entry_cell(small_world, np.array(cell), flies=True)
    assert tuple(prefix[0]) == cell and g.free[tuple(g.cells[start])]
    with pytest.raises(MapError, match="obstacle"):
        entry_cell(small_world, np.array(cell), flies=False)
    cfg = planner_config(1, 0, drone_kw={"speed": 1})
    belief = np.full(g.shape, 0.2, dtype=np.float32)
    d = make_planner("mars", cfg).plan(make_view(small_world, [cell], ["drones"], belief))["drone_0"]
    assert tuple(d.path[0]) == cell and d.action != 0
    path_length(g, d.path[len(prefix):])  # the part after the flight over the obstacle is a legal walk


@pytest.mark.parametrize("connectivity", [4, 8])
def test_fast_flyer_moves_never_oscillate(connectivity):
    free = np.random.default_rng(1).random((30, 30)) > 0.35
    grid = GridMap.from_occupancy(free, connectivity=connectivity)
    cfg = dataclasses.replace(planner_config().drones, speed=2, fly_over_obstacles=True)
    pos = np.array([0, 0])
    target = np.array([25, 18])
    seen = set()
    for _ in range(60):  # a walking route through the air: rows first, then columns
        steps = [pos + (min(k, target[0] - pos[0]), 0) for k in range(target[0] - pos[0] + 1)]
        steps += [steps[-1] + (0, k) for k in range(1, target[1] - steps[-1][1] + 1)]
        move, _ = choose_action(grid, pos, np.array(steps), cfg)
        if move == 0:
            break
        from hmars_rl.world.grid import MOVES

        pos = np.clip(pos + 2 * MOVES[move], 0, 29)
        assert tuple(pos) not in seen
        seen.add(tuple(pos))
    assert np.abs(pos - target).max() <= 1


def test_mars_parameters_are_checked():
    cfg = planner_config()
    with pytest.raises(ConfigError, match="unknown planner"):
        make_planner("no-such-planner", cfg)
    with pytest.raises(ConfigError, match="gamma"):
        make_planner("mars", cfg, gamma=1.5)
    with pytest.raises(ConfigError, match="unknown parameter"):
        make_planner("mars", cfg, window=3)


def run_episode(core, planner, steps: int, seed: int):
    core.reset(seed=seed)
    view = planner_view(core)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        if planner is None:
            actions = sample_legal_actions(core.action_mask(), gen)
        else:
            actions = torch.as_tensor(planner.actions(view))[None]
        core.step(actions)
    return int(core.mine_confirmed.sum()) + int(core.mine_defused.sum())


def test_mars_episode_beats_random(small_world):
    cfg = planner_config(mode="dyadic")
    cfg.max_steps = 1000
    cfg.targets.n_targets = 4
    cfg.targets.hotspot_sigma = 3.0
    core = make_core(cfg, 1, worlds=[small_world])
    planned = sum(run_episode(core, make_planner("mars", cfg), 80, s) for s in (0, 1))
    random = sum(run_episode(core, None, 80, s) for s in (0, 1))
    assert planned > random
