"""The region tokens (hmars_rl/envs/region_tokens.py) against a plain Python loop over cells."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from hmars_rl.envs import EnvConfig, make_core
from hmars_rl.envs.core import sample_legal_actions
from hmars_rl.envs.region_tokens import (
    AGENT_SCALARS,
    PATCH_CHANNELS,
    REGION_SCALARS,
    RegionTokens,
    token_layout,
)
from hmars_rl.world import belief as bel
from tests.conftest import make_world


def loop_tokens(core, b: int, a: int, patch: int) -> np.ndarray:
    """(R, F) one agent's tokens, cell by cell, from the simulator's state alone."""
    w = core.worlds[int(core.world_of_env[b])]
    grid, fin = w.grid, w.finest
    R, PP = core.max_regions, patch * patch
    belief = core.belief[b, : core.HW].double().numpy().reshape(core.H, core.W)
    searched = core.searched[b, : core.HW].numpy().reshape(core.H, core.W)
    out = np.zeros((R, len(token_layout(patch))))
    mean_size = grid.n_free / fin.n_regions
    unit = math.sqrt(mean_size)
    region_of = -np.ones((core.H, core.W), dtype=int)
    region_of[grid.cells[:, 0], grid.cells[:, 1]] = fin.region_of_cell
    agent_region = [region_of[tuple(core.pos[b, j].tolist())] for j in range(core.A)]
    d = core.config.drones
    dist = w.region_distances
    free_index = -np.ones((core.H, core.W), dtype=int)
    free_index[grid.cells[:, 0], grid.cells[:, 1]] = np.arange(grid.n_free)
    pr, pc = core.pos[b, a].tolist()
    travel = np.zeros(R)
    for k in range(fin.n_regions):
        rows, cols = np.nonzero(region_of == k)
        r0, c0, h, wd = rows.min(), cols.min(), rows.max() - rows.min() + 1, cols.max() - cols.min() + 1
        scale = max(h, wd, patch) / patch
        off_r, off_c = (patch - math.ceil(h / scale)) // 2, (patch - math.ceil(wd / scale)) // 2
        sums = np.zeros((4, PP))
        counts, area = np.zeros(PP), np.zeros(PP)
        info = 0.0
        for r in range(r0, r0 + h):
            for c in range(c0, c0 + wd):
                px = min(int((r - r0) // scale) + off_r, patch - 1) * patch + min(int((c - c0) // scale) + off_c, patch - 1)
                area[px] += 1
                sums[3, px] += not grid.free[r, c]
                if region_of[r, c] == k:
                    counts[px] += 1
                    sums[0, px] += belief[r, c]
                    sums[1, px] += searched[r, c]
                    info += float(bel.expected_entropy_reduction(np.array(belief[r, c]), d.pd, d.pfa).clip(0)) / math.log(2)
        out[k, 0:PP] = np.where(counts > 0, sums[0] / np.maximum(counts, 1), 0)
        out[k, PP : 2 * PP] = np.where(counts > 0, sums[1] / np.maximum(counts, 1), 0)
        out[k, 2 * PP : 3 * PP] = counts / np.maximum(area, 1)
        out[k, 3 * PP : 4 * PP] = sums[3] / np.maximum(area, 1)
        s = 4 * PP
        open_mines = sum(1 for m in range(core.mine_cell.shape[1])
                         if bool(core.mine_confirmed[b, m]) and not bool(core.mine_defused[b, m])
                         and region_of[divmod(int(core.mine_cell[b, m]), core.W)] == k)
        out[k, s : s + 8] = [belief[rows, cols].sum(), info / mean_size, len(rows) / mean_size, 1.0,
                             sum(1 for j in range(core.A) if agent_region[j] == k and core.agent_group[j] == "drones"),
                             sum(1 for j in range(core.A) if agent_region[j] == k and core.agent_group[j] == "humans"),
                             open_mines, 1 - int(core.t[b]) / core.config.max_steps]
        medoid = grid.cells[fin.medoid[k]]
        fi = free_index[pr, pc]
        travel[k] = dist[k, fi] if fi >= 0 else math.hypot(medoid[0] - pr, medoid[1] - pc)
        mates = sum(1 for j in range(core.A) if j != a and core.agent_group[j] == core.agent_group[a]
                    and int(core.goal_region[b, j]) == k)
        out[k, s + 8 : s + 12] = [travel[k] / unit, (medoid[0] - pr) / unit, (medoid[1] - pc) / unit, mates]
    out[int(np.argmin(travel[: fin.n_regions])), -1] = 1.0
    return out


@pytest.fixture(scope="module")
def worlds():
    return [make_world(18, 27, seed=5), make_world(18, 27, seed=6, density=0.3)]


def config(fly: bool) -> EnvConfig:
    cfg = EnvConfig()
    cfg.max_steps = 7  # several resets within the test
    cfg.drones.sensor_radius = 2.0
    cfg.drones.fly_over_obstacles = fly
    cfg.humans.confirm_radius = 1.0
    cfg.targets.n_targets = 4
    cfg.validate()
    return cfg


@pytest.mark.parametrize("patch,skip", [(4, 1), (3, 3)])
def test_tokens_match_a_loop_over_cells(worlds, patch, skip):
    """Incremental sums (every step) and recomputed ones (every third step) equal the loop's,
    across resets that draw another map, with goals set and flyers over buildings."""
    core = make_core(config(fly=True), 3, worlds=worlds)
    core.reset(seed=1)
    tokens = RegionTokens(core, patch)
    gen = torch.Generator().manual_seed(0)
    for t in range(16):
        if t % 4 == 0:
            core.set_goals(torch.randint(-1, int(core.world_n_regions.min()), (core.B, core.A), generator=gen))
        if t % skip == 0:
            b = torch.tensor([0, 1, 2, 2])
            a = torch.tensor([0, 3, 1, 2])
            got = tokens.actor_tokens(b, a).numpy()
            for i in range(len(b)):
                want = loop_tokens(core, int(b[i]), int(a[i]), patch)
                np.testing.assert_allclose(got[i], want, atol=2e-5, err_msg=f"step {t}, row {i}")
        res = core.step(sample_legal_actions(core.action_mask(), gen))
        done = res.terminated | res.truncated
        if bool(done.any()):
            core.reset(mask=done)
    assert tokens.world_neighbours.shape[:2] == (2, core.max_regions)


def test_layout_and_neighbours(worlds):
    core = make_core(config(fly=False), 1, worlds=worlds[:1])
    tokens = RegionTokens(core, 4)
    assert len(token_layout(4)) == 4 * 16 + len(REGION_SCALARS) + len(AGENT_SCALARS) and len(PATCH_CHANNELS) == 4
    adj = worlds[0].finest.adjacency.toarray()
    nb = tokens.world_neighbours[0].numpy()
    for k in range(worlds[0].finest.n_regions):
        assert sorted(nb[k][nb[k] >= 0].tolist()) == sorted(j for j in np.flatnonzero(adj[k]) if j != k)
