"""A session log replayed offline into the analysis of ``hmars study``: Granger leadership of
the two humans (:func:`hmars_rl.study.runner.leadership`, the study's windows and Bonferroni
rule) and Hoffman's fluency metrics on who did something useful in each step
(:func:`hmars_rl.study.runner.productive_activity`), from the same simulator state the live
session had (the log is replayed, and checked, tick by tick)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from hmars_rl.analysis.fluency import fluency_metrics
from hmars_rl.service.log import replay
from hmars_rl.study.runner import StudyConfig, leadership, productive_activity


def analyse_log(path: str | Path, open_session: Callable[[Any], Any], *, study: Optional[StudyConfig] = None) -> dict:
    """Leadership (first two humans) and fluency of the session logged at ``path``; JSON-ready.

    :param open_session: builds the session from its open message (the service's configs).
    :param study: the Granger settings (default: ``hmars study``'s).
    """
    study = study or StudyConfig()
    positions: list[np.ndarray] = []
    actions: list[np.ndarray] = []
    progressed: list[bool] = []
    shown: dict[str, list[bool]] = {}
    state: dict[str, Any] = {}

    def on_step(session, entry: dict) -> None:
        core = session.core
        if entry["kind"] == "open":
            positions.append(core.pos[0].numpy().copy())
            state["progress"], state["defused"] = core.mine_progress[0].clone(), 0
        elif entry["kind"] == "tick" and not entry["reply"].get("replayed"):
            positions.append(core.pos[0].numpy().copy())
            actions.append(core.last_action[0].numpy().copy())
            progress, n_def = core.mine_progress[0].clone(), int(core.mine_defused[0].sum())
            progressed.append(bool((progress > state["progress"]).any()) or n_def > state["defused"])
            state["progress"], state["defused"] = progress, n_def
        if entry["kind"] in ("open", "tick"):
            for h, m in entry["reply"]["guidance"].items():
                shown.setdefault(h, []).append(bool(m["shown"]["descriptive"]))

    session, lines = replay(path, open_session, on_step=on_step)
    dt = float(session.team.config.step_seconds)
    traj = np.asarray(positions)
    humans = [i for i, g in enumerate(session.core.agent_group) if g == "humans"]
    out: dict[str, Any] = {"session": session.id, "log": str(path), "lines": lines, "steps": len(actions),
                           "time_s": len(actions) * dt, "confirmed": session.confirmed, "defused": session.defused,
                           "terminated": session.terminated, "truncated": session.truncated,
                           "heatmap_share": {h: float(np.mean(v)) for h, v in shown.items()}}
    if len(humans) >= 2:
        a, b = humans[:2]
        lead = leadership(traj[:, a], traj[:, b], dt, study)
        names = session.core.agent_names
        renamed = {"participant": names[a], "confederate": names[b], None: None}
        out["leadership"] = {"pair": [names[a], names[b]], "start_s": lead["start_s"],
                             "leader": [renamed[x] for x in lead["leader"]],
                             "share": {names[k]: (lead["leader"].count(role) / len(lead["leader"])
                                                  if lead["leader"] else None)
                                       for k, role in ((a, "participant"), (b, "confederate"))}}
    if actions:
        active = productive_activity(traj, np.asarray(actions), np.asarray(progressed), session.core.defuse_action)
        out["fluency"] = dataclasses.asdict(fluency_metrics(active, session.core.agent_group, dt))
    return out
