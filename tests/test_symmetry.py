"""The window's eight symmetries and the move permutations that go with them (cloning augmentation)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hmars_rl.envs import EnvConfig, make_core
from hmars_rl.envs.symmetry import (N_SYMMETRIES, action_permutations, augment_cells, augment_regions,
                                    transform_pools, transform_window)
from hmars_rl.world import World
from hmars_rl.world.grid import MOVE_NAMES, GridMap
from hmars_rl.world.hierarchy import build_hierarchy

from .conftest import make_world


def names(perm: torch.Tensor) -> list[str]:
    return [MOVE_NAMES[int(a)] if int(a) < 5 else "defuse" for a in perm]


def test_a_quarter_turn_counter_clockwise_maps_north_to_west_and_fixes_stay_and_defuse():
    perm = action_permutations(6, 5)
    assert names(perm[0]) == ["stay", "N", "E", "S", "W", "defuse"]
    # perm[s, a] is the image of a: N -> W, E -> N, S -> E, W -> S.
    assert names(perm[1]) == ["stay", "W", "N", "E", "S", "defuse"]
    # The mirror (left-right) swaps east and west only.
    assert names(perm[4]) == ["stay", "N", "W", "S", "E", "defuse"]


@pytest.mark.parametrize("n_moves", [5, 9])
def test_the_permutations_form_the_group_of_the_square(n_moves):
    perm = action_permutations(n_moves + 1, n_moves)
    rows = {tuple(p.tolist()) for p in perm}
    assert len(rows) == N_SYMMETRIES  # eight distinct symmetries
    for p in perm:
        assert sorted(p.tolist()) == list(range(n_moves + 1))
    quarter, mirror = perm[1], perm[4]
    assert torch.equal(quarter[quarter[quarter[quarter]]], perm[0])  # four quarter turns are the identity
    assert torch.equal(mirror[mirror], perm[0])
    for s in range(1, 4):  # s quarter turns after the mirror
        twice = quarter
        for _ in range(s - 1):
            twice = quarter[twice]
        assert torch.equal(twice[mirror], perm[4 + s])


def rotated_world(world: World) -> World:
    """The map turned a quarter counter-clockwise (``np.rot90``): (H, W) -> (W, H)."""
    grid = GridMap.from_occupancy(np.rot90(world.grid.free).copy(), name="rotated", connectivity=world.grid.connectivity)
    return World(grid, build_hierarchy(grid))


def test_the_window_and_mask_of_a_rotated_map_are_the_transformed_window_and_permuted_mask():
    """The real check: the same state on the map turned a quarter, observed by the simulator."""
    world = make_world(20, 33, seed=5)
    turned = rotated_world(world)
    h, w = world.grid.shape
    free = np.argwhere(world.grid.free)
    rng = np.random.default_rng(0)
    # Agents near the edges as well as inside: the window's off-map cells must turn with it.
    picks = [free[0], free[-1]] + [free[i] for i in rng.choice(len(free), 2, replace=False)]
    cells = [[int(r), int(c)] for r, c in picks]
    turned_cells = [[w - 1 - c, r] for r, c in cells]  # np.rot90: (r, c) -> (W - 1 - c, r)
    cores = []
    for wd, start in ((world, cells), (turned, turned_cells)):
        cfg = EnvConfig()
        cfg.start_cells = start
        cfg.validate()
        core = make_core(cfg, 1, worlds=[wd])
        core.reset(seed=0)
        cores.append(core)
    a, b = cores
    belief = torch.from_numpy(rng.random((h, w))).float()
    searched = torch.from_numpy(rng.random((h, w)) < 0.3)
    a.grid_view(a.belief)[0] = belief
    b.grid_view(b.belief)[0] = torch.rot90(belief)
    a.grid_view(a.searched)[0] = searched
    b.grid_view(b.searched)[0] = torch.rot90(searched)
    win_a, mask_a = a.observe_windows()
    win_b, mask_b = b.observe_windows()
    perm = action_permutations(a.n_actions, a.n_moves)[1]
    # Belief, obstacles, searched, mates (the goal channels are blank without a goal).
    assert torch.equal(transform_window(win_a[0, :, :4], 1), win_b[0, :, :4])
    assert torch.equal(torch.zeros_like(mask_a[0]).scatter_(1, perm.expand(a.A, -1), mask_a[0]), mask_b[0])
    assert mask_a[0, :, 1:5].any()  # the test sees some legal moves, and some blocked (edges)
    assert not mask_a[0, :, 1:5].all()


def test_augment_applies_each_samples_own_symmetry_to_window_mask_and_label():
    n, c, k, n_moves = 64, 3, 5, 5
    gen = torch.Generator().manual_seed(3)
    window = torch.rand(n, c, k, k)
    mask = torch.rand(n, n_moves + 1) < 0.6
    action = torch.randint(n_moves + 1, (n,))
    mask[torch.arange(n), action] = True
    out, new_mask, new_action = augment_cells(window, mask, action, n_moves, gen)
    sym = torch.randint(N_SYMMETRIES, (n,), generator=torch.Generator().manual_seed(3))  # the same draw
    perm = action_permutations(n_moves + 1, n_moves)
    assert len(set(sym.tolist())) == N_SYMMETRIES
    for i in range(n):
        s = int(sym[i])
        assert torch.equal(out[i], transform_window(window[i], s))
        assert int(new_action[i]) == int(perm[s, action[i]])
        for act in range(n_moves + 1):
            assert bool(new_mask[i, perm[s, act]]) == bool(mask[i, act])
    assert new_mask[torch.arange(n), new_action].all()  # a legal label stays legal


def test_turned_pools_give_a_per_pixel_score_the_same_region_logits():
    """Images and pooling matrices turn together: for any per-pixel score (a 1 x 1 convolution,
    which commutes with the symmetries) the region logits, and so the labels, are unchanged."""
    from hmars_rl.policies.region import pool_by_world, region_pool_matrix

    g, worlds = 8, [make_world(16, 16, seed=s) for s in (1, 2)]
    r = max(w.finest.n_regions for w in worlds)
    pools = torch.from_numpy(np.stack([region_pool_matrix(w, g, r) for w in worlds]))
    gen = torch.Generator().manual_seed(0)
    images = torch.rand(40, 3, g, g, generator=gen)
    world = torch.randint(2, (40,), generator=gen)
    score = torch.nn.Conv2d(3, 1, 1)
    with torch.no_grad():
        want = pool_by_world(score(images).flatten(1), world, pools)
        turned, rows = augment_regions(images, world, len(worlds), gen)
        got = pool_by_world(score(turned).flatten(1), rows, transform_pools(pools))
        unturned = pool_by_world(score(turned).flatten(1), world, pools)
    assert torch.allclose(got, want, atol=1e-5)
    assert not torch.allclose(unturned, want, atol=1e-3)  # the pools must turn, or the labels would be wrong
    assert len(set((rows // len(worlds)).tolist())) == N_SYMMETRIES


def test_the_images_of_a_rotated_square_map_are_the_rotated_images():
    world = make_world(32, 32, seed=7)
    turned = rotated_world(world)
    cores = []
    for wd in (world, turned):
        cfg = EnvConfig()
        cfg.observation.global_size = 16
        cfg.validate()
        core = make_core(cfg, 1, worlds=[wd])
        core.reset(seed=0)
        cores.append(core)
    a, b = cores
    belief = torch.rand(32, 32, generator=torch.Generator().manual_seed(1))
    a.grid_view(a.belief)[0] = belief
    b.grid_view(b.belief)[0] = torch.rot90(belief)
    (glob_a, _), (glob_b, _) = a.observe_images(), b.observe_images()
    # Pooled belief and obstacles: the channels that do not depend on the region partition.
    assert torch.allclose(transform_window(glob_a[0, 0, :2], 1), glob_b[0, 0, :2], atol=1e-6)


def equivariance_gaps(policy, data: dict, core, pools: torch.Tensor) -> tuple[float, float]:
    """Mean |log-probability| difference between the policy on transformed inputs and its
    transformed output, over the seven non-identity symmetries: (cell level, region level)."""
    from hmars_rl.trainers import bc

    window, mask = torch.from_numpy(data["cell_window"]).float(), torch.from_numpy(data["cell_mask"])
    images, world = torch.from_numpy(data["region_images"]).float(), torch.from_numpy(data["region_world"]).long()
    n_regions = torch.from_numpy(data["region_n_regions"]).long()
    perm, turned = action_permutations(core.n_actions, core.n_moves), transform_pools(pools)
    cell, region = [], []
    with torch.no_grad():
        base = torch.log_softmax(bc.cell_logits(policy, "drones", window, mask), -1)
        base_r = torch.log_softmax(bc.region_logits(policy, "drones", images, world, n_regions, pools), -1)
        for s in range(1, N_SYMMETRIES):
            p = perm[s].expand_as(mask)
            moved = torch.zeros_like(mask).scatter_(1, p, mask)
            got = torch.log_softmax(bc.cell_logits(policy, "drones", transform_window(window, s), moved), -1)
            cell.append((got - torch.empty_like(base).scatter_(1, p, base)).abs()[moved].mean())
            got_r = torch.log_softmax(bc.region_logits(policy, "drones", transform_window(images, s),
                                                       world + s * pools.shape[0], n_regions, turned), -1)
            region.append((got_r - base_r).abs()[base_r > -1e8].mean())
    return float(torch.stack(cell).mean()), float(torch.stack(region).mean())


def test_cloning_with_the_symmetries_makes_both_levels_nearly_equivariant():
    from hmars_rl.envs.core import SearchCore
    from hmars_rl.envs.factory import make_worlds
    from hmars_rl.policies.team import TeamPolicy, region_pools
    from hmars_rl.trainers import bc

    from .test_teacher import run, setup

    env, learner = setup()
    data = run(env)
    core = SearchCore(env, make_worlds(env, 1), 1)
    pools = region_pools(core)
    gaps = {}
    # Summed over two initialisations: the margin of one depends on it (docs/BENCHMARKS.md, the team's mine).
    for augment in ((), ("cell", "region")):
        per_init = []
        for init in (0, 1):
            torch.manual_seed(init)
            policy = TeamPolicy(learner["spec"], learner["cfg"])
            bc.clone(policy, data, pools, bc.CloneSettings(epochs=20, batch_size=32, lr=1e-3, seed=0, augment=augment))
            per_init.append(equivariance_gaps(policy, data, core, pools))
        gaps[augment] = tuple(map(sum, zip(*per_init)))
    (cell, region), (cell_aug, region_aug) = gaps[()], gaps[("cell", "region")]
    assert cell_aug < 0.6 * cell, gaps
    assert region_aug < 0.6 * region, gaps
