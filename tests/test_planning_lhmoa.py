"""LH-MOA*: the Pareto front against brute-force enumeration, dominance, heuristic, weights, bounds."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from hmars_rl.envs import EnvConfig, make_core, planner_view
from hmars_rl.envs.config import GroupConfig
from hmars_rl.envs.view import PlannerView
from hmars_rl.errors import ConfigError
from hmars_rl.planning.base import make_planner
from hmars_rl.planning.baselines import Mover
from hmars_rl.planning.lhmoa import (
    LHMOAStar,
    _Label,
    dominates,
    pareto_front,
    search_problem,
    weighted_choice,
)
from hmars_rl.world import World
from hmars_rl.world.grid import MOVES, GridMap, move_cost, n_moves, step_is_legal



# ------------------------------------------------------------------ brute force


def brute_force_values(grid: GridMap, reward: np.ndarray, start, horizon: int, *, speed: int, flies: bool,
                       connectivity: int) -> list[tuple[float, float]]:
    """All (reward, cost) of every action sequence (stay included) of at most ``horizon`` steps.

    Independent of the planner's code: sub-steps straight from ``step_is_legal``; each landing
    cell's reward counted once, the start's never."""
    free = np.ones(grid.shape, dtype=bool) if flies else grid.free
    legal = {}

    def ok(r, c, m):
        if (r, c, m) not in legal:
            legal[(r, c, m)] = bool(step_is_legal(free, np.array([r]), np.array([c]), m)[0])
        return legal[(r, c, m)]

    values = []
    for length in range(horizon + 1):
        for seq in itertools.product(range(n_moves(connectivity)), repeat=length):
            r, c = start
            visited, R, C = {tuple(start)}, 0.0, 0.0
            for m in seq:
                for _ in range(speed if m else 0):
                    if not ok(r, c, m):
                        break
                    r, c = r + int(MOVES[m][0]), c + int(MOVES[m][1])
                    C += move_cost(m)
                if (r, c) not in visited:
                    visited.add((r, c))
                    R += float(reward[r, c])
            values.append((R, C))
    return values


def pareto(values: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The exact Pareto front (max reward, min cost), by increasing cost, duplicates merged."""
    out = []
    for R, C in sorted(values, key=lambda v: (v[1], -v[0])):
        if not out or R > out[-1][0]:
            out.append((R, C))
    return out


def tiny_grid(seed: int, shape=(5, 6), density=0.2, connectivity=4) -> GridMap:
    free = np.random.default_rng(seed).random(shape) > density
    return GridMap.from_occupancy(free, name="tiny", connectivity=connectivity)


def tiny_reward(grid: GridMap, seed: int) -> np.ndarray:
    rng = np.random.default_rng(100 + seed)
    r = rng.random(grid.shape) * (rng.random(grid.shape) > 0.3)  # some zero cells exercise dominance
    return np.where(grid.free, r, 0.0)


CASES = [  # (connectivity, speed, flies, horizon)
    (4, 1, False, 6),
    (8, 1, False, 3),
    (4, 2, True, 4),
    (8, 2, False, 3),
]


