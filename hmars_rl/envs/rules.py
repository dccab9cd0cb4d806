"""The game rules, each defined once: the simulator and every planner call these.

- **Groups**: :data:`GROUPS` (drones first, the simulator's agent order) and
  :func:`group_config`.
- **Defusing**: :func:`in_defuse_range` (the one range test), :func:`defusable` (which agent
  could work on which mine now) and :func:`mine_advances` (a mine has enough defusers).
- **The team's mine**: :func:`team_mine` (which confirmed mine the defusers of a team go to
  together, and who goes) and :func:`nearest_defusers`.
- **The drones' objective**: :func:`cell_information`, the expected entropy reduction of one
  drone reading of each cell, in nats.

The array functions take numpy arrays or torch tensors alike, as :mod:`hmars_rl.world.belief`
does: elementwise arithmetic and indexing only, so the simulator's batched tensors and a
planner's arrays of one environment go through the same lines.

Where callers deliberately apply a rule differently, a named parameter says so:
``defusable(..., respect_idle_mask=...)`` is True only for the simulator's action mask under
``defuse.mask_idle`` (the planners choose "defuse" at a mine while they wait for the team; the
masked simulator executes that as a stay, see ``trainers/teacher.py``), and
``team_mine(..., score=...)`` is ``"kth_nearest"`` for MARS and H-MARS (Euclidean) and
``"sum_nearest"`` for the baselines and the oracle (walking distances).
"""

from __future__ import annotations

from typing import Any, Literal, Optional

import numpy as np

from hmars_rl.envs.config import GROUPS, EnvConfig, GroupConfig
from hmars_rl.world import belief as bel

__all__ = ["GROUPS", "group_config", "defusers", "in_defuse_range", "defusable", "mine_advances",
           "nearest_defusers", "team_mine", "cell_information"]

Array = Any  # numpy.ndarray or torch.Tensor

#: Squared distances within this of ``radius ** 2`` are in range (integer cells, float radii).
_RANGE_EPS = 1e-9


def group_config(env_config: EnvConfig, group: str) -> GroupConfig:
    """The config of agent group ``group`` (``drones`` or ``humans``)."""
    return env_config.drones if group == "drones" else env_config.humans


def defusers(agent_groups, env_config: EnvConfig) -> list[int]:
    """Indices (increasing) of the agents whose group can defuse."""
    return [a for a, g in enumerate(agent_groups) if group_config(env_config, g).can_defuse]


def in_defuse_range(d_row: Array, d_col: Array, radius: float) -> Array:
    """Whether an agent ``(d_row, d_col)`` cells from a mine is within ``defuse.radius`` of it."""
    return d_row * d_row + d_col * d_col <= radius * radius + _RANGE_EPS


def defusable(agent_rows: Array, agent_cols: Array, mine_rows: Array, mine_cols: Array, open_mine: Array,
              can_defuse: Array, radius: float, *, team_size: int = 1, respect_idle_mask: bool = False) -> Array:
    """(..., A, M) bool: agent ``a`` could work on mine ``m`` now.

    Its group can defuse (``can_defuse`` (..., A)), the mine is confirmed and not defused
    (``open_mine`` (..., M)) and within ``radius`` (:func:`in_defuse_range`). Agents' cells are
    ``(agent_rows, agent_cols)`` (..., A), mines' ``(mine_rows, mine_cols)`` (..., M).

    :param respect_idle_mask: also require that the mine has a full team (``team_size``
        defusers) in range, so that defusing advances it (``defuse.mask_idle``): the
        simulator's action mask under that option. False for the planners, which choose to
        defuse at the team's mine while they wait for the partner.
    """
    reach = in_defuse_range(agent_rows[..., :, None] - mine_rows[..., None, :],
                            agent_cols[..., :, None] - mine_cols[..., None, :], radius)
    ok = can_defuse[..., :, None] & open_mine[..., None, :] & reach
    if respect_idle_mask:
        ok = ok & mine_advances(ok, team_size)[..., None, :]
    return ok


def mine_advances(working: Array, team_size: int) -> Array:
    """(..., M) bool: a mine has at least ``team_size`` of the (..., A, M) ``working`` agents on it."""
    return working.sum(-2) >= team_size


def nearest_defusers(dist: np.ndarray, team_size: int) -> np.ndarray:
    """The ``team_size`` rows of ``dist`` (D,) that are smallest, nearest first, ties to the lower row."""
    return np.argsort(np.asarray(dist), kind="stable")[:team_size]


def team_mine(dist: np.ndarray, team_size: int, *,
              score: Literal["kth_nearest", "sum_nearest"]) -> Optional[tuple[int, np.ndarray]]:
    """The mine a team of ``team_size`` defusers goes to together, and who goes.

    :param dist: (D, M) distance of each defuser (rows in agent order) to each candidate mine;
        ``inf`` where it cannot reach it. The metric is the caller's.
    :param score: what a mine costs: ``"kth_nearest"``, the distance of its ``team_size``-th
        nearest defuser (when the team can be there); ``"sum_nearest"``, the sum of the
        distances of its ``team_size`` nearest defusers, added nearest first.
    :return: ``(mine column, (team_size,) defuser rows nearest it, nearest first)`` for the
        mine of least finite cost (ties: the lower column); ``None`` without a mine, with
        fewer than ``team_size`` defusers, or when no mine has a finite cost.
    """
    dist = np.asarray(dist, dtype=np.float64)
    if dist.ndim != 2 or dist.shape[1] == 0 or dist.shape[0] < team_size or team_size < 1:
        return None
    near = np.sort(dist, axis=0)[:team_size]
    if score == "kth_nearest":
        cost = near[team_size - 1]
    elif score == "sum_nearest":
        cost = near[0]
        for row in near[1:]:  # in order, as a running sum: the same rounding for every team size
            cost = cost + row
    else:
        raise ValueError(f"team_mine: unknown score {score!r}")
    finite = np.flatnonzero(np.isfinite(cost))
    if finite.size == 0:
        return None
    k = int(finite[np.argmin(cost[finite])])
    return k, nearest_defusers(dist[:, k], team_size)


def cell_information(p: Array, pd: float, pfa: float) -> Array:
    """Per cell, the expected entropy reduction of one reading by a sensor ``(pd, pfa)``, in nats,
    clamped at 0 (near the belief's log-odds limit the formula can dip a hair below 0).

    The drones' objective: summed over a region it is ``M_R``'s region value (H-MARS's phase 2,
    the simulator's ``region_information``)."""
    x = bel.expected_entropy_reduction(p, pd, pfa)
    return x.clamp_min(0.0) if hasattr(x, "clamp_min") else np.maximum(x, 0.0)
