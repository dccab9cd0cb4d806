"""Hoffman's objective fluency metrics from a step log of who was active (DESIGN.md section 7).

After Hoffman 2019, "Evaluating fluency in human-robot collaboration" (IEEE THMS 49(3)), with
the robots being the ``'drones'`` group and the humans the ``'humans'`` group. An agent is
*active* in a step when it moves or defuses and *idle* when it stays (action 0); a group is
active in a step when at least one of its members is. Over the ``T`` logged steps (task time
``T * dt`` seconds):

- **human idle time** (H-IDLE): share of steps in which no human is active, i.e. every human
  stays. ``idle_per_agent`` gives each agent's own idle share as well.
- **robot idle time** (R-IDLE): share of steps in which no drone is active.
- **concurrent activity** (C-ACT): share of steps in which at least one human and at least one
  drone are active.
- **functional delay** (F-DEL): share of steps spent waiting in handovers, the time between the
  end of one group's action and the start of the other's. A handover from group G to the other
  group G' is a step in which only G is active, then ``d >= 0`` steps in which nobody is
  active, then a step in which only G' is active; its delay is ``d`` steps (``d * dt``
  seconds). Where the two groups overlap at either end (both active: Hoffman's negative delay,
  counted as none) or the same group resumes, there is no handover. Reported as the share of
  the task time, the total in seconds, and the mean per handover in seconds (NaN without a
  handover).

Pass the actions the simulator executed: it runs an illegal action as "stay", which this log
would otherwise count as activity.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional, Sequence

import numpy as np

from hmars_rl.envs.config import GROUPS
from hmars_rl.stats import mean_ci

SUMMARY_FIELDS = ("human_idle", "robot_idle", "concurrent_activity", "functional_delay", "functional_delay_s")


@dataclasses.dataclass
class FluencyMetrics:
    """Hoffman's four objective metrics of one episode (shares of the task time unless in seconds)."""

    steps: int
    task_time_s: float
    human_idle: float
    robot_idle: float
    concurrent_activity: float
    functional_delay: float  # share of the task time
    functional_delay_s: float  # total, seconds
    mean_delay_s: float  # per handover, seconds; NaN without a handover
    handovers: int
    idle_per_agent: list[float]


def active_from_actions(actions: np.ndarray, n_actions: Optional[int] = None) -> np.ndarray:
    """(T, A) bool: which agent is active in which step (action 0 = stay is idle, moves and defuse active).

    :param actions: (T, A) int actions: 0 = stay, ``n_actions - 1`` = defuse, others = moves.
    :param n_actions: size of the action set, to reject out-of-range actions; None checks ``>= 0`` only.
    """
    actions = np.asarray(actions)
    if not np.issubdtype(actions.dtype, np.integer):
        raise ValueError(f"actions: expected an int array, got dtype {actions.dtype}")
    bad = (actions < 0) | (actions >= n_actions if n_actions is not None else False)
    if bad.any():
        t, a = np.argwhere(bad)[0]
        allowed = f"[0, {n_actions})" if n_actions is not None else ">= 0"
        raise ValueError(f"actions: {actions[t, a]} at step {t}, agent {a} is outside {allowed}")
    return actions != 0


def handover_delays(drones_active: np.ndarray, humans_active: np.ndarray) -> np.ndarray:
    """Delays, in steps, of every handover between the two groups (module docstring: definition).

    :param drones_active: (T,) bool: some drone is active.
    :param humans_active: (T,) bool: some human is active.
    :return: (handovers,) int delays, in order.
    """
    state = drones_active.astype(int) | (humans_active.astype(int) << 1)  # 1 drones, 2 humans, 3 both
    busy = np.flatnonzero(state)
    # Consecutive busy steps with only nobody in between; one only-drones and one only-humans
    # is the one pair whose states XOR to 3 (both-active steps give 1 or 2 against either).
    is_handover = (state[busy[:-1]] ^ state[busy[1:]]) == 3
    return (np.diff(busy) - 1)[is_handover]


def _checked_log(log: np.ndarray, groups: Sequence[str], dt: float, n_actions: Optional[int]) -> np.ndarray:
    """The (T, A) bool active array; ValueError naming the problem for unusable input."""
    log = np.asarray(log)
    if log.ndim != 2 or log.shape[0] == 0:
        raise ValueError(f"log: expected a (T, A) array with T >= 1, got shape {log.shape}")
    if len(groups) != log.shape[1]:
        raise ValueError(f"groups: {len(groups)} given for {log.shape[1]} agents in the log")
    unknown = sorted(set(groups) - set(GROUPS))
    if unknown:
        raise ValueError(f"groups: unknown group {unknown[0]!r} (known: {', '.join(GROUPS)})")
    missing = [g for g in GROUPS if g not in groups]
    if missing:
        raise ValueError(f"groups: fluency needs both drones and humans, no agent is in {missing[0]!r}")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be a positive number of seconds, got {dt!r}")
    if log.dtype == bool:
        return log
    if np.issubdtype(log.dtype, np.integer):
        return active_from_actions(log, n_actions)
    raise ValueError(f"log: expected int actions or bool activity, got dtype {log.dtype}")


def fluency_metrics(log: np.ndarray, groups: Sequence[str], dt: float, *,
                    n_actions: Optional[int] = None) -> FluencyMetrics:
    """Hoffman's objective fluency metrics of one episode.

    :param log: (T, A) int actions (0 = stay, last index = defuse, others = moves) or (T, A)
        bool activity flags.
    :param groups: group of each agent, ``'drones'`` or ``'humans'`` (e.g. ``SearchCore.agent_group``).
    :param dt: seconds per step.
    :param n_actions: with int actions, the action-set size that bounds them.
    :return: the metrics, shares of the ``T`` steps.
    """
    active = _checked_log(log, groups, dt, n_actions)
    is_human = np.array([g == "humans" for g in groups])
    humans, drones = active[:, is_human].any(axis=1), active[:, ~is_human].any(axis=1)
    delays = handover_delays(drones, humans)
    steps = len(active)
    return FluencyMetrics(
        steps=steps,
        task_time_s=steps * dt,
        human_idle=float(np.mean(~humans)),
        robot_idle=float(np.mean(~drones)),
        concurrent_activity=float(np.mean(humans & drones)),
        functional_delay=float(delays.sum() / steps),
        functional_delay_s=float(delays.sum() * dt),
        mean_delay_s=float(delays.mean() * dt) if len(delays) else math.nan,
        handovers=len(delays),
        idle_per_agent=[float(x) for x in np.mean(~active, axis=0)],
    )


def summarise_fluency(metrics: Sequence[FluencyMetrics]) -> dict[str, dict]:
    """Mean and 95% Student-t CI, over episodes, of each metric in ``SUMMARY_FIELDS``.

    :param metrics: one entry per episode.
    :return: ``{field: {'mean': m, 'ci95': [lo, hi]}}``.
    """
    if not metrics:
        raise ValueError("summarise_fluency: no metrics given")
    out = {}
    for name in SUMMARY_FIELDS:
        m, lo, hi = mean_ci([getattr(x, name) for x in metrics])
        out[name] = {"mean": m, "ci95": [lo, hi]}
    return out
