"""MARS's replan on a fixed belief, compiled value-iteration sweep against numpy's:
`python benchmarks/bench_mars.py --json results/bench_mars.json`.

The belief is the one of ``hmars bench planners`` (an episode driven by H-MARS with compliant
simulated humans, ``--warmup`` steps on the map, seed 0); on it MARS plans ``--replans`` times
with each sweep, alternated (compiled, numpy, compiled, ...), process CPU time and wall time per
replan. Every decision of one sweep must equal the other's (action, target, path, values and
alternatives to 1e-9; in practice bit for bit), else the script exits 1. Also profiled: the share
of the replan spent in value iteration, per sweep.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.core import SearchCore
from hmars_rl.envs.view import planner_view
from hmars_rl.evaluation.bench_planners import make_bench_world
from hmars_rl.humans.follower import FollowerHuman
from hmars_rl.planning import make_planner, mars, valueiter


def fixed_view(name: str, warmup: int):
    world = make_bench_world(name)
    cfg = EnvConfig()
    cfg.targets.n_targets = 8
    cfg.max_steps = warmup + 2
    core = SearchCore(cfg, [world], 1)
    core.reset(seed=0)
    view = planner_view(core, 0)
    driver = make_planner("hmars", cfg)
    humans = {i: FollowerHuman(1.0, seed=i) for i, g in enumerate(core.agent_group) if g == "humans"}
    for _ in range(warmup):
        d = driver.plan(view)
        acts = np.array([humans[i].act(view, i, d[n], cfg) if i in humans else d[n].action
                         for i, n in enumerate(view.agent_names)])
        core.step(torch.from_numpy(acts)[None])
    return cfg, view


def flat(decisions) -> list:
    out = []
    for name in sorted(decisions):
        d = dataclasses.asdict(decisions[name])
        out.append({k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()})
    return out


def same(a, b, tol: float = 1e-9) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k], tol) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same(x, y, tol) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return abs(float(a) - float(b)) <= tol * max(1.0, abs(float(a)))
    return a == b


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", default="Boston_0_256")
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--replans", type=int, default=5)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg, view = fixed_view(args.map, args.warmup)
    planner = make_planner("mars", cfg)
    vi_time = [0.0]
    real_vi = mars.value_iteration

    def timed_vi(*a, **k):
        t0 = time.process_time()
        try:
            return real_vi(*a, **k)
        finally:
            vi_time[0] += time.process_time() - t0

    mars.value_iteration = timed_vi
    planner.plan(view)  # compiles the kernel (or loads it from numba's cache), warms the caches
    runs: dict[str, dict[str, list[float]]] = {k: {"cpu_s": [], "wall_s": [], "vi_cpu_s": []} for k in ("compiled", "numpy")}
    decisions = {}
    for _ in range(args.replans):
        for kind in ("compiled", "numpy"):
            valueiter.COMPILED = kind == "compiled"
            vi_time[0] = 0.0
            c0, w0 = time.process_time(), time.perf_counter()
            d = planner.plan(view)
            runs[kind]["cpu_s"].append(time.process_time() - c0)
            runs[kind]["wall_s"].append(time.perf_counter() - w0)
            runs[kind]["vi_cpu_s"].append(vi_time[0])
            decisions.setdefault(kind, flat(d))
    equal = decisions["compiled"] == decisions["numpy"]
    close = same(decisions["compiled"], decisions["numpy"])
    med = {k: {m: statistics.median(v) for m, v in r.items()} for k, r in runs.items()}
    result = {"benchmark": "MARS replan on a fixed belief, compiled sweep vs numpy", "map": args.map,
              "states": int(view.world.grid.n_free) if hasattr(view, "world") else None, "warmup": args.warmup,
              "replans": args.replans, "load_average": list(os.getloadavg()), "bit_equal": equal,
              "equal_to_1e-9": close, "median": med,
              "cpu_ratio": med["numpy"]["cpu_s"] / med["compiled"]["cpu_s"],
              "wall_ratio": med["numpy"]["wall_s"] / med["compiled"]["wall_s"],
              "vi_share": {k: med[k]["vi_cpu_s"] / med[k]["cpu_s"] for k in med}, "runs": runs}
    print(json.dumps({k: v for k, v in result.items() if k != "runs"}, indent=1))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0 if close else 1


if __name__ == "__main__":
    raise SystemExit(main())
