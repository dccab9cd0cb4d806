"""Simulated teammates of the leader-follower study: arrows only, with the heatmap, the confederate."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.core import SearchCore
from hmars_rl.humans.teammates import ArrowsTeammate, Confederate, HeatmapTeammate, softmax_choice, step_toward
from hmars_rl.envs.view import planner_view
from hmars_rl.errors import ConfigError
from hmars_rl.guidance.heatmap import Heatmap
from hmars_rl.planning.base import Decision
from hmars_rl.world import World
from hmars_rl.world.grid import GridMap
from hmars_rl.world.hierarchy import build_hierarchy
from hmars_rl.world.paths import distance_field

P, C = 2, 3  # agent indices of human_0 and human_1 (drones first)


@pytest.fixture(scope="module")
def open_world() -> World:
    """An obstacle-free, non-square 12 x 17 map in 4 regions: distances are Manhattan."""
    grid = GridMap.from_occupancy(np.ones((12, 17), dtype=bool), name="open12x17")
    return World(grid, build_hierarchy(grid, n_regions=4))


def env_config() -> EnvConfig:
    cfg = EnvConfig()
    cfg.targets = dataclasses.replace(cfg.targets, n_targets=1)
    cfg.hierarchy = dataclasses.replace(cfg.hierarchy, cache=False)
    cfg.validate()
    return cfg


def place(world: World, cells: list[tuple[int, int]], mine: tuple[int, int] | None = None, confirmed: bool = True):
    """A core with the 4 agents on ``cells`` and its single mine at ``mine`` (confirmed or not)."""
    cfg = env_config()
    core = SearchCore(cfg, [world], 1)
    core.reset(seed=0)
    core.pos[0] = torch.tensor(cells)
    core.target.zero_()
    if mine is None:  # no mine in play: nothing to confirm or defuse on the way
        core.mine_defused[0, 0] = True
    else:
        cell = mine[0] * core.W + mine[1]
        core.target[0, cell] = True
        core.mine_cell[0, 0] = cell
        core.mine_confirmed[0, 0] = confirmed
    core._mask = None  # positions and mines changed: the cached action mask is stale
    return core, planner_view(core), cfg


def go(action: int, name: str = "human_0") -> Decision:
    return Decision(name, "humans", action, 3, None, None, np.zeros((1, 2), dtype=np.int64), 0.0)


def move(core, agent: int, action: int) -> None:
    actions = torch.zeros(1, core.A, dtype=torch.long)
    actions[0, agent] = action
    core.step(actions)


def showing(heatmap: Heatmap | None, t: int = 0):
    """A stand-in for a guidance stream whose last record shows ``heatmap`` at step ``t``."""
    return SimpleNamespace(last=SimpleNamespace(t=t, show_heatmap=heatmap is not None, heatmap=heatmap))


def cell_heatmap(world: World, cells: list[tuple[int, int]], values: list[float]) -> Heatmap:
    items = np.array([world.grid.index_of(*c) for c in cells], dtype=np.int64)
    order = np.argsort(items)
    return Heatmap(1, 1, "cells", items[order], np.asarray(values, dtype=np.float64)[order])


# ------------------------------------------------------------------ arrows only


def test_arrows_teammate_follows_the_arrows_or_drifts_toward_its_partner(open_world):
    core, view, cfg = place(open_world, [(0, 0), (0, 0), (2, 2), (9, 14)])
    assert ArrowsTeammate(1.0, seed=0, partner=C).act(view, P, go(2), cfg) == 2
    drifter = ArrowsTeammate(0.0, seed=0, partner=C, near_cells=2.0)
    for _ in range(30):
        d = np.abs(view.positions[P] - view.positions[C]).sum()
        if np.hypot(*(view.positions[P] - view.positions[C])) <= 2.0:
            break
        move(core, P, drifter.act(view, P, go(0), cfg))
        assert np.abs(view.positions[P] - view.positions[C]).sum() == d - 1  # every step gets one nearer
    assert np.hypot(*(view.positions[P] - view.positions[C])) <= 2.0


def test_drift_follows_the_streets_around_obstacles(small_world):
    """On a map with obstacles each drift step shortens the shortest-path distance by one."""
    grid = small_world.grid
    far = distance_field(grid, 0)
    goal = tuple(grid.cells[int(np.argmax(np.where(np.isfinite(far), far, -1)))])
    core, view, cfg = place(small_world, [tuple(grid.cells[0])] * 3 + [goal])
    to_goal = distance_field(grid, grid.index_of(*goal))
    rng = np.random.default_rng(0)
    for _ in range(8):
        before = to_goal[grid.index_of(*view.positions[P])]
        move(core, P, step_toward(view, P, goal, cfg, rng))
        assert to_goal[grid.index_of(*view.positions[P])] == before - 1


def test_arrows_teammate_defuses_a_mine_in_reach_when_not_following(open_world):
    core, view, cfg = place(open_world, [(0, 0), (0, 0), (5, 5), (9, 14)], mine=(5, 6))
    assert ArrowsTeammate(0.0, seed=0, partner=C).act(view, P, go(1), cfg) == core.defuse_action
    assert ArrowsTeammate(1.0, seed=0, partner=C).act(view, P, go(1), cfg) == 1


# ------------------------------------------------------------------ with the heatmap


def test_without_a_heatmap_it_is_an_arrows_teammate(open_world):
    core, view, cfg = place(open_world, [(0, 0), (0, 0), (2, 2), (9, 14)])
    for stream in (None, showing(None)):
        h = HeatmapTeammate(0.5, seed=7, partner=C, stream=stream)
        a = ArrowsTeammate(0.5, seed=7, partner=C)
        assert [h.act(view, P, go(1), cfg) for _ in range(40)] == [a.act(view, P, go(1), cfg) for _ in range(40)]
        assert h.choices == 0


def test_a_stale_heatmap_is_not_used(open_world):
    core, view, cfg = place(open_world, [(0, 0), (0, 0), (2, 2), (9, 14)])
    h = HeatmapTeammate(1.0, seed=0, partner=C, stream=showing(cell_heatmap(open_world, [(2, 9)], [1.0]), t=5))
    assert h.act(view, P, go(3), cfg) == 3 and h.choices == 0  # the record is of another step: arrows


@pytest.mark.parametrize("scale,expect", [(1000.0, (2, 12)), (2.0, (7, 2))])
def test_heatmap_teammate_trades_value_against_distance(open_world, scale, expect):
    """Bright and far vs dim and near: a long distance scale goes for value, a short one for nearness."""
    core, view, cfg = place(open_world, [(0, 0), (0, 0), (2, 2), (11, 0)])
    hm = cell_heatmap(open_world, [(2, 12), (7, 2)], [1.0, 0.4])
    h = HeatmapTeammate(1.0, seed=0, partner=C, stream=showing(hm), rationality=200.0, distance_scale_cells=scale,
                        arrow_trust=0.0, hold_steps=50)
    start = np.abs(view.positions[P] - np.array(expect)).sum()
    for k in range(4):
        h.stream.last.t = int(view.t[0])
        move(core, P, h.act(view, P, go(0), cfg))
        assert h.target == ("cell", expect)
    assert np.abs(view.positions[P] - np.array(expect)).sum() == start - 4
    assert h.choices == 1


def test_heatmap_teammate_goes_to_a_bright_region_and_chooses_again_inside(open_world):
    level = open_world.finest
    core, view, cfg = place(open_world, [(0, 0), (0, 0), (0, 0), (11, 16)])
    here = int(level.region_of_cell[open_world.grid.index_of(0, 0)])
    far = int(np.argmax(level.travel[here]))
    values = np.full(level.n_regions, 0.01)
    values[far] = 2.0
    hm = Heatmap(2, 2, "regions", np.arange(level.n_regions), values, level=len(open_world.hierarchy.levels) - 1)
    h = HeatmapTeammate(1.0, seed=0, partner=C, stream=showing(hm), rationality=200.0, distance_scale_cells=1000.0,
                        arrow_trust=0.0, hold_steps=100)
    for _ in range(60):
        h.stream.last.t = int(view.t[0])
        move(core, P, h.act(view, P, go(0), cfg))
        if int(level.region_of_cell[open_world.grid.index_of(*view.positions[P])]) == far:
            break
    assert h.target == ("region", (hm.level, far))
    h.stream.last.t = int(view.t[0])
    h.act(view, P, go(0), cfg)
    assert h.choices == 2 and h.target == ("look", None)  # inside the bright region: its own look-around


def test_arrow_trust_one_and_a_mine_in_reach(open_world):
    core, view, cfg = place(open_world, [(0, 0), (0, 0), (2, 2), (11, 16)])
    hm = cell_heatmap(open_world, [(2, 12)], [1.0])
    h = HeatmapTeammate(0.0, seed=0, partner=C, stream=showing(hm), arrow_trust=1.0)
    assert h.act(view, P, go(3), cfg) == 3 and h.target == ("arrows", None)
    core, view, cfg = place(open_world, [(0, 0), (0, 0), (5, 5), (9, 14)], mine=(5, 6))
    h = HeatmapTeammate(1.0, seed=0, partner=C, stream=showing(hm))
    assert h.act(view, P, go(3), cfg) == core.defuse_action


def test_a_call_to_the_team_mine_is_followed_heatmap_or_not(open_world):
    """Guidance to the team's confirmed mine (assist / defuse) wins over an own target, with the compliance."""
    core, view, cfg = place(open_world, [(0, 0), (0, 0), (2, 2), (11, 16)])
    hm = cell_heatmap(open_world, [(2, 12)], [1.0])
    call = dataclasses.replace(go(3), values={"assist": 1.0})
    assert HeatmapTeammate(1.0, seed=0, partner=C, stream=showing(hm), arrow_trust=0.0).act(view, P, call, cfg) == 3
    own = HeatmapTeammate(0.0, seed=0, partner=C, stream=showing(hm), arrow_trust=0.0)
    assert own.act(view, P, call, cfg) == 2 and own.target == ("cell", (2, 12))  # east, to its own target


