"""The batched simulator and its faces: library checkers, determinism, rules, zero-copy view."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from pettingzoo.test import parallel_api_test, parallel_seed_test
from torchrl.envs.utils import check_env_specs

from hmars_rl.envs import EnvConfig, make_core, make_parallel_env, make_torchrl_env, planner_view
from hmars_rl.envs.core import sample_legal_actions
from hmars_rl.errors import ConfigError
from hmars_rl.world import belief as bel


def short_config(**changes) -> EnvConfig:
    cfg = EnvConfig()
    cfg.max_steps = 40
    for k, v in changes.items():
        setattr(cfg, k, v)
    cfg.validate()
    return cfg


def run(core, steps: int, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    rewards = []
    for _ in range(steps):
        res = core.step(sample_legal_actions(core.action_mask(), gen))
        rewards.append(res.reward.clone())
    return torch.stack(rewards)


# ------------------------------------------------------------------ library checkers


def test_pettingzoo_api_and_seed_tests(small_world):
    cfg = short_config()
    parallel_api_test(make_parallel_env(cfg, worlds=[small_world]), num_cycles=120)
    parallel_seed_test(lambda: make_parallel_env(cfg, worlds=[small_world]), num_cycles=60)


@pytest.mark.parametrize("batch_size", [1, 64])
def test_torchrl_check_env_specs(small_world, batch_size):
    env = make_torchrl_env(short_config(), batch_size, worlds=[small_world])
    check_env_specs(env, seed=0)
    assert set(env.group_map) == {"drones", "humans"}


def test_torchrl_rollout_resets_finished_envs(small_world):
    env = make_torchrl_env(short_config(max_steps=10), 3, worlds=[small_world])
    td = env.rollout(25, break_when_any_done=False)
    assert td["next", "truncated"].sum() == 3 * 2  # every env truncated at steps 10 and 20
    assert not td["next", "terminated"].any()
    assert td["next", "drones", "reward"].shape == (3, 25, 2, 1)


def test_default_config_runs_on_procedural_map():
    core = make_core(EnvConfig(), 2)
    assert core.worlds[0].grid.shape == (64, 64)
    core.reset(seed=0)
    assert core.worlds[0].finest.n_regions == round(core.worlds[0].grid.n_free ** 0.5)
    run(core, 3)


# ------------------------------------------------------------------ determinism


def test_same_seed_same_trajectory_different_seed_differs(small_world):
    cfg = short_config()
    a, b, c = (make_core(cfg, 4, worlds=[small_world]) for _ in range(3))
    a.reset(seed=7), b.reset(seed=7), c.reset(seed=8)
    ra, rb, rc = run(a, 30), run(b, 30), run(c, 30)
    assert torch.equal(ra, rb) and torch.equal(a.belief, b.belief) and torch.equal(a.pos, b.pos)
    assert not torch.equal(a.belief, c.belief)


# ------------------------------------------------------------------ rules


def test_walkers_never_enter_obstacles_even_with_illegal_actions(small_world):
    core = make_core(short_config(start="random"), 8, worlds=[small_world])
    core.reset(seed=0)
    gen = torch.Generator().manual_seed(1)
    free = torch.from_numpy(small_world.grid.free.copy())
    humans = core.group_slices["humans"]
    for _ in range(60):
        core.step(torch.randint(-1, core.n_actions + 2, (core.B, core.A), generator=gen))
        pos = core.pos[:, humans]
        assert free[pos[..., 0], pos[..., 1]].all()
        assert (core.pos[..., 0] >= 0).all() and (core.pos[..., 0] < core.H).all()
        assert (core.pos[..., 1] >= 0).all() and (core.pos[..., 1] < core.W).all()


def test_action_mask_matches_grid_rule(world8):
    from hmars_rl.world.grid import step_is_legal

    cfg = short_config(start="random")
    cfg.map = dataclasses.replace(cfg.map, connectivity=8)
    core = make_core(cfg, 5, worlds=[world8])
    core.reset(seed=2)
    mask = core.action_mask()
    assert mask.shape == (5, core.A, 10)
    for b in range(5):
        for a in range(*core.group_slices["humans"].indices(core.A)):
            r, c = core.pos[b, a].tolist()
            for m in range(9):
                want = bool(step_is_legal(world8.grid.free, np.array([r]), np.array([c]), m)[0])
                assert bool(mask[b, a, m]) == want


def test_truncated_and_terminated_are_kept_apart(small_world):
    core = make_core(short_config(max_steps=5), 2, worlds=[small_world])
    core.reset(seed=0)
    for i in range(5):
        res = core.step(torch.zeros(2, core.A, dtype=torch.long))
    assert res.truncated.all() and not res.terminated.any()


def place_one_mine_next_to_humans(core, world):
    """Move both humans onto one free cell with a free neighbour and put the only mine there."""
    grid = world.grid
    for r, c in grid.cells.tolist():
        if c + 1 < grid.width and grid.free[r, c + 1]:
            break
    core.pos[:, :] = torch.tensor([r, c])
    cell = r * core.W + c + 1
    core.target.zero_()
    core.target[:, cell] = True
    core.mine_cell[:, 0] = cell
    return cell


@pytest.mark.parametrize("mode,defusers,expect", [("single", 1, True), ("dyadic", 1, False), ("dyadic", 2, True)])
def test_confirm_then_defuse_terminates(small_world, mode, defusers, expect):
    cfg = short_config()
    cfg.targets = dataclasses.replace(cfg.targets, n_targets=1)
    cfg.defuse = dataclasses.replace(cfg.defuse, mode=mode, steps=3)
    core = make_core(cfg, 1, worlds=[small_world])
    core.reset(seed=0)
    cell = place_one_mine_next_to_humans(core, small_world)
    res = core.step(torch.zeros(1, core.A, dtype=torch.long))  # humans see it within confirm radius 1
    assert res.confirmed.item() == 1 and core.mine_confirmed.all()
    assert core.belief[0, cell] == 1.0
    humans = list(range(*core.group_slices["humans"].indices(core.A)))
    assert core.action_mask()[0, humans, core.defuse_action].all()
    assert not core.action_mask()[0, core.group_slices["drones"], core.defuse_action].any()
    act = torch.zeros(1, core.A, dtype=torch.long)
    act[0, humans[:defusers]] = core.defuse_action
    for _ in range(3):
        res = core.step(act)
    assert bool(res.terminated[0]) is expect
    assert not res.truncated.any()
    if expect:
        assert res.defused.item() == 1 and core.belief[0, cell] == 0.0
        assert res.reward.item() >= cfg.reward.defuse - cfg.reward.time_penalty - 1.0


@pytest.mark.parametrize("mode", ["single", "dyadic"])
def test_mask_idle_allows_defuse_only_where_a_mine_can_advance(small_world, mode):
    """With defuse.mask_idle a dyadic mine needs both humans in range for either to defuse (two humans
    each at a mine of its own: neither may), a single one only its defuser; without it any human in
    range may (and a lone dyadic defuser then only waits)."""
    cfg = short_config()
    cfg.targets = dataclasses.replace(cfg.targets, n_targets=2)
    allowed = {}
    for idle in (False, True):
        cfg.defuse = dataclasses.replace(cfg.defuse, mode=mode, mask_idle=idle)
        core = make_core(cfg, 1, worlds=[small_world])
        core.reset(seed=0)
        place_one_mine_next_to_humans(core, small_world)
        humans = list(range(*core.group_slices["humans"].indices(core.A)))
        here = core.pos[0, 0].tolist()
        far = max(small_world.grid.cells.tolist(), key=lambda rc: abs(rc[0] - here[0]) + abs(rc[1] - here[1]))
        core.mine_cell[0, 1] = far[0] * core.W + far[1]
        core.mine_confirmed[0] = True
        core.mine_defused[0] = False
        core._mask = None
        together = core.action_mask()[0, humans, core.defuse_action].tolist()
        core.pos[0, humans[1]] = torch.tensor(far)  # the second human at the other mine
        core._mask = None
        apart = core.action_mask()[0, humans, core.defuse_action].tolist()
        allowed[idle] = (together, apart)
    assert allowed[False] == ([True, True], [True, True])
    assert allowed[True] == ([True, True], [True, True] if mode == "single" else [False, False])


def test_overlapping_footprints_use_both_readings(small_world):
    """Two drones on one cell: every shared cell must reflect two readings, not one."""
    cfg = short_config(start="together")
    cfg.targets = dataclasses.replace(cfg.targets, prior="uniform")
    cfg.humans = dataclasses.replace(cfg.humans, count=0, can_defuse=False)
    cfg.drones = dataclasses.replace(cfg.drones, pd=0.8, pfa=0.2, can_defuse=True)
    cfg.defuse = dataclasses.replace(cfg.defuse, mode="single")
    core = make_core(cfg, 16, worlds=[small_world])
    core.reset(seed=3)
    p0 = core.belief[:, : core.HW].clone()
    core.step(torch.zeros(16, core.A, dtype=torch.long))
    touched = core.searched[:, : core.HW]
    p = float(p0[touched][0])
    two = {bel.posterior(bel.posterior(np.array([p]), np.array([a]), 0.8, 0.2), np.array([b]), 0.8, 0.2)[0]
           for a in (True, False) for b in (True, False)}
    got = core.belief[:, : core.HW][touched].numpy()
    assert np.isclose(got[:, None], np.array(sorted(two))[None, :], atol=1e-5).any(1).all()


def test_entropy_drop_adds_up_to_the_entropy_change(small_world):
    core = make_core(short_config(max_steps=500), 6, worlds=[small_world])
    core.reset(seed=5)
    h0 = core.entropy().clone()
    gen = torch.Generator().manual_seed(0)
    total = torch.zeros(6)
    for _ in range(80):
        total += core.step(sample_legal_actions(core.action_mask(), gen)).entropy_drop
    assert torch.allclose(h0 - core.entropy(), total, atol=1e-2, rtol=1e-4)


def test_belief_stays_a_probability_and_prior_sums_to_targets(small_world):
    core = make_core(short_config(), 8, worlds=[small_world])
    core.reset(seed=1)
    assert torch.allclose(core.belief[:, : core.HW].sum(1), torch.full((8,), 8.0), atol=1e-3)
    assert (core.belief[:, : core.HW][~core.free[:, : core.HW]] == 0).all()
    run(core, 50)
    b = core.belief[:, : core.HW]
    assert (b >= 0).all() and (b <= 1).all()


def test_mines_are_distinct_free_cells(small_world):
    core = make_core(short_config(), 32, worlds=[small_world])
    core.reset(seed=0)
    for row in core.mine_cell.tolist():
        assert len(set(row)) == len(row)
        assert all(small_world.grid.free.reshape(-1)[c] for c in row)


# ------------------------------------------------------------------ observations and views


def test_window_is_a_crop_of_the_belief(small_world):
    core = make_core(short_config(start="random"), 3, worlds=[small_world])
    core.reset(seed=4)
    run(core, 5)
    obs = core.observe()
    r = core.config.observation.window_radius
    belief = core.grid_view(core.belief)
    for b in range(3):
        for a in range(core.A):
            row, col = core.pos[b, a].tolist()
            win = obs["window"][b, a, 0]
            for dr in (-r, 0, r):
                for dc in (-r, 0, r):
                    rr, cc = row + dr, col + dc
                    want = float(belief[b, rr, cc]) if 0 <= rr < core.H and 0 <= cc < core.W else 0.0
                    assert float(win[dr + r, dc + r]) == pytest.approx(want)
                    off_map_or_blocked = not (0 <= rr < core.H and 0 <= cc < core.W) or not small_world.grid.free[rr, cc]
                    assert float(obs["window"][b, a, 1, dr + r, dc + r]) == float(off_map_or_blocked)


def test_observation_shapes_and_regional_mass(small_world):
    core = make_core(short_config(), 2, worlds=[small_world])
    core.reset(seed=0)
    obs = core.observe()
    g, k = core.config.observation.global_size, core.window_size
    assert obs["global"].shape == (2, core.A, 5, g, g)
    assert obs["regional"].shape == (2, core.A, 4, g, g)
    assert obs["window"].shape == (2, core.A, 7, k, k)
    assert obs["state"].shape == (2, 7, g, g)
    per_region = core.region_expected_targets()
    assert torch.allclose(per_region.sum(1), core.belief[:, : core.HW].sum(1), atol=1e-3)
    ref = small_world.finest.expected_targets(core.belief[0, : core.HW].numpy()[small_world.grid.free.reshape(-1)])
    assert np.allclose(per_region[0].numpy(), ref, atol=1e-5)


def test_region_information_matches_bayes_in_a_loop_over_regions(small_world):
    """The drones' region objective: per cell H(p) - E[H(posterior)] of one drone reading, by
    scipy's entropy and Bayes' rule written out, summed over each region."""
    from scipy.stats import entropy

    core = make_core(short_config(), 2, worlds=[small_world])
    core.reset(seed=0)
    run(core, 6)  # readings make the belief uneven
    got = core.region_information()
    pd, pfa = core.config.drones.pd, core.config.drones.pfa
    p = core.belief[1, : core.HW].numpy().astype(np.float64)[small_world.grid.free.reshape(-1)]
    region = small_world.finest.region_of_cell

    def gain(q):
        yes = pd * q + pfa * (1 - q)
        after = [(yes, pd * q / yes), (1 - yes, (1 - pd) * q / (1 - yes))]
        return entropy([q, 1 - q], base=2) - sum(w * entropy([r, 1 - r], base=2) for w, r in after if w > 0)

    assert got.shape == (2, core.max_regions)
    for k in range(small_world.finest.n_regions):
        want = sum(gain(q) for q in p[region == k])
        assert float(got[1, k]) == pytest.approx(want, rel=1e-4, abs=1e-5), k


def test_mates_goals_show_the_goals_of_the_other_agents_of_the_group(small_world):
    """Agent a's channel counts, per cell, the *other* agents of its group heading for the cell's
    region (a block-mean loop reference); its own goal and the other group's never show."""
    cfg = short_config()
    core = make_core(cfg, 1, worlds=[small_world])
    core.reset(seed=0)
    n = small_world.finest.n_regions
    assert [core.agent_group[a] for a in range(core.A)] == ["drones", "drones", "humans", "humans"]
    core.set_goals(torch.tensor([[0, n - 1, 1 % n, -1]]))
    got = core.mates_goals()[0].numpy()
    g = cfg.observation.global_size
    region = core.grid_view(core.region)[0].numpy()
    h, w = region.shape
    for a in range(core.A):
        heading = np.zeros((h, w))
        for m in range(core.A):
            if m != a and core.agent_group[m] == core.agent_group[a] and core.goal_region[0, m] >= 0:
                heading += region == int(core.goal_region[0, m])
        want = np.array([[heading[i * h // g : -(-(i + 1) * h // g), j * w // g : -(-(j + 1) * w // g)].mean()
                          for j in range(g)] for i in range(g)])
        np.testing.assert_allclose(got[a], want, atol=1e-6)
    assert got[2].sum() == 0  # human 0's mate has no goal, and the drones' goals are not its group's
    assert got[3].sum() > 0 and got[0].sum() > 0 and got[1].sum() > 0
    _, regional = core.observe_images()
    np.testing.assert_array_equal(regional[0, :, 2].numpy(), got)


def test_region_inputs_of_some_agents_are_their_rows_of_the_full_images(small_world):
    """The rollout and the teacher build images for the agents choosing a region only; those must
    be the same numbers as the full observation's, per-environment channels included."""
    from tests.conftest import make_world

    core = make_core(short_config(start="random"), 5, worlds=[small_world, make_world(seed=5)])
    core.reset(seed=1)
    run(core, 12)
    core.set_goals(torch.randint(-1, 3, core.goal_region.shape, generator=torch.Generator().manual_seed(0)))
    b, a = torch.tensor([4, 0, 0, 2, 4]), torch.tensor([1, 0, 3, 2, 3])  # env 1 and 3 absent, env 0 twice
    full = torch.cat(core.observe_images(), 2)
    assert torch.equal(core.region_inputs(b, a), full[b, a])
    assert torch.equal(core.region_inputs(b, a, core.pooled_maps()), full[b, a])
    envs = torch.tensor([0, 2, 4])
    assert torch.equal(core.region_information(envs), core.region_information()[envs])
    assert torch.equal(core.region_expected_targets(envs), core.region_expected_targets()[envs])


def test_planner_view_shares_memory_and_hides_mines(small_world):
    core = make_core(short_config(start="random"), 4, worlds=[small_world])
    core.reset(seed=0)
    view = planner_view(core, 2)
    assert np.shares_memory(view.belief, core.belief.numpy())
    assert view.belief.shape == small_world.grid.shape
    run(core, 5)
    assert np.shares_memory(view.positions, core.pos.numpy())
    assert np.array_equal(view.positions, core.pos[2].numpy())  # updated in place, no copy
    assert np.array_equal(view.belief, core.grid_view(core.belief)[2].numpy())
    assert not hasattr(view, "target") and not hasattr(view, "mines")
    with pytest.raises(IndexError):
        planner_view(core, 4)


def test_start_cell_inside_obstacle_is_refused(small_world):
    grid = small_world.grid
    blocked = np.argwhere(~grid.free)[0].tolist()
    free = grid.cells[0].tolist()
    cfg = short_config(start_cells=[free, free, free, blocked])
    with pytest.raises(ConfigError, match=r"start_cells\[3\].*inside an obstacle"):
        make_core(cfg, 1, worlds=[small_world])
    # Drones fly: a drone may start above a building.
    make_core(short_config(start_cells=[blocked, free, free, free]), 1, worlds=[small_world])


def test_a_pool_of_maps_gives_each_env_its_own_world():
    from tests.conftest import make_world

    pool = [make_world(15, 22, seed=s) for s in (10, 11, 12)]
    core = make_core(short_config(start="random"), 12, worlds=pool)
    core.reset(seed=0)
    assert len(set(core.world_of_env.tolist())) > 1
    gen = torch.Generator().manual_seed(0)
    for _ in range(30):
        core.step(torch.randint(0, core.n_actions, (core.B, core.A), generator=gen))
    humans = core.group_slices["humans"]
    for b in range(core.B):
        world = pool[int(core.world_of_env[b])]
        assert torch.equal(core.free[b, : core.HW], torch.from_numpy(world.grid.free.reshape(-1).copy()))
        for r, c in core.pos[b, humans].tolist():
            assert world.grid.free[r, c]
        assert planner_view(core, b).world is world


def test_global_view_is_the_block_average_of_the_belief():
    from tests.conftest import make_world
    import torch.nn.functional as F

    for shape in ((32, 64), (20, 33)):  # the fast divisible path and the adaptive fallback
        world = make_world(*shape, seed=1)
        core = make_core(short_config(), 2, worlds=[world])
        core.reset(seed=0)
        run(core, 3)
        g = core.config.observation.global_size
        obs = core.observe()
        ref = F.adaptive_avg_pool2d(core.grid_view(core.belief)[:, None], (g, g))[:, 0]
        for a in range(core.A):
            assert torch.allclose(obs["global"][:, a, 0], ref, atol=1e-6)
        # The self channel marks exactly one pooled cell per agent.
        assert torch.equal(obs["global"][:, :, 4].sum((-1, -2)), torch.ones(2, core.A))


def test_follower_human_follows_a_defuse_guidance_and_ignores_other_mines(small_world):
    """A compliant human does what the guidance says, even beside a mine it was not sent to."""
    from hmars_rl.humans.follower import FollowerHuman
    from hmars_rl.planning.base import Decision

    cfg = short_config()
    cfg.targets = dataclasses.replace(cfg.targets, n_targets=1)
    core = make_core(cfg, 1, worlds=[small_world])
    core.reset(seed=0)
    place_one_mine_next_to_humans(core, small_world)
    core.step(torch.zeros(1, core.A, dtype=torch.long))  # confirms the mine
    view = planner_view(core, 0)
    human = list(range(*core.group_slices["humans"].indices(core.A)))[0]
    go_north = Decision(view.agent_names[human], "humans", 1, 3, None, None, np.zeros((1, 2), dtype=np.int64), 0.0)
    assert FollowerHuman(1.0).act(view, human, go_north, cfg) == 1
    assert FollowerHuman(0.0).act(view, human, go_north, cfg) == core.defuse_action  # on its own: defuse


def test_goal_progress_channel_points_down_the_distance_field(small_world):
    """The window's last channel is (d(agent) - d(cell)) / r toward the goal region (-1 blocked, 0 no goal)."""
    from hmars_rl.world.paths import distance_field

    core = make_core(short_config(start="random"), 2, worlds=[small_world])
    core.reset(seed=3)
    assert float(core.observe_windows()[0][..., 5, :, :].abs().max()) == 0.0  # no goal yet
    goal = 2
    core.set_goals(torch.full_like(core.goal_region, goal))
    win = core.observe_windows()[0][:, :, 5]
    grid, r = small_world.grid, core.config.observation.window_radius
    d = distance_field(grid, np.flatnonzero(small_world.finest.region_of_cell == goal))
    for b in range(2):
        for a in range(core.A):
            row, col = core.pos[b, a].tolist()
            here = d[grid.cell_index[row, col]]
            for dr in range(-r, r + 1):
                for dc in range(-r, r + 1):
                    rr, cc = row + dr, col + dc
                    got = float(win[b, a, dr + r, dc + r])
                    if not (0 <= rr < core.H and 0 <= cc < core.W) or not grid.free[rr, cc]:
                        assert got == -1.0
                    else:
                        want = np.clip((here - d[grid.cell_index[rr, cc]]) / r, -1, 1)
                        assert got == pytest.approx(want, abs=1e-6)


def test_mate_progress_channel_points_to_the_nearest_group_mate(small_world):
    """The window's channel 6 is (e(agent) - e(cell)) / r toward the nearest other agent of the
    agent's group (straight-line e, ties to the lower index), a loop reference; 0 without a mate."""
    core = make_core(short_config(start="random"), 3, worlds=[small_world])
    core.reset(seed=5)
    assert core.WINDOW_LAYOUT[6] == "mate_progress" and core.WINDOW_CHANNELS == 7
    win = core.observe_windows()[0][:, :, 6]
    r = core.config.observation.window_radius
    groups = core.agent_group
    for b in range(3):
        pos = core.pos[b].tolist()
        for a in range(core.A):
            mates = [j for j in range(core.A) if j != a and groups[j] == groups[a]]
            mate = min(mates, key=lambda j: (np.hypot(pos[j][0] - pos[a][0], pos[j][1] - pos[a][1]), j))
            here = np.hypot(pos[mate][0] - pos[a][0], pos[mate][1] - pos[a][1])
            for dr in range(-r, r + 1):
                for dc in range(-r, r + 1):
                    there = np.hypot(pos[mate][0] - pos[a][0] - dr, pos[mate][1] - pos[a][1] - dc)
                    want = np.clip((here - there) / r, -1, 1)
                    assert float(win[b, a, dr + r, dc + r]) == pytest.approx(want, abs=1e-5)
    alone = dataclasses.replace(short_config(), drones=dataclasses.replace(EnvConfig().drones, count=1))
    solo = make_core(alone, 1, worlds=[small_world])
    solo.reset(seed=0)
    drone = solo.agent_group.index("drones")
    assert float(solo.observe_windows()[0][0, drone, 6].abs().max()) == 0.0  # no mate: blank
    human = solo.agent_group.index("humans")  # the two humans start on one cell: every other cell is farther
    assert float(solo.observe_windows()[0][0, human, 6].max()) == 0.0 > float(solo.observe_windows()[0][0, human, 6].min())


@pytest.mark.parametrize("kh, kw", [(1, 1), (2, 2), (2, 3), (4, 4), (8, 8)])
def test_block_mean_is_avg_pool2d(kh, kw):
    from hmars_rl.envs.core import block_mean

    gen = torch.Generator().manual_seed(kh * 10 + kw)
    images = torch.rand(3, 4, 8 * kh, 6 * kw, generator=gen)
    expected = torch.nn.functional.avg_pool2d(images, (kh, kw))
    got = block_mean(images, kh, kw)
    assert got.shape == expected.shape == (3, 4, 8, 6)
    if (kh, kw) in ((1, 1), (2, 2)):
        assert torch.equal(got, expected)  # the observations' 64 -> 32 pooling: the same bits as before
    else:
        torch.testing.assert_close(got, expected, rtol=0, atol=1e-6)
    one = images[0, 0]  # any leading shape, none included
    torch.testing.assert_close(block_mean(one, kh, kw), expected[0, 0], rtol=0, atol=1e-6)


def test_mates_goals_from_the_region_images_equal_pooling_each_goal_indicator():
    from hmars_rl.envs.factory import make_worlds

    cfg = EnvConfig()
    core = make_core(cfg, 6, worlds=make_worlds(cfg, 3))
    core.reset(seed=5)
    gen = torch.Generator().manual_seed(0)
    core.set_goals(torch.randint(-1, core.max_regions, (core.B, core.A), generator=gen))
    region = core.region[:, : core.HW]
    goal = core.goal_region
    heading = ((region[:, None, :] == goal[:, :, None]) & (goal[:, :, None] >= 0)).float()
    g = cfg.observation.global_size
    pooled = torch.nn.functional.avg_pool2d(heading.view(core.B, core.A, core.H, core.W), (core.H // g, core.W // g))
    expected = torch.einsum("ij,bjgh->bigh", core.mates, pooled)
    assert len(set(core.world_of_env.tolist())) > 1  # the table is indexed by each env's own map
    assert expected.sum() > 0 and torch.equal(core.mates_goals(), expected)


def test_goals_enter_the_core_only_through_set_goals_which_checks_them(small_world):
    core = make_core(short_config(), 2, worlds=[small_world])
    core.reset(seed=0)
    goals = torch.tensor([[0, 1, -1, 2], [3, -1, 0, 0]])
    core.set_goals(goals)
    assert torch.equal(core.goal_region, goals)
    with pytest.raises(ValueError, match=r"shape \(1, 4\).*\(2, 4\)"):
        core.set_goals(goals[:1])
    with pytest.raises(ValueError, match="region ids"):
        core.set_goals(torch.full_like(goals, core.max_regions))
    core.reset(seed=1)
    assert bool((core.goal_region == -1).all())  # a reset clears them
