"""Targets found (and defused) within a time budget, per planner and map (paper 4.1).

Every (map, planner, seed) plays one episode of ``steps`` steps in the interaction loop with
simulated humans who follow their guidance with probability ``compliance``. Reported per map
and planner: mean and 95% CI (Student t over seeds) of mines confirmed and defused, and each as
a fraction of the oracle's on the same seeds (mean of per-seed ratios). A planner whose
estimated total time exceeds ``planner_budget_s`` on a map runs on fewer seeds, reported so.
Episodes run in worker processes, one torch thread each.
"""

from __future__ import annotations

import concurrent.futures as cf
import time
from typing import Optional, Sequence

import numpy as np

from hmars_rl.envs.config import EnvConfig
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


def run_task_benchmark(*, maps: Sequence[str] = TASK_MAPS, planners: Sequence[str] = TASK_PLANNERS,
                       seeds: int = 20, steps: int = 200, compliance: float = 0.9, workers: int = 2,
                       planner_budget_s: float = 900.0, maps_dir: Optional[str] = None,
                       params: Optional[dict] = None, progress: bool = True) -> dict:
    """Run the task benchmark; returns the episodes and the per-(map, planner) summary."""
    from tqdm import tqdm

    params = params or {}
    episodes, reduced = [], {}
    with cf.ProcessPoolExecutor(max_workers=workers) as pool:
        for name in maps:
            for planner in planners:
                # Probe one seed first: its time decides how many seeds fit the budget.
                first = pool.submit(_episode, (name, planner, 0, steps, compliance, maps_dir, params)).result()
                episodes.append(first)
                n = seeds
                if first["seconds"] * seeds / workers > planner_budget_s:
                    n = max(1, int(planner_budget_s * workers / first["seconds"]))
                    reduced[f"{name}/{planner}"] = (f"{n} of {seeds} seeds: one episode took {first['seconds']:.0f} s, "
                                                    f"budget {planner_budget_s:.0f} s per planner and map")
                jobs = [(name, planner, s, steps, compliance, maps_dir, params) for s in range(1, n)]
                for ep in tqdm(pool.map(_episode, jobs), total=len(jobs), desc=f"{name}/{planner}",
                               disable=not progress):
                    episodes.append(ep)
    return {"benchmark": "targets found within a time budget", "steps": steps, "compliance": compliance,
            "seeds": seeds, "reduced": reduced, "rows": summarise(episodes), "episodes": episodes}
