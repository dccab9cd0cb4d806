"""Every comparison of the paper's section 4, run in order into one folder, then one report.

The four sections reuse the verbs' library functions: 4.1 time is ``hmars bench planners``
(:func:`~hmars_rl.evaluation.bench_planners.run_planner_benchmark`), 4.1 targets ``hmars bench
task`` (:func:`~hmars_rl.evaluation.bench_task.run_task_benchmark`), 4.2 ``hmars guide
--compare`` (:func:`~hmars_rl.guidance.compare.run_guidance_comparison`), 4.3 ``hmars study``
(:func:`~hmars_rl.study.runner.run_study`, Granger leadership against its shift null). Each
section's result is written to ``OUT/<section>.json`` as soon as it ends; the task section also
appends every episode to its resumable episodes file (``OUT/task_episodes.jsonl`` unless given).
A run that is stopped continues when the same command is given again: finished sections are
read back, the task section skips the episodes its file holds. ``OUT/replicate_config.json``
records the run's settings, and a rerun with other settings is refused rather than mixed in.

Then :mod:`hmars_rl.replicate.verdicts` decides each hypothesis and
:mod:`hmars_rl.replicate.report` writes ``OUT/report.md`` (the plots beside it) and
``OUT/report.json``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

from hmars_rl.config import check, finite_json, fld, to_dict
from hmars_rl.errors import ConfigError
from hmars_rl.evaluation.bench_planners import (
    DEFAULT_MAPS,
    STREET_1024,
    bench_grid,
    make_bench_world,
    plot_planner_times,
    run_planner_benchmark,
)
from hmars_rl.evaluation.bench_task import TASK_MAPS, EpisodeFile, run_task_benchmark
from hmars_rl.guidance.compare import plot_comparison, run_guidance_comparison
from hmars_rl.planning.base import planner_class
from hmars_rl.replicate.report import plot_targets, write_report
from hmars_rl.replicate.verdicts import all_verdicts
from hmars_rl.study.plots import plot_leadership, plot_outcomes
from hmars_rl.study.runner import (
    SIMULATION_LABEL,
    StudyConfig,
    describe_parameters,
    run_study,
)

SECTIONS = ("planners", "task", "guidance", "study")
TITLES = {"planners": "4.1 planning time vs states (bench planners)",
          "task": "4.1 mines within the time window (bench task)",
          "guidance": "4.2 the four descriptive types' load (guide --compare)",
          "study": "4.3 the leader-follower study, conditions 1-3 (study)"}
#: 4.1 time's default maps: bench planners' own, less the 1024 street maps, which do not ship
#: with the package (a fresh clone runs the default as it is).
SHIPPED_TIME_MAPS = tuple(m for m in DEFAULT_MAPS if m not in STREET_1024)
CONFIG_FILE = "replicate_config.json"
EPISODES_FILE = "task_episodes.jsonl"


@dataclasses.dataclass
class ReplicateConfig:
    """``hmars replicate``: the sizes of the four section-4 comparisons (docs/REPLICATE.md)."""

    planner_maps: list[str] = fld(list(SHIPPED_TIME_MAPS), "4.1 time: the maps, of growing size (bench planners' "
                                  "names; the 1024 maps need hmars maps fetch first)")
    time_planners: list[str] = fld(["hmars", "mars", "lhmoa", "greedy"], "4.1 time: the planners timed")
    replans: int = fld(20, "4.1 time: timed replans per map and planner")
    cap_s: float = fld(30.0, "4.1 time: a planner whose replan takes longer is skipped on that map and larger ones")
    task_maps: list[str] = fld(list(TASK_MAPS), "4.1 targets: the maps of the task benchmark")
    task_planners: list[str] = fld(["oracle", "hmars", "mars", "lhmoa", "greedy"],
                                   "4.1 targets: the planners, the oracle first (fractions of its mines)")
    seeds: int = fld(20, "4.1 targets: seeds per map and planner")
    steps: int = fld(200, "4.1 targets: steps per episode, the time window")
    compliance: float = fld(0.9, "4.1 targets: probability a simulated human follows its guidance")
    planner_budget_s: float = fld(1e6, "4.1 targets: a planner whose seeds would take longer than this on a map "
                                       "runs on fewer seeds (reported)")
    guide_map: str = fld("Boston_0_256", "4.2: the map of the guidance comparison")
    guide_episodes: int = fld(20, "4.2: seeded episodes (seeds 0, 1, ...)")
    guide_steps: int = fld(200, "4.2: steps per episode")
    study_map: str = fld("Boston_0_256", "4.3: the study map")
    dyads: int = fld(30, "4.3: simulated participants, each playing conditions 1-3")
    study_steps: int = fld(450, "4.3: steps per round, the time window (x guidance.step_seconds)")
    workers: int = fld(2, "worker processes of the task benchmark and the study (1: in this process)")

    def validate(self) -> None:
        """Raise ConfigError naming the value that is out of range."""
        for name in ("replans", "seeds", "steps", "guide_episodes", "guide_steps", "dyads", "study_steps", "workers"):
            value = getattr(self, name)
            check(isinstance(value, int) and value >= 1, f"{name}: must be >= 1, got {value!r}")
        check(self.cap_s > 0, f"cap_s: must be > 0, got {self.cap_s!r}")
        check(self.planner_budget_s > 0, f"planner_budget_s: must be > 0, got {self.planner_budget_s!r}")
        check(0.0 <= self.compliance <= 1.0, f"compliance: must lie in [0, 1], got {self.compliance!r}")
        for name in ("planner_maps", "time_planners", "task_maps", "task_planners"):
            check(len(getattr(self, name)) >= 1, f"{name}: needs at least one entry")
        check("hmars" in self.time_planners and "mars" in self.time_planners,
              f"time_planners: 4.1 time compares hmars with mars, got {self.time_planners!r}")
        check(self.task_planners[0] == "oracle" and {"hmars", "lhmoa"} <= set(self.task_planners),
              f"task_planners: the oracle first, then at least hmars and lhmoa, got {self.task_planners!r}")
        for name in self.time_planners + self.task_planners:
            planner_class(name)

    def maps(self) -> list[str]:
        """Every map the run needs, each once."""
        return list(dict.fromkeys(self.planner_maps + self.task_maps + [self.guide_map, self.study_map]))


#: ``--quick``: every comparison at a size that finishes in minutes (docs/REPLICATE.md gives the
#: measured time); the intervals are wide, the report says so.
QUICK = {"planner_maps": ["grid9x5", "random32", "random100", "city200", "Boston_0_256"], "replans": 5,
         "cap_s": 10.0, "task_maps": ["random32", "random100"], "task_planners": ["oracle", "hmars", "mars", "lhmoa"],
         "seeds": 5, "steps": 100, "planner_budget_s": 60.0,
         "guide_episodes": 6, "guide_steps": 100, "dyads": 6, "study_steps": 120}


def quick_config() -> ReplicateConfig:
    """The ``--quick`` settings (:data:`QUICK`)."""
    return dataclasses.replace(ReplicateConfig(), **QUICK)


# ------------------------------------------------------------------------------- expected time

#: Seconds of one full replan (2 drones + 2 humans) as ``a + b * states``, measured on this
#: project's 2-core machine at load 1-5 (results/bench_planners.json and
#: results/replicate_streets/planners.json, 2026-12-21; MARS with the compiled sweep).
REPLAN_S: dict[str, tuple[float, float]] = {
    "hmars": (0.005, 6e-9), "mars": (0.0, 1.2e-5), "lhmoa": (0.1, 0.0), "greedy": (0.0, 1.4e-6),
    "lawnmower": (0.001, 2e-7), "random": (0.0005, 0.0), "oracle": (0.02, 0.0),
}
STEP_S = 0.005  # the simulator and the simulated humans, per step
#: Seconds of one step of a task-benchmark episode (plan, simulated humans, simulator) as
#: ``a + b * states``, measured here at load average 5-6 (2026-12-21, MARS with the compiled sweep).
TASK_STEP_S: dict[str, tuple[float, float]] = {
    "hmars": (0.02, 0.0), "mars": (0.02, 1.5e-5), "lhmoa": (0.15, 0.0), "greedy": (0.03, 7e-7),
    "lawnmower": (0.01, 1e-7), "random": (0.005, 0.0), "oracle": (0.015, 0.0),
}
GUIDE_STEP_S = 0.018  # an H-MARS step with the four heatmap types measured (results/replicate_streets, load 3-5)
STUDY_STEP_S = 0.025  # a study step on Boston_0_256, one worker (results/replicate_streets: 184 s, 2 workers)


def _replan_s(planner: str, states: int) -> float:
    a, b = REPLAN_S.get(planner, (0.05, 0.0))
    return a + b * states


def expected_seconds(cfg: ReplicateConfig, states: dict[str, int], done: frozenset = frozenset(),
                     held: frozenset = frozenset()) -> dict[str, float]:
    """Expected seconds of each section still to run (the unit costs above).

    :param states: free cells of every map of ``cfg``.
    :param done: sections already written (0 s).
    :param held: (map, planner, seed) of the task episodes the episodes file holds.
    """
    out = {}
    t = 0.0
    for m in cfg.planner_maps:
        n = states[m]
        t += 1.0 + 2e-6 * n + 30 * (STEP_S + _replan_s("hmars", n))  # grid, hierarchy, warm-up and driving
        for p in cfg.time_planners:
            one = _replan_s(p, n)
            t += one if one > cfg.cap_s else cfg.replans * one
    out["planners"] = t
    t = 0.0
    for m in cfg.task_maps:
        for p in cfg.task_planners:
            a, b = TASK_STEP_S.get(p, (0.05, 0.0))
            episode = cfg.steps * (a + b * states[m])
            seeds = min(cfg.seeds, max(1, int(cfg.planner_budget_s * cfg.workers / episode)))
            t += episode * sum((m, p, s) not in held for s in range(seeds))
    out["task"] = t / cfg.workers
    out["guidance"] = 10.0 + cfg.guide_episodes * cfg.guide_steps * GUIDE_STEP_S + 2e-5 * states[cfg.guide_map]
    # 45 s: the workers' start, each loading the map's hierarchy (the --quick run's first round)
    out["study"] = 45.0 + 3 * cfg.dyads * cfg.study_steps * STUDY_STEP_S / min(cfg.workers, 3 * cfg.dyads)
    return {k: (0.0 if k in done else v) for k, v in out.items()}


def _hours(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.0f} min" if seconds < 5400 else f"{seconds / 3600:.1f} h"


# ------------------------------------------------------------------------------- the run


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: not a section file of hmars replicate ({exc}); delete it to rerun the section") from None


def _write_json(path: Path, payload: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(finite_json(payload), indent=1) + "\n")
    os.replace(tmp, path)  # a kill mid-write leaves the old file or none, never half a section


def _outputs(out: Path, episodes: Path) -> list[Path]:
    """The files a run writes under ``out`` (what ``overwrite`` removes)."""
    files = [out / f"{s}.json" for s in SECTIONS] + [out / CONFIG_FILE, out / "report.md", out / "report.html",
                                                       out / "report.json"]
    files += list(out.glob("*.png"))
    if episodes.parent == out:
        files.append(episodes)
    return files


def refuse_finished(out: Path, overwrite: bool) -> None:
    """ConfigError when ``out`` holds a finished report and ``overwrite`` is not given."""
    if (out / "report.md").exists() and not overwrite:
        raise ConfigError(f"--out: {out} already holds a report (report.md); give --overwrite to run it again, "
                          "or another folder")


def prepare_out(out: Path, settings: dict, episodes: Path, overwrite: bool) -> None:
    """Refuse a finished report (unless ``overwrite``) or a stopped run of other settings; record
    these settings. ``overwrite`` removes what an earlier run wrote there."""
    refuse_finished(out, overwrite)
    if overwrite:
        for f in _outputs(out, episodes):
            f.unlink(missing_ok=True)
    cfg_path = out / CONFIG_FILE
    if cfg_path.exists():
        before = _read_json(cfg_path)
        if before != settings:
            changed = sorted(k for k in set(before) | set(settings) if before.get(k) != settings.get(k))
            raise ConfigError(f"--out: {out} holds a stopped run with other settings ({', '.join(changed)}); "
                              "give the same settings to continue it, --overwrite to start again, or another folder")
    out.mkdir(parents=True, exist_ok=True)
    cfg_path.write_text(json.dumps(settings, indent=1) + "\n")


def _study_config(cfg: ReplicateConfig, base: StudyConfig) -> StudyConfig:
    return dataclasses.replace(base, map=cfg.study_map, dyads=cfg.dyads, steps=cfg.study_steps,
                               workers=cfg.workers, conditions=[1, 2, 3])


def run_section(name: str, cfg: ReplicateConfig, env_config, guidance_config, study_base: StudyConfig,
                episodes: Path, maps_dir: str | None, progress: bool) -> dict:
    """Run one section with its verb's library function; its JSON-ready result."""
    if name == "planners":
        return run_planner_benchmark(maps=cfg.planner_maps, planners=cfg.time_planners, replans=cfg.replans,
                                     cap_s=cfg.cap_s, maps_dir=maps_dir, progress=progress)
    if name == "task":
        return run_task_benchmark(maps=cfg.task_maps, planners=cfg.task_planners, seeds=cfg.seeds, steps=cfg.steps,
                                  compliance=cfg.compliance, workers=cfg.workers,
                                  planner_budget_s=cfg.planner_budget_s, maps_dir=maps_dir, progress=progress,
                                  episodes=episodes)
    if name == "guidance":
        world = make_bench_world(cfg.guide_map, maps_dir)
        return run_guidance_comparison(world, env_config, planner="hmars", episodes=cfg.guide_episodes,
                                       steps=cfg.guide_steps, seed=0, guidance=guidance_config, compliance=1.0,
                                       progress=progress)
    study = _study_config(cfg, study_base)
    result = run_study(study, env_config, guidance_config, maps_dir=maps_dir, progress=progress)
    result["parameters"] = describe_parameters(study, env_config, guidance_config)
    return result


