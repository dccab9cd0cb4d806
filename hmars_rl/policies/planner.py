"""The learned hierarchical team as a :class:`~hmars_rl.planning.base.Planner`.

``make_planner("learned", env_config, checkpoint=PATH)`` loads a trained team; attached to a
core (``attach(core, env)``, as the oracle) it plans that environment through the same
interaction loop, benchmarks and guidance as the tabular planners. Each call runs the
:class:`~hmars_rl.policies.team.TeamController` on a batch-1 core (the one environment) and
turns its choices into :class:`~hmars_rl.planning.base.Decision` s: ``phase`` 2 while the
agent is outside its goal region, 3 inside; ``target_region`` the goal; ``path`` the shortest
path to the goal region's nearest cell (phase 2) or the next cell (phase 3);
``values`` the option's age and the action's probability.
"""

from __future__ import annotations

import math
from typing import Any, Optional

import numpy as np
import torch

from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.view import PlannerView
from hmars_rl.errors import ConfigError
from hmars_rl.planning.base import Decision, Planner, register
from hmars_rl.policies.checkpoint import load_policy
from hmars_rl.policies.team import TeamController, TeamSpec
from hmars_rl.world.grid import MOVES
from hmars_rl.world.paths import descend


def check_temperatures(temperature: float, region_temperature: Optional[float], where: str = "") -> None:
    """:class:`ConfigError` unless the sampling temperatures are > 0 (``region_temperature`` may be None)."""
    for name, t in (("temperature", temperature), ("region_temperature", region_temperature)):
        if t is not None and not t > 0:
            raise ConfigError(f"{where}{name}: must be > 0 (greedy is the argmax), got {t}")


@register("learned")
class LearnedPlanner(Planner):
    """A trained :class:`~hmars_rl.policies.team.TeamPolicy` behind the planner interface.

    :param checkpoint: a checkpoint written by ``hmars train`` (or ``policy``: a TeamPolicy).
    :param greedy: take the most probable region and action (default) instead of sampling.
    :param temperature: when not greedy, sample from ``softmax(logits / temperature)`` (1: the
        policy as trained).
    :param region_temperature: when not greedy, that of the region choices alone (default:
        ``temperature``).
    :param seed: seed of the sampling generator.
    :param paths: compute the phase-2 path to the goal region (for guidance: a walk down the
        world's cached distance field of that region); without, ``path`` is the agent's cell
        and the next one.
    :param verify: refuse a checkpoint without a valid digest (see :func:`~hmars_rl.policies.checkpoint.load_checkpoint`).
    """

    def __init__(self, env_config: EnvConfig, *, checkpoint: Optional[str] = None, policy: Any = None,
                 greedy: bool = True, temperature: float = 1.0, region_temperature: Optional[float] = None,
                 seed: int = 0, paths: bool = True, verify: bool = True, **params: Any):
        if params:
            raise ConfigError(f"planner.learned: unknown parameter(s) {sorted(params)} (known: checkpoint, policy, greedy, temperature, verify, "
                              "region_temperature, "
                              "seed, paths)")
        if policy is None:
            if checkpoint is None:
                raise ConfigError("planner.learned: needs checkpoint=PATH")

            policy = load_policy(checkpoint, verify=verify)
        check_temperatures(temperature, region_temperature, "planner.learned: ")
        super().__init__(env_config, checkpoint=checkpoint, greedy=greedy, temperature=temperature,
                         region_temperature=region_temperature, seed=seed)
        self.policy = policy.eval()
        self.greedy, self.temperature, self.seed, self.paths = bool(greedy), float(temperature), int(seed), bool(paths)
        self.region_temperature = None if region_temperature is None else float(region_temperature)
        self._ctl = None
        self._core = None

    def attach(self, core: Any, env: int = 0) -> "LearnedPlanner":
        """Plan environment 0 of a batch-1 ``core``; returns self."""

        if core.B != 1 or env != 0:
            raise ValueError(f"the learned planner plans a batch-1 core, got batch {core.B} (env {env})")
        if TeamSpec.of(core) != self.policy.spec:
            raise ConfigError(f"planner.learned: the checkpoint's team {self.policy.spec} does not match this "
                              f"simulator's {TeamSpec.of(core)}")
        self._core = core
        self._ctl = TeamController(self.policy, core, seed=self.seed, greedy=self.greedy, temperature=self.temperature,
                                   region_temperature=self.region_temperature)
        return self

    def plan(self, view: PlannerView) -> dict[str, Decision]:
        if self._ctl is None:
            raise ConfigError("planner.learned: call attach(core) before plan(view)")
        if int(view.t[0]) == 0:
            self._ctl.options.end(torch.ones(1, dtype=torch.bool))  # a new episode
        act = self._ctl.act()
        grid = view.world.grid
        here = view.world.finest.region_of_cell
        out = {}
        for a, name in enumerate(view.agent_names):
            pos = view.positions[a]
            goal = int(self._ctl.options.goal[0, a])
            cell = grid.cell_index[int(pos[0]), int(pos[1])] if grid.free[int(pos[0]), int(pos[1])] else -1
            inside = cell >= 0 and int(here[cell]) == goal
            action = int(act.action[0, a])
            path = self._path(view, pos, goal, action, inside or not self.paths)
            out[name] = Decision(agent=name, group=view.agent_groups[a], action=action, phase=3 if inside else 2,
                                 target_cell=(int(path[-1, 0]), int(path[-1, 1])), target_region=goal,
                                 path=path, value=math.exp(float(act.action_logp[0, a])),
                                 values={"option_age": float(self._ctl.options.age[0, a]),
                                         "action_probability": math.exp(float(act.action_logp[0, a]))})
        return out

    @staticmethod
    def _path(view: PlannerView, pos: np.ndarray, goal: int, action: int, inside: bool) -> np.ndarray:
        here = np.asarray(pos, dtype=np.int64)[None]
        step = here + (MOVES[action] if action < len(MOVES) else 0)
        grid = view.world.grid
        if inside or goal < 0 or not grid.free[int(pos[0]), int(pos[1])]:
            return np.concatenate([here, step]) if action != 0 and action < len(MOVES) else here

        return descend(grid, view.world.region_distances[goal], (int(pos[0]), int(pos[1])))
