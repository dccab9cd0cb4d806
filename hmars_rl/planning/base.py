"""One planner interface: ``plan(view) -> {agent: Decision}``.

A :class:`Decision` is everything a planner decided for one agent and why: the next action, the
target cell and region, the path there, the phase (1 local window, 2 inter-regional, 3
intra-regional, or ``"flat"`` for non-hierarchical planners), the values behind the choice and
the best alternatives it passed over. Guidance and explanations are built from decisions only,
never from a planner's internals.
"""

from __future__ import annotations

import abc
import dataclasses
import importlib
from typing import Any, Callable, Literal, Optional, Union

import numpy as np

from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.rules import defusable, group_config
from hmars_rl.envs.view import PlannerView
from hmars_rl.errors import ConfigError
from hmars_rl.world.grid import n_moves

Phase = Union[Literal[1, 2, 3], Literal["flat"]]


@dataclasses.dataclass(frozen=True)
class Alternative:
    """An option the planner considered and did not take."""

    value: float
    target_cell: Optional[tuple[int, int]] = None
    target_region: Optional[int] = None
    details: dict[str, float] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Decision:
    """One agent's decision.

    :ivar agent: agent name (``drone_0``, ``human_1``, ...).
    :ivar group: ``drones`` or ``humans``.
    :ivar action: the next action index of the simulator (0 stay, 1.. moves, last = defuse).
    :ivar phase: 1, 2, 3 (H-MARS phases) or ``"flat"``.
    :ivar target_cell: (row, col) the agent heads for (phase 2: the boundary cell of the region).
    :ivar target_region: finest-level region id of the target, when known.
    :ivar path: (K, 2) cells from the agent's cell to ``target_cell``, both included.
    :ivar value: the value of the chosen option, in the planner's own units.
    :ivar values: named numbers that made the choice (e.g. expected_targets, distance, penalty).
    :ivar alternatives: the best options not taken, best first.
    """

    agent: str
    group: str
    action: int
    phase: Phase
    target_cell: Optional[tuple[int, int]]
    target_region: Optional[int]
    path: np.ndarray
    value: float
    values: dict[str, float] = dataclasses.field(default_factory=dict)
    alternatives: tuple[Alternative, ...] = ()

    @property
    def path_length_cells(self) -> int:
        return max(0, len(self.path) - 1)


class Planner(abc.ABC):
    """A tabular planner. Subclasses set ``name`` and implement :meth:`plan`.

    :param env_config: the simulator's config (sensors, defusing, connectivity): what the
        planner plans for.
    :param params: not kept here: each planner validates and keeps its own parameters.
    """

    name: str = "planner"

    def __init__(self, env_config: EnvConfig, **params: Any):
        self.env_config = env_config

    @abc.abstractmethod
    def plan(self, view: PlannerView) -> dict[str, Decision]:
        """A decision for every agent of the view's environment."""

    def actions(self, view: PlannerView) -> np.ndarray:
        """(A,) the next action of every agent, in the view's agent order."""
        decisions = self.plan(view)
        return np.array([decisions[name].action for name in view.agent_names], dtype=np.int64)


PLANNERS: dict[str, Callable[..., Planner]] = {}

#: Where each planner is defined, by name. A planner registers itself when its module is first
#: imported; naming modules by string lets this layer offer ``learned`` (defined with the
#: policies, a layer above) without importing it.
PLANNER_MODULES: dict[str, str] = {
    "hmars": "hmars_rl.planning.hmars",
    "mars": "hmars_rl.planning.mars",
    "lhmoa": "hmars_rl.planning.lhmoa",
    "oracle": "hmars_rl.planning.oracle",
    "greedy": "hmars_rl.planning.baselines",
    "lawnmower": "hmars_rl.planning.baselines",
    "random": "hmars_rl.planning.baselines",
    "learned": "hmars_rl.policies.planner",
}


def register(name: str) -> Callable[[type[Planner]], type[Planner]]:
    """Class decorator: make a planner available to :func:`make_planner` under ``name``."""

    def deco(cls: type[Planner]) -> type[Planner]:
        cls.name = name
        PLANNERS[name] = cls
        return cls

    return deco


def planner_class(name: str) -> Callable[..., Planner]:
    """The class registered as ``name``, importing its module on first use; ConfigError naming the known ones."""
    if name not in PLANNERS and name in PLANNER_MODULES:
        importlib.import_module(PLANNER_MODULES[name])
    if name not in PLANNERS:
        known = ", ".join(sorted(set(PLANNERS) | set(PLANNER_MODULES)))
        raise ConfigError(f"planner: unknown planner {name!r} (known: {known})")
    return PLANNERS[name]


def make_planner(name: str, env_config: EnvConfig, **params: Any) -> Planner:
    """The planner registered as ``name``, built for ``env_config`` with ``params``."""
    return planner_class(name)(env_config, **params)


# Move index of each (d_row, d_col) in {-1, 0, 1}^2.
_MOVE_OF = {tuple(d): i for i, d in enumerate(__import__("hmars_rl.world.grid", fromlist=["MOVES"]).MOVES.tolist())}


def move_action(src: tuple[int, int] | np.ndarray, dst: tuple[int, int] | np.ndarray) -> int:
    """The move index taking a cell to an adjacent (or the same) cell; ValueError if not adjacent."""
    d = (int(dst[0]) - int(src[0]), int(dst[1]) - int(src[1]))
    if d not in _MOVE_OF:
        raise ValueError(f"cells {tuple(src)} and {tuple(dst)} are not adjacent")
    return _MOVE_OF[d]


def path_action(path: np.ndarray) -> int:
    """The first move along a (K, 2) path (stay for a path of one cell)."""
    return 0 if len(path) < 2 else move_action(path[0], path[1])


def defuse_action(env_config: EnvConfig) -> int:
    """The simulator's index of the defuse action (after the moves)."""

    return n_moves(env_config.map.connectivity)


def can_defuse_now(view: PlannerView, agent: int, env_config: EnvConfig) -> Optional[tuple[int, int]]:
    """The open confirmed mine agent ``agent`` can work on from where it stands, if any.

    The simulator's rule (:func:`hmars_rl.envs.rules.defusable`): the agent's group can defuse
    and a confirmed, undefused mine lies within ``defuse.radius``; the first such mine. Without
    the team rule of ``defuse.mask_idle`` (``respect_idle_mask=False``): a planner chooses to
    defuse there even while the rest of the team is on its way (the simulator then masks it).
    """
    group = group_config(env_config, view.agent_groups[agent])
    mines = view.confirmed_open_mines
    pos = view.positions[agent]
    ok = defusable(pos[None, 0], pos[None, 1], mines[:, 0], mines[:, 1], np.ones(len(mines), dtype=bool),
                   np.array([group.can_defuse]), env_config.defuse.radius, respect_idle_mask=False)[0]
    hit = np.flatnonzero(ok)
    return (int(mines[hit[0], 0]), int(mines[hit[0], 1])) if hit.size else None


def per_world_cache(build: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """``build(world)`` computed once per world and kept while the world lives (weakly keyed)."""
    import weakref

    cache: "weakref.WeakKeyDictionary[Any, Any]" = weakref.WeakKeyDictionary()

    def get(world: Any) -> Any:
        value = cache.get(world)
        if value is None:
            value = cache[world] = build(world)
        return value

    get.__doc__ = f"The cached ``{getattr(build, '__name__', 'value')}`` of a world."
    return get
