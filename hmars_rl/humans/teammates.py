"""Simulated teammates of the leader-follower study (paper section 4.3.2; DESIGN.md section 7).

Three models of a human who acts on the guidance it is shown. They are models with stated
parameters, not data about people: every number below is an assumption of the simulation.
All take their randomness from their own seeded generator and have the interface of
:class:`~hmars_rl.humans.follower.FollowerHuman` (``act(view, agent, decision, env_config)``), so
:func:`~hmars_rl.rollout.episode.run_episode` plays them as it plays any simulated human.

- :class:`ArrowsTeammate`: **arrows only**. Follows the prescriptive guidance (the decision's
  action) with probability ``compliance``; otherwise defuses when a confirmed mine is in reach
  and else *drifts toward the teammate*: a step along a shortest path to the teammate's cell
  (looking around on its own, as FollowerHuman, once within ``near_cells`` of it).
- :class:`HeatmapTeammate`: an ArrowsTeammate that, **whenever its stream shows the heatmap**,
  chooses its own targets from it with bounded rationality: a softmax over the shown items
  (cells or regions) of ``rationality * (value / max value - distance / distance_scale_cells)``,
  i.e. the best item is worth ``distance_scale_cells`` cells of walking. It walks a shortest
  path to the chosen cell (a region: to its medoid; its own region: looks around on its own)
  and chooses again when it gets there, after ``hold_steps`` steps, or when the heatmap changes
  kind (cells <-> regions). With probability ``arrow_trust`` a choice is "go with the arrows"
  for ``hold_steps`` steps instead. A confirmed mine in reach is defused first, and guidance
  that calls it to the team's confirmed mine (:func:`is_mine_call`) is followed with
  probability ``compliance``, heatmap or not: the mine needs both teammates.
- :class:`Confederate`: the study's research confederate, "always follow the system guidance
  except to diverge when the location of a mine is confirmed visually": follows the decision
  with probability ``compliance`` (default 1), except when a confirmed open mine lies within
  ``sight_cells`` (Euclidean, no line-of-sight test), where it walks to that mine and defuses.
  It ignores the heatmap whatever it is shown (the paper's instruction keeps its play regular
  across conditions).

What a teammate is shown comes from its guidance stream
(:class:`~hmars_rl.guidance.streams.GuidanceStream`, ``stream.last``, filled by the guidance
hook before the humans act); a teammate without a stream sees arrows only. Nothing couples two
teammates but the simulator: dyadic defusing (both within ``defuse.radius``, both defusing),
the shared belief the planner guides them on, and the drift of an arrows-only teammate.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional

import numpy as np

from hmars_rl.config import check, check_probability
from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.view import PlannerView
from hmars_rl.humans.follower import FollowerHuman
from hmars_rl.planning.base import Decision, can_defuse_now, defuse_action, move_action
from hmars_rl.world.grid import MOVES, n_moves, step_is_legal
from hmars_rl.world.paths import advance_path, distance_field, shortest_path


def legal_moves(view: PlannerView, agent: int, env_config: EnvConfig) -> list[int]:
    """Move indices (stay included) agent ``agent`` can make from where it stands."""
    free = view.world.grid.free
    r, c = (int(x) for x in view.positions[agent])
    return [m for m in range(n_moves(env_config.map.connectivity))
            if m == 0 or step_is_legal(free, np.array([r]), np.array([c]), m)[0]]


def step_toward(view: PlannerView, agent: int, goal: tuple[int, int], env_config: EnvConfig,
                rng: np.random.Generator) -> int:
    """The legal move that shortens agent ``agent``'s shortest-path distance to ``goal`` most.

    Distances come from a Dijkstra search around ``goal`` bounded by twice the straight-line
    distance plus 8 cells (cheap on large maps); where that finds no way, the move nearest in
    straight line is taken. Ties are broken at random; stay (0) when no move gets nearer.
    """

    grid = view.world.grid
    r, c = (int(x) for x in view.positions[agent])
    moves = legal_moves(view, agent, env_config)
    rows = np.array([r + MOVES[m][0] for m in moves])
    cols = np.array([c + MOVES[m][1] for m in moves])
    straight = np.hypot(rows - goal[0], cols - goal[1])
    gi = int(grid.cell_index[goal[0], goal[1]])
    dist = np.full(len(moves), np.inf)
    if gi >= 0:
        field = distance_field(grid, gi, limit=2.0 * float(straight[0]) + 8.0)
        dist = field[grid.cell_index[rows, cols]]
    score = dist if np.isfinite(dist).any() else straight
    best = np.flatnonzero(score <= score.min() + 1e-9)
    if score[0] <= score.min() + 1e-9:  # staying is as good as any move: nothing gets nearer
        return 0
    return int(moves[int(rng.choice(best))])


def _heatmap_shown(stream: Any, view: PlannerView):
    """The heatmap ``stream`` shows at the view's step, or None (no stream, arrows only, stale)."""
    rec = getattr(stream, "last", None) if stream is not None else None
    if rec is None or not rec.show_heatmap or rec.t != int(np.asarray(view.t).reshape(-1)[0]):
        return None
    return rec.heatmap