def draw_plots(sections: dict, out: Path) -> dict[str, str]:
    """The pictures of the sections that ran, as files under ``out``; their names by key."""
    plots = {}
    if "planners" in sections:
        plots["planning_time"] = plot_planner_times(sections["planners"], out / "planning_time.png").name
    if "task" in sections:
        plots["targets"] = plot_targets(sections["task"], out / "targets.png").name
    if "guidance" in sections:
        plots["guidance"] = plot_comparison(sections["guidance"], out / "guidance_compare.png").name
    if "study" in sections:
        plots["study_leadership"] = plot_leadership(sections["study"], out / "study_leadership.png").name
        plots["study_outcomes"] = plot_outcomes(sections["study"], out / "study_outcomes.png").name
    return plots


def run_replicate(cfg: ReplicateConfig, env_config, guidance_config, out: str | Path, *,
                  study_base: StudyConfig | None = None, task_episodes: str | Path | None = None,
                  overwrite: bool = False, maps_dir: str | None = None, quick: bool = False,
                  progress: bool = True, say: Callable[[str], None] = print) -> dict:
    """Run (or continue) every section into ``out`` and write the report; returns report.json's content.

    :param study_base: the study settings the run sizes (default: :class:`StudyConfig`'s).
    :param task_episodes: the task benchmark's episodes file (default ``out/task_episodes.jsonl``);
        an existing one is continued.
    :param overwrite: run again into a folder that holds a report (its files are removed first).
    :param quick: only labels the report (``cfg`` holds the sizes).
    :param say: where the expected time and the section lines go.
    """
    cfg.validate()
    study_base = study_base or StudyConfig()
    _study_config(cfg, study_base).validate(guidance_config.step_seconds)
    env_config.validate()
    out = Path(out)
    refuse_finished(out, overwrite)
    states = {m: bench_grid(m, maps_dir)[0].n_free for m in cfg.maps()}  # a missing map fails here, before any work
    episodes = Path(task_episodes) if task_episodes else out / EPISODES_FILE
    settings = {"replicate": to_dict(cfg), "study": to_dict(study_base), "env": to_dict(env_config),
                "guidance": to_dict(guidance_config),
                "task_episodes": EPISODES_FILE if task_episodes is None else str(episodes.resolve())}
    prepare_out(out, settings, episodes, overwrite)
    held = frozenset()
    if episodes.exists():
        held = frozenset(EpisodeFile(episodes, cfg.steps, cfg.compliance).done)
    sections = {s: _read_json(out / f"{s}.json") for s in SECTIONS if (out / f"{s}.json").exists()}
    expected = expected_seconds(cfg, states, frozenset(sections), held)
    resumed = f"; continuing: {', '.join(sections) or 'no section'} done, {len(held)} task episodes held" \
        if sections or held else ""
    left = ", ".join(f"{k} {_hours(v)}" for k, v in expected.items() if v)
    say(f"hmars replicate ({'quick' if quick else 'full'}): " + (
        f"expected about {_hours(sum(expected.values()))} ({left}; from unit costs measured on a 2-core machine "
        f"at load 2-6, slower when it is busier)" if left else "every section done: the report only")
        + resumed)
    wall = {}
    for i, name in enumerate(SECTIONS):
        if name in sections:
            continue
        say(f"[{i + 1}/{len(SECTIONS)}] {TITLES[name]}: expected about {_hours(expected[name])}")
        t0 = time.perf_counter()
        result = run_section(name, cfg, env_config, guidance_config, study_base, episodes, maps_dir, progress)
        wall[name] = time.perf_counter() - t0
        result["replicate_wall_s"] = wall[name]
        _write_json(out / f"{name}.json", result)
        sections[name] = _read_json(out / f"{name}.json")  # the report reads what the file holds
    verdicts = all_verdicts(sections)
    plots = draw_plots(sections, out)
    report = {"label": SIMULATION_LABEL, "quick": quick, "config": to_dict(cfg),
              "expected_s": expected, "wall_s": {s: sections[s].get("replicate_wall_s") for s in SECTIONS},
              "load_average": list(os.getloadavg()), "finished": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
              "files": {s: f"{s}.json" for s in SECTIONS}, "task_episodes": settings["task_episodes"],
              "hypotheses": verdicts, "plots": plots}
    report = finite_json(report)
    write_report(report, sections, out)
    said = ", ".join(f"{v['id']} {v['verdict']}" for v in verdicts)
    say(f"report: {out / 'report.md'} ({said})")
    return report
