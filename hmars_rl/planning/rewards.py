"""The planners' per-cell rewards, from the belief (DESIGN.md section 3).

- robots (``M_R``): expected entropy reduction of the sensor footprint at a cell;
- humans (``M_H``): expected number of targets a visit finds, the sum of ``p`` over the
  confirm footprint.

Both are evaluated only at the cells a planner asks about (a window, a region, or all free
cells), by gathering the footprint: no full-map convolution when a window suffices.
Planning ignores line of sight (an optimistic footprint); the simulator applies it.
"""

from __future__ import annotations

import numpy as np

from hmars_rl.envs.config import GroupConfig
from hmars_rl.world import belief as bel


def reward_radius(group: str, cfg: GroupConfig) -> float:
    """Radius of the footprint ``group``'s reward sums over (and that a planner's target claims):
    the sensor radius for drones, the confirm radius for humans."""
    return cfg.sensor_radius if group == "drones" else cfg.confirm_radius


def footprint_values(values: np.ndarray, rows: np.ndarray, cols: np.ndarray, radius: float) -> np.ndarray:
    """(K, F) ``values`` (H, W) at the footprint of each of the K cells; 0 off the map."""
    h, w = values.shape
    offs = bel.footprint_offsets(radius)
    r = np.asarray(rows)[:, None] + offs[:, 0]
    c = np.asarray(cols)[:, None] + offs[:, 1]
    inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    return np.where(inside, values[np.clip(r, 0, h - 1), np.clip(c, 0, w - 1)], 0.0)


def robot_reward(belief: np.ndarray, rows: np.ndarray, cols: np.ndarray, sensor: GroupConfig) -> np.ndarray:
    """(K,) expected entropy reduction (nats) of one reading of the footprint at each cell."""
    p = footprint_values(belief, rows, cols, sensor.sensor_radius).astype(np.float64)
    return bel.expected_entropy_reduction(p, sensor.pd, sensor.pfa).sum(1)


def human_reward(belief: np.ndarray, rows: np.ndarray, cols: np.ndarray, human: GroupConfig) -> np.ndarray:
    """(K,) expected targets found by visiting each cell: sum of p over the confirm footprint."""
    return footprint_values(belief, rows, cols, human.confirm_radius).astype(np.float64).sum(1)


def group_reward(group: str, belief: np.ndarray, rows: np.ndarray, cols: np.ndarray, cfg: GroupConfig) -> np.ndarray:
    """The reward of ``group`` (``drones`` -> robot reward, ``humans`` -> human reward)."""
    return (robot_reward if group == "drones" else human_reward)(belief, rows, cols, cfg)
