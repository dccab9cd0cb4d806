"""The leader-follower study of paper section 4.3.2, in simulation (DESIGN.md section 7).

Every dyad is a simulated participant (``human_0``, a :class:`~hmars_rl.humans.teammates.HeatmapTeammate`
with parameters drawn per dyad from :class:`ParticipantConfig`'s ranges) and the study's
confederate (``human_1``, a :class:`~hmars_rl.humans.teammates.Confederate`), with the drone
teammates of the environment config, all guided by one planner (H-MARS by default). Each dyad
plays one round per condition, within subjects:

1. participant: heatmap + arrows (``both``); confederate: arrows (``prescriptive``);
2. participant: arrows; confederate: heatmap + arrows;
3. both: the heatmap switches between them (:class:`~hmars_rl.guidance.switching.HeatmapSwitcher`),
   the holder ``both``, the other ``prescriptive``.

Condition orders are counterbalanced: dyad ``i`` plays the ``i mod k``-th of the ``k``
permutations of the conditions (all 6 for three conditions, so 30 dyads give each order 5
times). Every round has its own seed, hence a new mine layout, start cell and sensor noise:
``seed * 1000003 + dyad * 101 + position in the order``.

Measured per round (:func:`run_round`): mines confirmed and defused within the round's
``steps`` (the time window); Granger leadership of participant vs confederate in sliding
windows (:func:`~hmars_rl.analysis.granger.granger_leadership`, sample period the guidance's
``step_seconds``; decided against circular-shift surrogates, ``granger.null``), each window labelled *with heatmap* when the participant held the heatmap in
more than ``heatmap_window_share`` of its steps; leadership shares and balance; heatmap
switches; the visual load of the heatmaps shown (:func:`~hmars_rl.guidance.heatmap.visual_load`)
as the workload proxy; Hoffman's fluency metrics (drones vs humans,
:func:`~hmars_rl.analysis.fluency.fluency_metrics`) on who did something useful in each step
(:func:`productive_activity`: moved, or defused together). With ``axes``
(default) Granger runs on both signed velocity components (a grid walker's speed is almost
always 1 cell per step, so the speed series is constant) and a direction counts as significant
when either component's test is, at ``alpha / 2`` each (Bonferroni), with the larger of the
significant components' strengths. :mod:`hmars_rl.study.stats` turns the rounds into the
per-condition table and the tests of the hypotheses.

Everything here is a simulation with model parameters; nothing is, or may be reported as,
data about people.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import itertools
import math
import time
from typing import Literal, Optional, Sequence

import numpy as np

from hmars_rl.analysis.fluency import fluency_metrics
from hmars_rl.analysis.granger import (
    GrangerConfig,
    granger_leadership,
    series_samples_needed,
)
from hmars_rl.config import check, fld, to_dict
from hmars_rl.errors import ConfigError
from hmars_rl.evaluation.bench_planners import make_bench_world
from hmars_rl.guidance.streams import TeamGuidance
from hmars_rl.guidance.switching import (
    HeatmapSwitcher,
    Moment,
    SwitchingConfig,
    apply_holder,
)
from hmars_rl.humans.teammates import Confederate, HeatmapTeammate
from hmars_rl.rollout.episode import make_episode, run_episode
from hmars_rl.study.stats import summarise_study

CONDITIONS: dict[int, str] = {
    1: "participant heatmap + arrows, confederate arrows",
    2: "participant arrows, confederate heatmap + arrows",
    3: "dynamic: the heatmap switches between them",
}
PARTICIPANT, CONFEDERATE = "human_0", "human_1"
SIMULATION_LABEL = "SIMULATION: simulated teammates with model parameters, not human data"


def _study_granger() -> GrangerConfig:
    # 30 samples a window at 2 s a step, 10 between starts; lags up to 3 steps (6 s). 99 shifts
    # resolve p to 0.01, under the Bonferroni level alpha / 2 of the two velocity components.
    return GrangerConfig(window_s=60.0, step_s=20.0, max_lag=3, ic="aic", alpha=0.05, velocity="axis0",
                         null="shift", surrogates=99)


def _check_range(values: Sequence[float], name: str, lo: float, hi: float = math.inf) -> None:
    check(len(values) == 2, f"{name}: expected [low, high], got {list(values)!r}")
    check(lo <= values[0] <= values[1] <= hi,
          f"{name}: need {lo} <= low ({values[0]}) <= high ({values[1]})" + (f" <= {hi}" if hi < math.inf else ""))


@dataclasses.dataclass
class ParticipantConfig:
    """The simulated participant (HeatmapTeammate); ranges are drawn uniformly per dyad."""

    compliance: list[float] = fld([0.6, 0.9], "probability of following the arrows at a step (arrows only): [low, high]")
    rationality: list[float] = fld([4.0, 12.0], "softmax inverse temperature of heatmap target choices: [low, high]")
    distance_scale_cells: float = fld(40.0, "cells of walking worth the brightest heatmap item over an empty one")
    arrow_trust: float = fld(0.2, "with the heatmap: probability that a choice is to go with the arrows")
    hold_steps: int = fld(15, "with the heatmap: steps a target choice is kept at most")
    near_cells: float = fld(2.0, "arrows only: drifting toward the teammate stops this close (cells)")

    def validate(self) -> None:
        _check_range(self.compliance, "compliance", 0.0, 1.0)
        _check_range(self.rationality, "rationality", 0.0)
        check(self.distance_scale_cells > 0, f"distance_scale_cells: must be > 0, got {self.distance_scale_cells!r}")
        check(0.0 <= self.arrow_trust <= 1.0, f"arrow_trust: must lie in [0, 1], got {self.arrow_trust!r}")
        check(self.hold_steps >= 1, f"hold_steps: must be >= 1, got {self.hold_steps!r}")
        check(self.near_cells >= 0, f"near_cells: must be >= 0, got {self.near_cells!r}")


@dataclasses.dataclass
class ConfederateConfig:
    """The research confederate (Confederate): follows the guidance except for a mine in sight."""

    compliance: float = fld(1.0, "probability of following the arrows at a step")
    sight_cells: float = fld(5.0, "a confirmed mine this close (cells) is walked to and defused")

    def validate(self) -> None:
        check(0.0 <= self.compliance <= 1.0, f"compliance: must lie in [0, 1], got {self.compliance!r}")
        check(self.sight_cells >= 0, f"sight_cells: must be >= 0, got {self.sight_cells!r}")


@dataclasses.dataclass
class StudyConfig:
    """``hmars study``: conditions 1-3 of paper 4.3.2 with simulated dyads (docs/STUDY.md)."""

    dyads: int = fld(30, "simulated participants, each playing every condition once")
    conditions: list[int] = fld([1, 2, 3], "conditions played (paper 4.3.2): 1, 2, 3")
    map: str = fld("Boston_0_256", "the study map (a named map or one of make_bench_world's procedural ones)")
    steps: int = fld(450, "steps per round: the time window (x guidance.step_seconds; 450 x 2 s = 15 min)")
    planner: str = fld("hmars", "the planner guiding drones and humans")
    seed: int = fld(0, "base seed of rounds and participants")
    workers: int = fld(2, "worker processes (1: in this process)")
    participant: ParticipantConfig = fld(ParticipantConfig(), "the simulated participant's model")
    confederate: ConfederateConfig = fld(ConfederateConfig(), "the confederate's model")
    switching: SwitchingConfig = fld(SwitchingConfig(), "condition 3's heatmap switching")
    granger: GrangerConfig = fld(_study_granger(), "Granger leadership windows (window_s, step_s whole steps)")
    axes: bool = fld(True, "Granger on both velocity components, Bonferroni-combined (false: granger.velocity only)")
    heatmap_window_share: float = fld(0.5, "a window is 'with heatmap' when the participant held it in more than this share")
    test: Literal["wilcoxon", "t"] = fld("wilcoxon", "paired test: Wilcoxon signed-rank or paired t")

    def validate(self, step_seconds: float = 2.0) -> None:
        """Raise ConfigError naming the values that conflict.

        :param step_seconds: seconds per step (the guidance's ``step_seconds``), Granger's dt.
        """
        check(isinstance(self.dyads, int) and self.dyads >= 1, f"dyads: must be >= 1, got {self.dyads!r}")
        check(len(self.conditions) >= 1, "conditions: need at least one condition")
        for c in self.conditions:
            check(c in CONDITIONS, f"conditions: unknown condition {c!r} (known: {', '.join(map(str, CONDITIONS))})")
        check(len(set(self.conditions)) == len(self.conditions), f"conditions: listed twice in {self.conditions!r}")
        check(self.steps >= 1, f"steps: must be >= 1, got {self.steps!r}")
        check(self.workers >= 1, f"workers: must be >= 1, got {self.workers!r}")
        check(0.0 <= self.heatmap_window_share < 1.0,
              f"heatmap_window_share: must lie in [0, 1), got {self.heatmap_window_share!r}")
        check(self.test in ("wilcoxon", "t"), f"test: unknown paired test {self.test!r} (known: wilcoxon, t)")
        for name in ("participant", "confederate", "switching"):
            try:
                getattr(self, name).validate()
            except ConfigError as exc:
                raise ConfigError(f"{name}.{exc}") from None
        g = self.granger
        for name in ("window_s", "step_s"):
            value = getattr(g, name)
            samples = value / step_seconds
            check(value > 0 and abs(samples - round(samples)) < 1e-9,
                  f"granger.{name} ({value} s) is not a whole number of steps of {step_seconds} s")
        try:
            g.validate(step_seconds)
        except ConfigError as exc:
            raise ConfigError(f"granger.{exc}") from None
        check(self.steps >= g.window_samples(step_seconds),
              f"steps ({self.steps} = {self.steps * step_seconds:g} s) is shorter than one Granger window "
              f"(granger.window_s {g.window_s:g} s)")


# ------------------------------------------------------------------------------- the plan


@dataclasses.dataclass(frozen=True)
class RoundSpec:
    """One round: which dyad plays which condition, with which seed and participant."""

    dyad: int
    position: int  # place of the round in the dyad's order, 0-based
    condition: int
    order: tuple[int, ...]
    seed: int
    compliance: float
    rationality: float
    first_holder: str  # condition 3: who holds the heatmap first


def condition_orders(conditions: Sequence[int]) -> list[tuple[int, ...]]:
    """All orders of ``conditions`` (lexicographic): dyad ``i`` plays order ``i mod len``."""
    return list(itertools.permutations(sorted(conditions)))


def plan_rounds(study: StudyConfig) -> list[RoundSpec]:
    """Every round of the study, dyad by dyad in play order (module docstring: seeds, orders)."""
    orders = condition_orders(study.conditions)
    p = study.participant
    out = []
    for dyad in range(study.dyads):
        rng = np.random.default_rng([study.seed, dyad])
        compliance = float(rng.uniform(*p.compliance))
        rationality = float(rng.uniform(*p.rationality))
        first = study.switching.first
        holder = {"participant": PARTICIPANT, "confederate": CONFEDERATE}.get(
            first, PARTICIPANT if dyad % 2 == 0 else CONFEDERATE)
        order = orders[dyad % len(orders)]
        for pos, cond in enumerate(order):
            out.append(RoundSpec(dyad, pos, cond, order, study.seed * 1_000_003 + dyad * 101 + pos,
                                 compliance, rationality, holder))
    return out


# ------------------------------------------------------------------------------- one round


def modalities(condition: int) -> dict[str, str]:
    """The streams' modalities at the start of a round of ``condition`` (3: set by the switcher)."""
    if condition == 1:
        return {PARTICIPANT: "both", CONFEDERATE: "prescriptive"}
    if condition == 2:
        return {PARTICIPANT: "prescriptive", CONFEDERATE: "both"}
    return {PARTICIPANT: "prescriptive", CONFEDERATE: "prescriptive"}


def combined_leaders(results: Sequence, alpha: float) -> list[Optional[str]]:
    """Per window, the leader over several Granger runs (velocity components), Bonferroni-combined.

    A direction is significant in a window when any run's p-value is below ``alpha / runs``; its
    strength is the largest strength among those runs. Then the rule of
    :func:`~hmars_rl.analysis.granger.leader_labels`: the only significant direction's source,
    the stronger one if both are, None if neither.
    """
    level = alpha / len(results)

    def direction(attr: str) -> tuple[np.ndarray, np.ndarray]:
        sig = np.stack([getattr(r, attr).significant(level) for r in results])
        strength = np.stack([np.where(s, np.nan_to_num(getattr(r, attr).strength, nan=-np.inf), -np.inf)
                             for r, s in zip(results, sig)])
        return sig.any(0), strength.max(0)

    sig_a, str_a = direction("a_to_b")
    sig_b, str_b = direction("b_to_a")
    a = sig_a & (~sig_b | (str_a > str_b))
    b = sig_b & (~sig_a | (str_b > str_a))
    return ["a" if x else "b" if y else None for x, y in zip(a, b)]


def leadership(traj_p: np.ndarray, traj_c: np.ndarray, dt: float, study: StudyConfig) -> dict:
    """Granger leadership of participant (a) vs confederate (b): window starts and leaders.

    :return: ``{'start_s', 'end_s', 'leader'}`` lists; no windows when the round is shorter than
        the null needs (one window under ``f``; two and ``1 / alpha`` shifts under ``shift``).
    """
    g = study.granger
    if len(traj_p) - 1 < series_samples_needed(g, dt):
        return {"start_s": [], "end_s": [], "leader": []}
    if study.axes:
        runs = [granger_leadership(traj_p, traj_c, dt, dataclasses.replace(g, velocity=v)) for v in ("axis0", "axis1")]
        leaders = combined_leaders(runs, g.alpha)
    else:
        runs = [granger_leadership(traj_p, traj_c, dt, g)]
        leaders = runs[0].leader
    name = {"a": "participant", "b": "confederate", None: None}
    return {"start_s": runs[0].start_s.tolist(), "end_s": runs[0].end_s.tolist(), "leader": [name[x] for x in leaders]}


def _window_shares(mask: np.ndarray, dt: float, starts_s: Sequence[float], n: int) -> list[float]:
    """Share of each window's velocity samples (steps) in which ``mask`` holds."""
    out = []
    for s in starts_s:
        k = int(round(s / dt))
        seg = mask[k:k + n]
        out.append(float(seg.mean()) if seg.size else math.nan)
    return out


def _led_so_far(pos: list, dt: float, study: StudyConfig, cache: dict) -> dict[str, int]:
    """Windows each teammate led in the trajectories so far (condition 3 steered by Granger).

    Measured afresh only once another window has completed (``cache`` keeps the last count by
    the number of windows): under the shift null every window's p-value depends on the whole
    series, and the switcher asks at every candidate moment.
    """
    g = study.granger
    windows = max(0, (len(pos) - 1 - g.window_samples(dt)) // g.step_samples(dt) + 1)
    if cache.get("windows") != windows:
        arr = np.asarray(pos)
        lead = leadership(arr[:, 0], arr[:, 1], dt, study)["leader"]
        cache.update(windows=windows, led={PARTICIPANT: lead.count("participant"),
                                           CONFEDERATE: lead.count("confederate")})
    return cache["led"]


def productive_activity(positions: np.ndarray, actions: np.ndarray, progressed: np.ndarray,
                        defuse_action: int) -> np.ndarray:
    """(T, A) bool: who did something useful in each step, for the fluency metrics.

    An agent is active in a step when it moved (its cell changed) or defused while the mine's
    defusing advanced (both humans at it); standing still, and defusing alone while waiting for
    the teammate, are idle. (Counting every defuse action as activity, as
    :func:`~hmars_rl.analysis.fluency.active_from_actions` does, would make a human who waits
    at a mine for tens of steps look busy.)

    :param positions: (T + 1, A, 2) cells before each step and after the last.
    :param actions: (T, A) executed actions.
    :param progressed: (T,) bool: some mine's defusing advanced (or completed) in the step.
    :param defuse_action: the simulator's defuse action index.
    """
    moved = np.any(positions[1:] != positions[:-1], axis=-1)
    return moved | ((actions == defuse_action) & progressed[:, None])


def run_round(spec: RoundSpec, world, env_config, guidance_config, study: StudyConfig) -> dict:
    """Play one round and measure it (module docstring); a JSON-ready dict.

    :param world: the study map with its hierarchy.
    :param env_config: the simulator's config (its map section is ignored: ``world`` is used).
    :param guidance_config: the guidance; every stream's modality is set per condition.
    """

    dt = float(guidance_config.step_seconds)
    cfg = dataclasses.replace(env_config, seed=spec.seed, max_steps=study.steps)
    ep = make_episode(cfg, study.planner, world=world, compliance=None)
    core, planner = ep.core, ep.planner
    humans = [n for n, g in zip(core.agent_names, core.agent_group) if g == "humans"]
    if humans != [PARTICIPANT, CONFEDERATE]:
        raise ConfigError(f"env.humans.count: the study needs exactly 2 humans (participant and confederate), "
                          f"the config has {len(humans)}")
    team = TeamGuidance(guidance_config, cfg, world, core.agent_names, core.agent_group)
    for name, m in modalities(spec.condition).items():
        team.set_modality(name, m)
    ip, ic = core.agent_names.index(PARTICIPANT), core.agent_names.index(CONFEDERATE)
    p, c = study.participant, study.confederate
    participant = HeatmapTeammate(compliance=spec.compliance, seed=spec.seed * 2 + 1, partner=ic,
                                  near_cells=p.near_cells, stream=team.stream(PARTICIPANT),
                                  rationality=spec.rationality, distance_scale_cells=p.distance_scale_cells,
                                  arrow_trust=p.arrow_trust, hold_steps=p.hold_steps)
    confederate = Confederate(compliance=c.compliance, seed=spec.seed * 2 + 2, sight_cells=c.sight_cells,
                              stream=team.stream(CONFEDERATE))
    switcher = HeatmapSwitcher(study.switching, (PARTICIPANT, CONFEDERATE), spec.first_holder, dt) \
        if spec.condition == 3 else None
    guide = team.hook()
    pos: list[np.ndarray] = []  # (A, 2) per step, before it
    actions: list[np.ndarray] = []  # (A,) executed, per step
    progressed: list[bool] = []  # per step: a mine's defusing advanced
    state = {"defused": 0, "last_defusal": None, "progress": core.mine_progress[0].clone()}
    led_cache: dict = {}

    def after_step() -> None:  # what the simulator did in the step just taken
        actions.append(core.last_action[0].numpy().copy())
        progress = core.mine_progress[0].clone()
        n_def = int(core.mine_defused[0].sum())
        progressed.append(bool((progress > state["progress"]).any()) or n_def > state["defused"])
        state["progress"] = progress
        if n_def > state["defused"]:
            state["defused"], state["last_defusal"] = n_def, len(actions)

    def on_step(view, decisions) -> None:
        t = int(view.t[0])
        if t > 0:
            after_step()
        pos.append(view.positions.copy())
        if switcher is not None:
            since = None if state["last_defusal"] is None else (t - state["last_defusal"]) * dt
            moment = Moment(since, {n: decisions[n].phase == 2 for n in (PARTICIPANT, CONFEDERATE)})
            led = (lambda: _led_so_far([x[[ip, ic]] for x in pos], dt, study, led_cache)) \
                if study.switching.balance == "granger" else None
            apply_holder(team, switcher.step(t, moment, led), (PARTICIPANT, CONFEDERATE))
        guide(view, decisions)

    t0 = time.perf_counter()
    log = run_episode(core, planner, humans={ip: participant, ic: confederate}, seed=spec.seed,
                      max_steps=study.steps, on_step=on_step)
    after_step()
    pos.append(core.pos[0].numpy().copy())
    traj = np.asarray(pos)
    lead = leadership(traj[:, ip], traj[:, ic], dt, study)
    rec_p = team.stream(PARTICIPANT).history
    rec_c = team.stream(CONFEDERATE).history
    p_heat = np.array([r.show_heatmap for r in rec_p], dtype=bool)
    n = study.granger.window_samples(dt)
    heat_share = _window_shares(p_heat, dt, lead["start_s"], n)
    fl = fluency_metrics(productive_activity(traj, np.asarray(actions), np.asarray(progressed), core.defuse_action),
                         core.agent_group, dt)

    def load(records, key: str) -> float:
        return float(np.mean([r.load[key] if r.show_heatmap else 0.0 for r in records])) if records else math.nan

    return {
        "dyad": spec.dyad, "position": spec.position, "condition": spec.condition, "order": list(spec.order),
        "seed": spec.seed, "participant": {"compliance": spec.compliance, "rationality": spec.rationality},
        "steps": log.steps, "time_s": log.steps * dt, "confirmed": log.summary()["confirmed"],
        "defused": log.summary()["defused"], "terminated": log.terminated,
        "windows": {"start_s": lead["start_s"], "leader": lead["leader"], "participant_heatmap": heat_share},
        "participant_heatmap_share": float(p_heat.mean()) if p_heat.size else math.nan,
        "workload": {"participant_items": load(rec_p, "items"), "participant_entropy_bits": load(rec_p, "entropy_bits"),
                     "confederate_items": load(rec_c, "items"),
                     "team_items": load(rec_p, "items") + load(rec_c, "items")},
        "switching": switcher.summary() if switcher is not None else {"switches": 0},
        "heatmap_choices": participant.choices,
        "fluency": dataclasses.asdict(fl),
        "participant_idle": fl.idle_per_agent[ip],
        "seconds": time.perf_counter() - t0,
    }


# ------------------------------------------------------------------------------- the study

_WORLDS: dict = {}


def _world(name: str, maps_dir: Optional[str]):
    if name not in _WORLDS:
        _WORLDS[name] = make_bench_world(name, maps_dir)
    return _WORLDS[name]


def _round_job(args: tuple) -> dict:
    """One round in a worker process (one torch thread)."""
    import torch

    torch.set_num_threads(1)
    spec, env_config, guidance_config, study, maps_dir = args
    return run_round(spec, _world(study.map, maps_dir), env_config, guidance_config, study)


def run_study(study: StudyConfig, env_config, guidance_config, *, maps_dir: Optional[str] = None,
              progress: bool = True) -> dict:
    """Every round of the study, then the per-condition summary and the hypothesis tests.

    :param study: the study (validated here against ``guidance_config.step_seconds``).
    :param env_config: the simulator's config (2 humans; drones as configured).
    :param guidance_config: the guidance config (heatmap type, hysteresis, step_seconds).
    :return: ``{'label', 'config', 'rounds', 'summary', 'tests', ...}``, JSON-ready.
    """
    from tqdm import tqdm

    study.validate(guidance_config.step_seconds)
    if env_config.humans.count != 2:
        raise ConfigError(f"env.humans.count: the study needs exactly 2 humans (participant and confederate), "
                          f"the config has {env_config.humans.count}")
    world = _world(study.map, maps_dir)  # fail fast on a bad map, and warm the hierarchy cache
    specs = plan_rounds(study)
    jobs = [(s, env_config, guidance_config, study, maps_dir) for s in specs]
    t0 = time.perf_counter()
    bar = tqdm(total=len(jobs), desc="study rounds", unit="round", disable=not progress)
    rounds = []
    if study.workers == 1:
        for job in jobs:
            rounds.append(_round_job(job))
            bar.update(1)
    else:
        with cf.ProcessPoolExecutor(max_workers=study.workers) as pool:
            for r in pool.map(_round_job, jobs):
                rounds.append(r)
                bar.update(1)
    bar.close()
    wall = time.perf_counter() - t0
    return {
        "label": SIMULATION_LABEL,
        "study": "leader-follower study, paper section 4.3.2, conditions " + ", ".join(map(str, study.conditions)),
        "conditions": {c: CONDITIONS[c] for c in study.conditions},
        "map": world.grid.name, "free_cells": world.grid.n_free, "regions": world.finest.n_regions,
        "team": {"drones": env_config.drones.count, "humans": env_config.humans.count,
                 "defuse": env_config.defuse.mode},
        "step_seconds": guidance_config.step_seconds, "heatmap_type": guidance_config.heatmap,
        "config": to_dict(study), "wall_s": wall,
        "orders": [list(o) for o in condition_orders(study.conditions)],
        "summary": summarise_study(rounds, study),
        "rounds": rounds,
    }


def describe_parameters(study: StudyConfig, env_config, guidance_config) -> list[str]:
    """The model parameters as lines of text, for the report beside every table."""
    p, c, s, g = study.participant, study.confederate, study.switching, study.granger
    return [
        f"participant (HeatmapTeammate): compliance ~ U{tuple(p.compliance)}, rationality ~ U{tuple(p.rationality)}, "
        f"distance_scale_cells {p.distance_scale_cells:g}, arrow_trust {p.arrow_trust:g}, hold_steps {p.hold_steps}, "
        f"near_cells {p.near_cells:g}",
        f"confederate (Confederate): compliance {c.compliance:g}, sight_cells {c.sight_cells:g}",
        f"switching: min_dwell_s {s.min_dwell_s:g}, after_defuse_s {s.after_defuse_s:g}, transit {s.transit}, "
        f"balance {s.balance}, first {s.first}" + (f", max_dwell_s {s.max_dwell_s:g}" if s.max_dwell_s else ""),
        f"granger: window {g.window_s:g} s, step {g.step_s:g} s, max_lag {g.max_lag}, {g.ic}, alpha {g.alpha:g}, "
        + (f"null shift ({g.surrogates} circular shifts), " if g.null == "shift" else "null f (plain F-test), ")
        + ("both velocity components (Bonferroni)" if study.axes else f"velocity {g.velocity}"),
        f"team: {env_config.drones.count} drones + {env_config.humans.count} humans, defuse {env_config.defuse.mode} "
        f"(radius {env_config.defuse.radius:g}, {env_config.defuse.steps} steps), {env_config.targets.n_targets} mines "
        f"({env_config.targets.prior} prior), {study.steps} steps x {guidance_config.step_seconds:g} s, heatmap type "
        f"{guidance_config.heatmap}, planner {study.planner}",
    ]
