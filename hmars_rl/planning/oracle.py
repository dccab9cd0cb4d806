"""The oracle: a planner that knows where the mines are (the upper bound on targets found).

A reference bound in practice, not a proven optimum: it never searches, but its assignment of
humans to mines is greedy (round by round, smallest summed distance), not an optimal tour.

It reads the hidden truth, which no other planner sees, in one of two ways:

- ``planner.attach(core, env)``: read ``core.mine_cell[env]`` and ``core.mine_defused[env]``
  at every ``plan`` (the core is not changed);
- ``planner.plan(view, truth=cells)``: the undefused mines given directly, as flat cell
  indices ``row * W + col`` (M,) or ``(row, col)`` pairs (M, 2). ``truth`` wins over ``attach``.

Without either, ``plan`` raises ConfigError.

Behaviour. The agents that can defuse (humans) are assigned to undefused mines in rounds: each
round takes the mine and the ``defuse.team_size`` unassigned defusers with the smallest sum of
walking distances (0 for a defuser already within ``defuse.radius``), so with dyadic defusing
both humans go to the same mine; leftover defusers go to their nearest remaining (else
assigned) mine. A defuser walks to its mine's cell (arriving there confirms it), and defuses
once the mine is confirmed and within range. With dyadic defusing it defuses only its assigned
mine (alone at another it would make no progress and block its partner); with single defusing it
defuses whenever ``can_defuse_now``. Agents that cannot defuse (drones) fly to the nearest
unconfirmed mine (``drones="mines"``) or stay (``drones="stay"``): they cannot change the bound.
Unreachable mines are skipped; no mine left (or none reachable): stay.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import numpy as np

from hmars_rl.config import fld
from hmars_rl.envs import rules
from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.view import PlannerView
from hmars_rl.errors import ConfigError
from hmars_rl.planning.base import Decision, Planner, can_defuse_now, defuse_action, register
from hmars_rl.planning.baselines import Cell, PlanContext, finish, in_defuse_range, parse_params


@dataclasses.dataclass
class OracleParams:
    """Parameters of the oracle."""

    drones: Literal["mines", "stay"] = fld("mines", "what agents that cannot defuse do: fly to the nearest unconfirmed mine, or stay")


@register("oracle")
class OraclePlanner(Planner):
    """Knows the mines; see the module docstring for how it receives them and what it does."""

    def __init__(self, env_config: EnvConfig, **params: Any):
        super().__init__(env_config)
        self.p = parse_params(OracleParams, "oracle", params)
        self._core: Any = None
        self._env = 0

    def attach(self, core: Any, env: int = 0) -> "OraclePlanner":
        """Read the truth of environment ``env`` of ``core`` at every plan; returns self."""
        if not 0 <= env < core.B:
            raise IndexError(f"env index {env} outside the batch of {core.B}")
        self._core, self._env = core, int(env)
        return self

    def truth(self, view: PlannerView, truth: Any = None) -> np.ndarray:
        """(M, 2) (row, col) of the undefused mines."""
        w = view.belief.shape[1]
        if truth is None:
            if self._core is None:
                raise ConfigError("planner.oracle: no truth given; call attach(core, env) or pass plan(view, truth=...)")
            cells = self._core.mine_cell[self._env].cpu().numpy()
            cells = cells[~self._core.mine_defused[self._env].cpu().numpy()]
            w = self._core.W
        else:
            cells = np.asarray(truth, dtype=np.int64)
        if cells.ndim == 2 and cells.shape[1] == 2:
            return cells.reshape(-1, 2)
        cells = cells.reshape(-1)
        return np.stack([cells // w, cells % w], 1)

    def plan(self, view: PlannerView, truth: Any = None) -> dict[str, Decision]:
        mines = [(int(r), int(c)) for r, c in self.truth(view, truth)]
        ctx = PlanContext(view, self.env_config)
        cfg = ctx.cfg
        k = cfg.defuse.team_size
        confirmed = {(int(r), int(c)) for r, c in view.confirmed_open_mines}

        def in_range(a: int, m: Cell) -> bool:
            return in_defuse_range(view, a, m, cfg)

        def dist(a: int, m: Cell) -> float:
            return 0.0 if in_range(a, m) else float(ctx.dist(a)[m])

        defusers = rules.defusers(view.agent_groups, cfg)
        assigned: dict[int, Cell] = {}
        free_mines = list(mines)
        todo = list(defusers)
        while free_mines and len(todo) >= k:
            best = rules.team_mine(np.array([[dist(a, m) for m in free_mines] for a in todo]), k, score="sum_nearest")
            if best is None:
                break
            m = free_mines[best[0]]
            for a in [todo[i] for i in best[1]]:
                assigned[a] = m
                todo.remove(a)
            free_mines.remove(m)
        for a in todo:  # leftovers: the nearest remaining mine, else the nearest assigned one
            for pool in (free_mines, list(set(assigned.values()))):
                reach = [(dist(a, m), m) for m in pool if np.isfinite(dist(a, m))]
                if reach:
                    assigned[a] = min(reach)[1]
                    break

        out: dict[int, Decision] = {}
        for a in range(ctx.A):
            pos = ctx.pos(a)
            if a in defusers:
                m = assigned.get(a)
                here = can_defuse_now(view, a, cfg)
                if (m is not None and m in confirmed and in_range(a, m)) or (k == 1 and here is not None):
                    target = m if (m is not None and m in confirmed and in_range(a, m)) else here
                    out[a] = ctx.decision(a, defuse_action(cfg), target, np.array([pos]), 1.0, {"defusing": 1.0})
                elif m is not None:
                    out[a] = ctx.move_to(a, m, -dist(a, m), {"distance": dist(a, m), "mine_confirmed": float(m in confirmed)})
                else:
                    out[a] = ctx.stay(a)
                continue
            unconfirmed = [m for m in mines if m not in confirmed]
            if self.p.drones == "stay" or not unconfirmed:
                out[a] = ctx.stay(a)
                continue
            d = ctx.dist(a)
            m = min(unconfirmed, key=lambda m: (d[m], m))
            if not np.isfinite(d[m]):
                out[a] = ctx.stay(a)
            else:
                out[a] = ctx.move_to(a, m, -float(d[m]), {"distance": float(d[m])})
        return finish(view, out)

    def actions(self, view: PlannerView, truth: Any = None) -> np.ndarray:
        """(A,) the next action of every agent, in the view's agent order."""
        decisions = self.plan(view, truth)
        return np.array([decisions[name].action for name in view.agent_names], dtype=np.int64)