def test_softmax_choice_from_uniform_to_argmax():
    rng = np.random.default_rng(0)
    u = np.array([0.0, 0.5, 1.0])
    counts = np.bincount([softmax_choice(u, 0.0, rng) for _ in range(3000)], minlength=3)
    assert np.all(np.abs(counts / 3000 - 1 / 3) < 0.04)
    assert {softmax_choice(u, 500.0, rng) for _ in range(200)} == {2}
    # p ∝ exp(beta u): with beta = ln 2 per unit, item 2 is twice as likely as item 0.
    counts = np.bincount([softmax_choice(np.array([0.0, 1.0]), np.log(2.0), rng) for _ in range(6000)])
    assert abs(counts[1] / counts[0] - 2.0) < 0.2


# ------------------------------------------------------------------ the confederate


def test_confederate_follows_the_guidance_except_for_a_mine_in_sight(open_world):
    hm = cell_heatmap(open_world, [(9, 9)], [1.0])
    core, view, cfg = place(open_world, [(0, 0), (0, 0), (0, 0), (5, 5)])
    conf = Confederate(seed=0, sight_cells=4.0, stream=showing(hm))
    assert [conf.act(view, C, go(a, "human_1"), cfg) for a in (1, 2, 3, 4)] == [1, 2, 3, 4]  # heatmap ignored
    core, view, cfg = place(open_world, [(0, 0), (0, 0), (0, 0), (5, 5)], mine=(5, 8))
    conf = Confederate(seed=0, sight_cells=4.0)
    for k in (6, 7):
        move(core, C, conf.act(view, C, go(4, "human_1"), cfg))  # the arrow says west; the mine is east
        assert tuple(view.positions[C]) == (5, k)
    assert conf.act(view, C, go(4, "human_1"), cfg) == core.defuse_action  # within the defuse radius
    core, view, cfg = place(open_world, [(0, 0), (0, 0), (0, 0), (5, 5)], mine=(5, 12))
    assert Confederate(seed=0, sight_cells=4.0).act(view, C, go(4, "human_1"), cfg) == 4  # out of sight
    core, view, cfg = place(open_world, [(0, 0), (0, 0), (0, 0), (5, 5)], mine=(5, 8), confirmed=False)
    assert Confederate(seed=0, sight_cells=4.0).act(view, C, go(4, "human_1"), cfg) == 4  # not confirmed yet


