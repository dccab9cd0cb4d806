"""Simulated humans: how a teammate acts on the guidance it gets.

Every model has stated parameters and draws only from its own seeded generator.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.view import PlannerView
from hmars_rl.errors import ConfigError
from hmars_rl.planning.base import Decision, can_defuse_now, defuse_action
from hmars_rl.planning.rewards import human_reward
from hmars_rl.world.grid import MOVES, n_moves, step_is_legal


@dataclasses.dataclass
class FollowerHuman:
    """Follows the prescriptive guidance (defusing included) with probability ``compliance``.

    Otherwise it acts on its own: it defuses when a confirmed mine is within range, else moves
    greedily on what it sees: to the legal neighbouring cell (or stays) whose confirm
    footprint holds the most belief, ties broken at random.

    :param compliance: probability of taking the recommended action at a step.
    :param seed: seed of the model's own generator.
    """

    compliance: float = 0.9
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.compliance <= 1.0:
            raise ConfigError(f"compliance: must lie in [0, 1], got {self.compliance!r}")
        self.rng = np.random.default_rng(self.seed)

    def act(self, view: PlannerView, agent: int, decision: Optional[Decision], env_config: EnvConfig) -> int:
        """The action human ``agent`` takes this step."""
        if decision is not None and self.rng.random() < self.compliance:
            # The guidance already says when to defuse (with dyadic defusing, which mine the
            # pair works on); overriding it here would strand a human at the wrong mine.
            return int(decision.action)
        if can_defuse_now(view, agent, env_config) is not None:
            return defuse_action(env_config)
        return self.greedy_move(view, agent, env_config)

    def greedy_move(self, view: PlannerView, agent: int, env_config: EnvConfig) -> int:
        free = view.world.grid.free
        r, c = (int(x) for x in view.positions[agent])
        moves = [m for m in range(n_moves(env_config.map.connectivity))
                 if step_is_legal(free, np.array([r]), np.array([c]), m)[0] or m == 0]
        rows = np.array([r + MOVES[m][0] for m in moves])
        cols = np.array([c + MOVES[m][1] for m in moves])
        value = human_reward(view.belief, rows, cols, env_config.humans)
        best = np.flatnonzero(value >= value.max() - 1e-12)
        return int(moves[int(self.rng.choice(best))])