@pytest.mark.parametrize("connectivity,speed,flies,horizon", CASES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_front_matches_brute_force(connectivity, speed, flies, horizon, seed):
    grid = tiny_grid(seed, connectivity=connectivity)
    reward = tiny_reward(grid, seed)
    mover = Mover(grid, GroupConfig(speed=speed, fly_over_obstacles=flies), connectivity)
    start = tuple(int(v) for v in grid.cells[seed * 3 % grid.n_free])
    expected = pareto(brute_force_values(grid, reward, start, horizon, speed=speed, flies=flies,
                                         connectivity=connectivity))
    for prune in (True, False):
        res = pareto_front(reward, mover, start, horizon, prune=prune)
        got = [(p.reward, p.cost) for p in res.front]
        assert len(got) == len(expected), (prune, got, expected)
        np.testing.assert_allclose(np.array(got), np.array(expected), rtol=0, atol=1e-9)
        assert not res.stats.capped
        for p in res.front:  # each member's path really has its values
            assert (p.reward, p.cost) == pytest.approx(path_values(p, grid, reward, start, speed, flies), abs=1e-9)


def path_values(p, grid, reward, start, speed, flies):
    mover = Mover(grid, GroupConfig(speed=speed, fly_over_obstacles=flies), grid.connectivity)
    cell, visited, R, C = tuple(start), {tuple(start)}, 0.0, 0.0
    for i, m in enumerate(p.moves):
        cell, done = mover.landing(cell, m)
        assert done > 0 and cell == tuple(p.cells[i + 1])
        C += done * move_cost(m)
        if cell not in visited:
            visited.add(cell)
            R += reward[cell]
    return R, C


def test_zero_horizon_front_is_the_stay_path():
    grid = tiny_grid(0)
    res = pareto_front(tiny_reward(grid, 0), Mover(grid, GroupConfig(), 4), tuple(grid.cells[0]), 0)
    assert [(p.reward, p.cost, p.steps) for p in res.front] == [(0.0, 0.0, 0)]


def test_pruning_cuts_work_but_not_the_front():
    grid = tiny_grid(7, shape=(7, 8), density=0.15)
    reward = tiny_reward(grid, 7)
    mover = Mover(grid, GroupConfig(speed=1), 4)
    start = tuple(int(v) for v in grid.cells[grid.n_free // 2])
    full = pareto_front(reward, mover, start, 6, prune=False)
    pruned = pareto_front(reward, mover, start, 6, prune=True)
    np.testing.assert_allclose([(p.reward, p.cost) for p in pruned.front], [(p.reward, p.cost) for p in full.front],
                               rtol=0, atol=1e-9)
    assert pruned.stats.pruned_dominance > 0 and pruned.stats.pruned_filter > 0
    assert pruned.stats.expansions < full.stats.expansions / 5


def test_dominance_rule():
    # Labels at one cell; ``got`` = the positive-reward cells collected (x = 1: 0.5, y = 4: 0.2).
    a = _Label(0.5, 2.0, 2, 3, frozenset({1}), None, 0)
    b = _Label(0.2, 2.0, 2, 3, frozenset({4}), None, 0)
    # A plain (reward, cost) comparison says a dominates b, but a continuation through cell 1
    # gives b 0.7 and a 0.5: not pruned.
    assert not dominates(a, b) and not dominates(b, a)
    c = _Label(0.5, 3.0, 3, 3, frozenset({1}), None, 0)  # the same cells, more steps and cost
    assert dominates(a, c) and not dominates(c, a)
    d = _Label(0.5, 2.0, 2, 3, frozenset({1}), None, 0)
    assert dominates(a, d) and dominates(d, a)  # equal: either may go
    e = _Label(0.5, 1.0, 3, 3, frozenset({1}), None, 0)  # cheaper, but fewer steps left
    assert not dominates(a, e) and not dominates(e, a)
    f = _Label(0.7, 2.0, 2, 3, frozenset({1, 4}), None, 0)  # holds all that a and b hold
    assert dominates(f, a) and dominates(f, b) and not dominates(a, f)


def test_naive_dominance_would_lose_front_members():
    """Corridor, start at column 1. After two steps, W-E and E-W both stand on the start with
    reward 0.5 and cost 2: equal under a plain (reward, cost) comparison, so a naive search keeps
    one. Only W-E (holding the left 0.5) extends to E, E for 1.4 at cost 4; E-W holds the right
    0.5 and gets 0.9. The exact rule keeps both (neither collected set contains the other)."""
    grid = GridMap(np.ones((1, 6), dtype=bool), name="corridor")
    reward = np.array([[0.5, 0.0, 0.5, 0.4, 0.0, 0.1]])
    mover = Mover(grid, GroupConfig(speed=1), 4)
    expected = pareto(brute_force_values(grid, reward, (0, 1), 4, speed=1, flies=False, connectivity=4))
    assert (1.4, 4.0) in [(round(r, 9), c) for r, c in expected]
    got = [(p.reward, p.cost) for p in pareto_front(reward, mover, (0, 1), 4).front]
    np.testing.assert_allclose(got, expected, atol=1e-12)


def test_heuristic_is_admissible():
    for connectivity, speed, flies, horizon in CASES:
        grid = tiny_grid(3, connectivity=connectivity)
        reward = tiny_reward(grid, 3)
        mover = Mover(grid, GroupConfig(speed=speed, fly_over_obstacles=flies), connectivity)
        start = tuple(int(v) for v in grid.cells[0])
        prob = search_problem(reward, mover, start, horizon)
        local = np.array(prob.reward)
        for cell in grid.cells[:: max(1, grid.n_free // 6)]:
            cell = tuple(int(v) for v in cell)
            here = prob.local(cell)
            if not 0 <= here < len(local) or prob.cell(here) != cell:
                continue
            for left in range(horizon + 1):
                zeroed = local.reshape(-1, prob.width).copy()
                values = brute_force_values(grid, window_to_grid(zeroed, prob, grid, cell), cell, left,
                                            speed=speed, flies=flies, connectivity=connectivity)
                best = max(R for R, _ in values)
                assert prob.heuristic(here, left) >= best - 1e-12, (cell, left)


def window_to_grid(local, prob, grid, cell):
    """The window's rewards on the full map (0 outside it), the cell's own reward excluded."""
    out = np.zeros(grid.shape)
    r0, c0 = prob.origin
    out[r0 : r0 + local.shape[0], c0 : c0 + local.shape[1]] = local
    out[cell] = 0.0
    return out


# ------------------------------------------------------------------ the planner


def small_config(**changes) -> EnvConfig:
    cfg = EnvConfig()
    cfg.max_steps = 60
    cfg.targets.n_targets = 3
    for k, v in changes.items():
        setattr(cfg, k, v)
    cfg.validate()
    return cfg


@pytest.fixture(scope="module")
def core_view(small_world):
    cfg = small_config()
    core = make_core(cfg, worlds=[small_world])
    core.reset(seed=3)
    return cfg, core, planner_view(core)


def test_weight_extremes(core_view):
    cfg, core, view = core_view
    hi = LHMOAStar(cfg, horizon=6, weight=1.0, claim=False)
    lo = LHMOAStar(cfg, horizon=6, weight=0.0, claim=False, allow_stay=True)
    lo_moving = LHMOAStar(cfg, horizon=6, weight=0.0, claim=False)
    dec_hi, dec_lo, dec_lm = hi.plan(view), lo.plan(view), lo_moving.plan(view)
    for name in view.agent_names:
        front = hi.last_results[name].front
        assert len(front) > 2
        assert dec_hi[name].values["reward"] == pytest.approx(max(p.reward for p in front))
        assert dec_hi[name].values["reward"] > 0 and dec_hi[name].action != 0
        assert dec_lo[name].values["path_cost"] == 0.0 and dec_lo[name].action == 0  # min cost: stay
        assert len(dec_lo[name].path) == 1
        assert dec_lm[name].values["path_cost"] == pytest.approx(front[1].cost)  # cheapest moving member
        assert dec_lm[name].action != 0
    mid = LHMOAStar(cfg, horizon=6, weight=0.5, claim=False).plan(view)
    for name in view.agent_names:
        assert dec_lo[name].values["path_cost"] <= mid[name].values["path_cost"] <= dec_hi[name].values["path_cost"]


def test_weighted_choice_normalises_and_breaks_ties_to_cheaper():
    from hmars_rl.planning.lhmoa import ParetoPath

    front = [ParetoPath(r, c, (), np.zeros((1, 2), np.int64)) for r, c in [(0, 0), (2, 1), (3, 2), (4, 4)]]
    assert weighted_choice(front, 1.0)[0] == 3
    assert weighted_choice(front, 0.0)[0] == 0
    assert weighted_choice(front, 0.0, allow_stay=False)[0] == 1
    below = [ParetoPath(r, c, (), np.zeros((1, 2), np.int64)) for r, c in [(0, 0), (1, 2), (4, 4)]]
    assert weighted_choice(below, 0.5)[0] == 0  # every score <= 0: stay wins ...
    assert weighted_choice(below, 0.5, allow_stay=False)[0] == 2  # ... unless it may not compete
    i, score = weighted_choice(front, 0.5)  # 0.5*r/4 - 0.5*c/4: 0, .125, .125, 0 -> tie to cost 1
    assert i == 1 and score[2] == pytest.approx(score[1])


def test_decision_fields(core_view):
    cfg, core, view = core_view
    pl = make_planner("lhmoa", cfg, horizon=5, n_alternatives=3)
    dec = pl.plan(view)
    mask = core.action_mask()[0]
    for a, name in enumerate(view.agent_names):
        d = dec[name]
        assert mask[a, d.action]
        assert d.phase == "flat" and tuple(d.path[0]) == tuple(view.positions[a])
        assert tuple(d.path[-1]) == d.target_cell
        assert np.abs(np.diff(d.path, axis=0)).max() <= 1  # adjacent cells
        front = pl.last_results[name].front
        values = {(round(p.reward, 9), round(p.cost, 9)) for p in front}
        assert len(d.alternatives) == min(3, len(front) - 1)
        for alt in d.alternatives:
            assert (round(alt.details["reward"], 9), round(alt.details["path_cost"], 9)) in values
            assert alt.value <= d.value + 1e-12


def test_claims_spread_agents_that_start_together(core_view):
    cfg, core, view = core_view  # all agents start on one cell
    assert (view.positions == view.positions[0]).all()
    alone = LHMOAStar(cfg, horizon=6, weight=1.0, claim=False).plan(view)
    claimed = LHMOAStar(cfg, horizon=6, weight=1.0, claim=True).plan(view)
    for a, b in (("drone_0", "drone_1"), ("human_0", "human_1")):
        assert alone[a].path.tolist() == alone[b].path.tolist()  # same start, same belief
        assert claimed[a].path.tolist() == alone[a].path.tolist()  # the first plans as if alone
        assert claimed[b].path.tolist() != claimed[a].path.tolist()
        assert claimed[b].values["reward"] < alone[b].values["reward"]


def test_bounds_bite_and_are_reported(core_view):
    cfg, core, view = core_view
    pl = LHMOAStar(cfg, horizon=20, max_expansions=50, max_labels_per_cell=2)
    dec = pl.plan(view)
    mask = core.action_mask()[0]
    for a, name in enumerate(view.agent_names):
        st = pl.last_results[name].stats
        assert st.expansions <= 50 and st.capped
        assert dec[name].values["capped"] == 1.0 and mask[a, dec[name].action]


@pytest.mark.parametrize("bad,field", [({"horizon": 0}, "horizon"), ({"horizon": -3}, "horizon"),
                                       ({"weight": 1.5}, "weight"), ({"max_expansions": 0}, "max_expansions"),
                                       ({"horizn": 5}, "horizn")])
def test_bad_parameters_raise_config_error(bad, field):
    with pytest.raises(ConfigError, match=f"planner.lhmoa.{field}"):
        make_planner("lhmoa", small_config(), **bad)


def test_all_zero_belief_stays(core_view):
    cfg, core, view = core_view
    zero = PlannerView(**{**view.__dict__, "belief": np.zeros_like(view.belief)})
    dec = LHMOAStar(cfg, horizon=6).plan(zero)
    for d in dec.values():
        assert d.action == 0 and d.value == 0.0 and d.values["idle"] == 1.0


def test_beyond_horizon_heads_for_the_best_cell(small_world):
    cfg = small_config()
    core = make_core(cfg, worlds=[small_world])
    core.reset(seed=0)
    view = planner_view(core)
    grid = small_world.grid
    far = tuple(int(v) for v in grid.cells[-1])
    belief = np.zeros_like(view.belief)
    belief[far] = 0.9
    pv = PlannerView(**{**view.__dict__, "belief": belief})
    dec = LHMOAStar(cfg, horizon=2).plan(pv)
    human = dec["human_0"]
    start = tuple(int(v) for v in view.positions[cfg.drones.count])
    assert abs(far[0] - start[0]) + abs(far[1] - start[1]) > 2  # out of the horizon
    assert human.values["beyond_horizon"] == 1.0 and human.action != 0
    tr, tc = human.target_cell  # the nearest cell whose confirm footprint holds the mass
    assert (tr - far[0]) ** 2 + (tc - far[1]) ** 2 <= cfg.humans.confirm_radius ** 2
    off = LHMOAStar(cfg, horizon=2, beyond_horizon=False).plan(pv)["human_0"]
    assert off.action == 0


def test_unreachable_reward_is_ignored():
    # Two components (GridMap() keeps them; from_occupancy would drop one): a wall at column 3.
    free = np.ones((5, 7), dtype=bool)
    free[:, 3] = False
    grid = GridMap(free, name="split")
    world = World(grid, None)
    cfg = small_config()
    cfg.drones.count = 0
    cfg.humans.count = 2
    cfg.validate()
    belief = np.zeros((5, 7), dtype=np.float32)
    belief[:, 5] = 0.5  # all mass on the right; both humans on the left
    view = PlannerView(world=world, agent_names=("human_0", "human_1"), agent_groups=("humans", "humans"),
                       belief=belief, searched=np.zeros((5, 7), bool), positions=np.array([[2, 0], [2, 1]]),
                       mine_cells=np.zeros(0, np.int64), mine_confirmed=np.zeros(0, bool),
                       mine_defused=np.zeros(0, bool), goal_region=np.full(2, -1), t=np.zeros(1, np.int64))
    dec = LHMOAStar(cfg, horizon=4).plan(view)
    for d in dec.values():
        assert d.action == 0 and d.values["idle"] == 1.0


def test_episode_runs_legally_and_finds_mines(small_world):
    cfg = small_config(max_steps=120)
    core = make_core(cfg, worlds=[small_world])
    core.reset(seed=5)
    view = planner_view(core)
    pl = LHMOAStar(cfg, horizon=6, max_expansions=600)
    confirmed = 0
    for _ in range(120):
        acts = pl.actions(view)
        mask = core.action_mask()[0]
        assert all(bool(mask[a, acts[a]]) for a in range(core.A))
        res = core.step(torch.as_tensor(acts)[None])
        confirmed += int(res.confirmed)
        if res.terminated.any():
            break
    assert confirmed >= 1