@dataclasses.dataclass
class ArrowsTeammate(FollowerHuman):
    """Arrows only: follows the prescriptive guidance or drifts toward the teammate.

    At each step, with probability ``compliance`` it takes the recommended action (defusing
    included). Otherwise it defuses when a confirmed mine is within ``defuse.radius``, else it
    steps along a shortest path toward ``partner`` (:func:`step_toward`), and once within
    ``near_cells`` (Euclidean) of it moves greedily on what it sees (FollowerHuman).

    :param compliance: probability of taking the recommended action at a step.
    :param seed: seed of the model's own generator.
    :param partner: agent index of the teammate it drifts toward (None: no drift, greedy).
    :param near_cells: within this distance of the partner it stops drifting.
    :param stream: its guidance stream (unused by this model; see HeatmapTeammate).
    """

    partner: Optional[int] = None
    near_cells: float = 2.0
    stream: Any = dataclasses.field(default=None, repr=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        check(self.near_cells >= 0, f"near_cells: must be >= 0, got {self.near_cells!r}")

    def act(self, view: PlannerView, agent: int, decision: Optional[Decision], env_config: EnvConfig) -> int:
        """The action this teammate takes this step."""
        if decision is not None and self.rng.random() < self.compliance:
            return int(decision.action)
        return self.own_action(view, agent, env_config)

    def own_action(self, view: PlannerView, agent: int, env_config: EnvConfig) -> int:
        """What it does when not following the arrows: defuse, drift toward the partner, or look around."""
        if can_defuse_now(view, agent, env_config) is not None:
            return defuse_action(env_config)
        if self.partner is not None:
            goal = (int(view.positions[self.partner][0]), int(view.positions[self.partner][1]))
            here = view.positions[agent]
            if np.hypot(here[0] - goal[0], here[1] - goal[1]) > self.near_cells:
                return step_toward(view, agent, goal, env_config, self.rng)
        return self.greedy_move(view, agent, env_config)


@dataclasses.dataclass
class HeatmapTeammate(ArrowsTeammate):
    """With the heatmap: chooses its own targets from it by a softmax over value minus distance.

    When its stream shows no heatmap it is an :class:`ArrowsTeammate`. When it shows one, each
    *choice* draws an item ``k`` of the shown heatmap (cells of types 1/3, regions of type 2)
    with probability proportional to ``exp(rationality * (v_k / max v - d_k / distance_scale_cells))``,
    ``v_k`` the shown value (``p`` of a cell, expected targets of a region) and ``d_k`` the
    distance in cells (straight line to a cell; the level's region ``travel`` to a region).
    With probability ``arrow_trust`` the choice is "follow the arrows" instead. The target is
    pursued along a shortest path (a region's medoid; its own region: greedy look-around) and
    chosen again when reached (a cell within the confirm radius; a region entered), after
    ``hold_steps`` steps, or when the heatmap's kind changes. A confirmed mine within
    ``defuse.radius`` is defused first (it needs the teammate there too), and a decision that
    calls it to the team's confirmed mine (:func:`is_mine_call`) is followed with probability
    ``compliance``: in the game the mine shows on both minimaps and cannot be defused alone.

    :param rationality: inverse temperature of the softmax (0: uniform choice; large: argmax).
    :param distance_scale_cells: cells of walking worth the difference between the brightest
        item and an empty one.
    :param arrow_trust: probability that a choice is to go with the arrows.
    :param hold_steps: steps a choice is kept at most.
    """

    rationality: float = 8.0
    distance_scale_cells: float = 40.0
    arrow_trust: float = 0.2
    hold_steps: int = 15

    def __post_init__(self) -> None:
        super().__post_init__()
        check(self.rationality >= 0, f"rationality: must be >= 0, got {self.rationality!r}")
        check(self.distance_scale_cells > 0, f"distance_scale_cells: must be > 0, got {self.distance_scale_cells!r}")
        check_probability(self.arrow_trust, "arrow_trust")
        check(self.hold_steps >= 1, f"hold_steps: must be >= 1, got {self.hold_steps!r}")
        # ("cell", (r, c)) | ("region", (level, k)) | ("arrows", None) | ("look", None)
        self.target: Optional[tuple[str, Any]] = None
        self.target_kind: Optional[str] = None  # the heatmap kind it was chosen from
        self.since = -(10**9)
        self.path: Optional[np.ndarray] = None
        self.choices = 0

    def act(self, view: PlannerView, agent: int, decision: Optional[Decision], env_config: EnvConfig) -> int:
        """The action this teammate takes this step (see the class docstring)."""
        hm = _heatmap_shown(self.stream, view)
        if hm is None:
            self.target = None
            return super().act(view, agent, decision, env_config)
        if can_defuse_now(view, agent, env_config) is not None:
            return defuse_action(env_config)
        if decision is not None and is_mine_call(decision) and self.rng.random() < self.compliance:
            self.target = None  # the team's mine first; a fresh choice afterwards
            return int(decision.action)
        t = int(np.asarray(view.t).reshape(-1)[0])
        pos = (int(view.positions[agent][0]), int(view.positions[agent][1]))
        if self.target is None or hm.kind != self.target_kind or t - self.since >= self.hold_steps \
                or self._reached(view, pos, env_config):
            self._choose(view, agent, hm, t)
        kind, what = self.target
        if kind == "arrows":
            return int(decision.action) if decision is not None else self.greedy_move(view, agent, env_config)
        if kind == "look":
            return self.greedy_move(view, agent, env_config)
        return self._walk(view, pos, what if kind == "cell" else self._medoid(view, what), agent, env_config)

    def _reached(self, view: PlannerView, pos: tuple[int, int], env_config: EnvConfig) -> bool:
        kind, what = self.target
        if kind == "cell":
            return float(np.hypot(pos[0] - what[0], pos[1] - what[1])) <= env_config.humans.confirm_radius + 1e-9
        if kind == "region":
            i = int(view.world.grid.cell_index[pos])
            return int(view.world.hierarchy.levels[what[0]].region_of_cell[i]) == what[1]
        return False

    def _choose(self, view: PlannerView, agent: int, hm, t: int) -> None:
        """Draw the next target from the shown heatmap (or the arrows)."""
        self.since, self.target_kind, self.path = t, hm.kind, None
        self.choices += 1
        values = np.asarray(hm.values, dtype=np.float64)
        if self.rng.random() < self.arrow_trust or values.size == 0 or not values.max() > 0:
            self.target = ("arrows", None)
            return
        grid = view.world.grid
        pos = view.positions[agent]
        if hm.kind == "cells":
            cells = grid.cells[hm.items]
            dist = np.hypot(cells[:, 0] - pos[0], cells[:, 1] - pos[1])
        else:
            level = view.world.hierarchy.levels[hm.level]
            here = int(level.region_of_cell[grid.cell_index[int(pos[0]), int(pos[1])]])
            dist = np.asarray(level.travel[here, hm.items], dtype=np.float64)
        k = softmax_choice(values / values.max() - dist / self.distance_scale_cells, self.rationality, self.rng)
        if hm.kind == "cells":
            r, c = grid.cells[hm.items[k]]
            self.target = ("cell", (int(r), int(c)))
        elif int(hm.items[k]) == here:
            self.target = ("look", None)
        else:
            self.target = ("region", (int(hm.level), int(hm.items[k])))

    @staticmethod
    def _medoid(view: PlannerView, region: tuple[int, int]) -> tuple[int, int]:
        level, k = region
        r, c = view.world.grid.cells[int(view.world.hierarchy.levels[level].medoid[k])]
        return int(r), int(c)

    def _walk(self, view: PlannerView, pos: tuple[int, int], goal: tuple[int, int], agent: int,
              env_config: EnvConfig) -> int:
        """The next move along a shortest path to ``goal`` (kept between steps)."""

        if self.path is None or tuple(self.path[-1]) != tuple(goal):
            self.path = shortest_path(view.world.grid, pos, goal)
        rest = advance_path(view.world.grid, self.path, pos)
        if rest is None or len(rest) < 2:
            self.target = None  # nothing left to walk: choose again next step
            return self.greedy_move(view, agent, env_config)
        self.path = rest
        return move_action(rest[0], rest[1])


def is_mine_call(decision: Decision) -> bool:
    """Whether the guidance sends the human to the team's confirmed mine (to help, or to defuse).

    H-MARS marks these decisions ``values["assist"]`` (walk to the team mine) and
    ``values["defuse"]`` (defuse it now).
    """
    return bool(decision.values.get("assist") or decision.values.get("defuse"))


def softmax_choice(utility: np.ndarray, rationality: float, rng: np.random.Generator) -> int:
    """Index drawn with probability proportional to ``exp(rationality * utility)``.

    :param utility: (K,) utilities, K >= 1.
    :param rationality: inverse temperature, >= 0.
    :param rng: the model's generator.
    """
    z = rationality * (np.asarray(utility, dtype=np.float64) - np.max(utility))
    p = np.exp(z)
    p /= p.sum()
    return int(rng.choice(len(p), p=p))


@dataclasses.dataclass
class Confederate(FollowerHuman):
    """The study's confederate: follows the guidance except when a mine is in sight.

    A confirmed, undefused mine within ``sight_cells`` (Euclidean) takes over: it defuses when
    within ``defuse.radius`` of it, else steps toward it (:func:`step_toward`). Otherwise it
    takes the recommended action with probability ``compliance`` and moves greedily on what it
    sees when not. The heatmap is never used.

    :param compliance: probability of taking the recommended action (default 1: always).
    :param seed: seed of the model's own generator.
    :param sight_cells: how far a confirmed mine is seen, in cells.
    :param stream: its guidance stream (unused: the confederate plays the same in every condition).
    """

    compliance: float = 1.0
    sight_cells: float = 5.0
    stream: Any = dataclasses.field(default=None, repr=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        check(self.sight_cells >= 0, f"sight_cells: must be >= 0, got {self.sight_cells!r}")

    def act(self, view: PlannerView, agent: int, decision: Optional[Decision], env_config: EnvConfig) -> int:
        """The action the confederate takes this step."""
        mine = self.mine_in_sight(view, agent)
        if mine is not None:
            if can_defuse_now(view, agent, env_config) is not None:
                return defuse_action(env_config)
            return step_toward(view, agent, mine, env_config, self.rng)
        return super().act(view, agent, decision, env_config)

    def mine_in_sight(self, view: PlannerView, agent: int) -> Optional[tuple[int, int]]:
        """The nearest confirmed open mine within ``sight_cells``, if any."""
        mines = view.confirmed_open_mines
        if len(mines) == 0:
            return None
        d = np.hypot(mines[:, 0] - view.positions[agent][0], mines[:, 1] - view.positions[agent][1])
        k = int(np.argmin(d))
        return (int(mines[k, 0]), int(mines[k, 1])) if d[k] <= self.sight_cells + 1e-9 else None
