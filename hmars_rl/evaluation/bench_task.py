"""Targets found (and defused) within a time budget, per planner and map (paper 4.1).

Every (map, planner, seed) plays one episode of ``steps`` steps in the interaction loop with
simulated humans who follow their guidance with probability ``compliance``. Reported per map
and planner: mean and 95% CI (Student t over seeds) of mines confirmed and defused, and each as
a fraction of the oracle's on the same seeds (mean of per-seed ratios). A planner whose
estimated total time exceeds ``planner_budget_s`` on a map runs on fewer seeds, reported so.
Episodes run in worker processes, one torch thread each.

Resumable (``episodes``, :class:`EpisodeFile`): every finished episode is appended to a JSONL
file as one line, flushed to disk; a rerun with the same file reads it, skips the (map,
planner, seed) it holds and summarises old and new together, so a run of hours survives being
stopped. Seeds run seed-major (seed 1 of every map and planner, then seed 2, ...), so a stopped
run leaves the same seeds on every map. A file written with other ``steps`` or ``compliance``
is refused; a last line cut off by a kill is dropped.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import os
import time
from pathlib import Path
from collections.abc import Sequence
from typing import Optional

import numpy as np

from hmars_rl.envs.config import EnvConfig
from hmars_rl.errors import ConfigError
from hmars_rl.evaluation.bench_planners import make_bench_world
from hmars_rl.rollout.episode import make_episode, run_episode
from hmars_rl.stats import mean_ci

TASK_MAPS = ("random100", "Boston_0_256", "Paris_1_256")
TASK_PLANNERS = ("oracle", "hmars", "mars", "lhmoa", "greedy", "lawnmower", "random")


def _episode(args: tuple) -> dict:
    """One episode in a worker: (map, planner, seed, steps, compliance, maps_dir, params)."""
    import torch

    torch.set_num_threads(1)
    name, planner_name, seed, steps, compliance, maps_dir, params = args
    world = _WORLDS.get(name) or _WORLDS.setdefault(name, make_bench_world(name, maps_dir))
    ep = make_episode(EnvConfig(), planner_name, world=world, seed=seed, max_steps=steps,
                      planner_params=params.get(planner_name, {}), compliance=compliance, human_seed=seed * 7)
    t0 = time.perf_counter()
    log = run_episode(ep.core, ep.planner, humans=ep.humans, seed=seed, max_steps=steps)
    return {"map": name, "planner": planner_name, "seed": seed, "seconds": time.perf_counter() - t0, **log.summary()}


_WORLDS: dict = {}


def summarise(episodes: list[dict]) -> list[dict]:
    """Per (map, planner): means with CIs, and fractions of the oracle on the same seeds."""
    rows = []
    oracle = {(e["map"], e["seed"]): e for e in episodes if e["planner"] == "oracle"}
    for key in sorted({(e["map"], e["planner"]) for e in episodes}):
        eps = [e for e in episodes if (e["map"], e["planner"]) == key]
        row = {"map": key[0], "planner": key[1], "seeds": len(eps),
               "replan_ms_median": float(np.median([e["replan_ms_median"] for e in eps]))}
        for metric in ("confirmed", "defused"):
            m, lo, hi = mean_ci([e[metric] for e in eps])
            row[metric] = {"mean": m, "ci95": [lo, hi]}
            ratios = [e[metric] / oracle[(e["map"], e["seed"])][metric] for e in eps
                      if (e["map"], e["seed"]) in oracle and oracle[(e["map"], e["seed"])][metric] > 0]
            if ratios:
                m, lo, hi = mean_ci(ratios)
                row[f"{metric}_vs_oracle"] = {"mean": m, "ci95": [lo, hi], "seeds": len(ratios)}
        rows.append(row)
    return rows


def _finished(pool: cf.Executor | None, jobs: list[tuple]):
    """Each job's episode as it finishes. Without a pool (one worker) a job starts only once the
    one before it has been taken (and so recorded): a run stopped after hours keeps every episode
    it finished, where submitting them all first would keep none."""
    if pool is None:
        yield from map(_episode, jobs)
        return
    for fut in cf.as_completed([pool.submit(_episode, job) for job in jobs]):
        yield fut.result()


def _key(ep: dict) -> tuple[str, str, int]:
    return ep["map"], ep["planner"], int(ep["seed"])


class EpisodeFile:
    """The episodes of a resumable run: one JSON line each, appended and flushed as they finish.

    :param path: the JSONL file (created with its folders when missing).
    :param steps: the run's steps per episode; a file holding another value is refused.
    :param compliance: the run's human compliance; likewise.
    :raises ConfigError: a line that is not an episode of this setting, or an unreadable file.
    """

    def __init__(self, path: str | Path, steps: int, compliance: float):
        self.path = Path(path)
        self.episodes: list[dict] = []
        if self.path.exists():
            text = self.path.read_text()
            lines = text.split("\n")
            if lines and lines[-1] and not text.endswith("\n"):
                # A kill during a write leaves a cut last line: that episode runs again.
                self.path.write_text("\n".join(lines[:-1]) + ("\n" if len(lines) > 1 else ""))
                lines = lines[:-1]
            for i, line in enumerate(x for x in lines if x.strip()):
                try:
                    ep = json.loads(line)
                    key = (ep["map"], ep["planner"], int(ep["seed"]), int(ep["steps_asked"]), float(ep["compliance"]))
                except (ValueError, KeyError, TypeError):
                    raise ConfigError(f"{self.path}: line {i + 1} is not an episode of hmars bench task") from None
                if key[3:] != (steps, compliance):
                    raise ConfigError(f"{self.path}: holds episodes of steps {key[3]}, compliance {key[4]:g}; this run "
                                      f"asks steps {steps}, compliance {compliance:g} (use another --episodes file)")
                self.episodes.append(ep)
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.touch()
        self.done = {_key(e): e for e in self.episodes}

    def add(self, episode: dict) -> None:
        """Append one finished episode (a line, flushed and synced before returning)."""
        with open(self.path, "a") as f:
            f.write(json.dumps(episode) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.episodes.append(episode)
        self.done[_key(episode)] = episode


def run_task_benchmark(*, maps: Sequence[str] = TASK_MAPS, planners: Sequence[str] = TASK_PLANNERS,
                       seeds: int = 20, steps: int = 200, compliance: float = 0.9, workers: int = 2,
                       planner_budget_s: float = 900.0, maps_dir: Optional[str] = None,
                       params: Optional[dict] = None, progress: bool = True,
                       episodes: Optional[str | Path] = None) -> dict:
    """Run the task benchmark; returns the episodes and the per-(map, planner) summary.

    :param episodes: a JSONL file to resume from and append to (module docstring); None: in memory.
    """
    from tqdm import tqdm

    params = params or {}
    log = EpisodeFile(episodes, steps, compliance) if episodes else None
    done = dict(log.done) if log else {}
    new: list[dict] = []
    reduced = {}

    def record(ep: dict) -> None:
        ep = {**ep, "steps_asked": steps, "compliance": compliance}
        if log:
            log.add(ep)
        done[_key(ep)] = ep
        new.append(ep)

    pairs = [(name, planner) for name in maps for planner in planners]
    with cf.ProcessPoolExecutor(max_workers=workers) if workers > 1 else contextlib.nullcontext() as pool:
        # Probe one seed of each first: its time decides how many seeds fit the budget.
        probes = [(name, planner, 0, steps, compliance, maps_dir, params) for name, planner in pairs
                  if (name, planner, 0) not in done]
        for ep in _finished(pool, probes):
            record(ep)
        counts = {}
        for name, planner in pairs:
            first = done[(name, planner, 0)]
            n = seeds
            if first["seconds"] * seeds / workers > planner_budget_s:
                n = max(1, int(planner_budget_s * workers / first["seconds"]))
                reduced[f"{name}/{planner}"] = (f"{n} of {seeds} seeds: one episode took {first['seconds']:.0f} s, "
                                                f"budget {planner_budget_s:.0f} s per planner and map")
            counts[(name, planner)] = n
        jobs = [(name, planner, s, steps, compliance, maps_dir, params) for s in range(1, seeds)
                for name, planner in pairs if s < counts[(name, planner)] and (name, planner, s) not in done]
        for ep in tqdm(_finished(pool, jobs), total=len(jobs), desc="task episodes", disable=not progress):
            record(ep)
    ran = {_key(e) for e in new}
    kept = sorted((e for (name, planner, s), e in done.items()
                   if (name, planner) in counts and s < counts[(name, planner)]),
                  key=lambda e: (e["map"], e["planner"], e["seed"]))
    return {"benchmark": "targets found within a time budget", "steps": steps, "compliance": compliance,
            "seeds": seeds, "reduced": reduced, "resumed": sum(_key(e) not in ran for e in kept),
            "rows": summarise(kept), "episodes": kept}
