"""Observation throughput, images vs region tokens (issue 28): `python benchmarks/bench_region_tokens.py
--json results/bench_region_tokens.json`.

The setting of `hmars bench env` (:func:`hmars_rl.evaluation.bench_env.bench_config`: 2 drones + 2
humans, sensor radius 3, uniformly random actions, finished episodes reset), on each map and batch
size, env-steps/s of:

- ``step``: the step alone;
- ``step+observe``: plus today's observations (:meth:`SearchCore.observe`: the PMF images of every
  agent, windows, masks, the critics' image state), what the cnn team reads;
- ``step+tokens``: plus the graph team's (:class:`RegionTokens`: the per-region features, which are
  also the critics' state, and every agent's per-region scalars), windows and masks;
- ``step+tokens_all``: as ``step+tokens`` with every agent's full (R, F) tokens materialised (a
  controller builds them for the deciding agents only);
- ``step+images`` and ``step+region_tokens``: the region level's part alone, without the cell
  level's windows and masks (the same in both teams): every agent's images and the image state,
  or the region features and every agent's scalars.

Median over repeats of the wall time of ``n`` consecutive steps (within episodes: the recomputation
of a reset environment's token sums, once per episode, is timed apart as ``refresh_ms_per_env``).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import torch

from hmars_rl.envs.core import SearchCore
from hmars_rl.envs.factory import build_grid, build_world
from hmars_rl.envs.region_tokens import RegionTokens
from hmars_rl.evaluation.bench_env import bench_config


def timed(core: SearchCore, tokens: RegionTokens, actions: torch.Tensor, mode: str) -> float:
    b = torch.arange(core.B).repeat_interleave(core.A)
    a = torch.arange(core.A).repeat(core.B)
    t0 = time.perf_counter()
    for act in actions:
        res = core.step(act)
        done = res.terminated | res.truncated
        if bool(done.any()):
            core.reset(done)
        if mode == "step+observe":
            core.observe()
        elif mode == "step+images":
            pooled = core.pooled_maps()
            core.observe_images(pooled)
            core.state(pooled)
        elif mode == "step+region_tokens":
            tokens.region_features()
            tokens.agent_scalars(b, a)
        elif mode in ("step+tokens", "step+tokens_all"):
            region = tokens.region_features()
            if mode == "step+tokens":
                tokens.agent_scalars(b, a)
            else:
                tokens.actor_tokens(b, a, region)
            core.observe_windows()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", nargs="+", default=["Boston_0_256"])
    ap.add_argument("--batch-sizes", nargs="+", type=int, default=[64, 256])
    ap.add_argument("--steps", type=int, default=20, help="observed steps per repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--modes", nargs="+", default=["step", "step+observe", "step+tokens", "step+tokens_all"])
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    ap.add_argument("--patch", type=int, default=8, help="the tokens' patch side P (policy.region_patch)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    rows = []
    for m in args.maps:
        cfg = bench_config(m, None)
        world = build_world(build_grid(cfg.map), cfg.hierarchy)
        for bs in args.batch_sizes:
            core = SearchCore(cfg, [world], bs)
            core.reset(seed=0)
            tokens = RegionTokens(core, args.patch)
            core.goal_distance_table()  # built once per core, outside the timing
            gen = torch.Generator().manual_seed(0)
            actions = torch.randint(0, core.n_actions, (args.steps, bs, core.A), generator=gen)
            row = {"map": m, "batch_size": bs, "regions": core.max_regions, "patch": args.patch, "agents": core.A,
                   "steps": args.steps,
                   "repeats": args.repeats}
            for mode in args.modes:
                timed(core, tokens, actions[:1], mode)  # warm-up (and the tokens' recomputation after other modes)
                med = statistics.median(timed(core, tokens, actions, mode) for _ in range(args.repeats))
                row[mode] = {"env_steps_per_s": round(bs * args.steps / med, 1),
                             "ms_per_batched_step": round(1000 * med / args.steps, 2)}
                print(f"{m} B={bs} R={core.max_regions} {mode:>16}: {row[mode]['env_steps_per_s']:>10,.0f} env-steps/s",
                      flush=True)
            # A reset environment's sums are recomputed from its cells, once per episode.
            t0 = time.perf_counter()
            tokens.refresh(torch.arange(bs))
            row["refresh_ms_per_env"] = round(1000 * (time.perf_counter() - t0) / bs, 3)
            row["episode_steps"] = cfg.max_steps
            for new, old in (("step+tokens", "step+observe"), ("step+region_tokens", "step+images")):
                if new in row and old in row:
                    row[f"{new} / {old}"] = round(row[new]["env_steps_per_s"] / row[old]["env_steps_per_s"], 1)
            rows.append(row)
    out = {"benchmark": "observation throughput, images vs region tokens",
           "machine": {"cpus": torch.get_num_threads(), "torch": torch.__version__,
                       "python": platform.python_version(), "processor": platform.processor() or platform.machine()},
           "rows": rows}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
