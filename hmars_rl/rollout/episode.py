"""The MARS interaction loop (paper section 2), one environment at a time.

Per step: the planner solves ``M_R`` and ``M_H`` on the current belief (``plan(view)``), the
robots take their actions, each human acts on its guidance through a simulated-human model,
and the simulator moves everyone, senses, updates the belief, confirms and defuses. The paper
alternates robots and humans; here both act in the same simulator step, so the humans'
guidance uses the belief after the robots' previous observations (one step later than a
strictly alternating loop). Repeats until every mine is defused or time runs out.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable, Optional

import numpy as np
import torch

from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.core import SearchCore
from hmars_rl.envs.factory import build_grid, make_core, make_worlds
from hmars_rl.envs.view import PlannerView, planner_view
from hmars_rl.humans.follower import FollowerHuman
from hmars_rl.planning.base import Decision, Planner, make_planner
from hmars_rl.world import World
from hmars_rl.world.memory import EPISODE_BYTES_PER_CELL, check_memory


@dataclasses.dataclass
class EpisodeLog:
    """What one episode produced, step by step."""

    steps: int = 0
    confirmed: list[int] = dataclasses.field(default_factory=list)  # cumulative, per step
    defused: list[int] = dataclasses.field(default_factory=list)  # cumulative, per step
    reward: list[float] = dataclasses.field(default_factory=list)
    replan_s: list[float] = dataclasses.field(default_factory=list)
    #: agent-steps of the defuse action in steps where no mine advanced (:func:`stalled_defusers`)
    stalled_defuse_steps: int = 0
    terminated: bool = False
    truncated: bool = False

    def summary(self) -> dict:
        rs = np.array(self.replan_s) if self.replan_s else np.zeros(1)
        return {
            "steps": self.steps,
            "confirmed": self.confirmed[-1] if self.confirmed else 0,
            "defused": self.defused[-1] if self.defused else 0,
            "return": float(np.sum(self.reward)),
            "terminated": self.terminated,
            "truncated": self.truncated,
            "stalled_defuse_steps": self.stalled_defuse_steps,
            "replan_ms_median": float(np.median(rs) * 1000),
            "replan_ms_p95": float(np.percentile(rs, 95) * 1000),
        }


@dataclasses.dataclass
class Episode:
    """What one episode is played with: a batch-1 core, its planner (attached when it reads the
    core) and the simulated humans by agent index."""

    core: SearchCore
    planner: Planner
    humans: dict[int, FollowerHuman]


def make_episode(env_config: EnvConfig, planner: str, *, world: Optional[World] = None, seed: Optional[int] = None,
                 max_steps: Optional[int] = None, planner_params: Optional[dict[str, Any]] = None,
                 compliance: Optional[float] = 1.0, human_seed: int = 0) -> Episode:
    """The set-up of one episode: the config with ``seed`` and ``max_steps`` applied, a batch-1 core
    on ``world`` (default: the config's own map), the planner registered as ``planner`` (attached to
    the core: the oracle reads the hidden mines, the learned team acts on it) and one
    :class:`FollowerHuman` of ``compliance`` per human, seeded ``human_seed + index``
    (``compliance=None``: no simulated humans, the caller brings its own).
    """
    changes = {k: v for k, v in (("seed", seed), ("max_steps", max_steps)) if v is not None}
    cfg = dataclasses.replace(env_config, **changes) if changes else env_config
    if world is None:
        grid = build_grid(cfg.map)
        check_memory(f"an episode on the {grid.height}x{grid.width} map {grid.name}",
                     grid.height * grid.width * EPISODE_BYTES_PER_CELL)
        core = make_core(cfg, 1, worlds=make_worlds(cfg, grid=grid))
    else:
        core = SearchCore(cfg, [world], 1)
    chosen = make_planner(planner, cfg, **(planner_params or {}))
    if hasattr(chosen, "attach"):
        chosen.attach(core, 0)
    humans = {} if compliance is None else {i: FollowerHuman(compliance, seed=human_seed + i)
                                            for i, g in enumerate(core.agent_group) if g == "humans"}
    return Episode(core, chosen, humans)


def run_episode(
    core: SearchCore,
    planner: Planner,
    *,
    humans: Optional[dict[int, FollowerHuman]] = None,
    seed: Optional[int] = None,
    max_steps: Optional[int] = None,
    on_step: Optional[Callable[[PlannerView, dict[str, Decision]], None]] = None,
) -> EpisodeLog:
    """Play one episode of environment 0 of ``core`` (batch size 1) with ``planner``.

    :param humans: the model of each human agent (by agent index); default: a
        :class:`FollowerHuman` with compliance 1 for every human (follows the guidance).
    :param on_step: called with the view and the decisions before each step (rendering, logs).
    """
    if core.B != 1:
        raise ValueError(f"the interaction loop plays one environment, the core has {core.B}")
    core.reset(seed=seed)
    view = planner_view(core, 0)
    if humans is None:
        humans = {i: FollowerHuman(1.0, seed=i) for i, g in enumerate(view.agent_groups) if g == "humans"}
    log = EpisodeLog()
    limit = max_steps or core.config.max_steps
    confirmed = defused = 0
    for _ in range(limit):
        t0 = time.perf_counter()
        decisions = planner.plan(view)
        log.replan_s.append(time.perf_counter() - t0)
        if on_step is not None:
            on_step(view, decisions)
        actions = np.zeros(core.A, dtype=np.int64)
        for i, name in enumerate(view.agent_names):
            d = decisions.get(name)
            if i in humans:
                actions[i] = humans[i].act(view, i, d, core.config)
            elif d is not None:
                actions[i] = d.action
        progress = core.mine_progress[0].clone()
        res = core.step(torch.from_numpy(actions)[None])
        log.stalled_defuse_steps += stalled_defusers(core, actions, progress, int(res.defused[0]))
        confirmed += int(res.confirmed[0])
        defused += int(res.defused[0])
        log.steps += 1
        log.confirmed.append(confirmed)
        log.defused.append(defused)
        log.reward.append(float(res.reward[0]))
        if bool(res.terminated[0]) or bool(res.truncated[0]):
            log.terminated, log.truncated = bool(res.terminated[0]), bool(res.truncated[0])
            break
    return log


def stalled_defusers(core: SearchCore, actions: np.ndarray, progress_before: torch.Tensor, defused: int) -> int:
    """The defusers of environment 0 that took the defuse action in a step where no mine's progress
    rose and none was defused (``progress_before``: its ``mine_progress`` before the step): with
    dyadic defusing, a human at a mine whose partner is elsewhere only waits."""
    if defused or bool((core.mine_progress[0] > progress_before).any()):
        return 0
    return int(((torch.from_numpy(actions) == core.defuse_action) & core.can_defuse).sum())
