"""Baselines (greedy, lawnmower, random), the oracle, and the rules every planner shares."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hmars_rl.envs import EnvConfig, make_core, planner_view
from hmars_rl.envs.view import PlannerView
from hmars_rl.errors import ConfigError
from hmars_rl.planning.base import PLANNER_MODULES, defuse_action, make_planner, planner_class
from hmars_rl.planning import lhmoa  # noqa: F401  (registers "lhmoa")
from hmars_rl.planning.baselines import GreedyPlanner, LawnmowerPlanner, RandomPlanner
from hmars_rl.planning.oracle import OraclePlanner
from hmars_rl.planning.rewards import group_reward
from hmars_rl.world import World
from hmars_rl.world.grid import GridMap
from hmars_rl.world.hierarchy import build_hierarchy
from hmars_rl.world.paths import distance_grid

from tests.conftest import make_world

NAMES = ("greedy", "lawnmower", "random", "lhmoa", "oracle")
FAST = {"lhmoa": {"horizon": 4, "max_expansions": 300}}


def config(**changes) -> EnvConfig:
    cfg = EnvConfig()
    cfg.max_steps = 80
    cfg.targets.n_targets = 3
    for k, v in changes.items():
        setattr(cfg, k, v)
    cfg.validate()
    return cfg


def planner_for(name, cfg, core=None, **params):
    pl = make_planner(name, cfg, **{**FAST.get(name, {}), **params})
    if name == "oracle" and core is not None:
        pl.attach(core, 0)
    return pl


def run_episode(name, cfg, world, seed, steps, **params):
    """Counts (confirmed, defused, steps taken) of one seeded episode, asserting legality."""
    core = make_core(cfg, worlds=[world])
    core.reset(seed=seed)
    view = planner_view(core)
    pl = planner_for(name, cfg, core, **params)
    confirmed = defused = 0
    for t in range(steps):
        acts = pl.actions(view)
        mask = core.action_mask()[0]
        assert all(bool(mask[a, acts[a]]) for a in range(core.A)), (name, t, acts)
        res = core.step(torch.as_tensor(acts)[None])
        confirmed += int(res.confirmed)
        defused += int(res.defused)
        if res.terminated.any():
            return confirmed, defused, t + 1
    return confirmed, defused, steps


def manual_view(world, groups, positions, belief, mines=(), confirmed=None, t=5) -> PlannerView:
    w = world.grid.width
    mines = np.array([r * w + c for r, c in mines], dtype=np.int64)
    confirmed = np.ones(len(mines), bool) if confirmed is None else np.asarray(confirmed, bool)
    counts = {"drones": 0, "humans": 0}
    names = []
    for g in groups:
        names.append(f"{g[:-1]}_{counts[g]}")
        counts[g] += 1
    return PlannerView(world=world, agent_names=tuple(names), agent_groups=tuple(groups),
                       belief=np.asarray(belief, np.float32), searched=np.zeros(world.grid.shape, bool),
                       positions=np.array(positions, dtype=np.int64), mine_cells=mines, mine_confirmed=confirmed,
                       mine_defused=np.zeros(len(mines), bool), goal_region=np.full(len(groups), -1),
                       t=np.array([t]))


# ------------------------------------------------------------------ registry and legality


def test_all_planners_registered_and_unknown_name_is_a_config_error():
    assert set(NAMES) <= set(PLANNER_MODULES)
    assert all(planner_class(n).name == n for n in NAMES)
    with pytest.raises(ConfigError, match="unknown planner 'nope'.*greedy.*lhmoa"):
        make_planner("nope", config())
    with pytest.raises(ConfigError, match="planner.greedy.claim"):
        make_planner("greedy", config(), claim="yes")


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(h=st.integers(4, 9), w=st.integers(4, 10), seed=st.integers(0, 10_000), density=st.floats(0.0, 0.4),
       connectivity=st.sampled_from([4, 8]), drones=st.integers(0, 2), humans=st.integers(1, 2),
       human_speed=st.integers(1, 2))
def test_every_planner_returns_only_legal_actions(h, w, seed, density, connectivity, drones, humans, human_speed):
    free = np.random.default_rng(seed).random((h, w)) > density
    free[h // 2, w // 2] = True
    grid = GridMap.from_occupancy(free, name="hyp", connectivity=connectivity)
    world = World(grid, build_hierarchy(grid))
    cfg = EnvConfig()
    cfg.map.connectivity = connectivity
    cfg.drones.count, cfg.humans.count, cfg.humans.speed = drones, humans, human_speed
    cfg.defuse.mode = "dyadic" if humans == 2 else "single"
    cfg.defuse.steps = 1
    cfg.targets.prior, cfg.targets.n_targets = "uniform", min(2, grid.n_free)
    cfg.start, cfg.max_steps, cfg.seed = "random", 30, seed
    cfg.validate()
    for name in NAMES:
        run_episode(name, cfg, world, seed, 8)


# ------------------------------------------------------------------ greedy


def test_greedy_targets_best_reward_per_distance(small_world):
    cfg = config()
    core = make_core(cfg, worlds=[small_world])
    core.reset(seed=2)
    for _ in range(4):  # a used belief
        core.step(torch.zeros(1, core.A, dtype=torch.long))
    view = planner_view(core)
    dec = GreedyPlanner(cfg, claim=False).plan(view)
    grid = small_world.grid
    cells = grid.cells
    for a, name in enumerate(view.agent_names):
        g = view.agent_groups[a]
        gcfg = cfg.drones if g == "drones" else cfg.humans
        reward = group_reward(g, view.belief.astype(np.float64), cells[:, 0], cells[:, 1], gcfg)
        if g == "drones":  # fliers: open-sky Manhattan distance
            d = np.abs(cells - view.positions[a]).sum(1).astype(float)
        else:
            d = distance_grid(grid, grid.index_of(*view.positions[a]))[cells[:, 0], cells[:, 1]]
        best = int(np.argmax(reward / (1 + d)))
        assert dec[name].target_cell == tuple(cells[best])
        assert dec[name].value == pytest.approx(reward[best] / (1 + d[best]))
        assert len(dec[name].alternatives) == 3 and all(x.value <= dec[name].value for x in dec[name].alternatives)


def test_all_cell_rewards_equal_rewards_py(small_world):
    from hmars_rl.planning.baselines import PlanContext

    cfg = config()
    core = make_core(cfg, worlds=[small_world])
    core.reset(seed=2)
    for _ in range(3):
        core.step(torch.zeros(1, core.A, dtype=torch.long))
    ctx = PlanContext(planner_view(core), cfg)
    cells = small_world.grid.cells
    for g, gcfg in (("drones", cfg.drones), ("humans", cfg.humans)):
        ref = group_reward(g, ctx.belief, cells[:, 0], cells[:, 1], gcfg)
        np.testing.assert_allclose(ctx.free_rewards(g), np.maximum(ref, 0), rtol=1e-12, atol=1e-15)


def test_greedy_claims_spread_a_group(small_world):
    cfg = config()
    core = make_core(cfg, worlds=[small_world])
    core.reset(seed=2)
    view = planner_view(core)
    assert (view.positions == view.positions[0]).all()
    alone = GreedyPlanner(cfg, claim=False).plan(view)
    spread = GreedyPlanner(cfg, claim=True).plan(view)
    assert alone["human_0"].target_cell == alone["human_1"].target_cell
    assert spread["human_0"].target_cell == alone["human_0"].target_cell
    assert spread["human_1"].target_cell != spread["human_0"].target_cell


@pytest.mark.parametrize("name", ["greedy", "lhmoa", "oracle"])
def test_all_zero_belief_means_stay(small_world, name):
    cfg = config()
    core = make_core(cfg, worlds=[small_world])
    core.reset(seed=0)
    view = planner_view(core)
    zero = PlannerView(**{**view.__dict__, "belief": np.zeros_like(view.belief)})
    pl = planner_for(name, cfg)
    # The oracle knows there is nothing left: no undefused mine.
    dec = pl.plan(zero, truth=[]) if name == "oracle" else pl.plan(zero)
    assert all(d.action == 0 and d.values.get("idle") == 1.0 for d in dec.values())


def test_lawnmower_and_random_ignore_the_belief(small_world):
    cfg = config()
    core = make_core(cfg, worlds=[small_world])
    core.reset(seed=0)
    view = planner_view(core)
    zero = PlannerView(**{**view.__dict__, "belief": np.zeros_like(view.belief)})
    for cls in (LawnmowerPlanner, RandomPlanner):
        a, b = cls(cfg).plan(view), cls(cfg).plan(zero)
        assert [d.action for d in a.values()] == [d.action for d in b.values()]


# ------------------------------------------------------------------ lawnmower


def test_lawnmower_strips_partition_the_map():
    world = make_world(14, 17, seed=4)
    grid = world.grid
    pl = LawnmowerPlanner(config())
    for group, spacing in (("humans", 3), ("drones", 7)):
        assert pl.spacing(group) == spacing
        sweeps = pl.sweeps(grid, group, 2)
        both = np.concatenate(sweeps)
        assert sorted(both.tolist()) == list(range(grid.n_free))  # every free cell once
        rows = [set(grid.cells[s, 0].tolist()) for s in sweeps]
        assert rows[0] and rows[1] and rows[0].isdisjoint(rows[1])  # strips of whole rows
        assert max(rows[0]) < min(rows[1])
        # Boustrophedon: consecutive lanes of a strip run in opposite directions.
        lanes = grid.cells[sweeps[0], 0] // spacing
        firsts = [grid.cells[sweeps[0][lanes == k], 1] for k in np.unique(lanes)]
        dirs = [np.sign(np.diff(c[[0, -1]]))[0] for c in firsts if len(c) > 1 and c[0] != c[-1]]
        assert all(d1 != d2 for d1, d2 in zip(dirs, dirs[1:]))


def test_lawnmower_covers_the_map_and_restarts_each_episode():
    world = make_world(10, 12, seed=1, density=0.15)
    cfg = config(start="random")
    cfg.drones.count = 0
    cfg.defuse.mode = "single"
    cfg.targets.n_targets = 1
    cfg.validate()
    core = make_core(cfg, worlds=[world])
    core.reset(seed=0)
    view = planner_view(core)
    pl = LawnmowerPlanner(cfg, assist=False)
    for t in range(120):
        acts = pl.actions(view)
        assert all(bool(core.action_mask()[0, a, acts[a]]) for a in range(core.A))
        core.step(torch.as_tensor(acts)[None])
        if pl._covered["humans"].sum() == world.grid.n_free or int(core.mine_defused[0].sum()):
            break
    covered = pl._covered["humans"][world.grid.free].mean()
    assert covered > 0.5
    core.reset(seed=1)
    pl.plan(view)  # t == 0: a new episode forgets the record
    assert pl._covered["humans"].sum() <= 2 * 5


def test_lawnmower_full_coverage_single_human():
    world = make_world(8, 9, seed=2, density=0.1)
    cfg = config(start="random")
    cfg.drones.count, cfg.humans.count = 0, 1
    cfg.humans.can_defuse = False  # no mine stops the sweep
    cfg.defuse.mode = "single"
    cfg.targets.n_targets = 1
    cfg.validate()
    core = make_core(cfg, worlds=[world])
    core.reset(seed=0)
    view = planner_view(core)
    pl = LawnmowerPlanner(cfg)
    for _ in range(2 * world.grid.n_free):
        core.step(torch.as_tensor(pl.actions(view))[None])
        if pl.passes["humans"]:
            break
    # A pass ends when every free cell was in the human's confirm footprint: well under one
    # step per free cell (the footprint covers 3 rows of a lane).
    assert pl.passes["humans"] == 1 and int(view.t[0]) < world.grid.n_free


# ------------------------------------------------------------------ random


def test_random_is_seeded_and_uses_no_global_rng(small_world):
    cfg = config()

    def actions(seed, global_seed):
        np.random.seed(global_seed)
        core = make_core(cfg, worlds=[small_world])
        core.reset(seed=0)
        view, pl, out = planner_view(core), RandomPlanner(cfg, seed=seed), []
        for _ in range(15):
            acts = pl.actions(view)
            out.append(acts.tolist())
            core.step(torch.as_tensor(acts)[None])
        return out

    assert actions(3, 0) == actions(3, 99)
    assert actions(3, 0) != actions(4, 0)
    assert all(a != 0 for step in actions(3, 0) for a in step)  # stay only when nothing else is legal


# ------------------------------------------------------------------ defusing


@pytest.mark.parametrize("name", ["greedy", "lawnmower", "random", "lhmoa"])
def test_humans_defuse_when_they_can_and_partners_assist(small_world, name):
    cfg = config()  # dyadic
    grid = small_world.grid
    mine = tuple(int(v) for v in grid.cells[grid.n_free // 2])
    far = tuple(int(v) for v in grid.cells[0])
    belief = np.where(grid.free, 0.05, 0.0)
    view = manual_view(small_world, ("drones", "drones", "humans", "humans"), [far, far, mine, far], belief,
                       mines=[mine])
    dec = planner_for(name, cfg).plan(view)
    assert dec["human_0"].action == defuse_action(cfg)
    if name != "random":  # random has assist off by default
        helper = dec["human_1"]
        assert helper.target_cell == mine and helper.values["assist"] == 1.0
        d = distance_grid(grid, grid.index_of(*mine))
        nxt = helper.path[1]
        assert d[tuple(nxt)] == d[far] - 1


def test_single_defusing_needs_no_assist(small_world):
    cfg = config()
    cfg.defuse.mode = "single"
    grid = small_world.grid
    mine = tuple(int(v) for v in grid.cells[grid.n_free // 2])
    far = tuple(int(v) for v in grid.cells[0])
    view = manual_view(small_world, ("humans", "humans"), [mine, far], np.where(grid.free, 0.05, 0.0), mines=[mine])
    dec = GreedyPlanner(cfg).plan(view)
    assert dec["human_0"].action == defuse_action(cfg) and "assist" not in dec["human_1"].values


# ------------------------------------------------------------------ oracle


@pytest.mark.parametrize("mode", ["dyadic", "single"])
def test_oracle_defuses_every_mine_within_budget(mode):
    world = make_world(12, 16, seed=5)
    cfg = config(max_steps=150)
    cfg.defuse.mode = mode
    cfg.validate()
    confirmed, defused, steps = run_episode("oracle", cfg, world, seed=1, steps=150)
    assert defused == cfg.targets.n_targets and steps < 150


def test_oracle_finds_at_least_as_many_as_greedy_and_random(small_world):
    cfg = config(max_steps=60)
    totals = {}
    for name in ("oracle", "greedy", "random"):
        totals[name] = np.array([run_episode(name, cfg, small_world, seed=s, steps=60)[:2] for s in range(3)])
    for other in ("greedy", "random"):
        assert (totals["oracle"][:, 1] >= totals[other][:, 1]).all(), totals  # defused, per episode
        assert totals["oracle"][:, 0].sum() >= totals[other][:, 0].sum(), totals  # confirmed


def test_oracle_truth_from_attach_or_argument(small_world):
    cfg = config()
    core = make_core(cfg, worlds=[small_world])
    core.reset(seed=4)
    view = planner_view(core)
    attached = OraclePlanner(cfg).attach(core, 0).plan(view)
    flat = core.mine_cell[0].numpy()
    given_flat = OraclePlanner(cfg).plan(view, truth=flat)
    given_cells = OraclePlanner(cfg).plan(view, truth=np.stack([flat // core.W, flat % core.W], 1))
    for name in view.agent_names:
        assert attached[name].target_cell == given_flat[name].target_cell == given_cells[name].target_cell
    humans = [attached[n].target_cell for n in view.agent_names if n.startswith("human")]
    assert len(set(humans)) == 1  # dyadic: both humans to the same mine
    with pytest.raises(ConfigError, match="no truth"):
        OraclePlanner(cfg).plan(view)


def test_oracle_and_greedy_skip_unreachable_targets():
    free = np.ones((5, 7), dtype=bool)
    free[:, 3] = False  # two components; GridMap() keeps both
    world = World(GridMap(free, name="split"), None)
    cfg = config()
    cfg.drones.count = 0
    cfg.defuse.mode = "single"
    cfg.validate()
    belief = np.zeros((5, 7))
    belief[:, 5] = 0.5
    belief[0, 0] = 0.01
    view = manual_view(world, ("humans", "humans"), [(2, 1), (4, 2)], belief, mines=[(2, 5), (0, 0)],
                       confirmed=[False, False])
    dec = OraclePlanner(cfg).plan(view, truth=[2 * 7 + 5, 0])
    assert all(d.target_cell == (0, 0) for d in dec.values())  # the reachable mine only
    dec = GreedyPlanner(cfg, claim=False).plan(view)
    assert all(d.target_cell[1] < 3 for d in dec.values())
    dec = OraclePlanner(cfg).plan(view, truth=[2 * 7 + 5])  # only an unreachable mine: stay
    assert all(d.action == 0 for d in dec.values())
