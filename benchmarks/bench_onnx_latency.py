"""Decision latency of the exported team through onnxruntime (issue 4, item 4; docs/EXPORT.md).

One decision is what the study simulator runs when every agent decides at once: both region
models (2 drones, 2 humans: a batch of 2 each) and both cell models (a batch of 2 each), on
Boston_0_256 with real observations of the simulator, onnxruntime on one intra-op thread.
Weights are random (the latency does not depend on them). Prints one JSON line; writes
``--json`` (default results/bench_onnx.json). Usage::

    python benchmarks/bench_onnx_latency.py [--map Boston_0_256] [--calls 500] [--json results/bench_onnx.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from hmars_rl.envs.config import EnvConfig, MapConfig
from hmars_rl.envs.core import SearchCore
from hmars_rl.evaluation.bench_planners import make_bench_world
from hmars_rl.export.onnx_export import export_team
from hmars_rl.policies.team import TeamSpec
from hmars_rl.policies.config import PolicyConfig
from hmars_rl.policies.checkpoint import build_policy

TARGET_MS = 2.0


def decision_inputs(core: SearchCore, arrays: dict, groups: dict[str, list[int]]) -> dict[str, dict[str, np.ndarray]]:
    """The feeds of the four models for environment 0 of ``core`` (every agent decides)."""
    obs = core.observe()
    images = torch.cat([obs["global"], obs["regional"]], 2)[0].numpy()
    window, mask = obs["window"][0].numpy(), obs["action_mask"][0].numpy().astype(np.float32)
    feeds = {}
    for group, ids in groups.items():
        feeds[f"{group}_region"] = {"images": images[ids], "pool": arrays["pool"],
                                    "mask": np.repeat(arrays["region_mask"][None], len(ids), 0)}
        feeds[f"{group}_cell"] = {"window": window[ids], "mask": mask[ids]}
    return feeds


def summary(ms: Sequence[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {"median": round(float(np.median(a)), 4), "p95": round(float(np.percentile(a, 95)), 4),
            "min": round(float(a.min()), 4)}


def run(map_name: str, calls: int, warmup: int) -> dict:
    """Export a random team for ``map_name``, then time ``calls`` decisions (after ``warmup``)."""
    torch.set_num_threads(1)
    world = make_bench_world(map_name)
    env = EnvConfig()
    env.map = MapConfig(source="file", name=map_name)
    core = SearchCore(env, [world], 1)
    core.reset(seed=0)
    spec = TeamSpec.of(core)
    policy = build_policy(spec, PolicyConfig(), seed=0)
    with tempfile.TemporaryDirectory() as tmp:
        out = export_team(policy, env, world, tmp, goal_distances=False)
        arrays = dict(np.load(next(iter(out["maps"].values()))))
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        sessions = {name: ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
                    for name, path in out["models"].items()}
    feeds = decision_inputs(core, arrays, {g: spec.agents(g) for g in spec.groups})
    per_model: dict[str, list[float]] = {name: [] for name in sessions}
    total, cells = [], []
    for i in range(warmup + calls):
        t0 = time.perf_counter()
        for name, sess in sessions.items():
            t = time.perf_counter()
            sess.run(None, feeds[name])
            per_model[name].append((time.perf_counter() - t) * 1e3)
        if i >= warmup:
            total.append((time.perf_counter() - t0) * 1e3)
            cells.append(sum(per_model[n][-1] for n in sessions if n.endswith("_cell")))
    return {
        "benchmark": "onnx decision latency",
        "map": map_name, "height": world.grid.shape[0], "width": world.grid.shape[1],
        "regions": world.finest.n_regions, "sizes": out["sizes"],
        "agents": {g: len(spec.agents(g)) for g in spec.groups},
        "calls": calls, "warmup": warmup, "intra_op_threads": 1,
        "decision_ms": summary(total),
        "cells_only_ms": summary(cells),
        "per_model_ms": {n: summary(v[warmup:]) for n, v in per_model.items()},
        "target_ms": TARGET_MS,
        "meets_target": {"median": bool(np.median(total) <= TARGET_MS),
                         "p95": bool(np.percentile(total, 95) <= TARGET_MS)},
        "machine": {"cpus": os.cpu_count(), "load_avg_1m": round(os.getloadavg()[0], 2),
                    "onnxruntime": ort.__version__, "python": platform.python_version(),
                    "processor": platform.processor() or platform.machine()},
    }


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", default="Boston_0_256", help="map name (hmars_rl.evaluation.bench_planners)")
    ap.add_argument("--calls", type=int, default=500, help="timed decisions (>= 200)")
    ap.add_argument("--warmup", type=int, default=20, help="untimed decisions first")
    ap.add_argument("--json", type=Path, default=Path("results/bench_onnx.json"), help="write the results here")
    args = ap.parse_args(argv)
    if args.calls < 200:
        ap.error(f"--calls: need >= 200 for a p95, got {args.calls}")
    result = run(args.map, args.calls, args.warmup)
    print(json.dumps(result))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
