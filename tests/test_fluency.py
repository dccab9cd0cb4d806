"""Hoffman's fluency metrics: hand-made logs with known answers and a plain-loop reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hmars_rl.analysis.fluency import active_from_actions, fluency_metrics, handover_delays, summarise_fluency
from hmars_rl.stats import mean_ci

DH = ["drones", "humans"]


def log_of(rows: str) -> np.ndarray:
    """Activity from a string per agent: 'x' active, '.' idle (one character per step)."""
    return np.array([[c == "x" for c in row] for row in rows.split()]).T


def reference_metrics(active: np.ndarray, groups: list[str], dt: float) -> dict:
    """The definitions of the module docstring, step by step in plain Python."""
    steps, agents = active.shape
    humans = [any(active[t, i] for i in range(agents) if groups[i] == "humans") for t in range(steps)]
    drones = [any(active[t, i] for i in range(agents) if groups[i] == "drones") for t in range(steps)]

    def only(t):
        return "d" if drones[t] and not humans[t] else "h" if humans[t] and not drones[t] else None

    delays = []
    for t in range(steps):
        if only(t) is None:
            continue
        u = t + 1
        while u < steps and not (drones[u] or humans[u]):
            u += 1
        if u < steps and only(u) not in (None, only(t)):
            delays.append(u - t - 1)
    return {
        "human_idle": sum(not h for h in humans) / steps,
        "robot_idle": sum(not d for d in drones) / steps,
        "concurrent_activity": sum(h and d for h, d in zip(humans, drones)) / steps,
        "functional_delay": sum(delays) / steps,
        "functional_delay_s": sum(delays) * dt,
        "mean_delay_s": sum(delays) * dt / len(delays) if delays else math.nan,
        "handovers": len(delays),
        "idle_per_agent": [sum(not active[t, i] for t in range(steps)) / steps for i in range(agents)],
    }


def test_hand_made_turn_taking_log():
    # step:          0123456789
    log = log_of("xx....x.x. ....xxxx..")  # drone, human
    m = fluency_metrics(log, DH, 0.5)
    # Handovers: drone ends at 1, human starts at 4 (delay 2); human alone at 7, drone at 8 (delay 0).
    # Steps 6 (both active) and 9 (idle at the end) belong to no handover.
    assert (m.steps, m.task_time_s, m.handovers) == (10, 5.0, 2)
    assert (m.human_idle, m.robot_idle, m.concurrent_activity) == (0.6, 0.6, 0.1)
    assert (m.functional_delay, m.functional_delay_s, m.mean_delay_s) == (0.2, 1.0, 0.5)
    assert m.idle_per_agent == [0.6, 0.6]


def test_groups_of_two_and_overlaps():
    # Two drones, two humans; the group is active when any member is.
    log = log_of("x.....x. .x...... ...xx... ........")
    groups = ["drones", "drones", "humans", "humans"]
    m = fluency_metrics(log, groups, 1.0)
    # drones active 0, 1, 6; humans 3, 4: handovers 1 -> 3 (delay 1) and 4 -> 6 (delay 1).
    assert (m.robot_idle, m.human_idle, m.concurrent_activity) == (5 / 8, 6 / 8, 0.0)
    assert (m.handovers, m.functional_delay, m.mean_delay_s) == (2, 2 / 8, 1.0)
    assert m.idle_per_agent == [6 / 8, 7 / 8, 6 / 8, 1.0]
    overlap = fluency_metrics(log_of("xxx... ..xxx."), DH, 1.0)  # human joins before the drone stops
    assert (overlap.handovers, overlap.functional_delay, overlap.concurrent_activity) == (0, 0.0, 1 / 6)


def test_all_idle_and_all_active():
    idle = fluency_metrics(np.zeros((5, 2), bool), DH, 1.0)
    assert (idle.human_idle, idle.robot_idle, idle.concurrent_activity, idle.handovers) == (1.0, 1.0, 0.0, 0)
    assert idle.functional_delay == 0.0 and math.isnan(idle.mean_delay_s)
    busy = fluency_metrics(np.ones((5, 2), bool), DH, 1.0)
    assert (busy.human_idle, busy.robot_idle, busy.concurrent_activity, busy.functional_delay) == (0.0, 0.0, 1.0, 0.0)


def test_actions_stay_is_idle_moves_and_defuse_active():
    n_actions = 6  # stay, 4 moves, defuse (connectivity 4)
    actions = np.array([[0, 5], [3, 0], [0, 0], [1, 2]])
    np.testing.assert_array_equal(active_from_actions(actions, n_actions), actions != 0)
    m = fluency_metrics(actions, ["humans", "drones"], 2.0, n_actions=n_actions)  # humans in column 0
    assert (m.human_idle, m.robot_idle, m.concurrent_activity) == (0.5, 0.5, 0.25)
    assert (m.handovers, m.functional_delay_s) == (1, 0.0)  # drone (defusing) alone at 0, human alone at 1


@pytest.mark.parametrize("seed", range(4))
def test_random_logs_match_loop_reference(seed):
    rng = np.random.default_rng(seed)
    steps, groups = 300, ["drones", "humans", "drones", "humans", "humans"][: 2 + seed % 4]
    actions = np.where(rng.random((steps, len(groups))) < 0.6, 0, rng.integers(1, 6, (steps, len(groups))))
    m = fluency_metrics(actions, groups, 0.5, n_actions=6)
    ref = reference_metrics(actions != 0, groups, 0.5)
    assert ref["handovers"] > 5  # the handover logic is exercised
    for key, value in ref.items():
        np.testing.assert_allclose(getattr(m, key), value, rtol=1e-12)


def test_handover_delays_at_the_edges():
    d, h = np.array([0, 1, 0, 0, 0], bool), np.array([0, 0, 0, 0, 1], bool)
    assert handover_delays(d, h).tolist() == [2]
    assert handover_delays(d[:2], h[:2]).tolist() == []


def test_bad_logs_raise_clear_errors():
    ok = np.zeros((4, 2), bool)
    with pytest.raises(ValueError, match="3 given for 2 agents"):
        fluency_metrics(ok, ["drones", "humans", "humans"], 1.0)
    with pytest.raises(ValueError, match="unknown group 'robots'"):
        fluency_metrics(ok, ["robots", "humans"], 1.0)
    with pytest.raises(ValueError, match="no agent is in 'drones'"):
        fluency_metrics(ok, ["humans", "humans"], 1.0)
    with pytest.raises(ValueError, match="dt"):
        fluency_metrics(ok, DH, 0.0)
    with pytest.raises(ValueError, match="dtype float64"):
        fluency_metrics(ok.astype(float), DH, 1.0)
    with pytest.raises(ValueError, match="T >= 1"):
        fluency_metrics(np.zeros((0, 2), bool), DH, 1.0)
    with pytest.raises(ValueError, match=r"6 at step 1, agent 0 is outside \[0, 6\)"):
        fluency_metrics(np.array([[0, 0], [6, 1]]), DH, 1.0, n_actions=6)
    with pytest.raises(ValueError, match="-1 at step 0"):
        active_from_actions(np.array([[-1, 0]]))


def test_summarise_fluency_uses_mean_ci():
    rng = np.random.default_rng(5)
    runs = [fluency_metrics(rng.random((50, 2)) < 0.5, DH, 1.0) for _ in range(3)]
    summary = summarise_fluency(runs)
    m, lo, hi = mean_ci([r.concurrent_activity for r in runs])
    assert summary["concurrent_activity"] == {"mean": m, "ci95": [lo, hi]}
    with pytest.raises(ValueError, match="no metrics"):
        summarise_fluency([])
