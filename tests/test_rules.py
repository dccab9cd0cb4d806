"""The one definition of each game rule (hmars_rl/envs/rules.py) against plain loops."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from hmars_rl.envs import rules
from hmars_rl.world import belief as bel
from hmars_rl.world.paths import path_cost


def _loop_defusable(pos, mines, open_mine, can, radius, team_size, idle):
    B, A, M = pos.shape[0], pos.shape[1], mines.shape[1]
    out = np.zeros((B, A, M), dtype=bool)
    for b in range(B):
        for a in range(A):
            for m in range(M):
                d2 = float((pos[b, a, 0] - mines[b, m, 0]) ** 2 + (pos[b, a, 1] - mines[b, m, 1]) ** 2)
                out[b, a, m] = bool(can[a] and open_mine[b, m] and math.sqrt(d2) <= radius + 1e-9)
        if idle:
            for m in range(M):
                if out[b, :, m].sum() < team_size:
                    out[b, :, m] = False
    return out


@pytest.mark.parametrize("idle", [False, True])
@pytest.mark.parametrize("radius", [0.0, 1.0, 1.5, 2.0])
def test_defusable_numpy_and_torch_agree_with_a_loop(idle, radius):
    rng = np.random.default_rng(3)
    B, A, M = 80, 4, 5
    pos = rng.integers(0, 4, size=(B, A, 2))
    mines = rng.integers(0, 4, size=(B, M, 2))
    open_mine = rng.random((B, M)) < 0.7
    can = np.array([False, True, True, True])
    want = _loop_defusable(pos, mines, open_mine, can, radius, 2, idle)
    got_np = rules.defusable(pos[..., 0], pos[..., 1], mines[..., 0], mines[..., 1], open_mine, can, radius,
                             team_size=2, respect_idle_mask=idle)
    t = torch.as_tensor
    got_t = rules.defusable(t(pos[..., 0]), t(pos[..., 1]), t(mines[..., 0]), t(mines[..., 1]), t(open_mine), t(can),
                            radius, team_size=2, respect_idle_mask=idle)
    np.testing.assert_array_equal(got_np, want)
    np.testing.assert_array_equal(got_t.numpy(), want)
    assert want.any() or radius == 0  # the draw exercises the rule


def test_mine_advances_counts_the_working_agents():
    working = np.array([[[True, False], [True, True], [False, False]]])  # (1, A=3, M=2)
    np.testing.assert_array_equal(rules.mine_advances(working, 2), [[True, False]])
    np.testing.assert_array_equal(rules.mine_advances(torch.as_tensor(working), 1).numpy(), [[True, True]])


def _loop_team_mine(dist, k, score):
    best = None
    for m in range(dist.shape[1]):
        d = sorted((float(dist[a, m]), a) for a in range(dist.shape[0]))[:k]
        cost = d[-1][0] if score == "kth_nearest" else sum(x for x, _ in d)
        if np.isfinite(cost) and (best is None or cost < best[0]):
            best = (cost, m, [a for _, a in d])
    return None if best is None else (best[1], best[2])


@pytest.mark.parametrize("score", ["kth_nearest", "sum_nearest"])
@pytest.mark.parametrize("k", [1, 2, 3])
def test_team_mine_is_the_loop_rule(score, k):
    rng = np.random.default_rng(k)
    for _ in range(200):
        d, m = int(rng.integers(1, 5)), int(rng.integers(0, 4))
        dist = rng.integers(0, 4, size=(d, m)).astype(np.float64)  # many ties
        dist[rng.random((d, m)) < 0.2] = np.inf
        got = rules.team_mine(dist, k, score=score)
        want = _loop_team_mine(dist, k, score) if d >= k and m else None
        if want is None:
            assert got is None
        else:
            assert got[0] == want[0] and got[1].tolist() == want[1]


def test_cell_information_is_the_clamped_entropy_reduction_in_nats():
    p = np.linspace(0.0, 1.0, 101)
    want = np.maximum(bel.expected_entropy_reduction(p, 0.99, 0.1), 0.0)
    np.testing.assert_array_equal(rules.cell_information(p, 0.99, 0.1), want)
    pt = torch.as_tensor(p, dtype=torch.float32)
    np.testing.assert_array_equal(rules.cell_information(pt, 0.99, 0.1).numpy(),
                                  bel.expected_entropy_reduction(pt, 0.99, 0.1).clamp_min(0.0).numpy())
    assert (rules.cell_information(p, 0.99, 0.1) >= 0).all()


def test_path_cost_is_the_sum_of_step_lengths():
    rng = np.random.default_rng(0)
    for n in range(0, 30):
        steps = rng.integers(-1, 2, size=(n, 2))
        path = np.concatenate([[[5, 5]], 5 + np.cumsum(steps, 0)]) if n else np.array([[5, 5]])
        want = 0.0
        for a, b in zip(path[:-1], path[1:]):
            d = np.abs(b - a)
            want += math.sqrt(2.0) if d.sum() == 2 else float(d.sum())
        assert path_cost(path) == pytest.approx(want, abs=1e-12)
    assert path_cost([(0, 0), (0, 0), (1, 1)]) == math.sqrt(2.0)  # a stay costs nothing


def test_footprint_cells_are_the_offsets_on_the_map():
    for cell in [(0, 0), (2, 3), (4, 5), (-1, 2)]:
        r, c = bel.footprint_cells(cell, 2.0, (5, 6))
        want = [(cell[0] + dr, cell[1] + dc) for dr, dc in bel.footprint_offsets(2.0)
                if 0 <= cell[0] + dr < 5 and 0 <= cell[1] + dc < 6]
        assert list(zip(r.tolist(), c.tolist())) == want


def test_one_groups_tuple():
    from hmars_rl.envs import config, core
    from hmars_rl.planning import hmars

    assert rules.GROUPS is config.GROUPS is core.GROUPS is hmars.GROUPS == ("drones", "humans")
