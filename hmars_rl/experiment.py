"""The experiment: the top-level config of the ``hmars`` command (one section per entry point),
and the jobs that span layers: training followed by the held-out evaluation, and seed sweeps."""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any, Callable, Optional

from hmars_rl.config import check, fld, from_dict, load_yaml
from hmars_rl.envs.config import EnvConfig
from hmars_rl.errors import ConfigError
from hmars_rl.evaluation.evaluate import evaluate, format_seeds_table, format_table
from hmars_rl.guidance.config import GuidanceConfig
from hmars_rl.policies.checkpoint import load_checkpoint
from hmars_rl.study.runner import StudyConfig
from hmars_rl.trainers.callbacks import Callback
from hmars_rl.trainers.collectors import ensure_ray
from hmars_rl.trainers.config import TrainConfig
from hmars_rl.trainers.trainer import RunOptions, Trainer

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "default.yaml"


@dataclasses.dataclass
class DemoConfig:
    """``hmars demo``: build the map, partition it, run a short batched simulation, draw it."""

    batch_size: int = fld(16, "environments simulated side by side")
    steps: int = fld(100, "steps simulated")
    out: str = fld("out/demo", "folder for the pictures and the summary JSON")

    def validate(self) -> None:
        check(self.batch_size >= 1, f"batch_size: must be >= 1, got {self.batch_size}")
        check(self.steps >= 1, f"steps: must be >= 1, got {self.steps}")


@dataclasses.dataclass
class ExperimentConfig:
    """Everything ``hmars`` reads from a YAML config."""

    env: EnvConfig = fld(EnvConfig(), "the search simulator")
    demo: DemoConfig = fld(DemoConfig(), "the demo job")
    train: TrainConfig = fld(TrainConfig(), "the training job (hmars train)")
    guidance: GuidanceConfig = fld(GuidanceConfig(), "guidance streams for the humans (hmars guide)")
    study: StudyConfig = fld(StudyConfig(), "the leader-follower study of paper 4.3.2 (hmars study)")


def load_config(path: Optional[str | Path] = None) -> ExperimentConfig:
    """The config at ``path``, or the embedded default ``configs/default.yaml``."""
    return load_yaml(ExperimentConfig, path or DEFAULT_CONFIG) if (path or DEFAULT_CONFIG.is_file()) \
        else from_dict(ExperimentConfig, {})


_PER_SEED = ("seed", "name", "runs_dir")  # the fields seed_run changes


def why_not_seeds(paths: list[str | Path]) -> Optional[str]:
    """Why the checkpoints are not the seeds of one run config, or None when they are: the same
    config but for :func:`seed_run`'s fields, distinct ``train.seed`` and the same phase and
    iteration. Only then is a mean across them, with its interval over seeds, meaningful."""
    loaded = [load_checkpoint(p) for p in paths]

    def shared(payload: dict) -> dict:
        cfg = copy.deepcopy(payload["config"])
        for k in _PER_SEED:
            cfg["train"].pop(k, None)
        return cfg

    def stage(payload: dict) -> tuple:
        return payload["counters"]["phase"], payload["counters"]["iteration"]

    first = loaded[0]
    for path, payload in zip(paths[1:], loaded[1:]):
        if shared(payload) != shared(first):
            differ = sorted(_differences(shared(first), shared(payload)))
            return f"{path} differs from {paths[0]} in {', '.join(differ[:4])}"
        if stage(payload) != stage(first):
            return f"{path} is at {stage(payload)}, {paths[0]} at {stage(first)} (phase, iteration)"
    seeds = [payload["config"]["train"]["seed"] for payload in loaded]
    if len(set(seeds)) != len(seeds):
        return f"train.seed repeats among the checkpoints: {seeds}"
    return None


def _differences(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted paths where two nested dicts differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in set(a) | set(b) for d in _differences(a.get(k), b.get(k), f"{prefix}{k}.")]
    return [] if a == b else [prefix.rstrip(".") or "the config"]