def test_same_seed_same_actions(open_world):
    def actions(seed):
        core, view, cfg = place(open_world, [(0, 0), (0, 0), (2, 2), (9, 14)])
        hm = cell_heatmap(open_world, [(2, 12), (3, 2), (10, 10)], [1.0, 0.8, 0.9])
        h = HeatmapTeammate(0.6, seed=seed, partner=C, stream=showing(hm), rationality=3.0, hold_steps=3)
        out = []
        for k in range(30):
            h.stream.last.show_heatmap = k % 10 < 6
            h.stream.last.t = int(view.t[0])
            out.append(h.act(view, P, go(1), cfg))
            move(core, P, out[-1])
        return out

    assert actions(3) == actions(3)
    assert actions(3) != actions(4)


@pytest.mark.parametrize("cls,kw,match", [
    (ArrowsTeammate, {"compliance": 1.5}, "compliance"),
    (ArrowsTeammate, {"near_cells": -1.0}, "near_cells"),
    (HeatmapTeammate, {"rationality": -1.0}, "rationality"),
    (HeatmapTeammate, {"distance_scale_cells": 0.0}, "distance_scale_cells"),
    (HeatmapTeammate, {"arrow_trust": 2.0}, "arrow_trust"),
    (HeatmapTeammate, {"hold_steps": 0}, "hold_steps"),
    (Confederate, {"sight_cells": -2.0}, "sight_cells"),
])
def test_bad_parameters_name_the_field(cls, kw, match):
    with pytest.raises(ConfigError, match=match):
        cls(**kw)
