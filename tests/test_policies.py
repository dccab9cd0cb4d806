"""Learned policies: region pooling, masks, decentralised actors vs centralised critics, options."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.core import SearchCore
from hmars_rl.policies import region_pool_matrix
from hmars_rl.policies.region import MASKED_LOGIT, RegionPolicy, pool_by_world
from hmars_rl.policies.team import TeamController, TeamPolicy, TeamSpec, agent_regions
from hmars_rl.policies.config import PolicyConfig
from hmars_rl.trainers.mappo import _CellActorNet
from hmars_rl.policies.checkpoint import build_policy


def make_core(world, batch=3, **changes) -> SearchCore:
    cfg = EnvConfig()
    cfg.max_steps = 30
    cfg.observation.global_size = 16
    for k, v in changes.items():
        setattr(cfg, k, v)
    cfg.validate()
    return SearchCore(cfg, [world], batch)


@pytest.fixture(scope="module")
def team(small_world):
    core = make_core(small_world)
    core.reset(seed=0)
    return core, build_policy(TeamSpec.of(core), PolicyConfig(), seed=0)


def test_region_pooling_matches_a_loop_over_cells(small_world):
    """P @ pixel_logits == mean over each region's cells of its (nearest-upsampled) pixel logit."""
    g = 16
    pool = region_pool_matrix(small_world, g, max_regions=small_world.finest.n_regions + 2)
    logits = np.random.default_rng(0).normal(size=g * g)
    grid, h, w = small_world.grid, *small_world.grid.shape
    got = pool @ logits
    for k in range(small_world.finest.n_regions):
        cells = grid.cells[small_world.finest.region_of_cell == k]
        want = np.mean([logits[(r * g // h) * g + c * g // w] for r, c in cells])
        assert got[k] == pytest.approx(want, rel=1e-5, abs=1e-6)
    assert np.all(got[-2:] == 0)  # padding rows


def test_pool_by_world_equals_per_sample_products():
    gen = torch.Generator().manual_seed(0)
    pools = torch.rand(3, 5, 64, generator=gen)
    px = torch.randn(9, 64, generator=gen)
    world = torch.tensor([2, 0, 1, 2, 2, 0, 1, 1, 0])
    want = torch.stack([pools[w] @ px[i] for i, w in enumerate(world.tolist())])
    got = pool_by_world(px, world, pools)
    assert torch.allclose(got, want, atol=1e-5)
    by_mask = torch.zeros_like(got)  # each map's rows selected by a mask: the same products, bit for bit
    for w in range(3):
        by_mask[world == w] = px[world == w] @ pools[w].t()
    assert torch.equal(got, by_mask)
    assert pool_by_world(px[:0], world[:0], pools).shape == (0, 5)


def test_region_policy_works_for_any_map_size_and_region_count():
    net = RegionPolicy()
    for g, r in ((16, 7), (32, 40)):
        out = net(torch.rand(2, 9, g, g), torch.rand(r, g * g), torch.ones(2, r))
        assert out.shape == (2, r)


def test_masks_are_never_violated_in_a_rollout(team):
    core, policy = team
    ctl = TeamController(policy, core, seed=1)
    for _ in range(25):
        legal = core.action_mask().clone()
        act = ctl.act()
        assert bool(legal.gather(-1, act.action[..., None]).all())
        goals = ctl.options.goal
        assert bool(((goals >= 0) & (goals < small_regions(core))).all())
        core.step(act.action)


def test_a_region_temperature_of_zero_takes_the_most_probable_regions_and_leaves_the_moves_sampled(team):
    from hmars_rl.policies.region import masked_logits, pool_by_world
    from hmars_rl.policies.team import region_mask, region_pools

    core, policy = team
    core.reset(seed=0)
    ctl = TeamController(policy, core, seed=1, region_temperature=0.0)
    assert ctl.temperature == 1.0 and ctl.region_temperature == 0.0
    ids_of = {g: ids for g, ids in ctl.slices.items()}
    b_of = {g: torch.arange(core.B).repeat_interleave(len(ids)) for g, ids in ids_of.items()}
    images = {g: core.region_inputs(b_of[g], ids.repeat(core.B)) for g, ids in ids_of.items()}
    act = ctl.act()
    assert bool(act.due.all())  # the first step: every agent chooses
    for g, ids in ids_of.items():
        b, net = b_of[g], policy.groups[g].region
        with torch.no_grad():
            logits = pool_by_world(net.pixel_logits(images[g]), core.world_of_env[b], region_pools(core))
        best = masked_logits(logits, region_mask(core)[b]).argmax(-1).view(core.B, len(ids))
        assert torch.equal(act.goal[:, ids], best)
    moves = [TeamController(policy, core, seed=s, region_temperature=0.0) for s in (1, 2)]
    core.reset(seed=0)
    first = moves[0].act().action
    core.reset(seed=0)
    assert not torch.equal(first, moves[1].act().action)  # the moves are still drawn, seed by seed
    with pytest.raises(ValueError, match="region_temperature: must be >= 0, got -1"):
        TeamController(policy, core, region_temperature=-1.0)


def small_regions(core):
    return core.world_n_regions[core.world_of_env][:, None]


def test_masked_logits_get_zero_probability():
    net = RegionPolicy()
    mask = torch.tensor([[1.0, 0.0, 1.0, 0.0]])
    with torch.no_grad():
        out = net(torch.rand(1, 9, 16, 16), torch.rand(4, 256), mask)
    assert float(out[0, 1]) == MASKED_LOGIT and float(torch.softmax(out, -1)[0, 1]) == 0.0


def test_sampling_temperature_sharpens_towards_the_argmax_and_keeps_masks():
    from hmars_rl.policies.region import masked_logits
    from hmars_rl.policies.team import sample

    logits = masked_logits(torch.tensor([[2.0, 1.0, 0.5, 3.0]]).repeat(4000, 1), torch.tensor([1.0, 1.0, 1.0, 0.0]))
    freq = {}
    for t in (1.0, 0.25):
        a, lp = sample(logits, torch.Generator().manual_seed(0), t)
        assert not bool((a == 3).any())  # masked at every temperature
        freq[t] = torch.bincount(a, minlength=4).double() / a.numel()
        want = torch.softmax(logits[0] / t, -1)  # the tempered distribution, and its log-probabilities
        assert torch.allclose(freq[t], want.double(), atol=0.03)
        assert torch.allclose(lp, torch.log(want)[a])
    assert freq[0.25][0] > freq[1.0][0]
    a, lp = sample(logits, None, 0.0)  # temperature 0 is the argmax
    assert bool((a == 0).all()) and torch.allclose(lp, torch.log_softmax(logits[0], -1)[0].expand(4000))


def test_shared_draws_keep_each_rows_distribution_and_masks_and_pair_agreeing_rows():
    """Inverse-CDF draws from given numbers: each row's frequencies are its own softmax (masked
    choices never drawn, also between allowed ones), equal to a loop reference, and two rows
    with one number per pair choose alike where their distributions agree, unlike independent draws."""
    from hmars_rl.policies.region import masked_logits
    from hmars_rl.policies.team import sample

    n = 4000
    base = masked_logits(torch.tensor([[2.0, -1.0, 1.0, 0.5, 3.0]]), torch.tensor([[1.0, 0.0, 1.0, 1.0, 0.0]]))
    near = base + torch.tensor([[0.0, 0.0, 0.1, 0.0, 0.0]])  # a teammate's similar policy
    u = torch.rand(n, generator=torch.Generator().manual_seed(0))
    a, lp = sample(base.repeat(n, 1), None, 1.0, u)
    b, _ = sample(near.repeat(n, 1), None, 1.0, u)
    p = torch.softmax(base[0], -1)
    cdf = torch.cumsum(p, 0).tolist()
    loop = [next(k for k in range(5) if x < cdf[k] and p[k] > 0) for x in u.tolist()]
    assert a.tolist() == loop
    assert not bool(((a == 1) | (a == 4)).any())
    assert torch.allclose(torch.bincount(a, minlength=5).double() / n, p.double(), atol=0.03)
    assert torch.allclose(lp, torch.log(p)[a])
    independent, _ = sample(near.repeat(n, 1), torch.Generator().manual_seed(1), 1.0)
    assert float((a == b).double().mean()) > 0.95 > 0.6 > float((a == independent).double().mean())


def test_controller_shares_the_humans_region_draws_only_when_configured(small_world):
    """With ``region_draws: shared_by_humans`` two humans of one policy deciding together on one cell
    choose one region; drawn independently they often differ."""
    same = {}
    for draws in ("independent", "shared_by_humans"):
        core = make_core(small_world, batch=64)
        core.reset(seed=0)  # start "together": both humans on one cell, no goals yet
        policy = build_policy(TeamSpec.of(core), PolicyConfig(region_draws=draws), seed=0)
        ctl = TeamController(policy, core, seed=3)
        ctl.act()
        humans = TeamSpec.of(core).agents("humans")
        goals = ctl.options.goal[:, humans]
        same[draws] = float((goals[:, 0] == goals[:, 1]).double().mean())
    assert same["shared_by_humans"] == 1.0 > same["independent"]


def test_decentralised_actor_ignores_other_agents_the_critic_does_not(team):
    core, policy = team
    cell = _CellActorNet(policy.groups["humans"].cell)
    window, mask = core.observe_windows()
    ids = TeamSpec.of(core).agents("humans")
    w, m = window[:, ids].clone(), mask[:, ids]
    before = cell(w, m)
    w[:, 1] = torch.rand_like(w[:, 1])  # another agent's input changes
    after = cell(w, m)
    assert torch.equal(before[:, 0], after[:, 0])
    assert not torch.equal(before[:, 1], after[:, 1])
    critic = policy.groups["humans"].cell_critic
    state = core.state()
    v0 = critic(state)
    # Move the drones (other agents): every human's centralised value sees it.
    state2 = state.clone()
    state2[:, 2] = torch.roll(state2[:, 2], shifts=3, dims=-1)
    v1 = critic(state2)
    assert not torch.allclose(v0[:, 0], v1[:, 0])


def test_options_end_on_arrival_and_timeout(small_world):
    core = make_core(small_world, batch=1, start="random")
    core.reset(seed=2)
    policy = build_policy(TeamSpec.of(core), PolicyConfig(option_timeout=4), seed=0)
    ctl = TeamController(policy, core, seed=0)
    opts = ctl.options
    assert bool(opts.due().all())  # no option yet
    here = agent_regions(core)
    opts.start(torch.ones_like(here, dtype=torch.bool), here)  # "stay" options
    for _ in range(3):
        opts.tick()
        assert not bool(opts.due().any())
    opts.tick()
    assert bool(opts.due().all())  # timeout
    other = torch.where(here == 0, torch.ones_like(here), torch.zeros_like(here))
    opts.start(torch.ones_like(here, dtype=torch.bool), other)
    assert not bool(opts.due().any())
    core.pos[0, 0] = torch.tensor(small_world.grid.cells[np.flatnonzero(small_world.finest.region_of_cell == int(other[0, 0]))[0]])
    due = opts.due()
    assert bool(due[0, 0]) and not bool(due[0, 1:].any())  # arrival ends agent 0's option only


def test_learned_planner_paths_lead_into_the_goal_region(small_world):
    from hmars_rl.envs.view import planner_view
    from hmars_rl.policies.planner import LearnedPlanner
    from hmars_rl.world.paths import path_length

    core = make_core(small_world, batch=1)
    policy = build_policy(TeamSpec.of(core), PolicyConfig(), 3)
    planner = LearnedPlanner(core.config, policy=policy, greedy=False, seed=1).attach(core)
    core.reset(seed=2)
    region_of = small_world.finest.region_of_cell
    phase2 = 0
    for _ in range(12):
        mask = core.action_mask()[0]
        decisions = planner.plan(planner_view(core, 0))
        for a, name in enumerate(core.agent_names):
            d = decisions[name]
            assert bool(mask[a, d.action])
            assert tuple(d.path[0]) == tuple(core.pos[0, a].tolist())
            if d.phase == 2 and small_world.grid.free[tuple(d.path[0])]:  # (a drone over a roof has no ground path)
                phase2 += 1
                end = small_world.grid.index_of(*d.path[-1])
                assert region_of[end] == d.target_region
                path_length(small_world.grid, d.path)  # raises on a step that is not a legal move
        core.step(torch.tensor([[decisions[n].action for n in core.agent_names]]))
    assert phase2 > 0  # the check above ran


@pytest.mark.parametrize("side", [32, 24, 8])
def test_a_critic_values_a_pooled_state_as_the_full_one(side):
    """Trainers pool a rollout's states once (``pooled_state``); the critic skips its own pooling
    of those and must give the values of the full-size state."""
    from hmars_rl.policies.critic import CentralCritic, pooled_state

    critic = CentralCritic(7, [0, 1], 4)
    state = torch.rand(5, 7, side, side, generator=torch.Generator().manual_seed(side))
    with torch.no_grad():
        assert torch.allclose(critic(pooled_state(state)), critic(state), atol=1e-6)
        assert pooled_state(state[None]).shape == (1, 5, 7, 16, 16)  # leading dims kept


def test_channels_last_convolutions_give_the_nchw_numbers():
    """The policies convolve channels-last for speed; flattening must still read (C, H, W) order,
    so each output equals the same layers run on NCHW tensors."""
    from hmars_rl.policies.cell import CellPolicy
    from hmars_rl.policies.region import self_distance

    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    region, cell = RegionPolicy(9, 16), CellPolicy(7, 11, 6, 32, 8)
    images, windows = torch.rand(5, 9, 32, 32, generator=gen), torch.rand(6, 7, 11, 11, generator=gen)
    with torch.no_grad():
        x = torch.cat([images, self_distance(images[:, 4])], 1)
        nchw_region = (region.encoder(x) + region.linear(x)).flatten(1)
        nchw_cell = cell.net(windows)
        assert region.pixel_logits(images).is_contiguous()
        assert torch.allclose(region.pixel_logits(images), nchw_region, atol=1e-5)
        assert torch.allclose(cell(windows, torch.ones(6, 6)), nchw_cell, atol=1e-5)


def test_a_critic_saved_with_the_old_pooling_layer_loads_with_the_same_tensors():
    from hmars_rl.policies.critic import CentralCritic

    saved = CentralCritic(7, [0, 1], 4, hidden=32)
    old_layout = {(f"trunk.{int(k.split('.')[1]) + 1}.{k.split('.', 2)[2]}" if k.startswith("trunk.") else k): v
                  for k, v in saved.state_dict().items()}
    assert "trunk.1.weight" in old_layout and "trunk.0.weight" not in old_layout
    fresh = CentralCritic(7, [0, 1], 4, hidden=32)
    fresh.load_state_dict(old_layout)  # strict: every key found
    for k, v in saved.state_dict().items():
        assert torch.equal(fresh.state_dict()[k], v)
    state = torch.rand(3, 7, 32, 32)
    assert torch.equal(fresh(state), saved(state))