class HeldOutEvaluation(Callback):
    """At the end of a run that was not interrupted, evaluate its newest checkpoint on
    ``train.eval.maps`` held-out maps (none: skipped), write ``eval.json`` to the run folder, print
    the table and add the summary to the run's result as ``eval``."""

    def __init__(self, progress: bool = True, say: Callable[[str], None] = print):
        self.progress, self.say = progress, say

    def on_end(self, trainer, result):
        ev = trainer.train.eval
        if result["interrupted"] or ev.maps == 0:
            return
        t0 = time.perf_counter()
        report = evaluate(trainer.env, result["checkpoint"], n_maps=ev.maps, heldout_seed=ev.heldout_seed,
                          steps=ev.steps, workers=trainer.train.teacher.workers, progress=self.progress)
        report["eval_s"] = time.perf_counter() - t0
        report["checkpoint"] = result["checkpoint"]
        Path(result["run"], "eval.json").write_text(json.dumps(report, indent=1))
        self.say(format_table(report["summary"]))
        result["eval"] = report["summary"]


def train_and_evaluate(exp, options: RunOptions = RunOptions(), say: Callable[[str], None] = print) -> dict:
    """``hmars train``: train, then evaluate on the held-out maps and print the table."""
    return Trainer(exp, callbacks=[HeldOutEvaluation(options.progress, say)], options=options, say=say).run()


def seed_run(exp, seed: int):
    """The experiment of one seed of a sweep: ``train.seed = seed``, run ``<name>_seed<seed>``."""
    out = copy.deepcopy(exp)
    out.train.seed = seed
    out.train.name = f"{exp.train.name}_seed{seed}"
    out.train.runs_dir = str(Path(exp.train.runs_dir).resolve())  # a Ray worker may run in another folder
    return out


def _train_in_ray_task(exp, options: RunOptions) -> dict:
    """One seed's whole training as a Ray task: the learner and its collector in the task's process."""
    t0 = time.time()
    result = Trainer(exp, options=dataclasses.replace(options, progress=False), say=lambda m: None).run()
    return result | {"pid": os.getpid(), "started": t0, "ended": time.time()}


def train_seeds(exp, seeds: list[int], options: RunOptions = RunOptions(), say: Callable[[str], None] = print) -> dict:
    """``hmars train --seeds 0,1,2``: one run per seed, then one evaluation of every final
    checkpoint on the same held-out maps, aggregated across seeds (mean and 95% CI over seeds).

    Locally the seeds run in turn, each with the configured collectors. With
    ``train.collector.backend: ray`` each seed is one Ray task of ``train.threads`` CPUs that
    collects in its own process (``direct``): seeds are what is spread over the cluster, and
    a task never waits for actors that the other tasks' CPUs keep from starting.
    """
    if len(set(seeds)) != len(seeds) or not seeds:
        raise ConfigError(f"--seeds: need distinct seeds, got {seeds}")
    runs = [seed_run(exp, s) for s in seeds]
    col = exp.train.collector
    if col.backend == "ray":
        ray = ensure_ray(col.ray_address, max(os.cpu_count() or 1, len(seeds) * exp.train.threads))
        for r in runs:
            r.train.collector = dataclasses.replace(r.train.collector, backend="direct", num_collectors=1, sync=True)
        task = ray.remote(num_cpus=exp.train.threads)(_train_in_ray_task)
        say(f"training {len(seeds)} seeds as Ray tasks")
        results = ray.get([task.remote(r, options) for r in runs])
    else:
        results = []
        for r in runs:
            say(f"seed {r.train.seed}: runs/{r.train.name}")
            results.append(Trainer(r, options=options, say=say).run())
    out: dict[str, Any] = {"seeds": seeds, "runs": [r["run"] for r in results],
                           "checkpoints": [r["checkpoint"] for r in results],
                           "tasks": [{k: r[k] for k in ("pid", "started", "ended")} for r in results if "pid" in r],
                           "exit_code": max(r["exit_code"] for r in results)}
    if exp.train.eval.maps == 0 or any(r["interrupted"] for r in results):
        return out
    ev = exp.train.eval
    report = evaluate(exp.env, out["checkpoints"], n_maps=ev.maps, heldout_seed=ev.heldout_seed, steps=ev.steps,
                      workers=exp.train.teacher.workers, progress=options.progress)
    path = Path(exp.train.runs_dir) / f"{exp.train.name}_seeds.json"
    path.write_text(json.dumps({k: v for k, v in report.items() if k != "episodes"} | {"seeds": seeds}, indent=1))
    say(format_table(report["summary"]))
    say(format_seeds_table(report["per_seed"], report["across_seeds"]))
    out["eval"] = report["across_seeds"]
    out["eval_json"] = str(path)
    return out
