"""Training throughput of MAPPO end to end (rollout + update), env-steps per second, per collector backend.

An env-step is one step of one environment (all its agents act). Measured on the default
config's team and maps, from a freshly initialised team (imitation skipped: its cost is the
teacher's, reported by ``hmars train`` as ``timers/teacher_s``), for each backend layout
given (``backend:collectors:sync|async``). The first iteration of each is a warm-up (lazy
tables, worker start-up) and is not timed. Prints and writes JSON:

    .venv/bin/python benchmarks/bench_train.py --iterations 6 --flops \\
        --layouts direct:1:sync process:2:sync process:2:async ray:2:sync ray:2:async --json results/bench_train.json

``--flops`` bounds the throughput from below the network arithmetic: one more in-process
iteration under ``torch.profiler`` counts the floating-point operations of the rollout and of
the update (the profiler counts forward convolutions and every matrix product; a convolution's
backward is counted as twice its forward, for the input and the weight gradients), and a
2048 x 2048 matrix product measures the machine's best rate at the same thread count. The
ceiling is the env-steps/s of an iteration that did nothing but that arithmetic at that rate.

``--autocast-update`` runs each update under ``torch.autocast("cpu", torch.bfloat16)``: convolutions
and matrix products in bfloat16 (this machine's CPU has AMX-BF16). It measures speed only: the
training code does not use it, and whether a team trained so learns as well is not measured here.

``--threads 1 --layouts process:1:async`` is the fastest layout on this 2-core machine: the learner's
update on one core while one worker collects the next rollout on the other (one update old;
"Collection backends" in docs/BENCHMARKS.md).

``--from-iteration 60`` times the iterations after the KL's decay (the default's last quarter), in
which the teacher's logits are computed for the logged KL's one minibatch only.

``--envs 32 64 128`` times each layout at each number of environments per rollout
(``train.ppo.envs``; by default the config's): the rollout's networks see larger batches and the
region update's sample cap (``ppo.region_samples``) is shared by more env-steps.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import torch


def parse_layout(text: str) -> tuple[str, int, bool]:
    backend, n, mode = text.split(":")
    if mode not in ("sync", "async"):
        raise SystemExit(f"layout {text!r}: the third part must be sync or async")
    return backend, int(n), mode == "sync"


def count_flops(trainer, col, iteration: int) -> dict:
    """GFLOP of one rollout and one update of ``trainer`` (see the module docstring)."""
    from torch.profiler import ProfilerActivity, profile

    def gflop(prof, backward: bool) -> float:
        events = prof.key_averages()
        conv = sum(e.flops for e in events if e.key == "aten::conv2d")
        return (sum(e.flops for e in events) + (2 * conv if backward else 0)) / 1e9

    with profile(activities=[ProfilerActivity.CPU], with_flops=True) as prof:
        ro = col.collect()
    rollout = gflop(prof, backward=False)  # the rollout runs under no_grad
    with profile(activities=[ProfilerActivity.CPU], with_flops=True) as prof:
        trainer.update(ro, iteration, lambda *a: None)
    return {"rollout_gflop": rollout, "update_gflop": gflop(prof, backward=True)}


def bfloat16_update(update):
    """``update`` run under CPU bfloat16 autocast."""
    def run(*args, **kwargs):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return update(*args, **kwargs)
    return run


def matmul_gflops(side: int = 2048, repeats: int = 10) -> float:
    """The median rate of a float32 ``side x side`` matrix product, GFLOP/s."""
    gen = torch.Generator().manual_seed(0)
    a, b = torch.rand(side, side, generator=gen), torch.rand(side, side, generator=gen)
    a @ b
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t)
    return 2 * side ** 3 / statistics.median(times) / 1e9


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=None)
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--layouts", nargs="+", default=["direct:1:sync"], help="backend:collectors:sync|async")
    ap.add_argument("--json", default=None)
    ap.add_argument("--flops", action="store_true", help="also count the arithmetic of an iteration (direct layouts)")
    ap.add_argument("--autocast-update", action="store_true",
                    help="run each update under bfloat16 autocast (a speed probe; see the module docstring)")
    ap.add_argument("--threads", type=int, default=None,
                    help="the learner's torch threads (default: the config's train.threads); with one, "
                         "process:1:async puts the update and the rollout on a core each")
    ap.add_argument("--from-iteration", type=int, default=0, metavar="N",
                    help="number the timed iterations from N: past train.ppo.kl_decay_iterations (60) the KL's "
                         "weight is 0 and the teacher's logits are computed for one minibatch only")
    ap.add_argument("--envs", type=int, nargs="+", default=None,
                    help="environments per rollout to time each layout at (default: the config's train.ppo.envs)")
    args = ap.parse_args()
    if args.from_iteration < 0:
        ap.error(f"--from-iteration: need at least 0, got {args.from_iteration}")
    if args.envs and min(args.envs) < 1:
        ap.error(f"--envs: need positive counts, got {args.envs}")

    from hmars_rl.envs.core import SearchCore

    from hmars_rl.experiment import load_config
    from hmars_rl.policies.team import TeamSpec
    from hmars_rl.trainers.collectors import CollectionJob, make_collector
    from hmars_rl.trainers.config import CollectorConfig
    from hmars_rl.trainers.mappo import MAPPO
    from hmars_rl.policies.checkpoint import build_policy

    exp = load_config(args.config)
    if args.threads is not None:
        if args.threads < 1:
            ap.error(f"--threads: need at least 1, got {args.threads}")
        exp.train.threads = args.threads
    torch.set_num_threads(exp.train.threads)
    torch.set_flush_denormal(True)
    worlds = exp.train.map_pool().worlds(exp.env)
    ppo = exp.train.ppo
    ppo.critic_warmup_iterations = 0  # time the full update from the first iteration
    rows = []
    for n_envs, layout in [(e, lay) for e in (args.envs or [ppo.envs]) for lay in args.layouts]:
        ppo.envs = n_envs
        backend, n, sync = parse_layout(layout)
        core = SearchCore(exp.env, worlds, ppo.envs)
        policy = build_policy(TeamSpec.of(core), exp.train.policy, 0)
        col = make_collector(CollectorConfig(backend=backend, num_collectors=n, sync=sync),
                             CollectionJob(exp.env, exp.train.map_pool(), ppo.rollout_steps, 0), policy, core)
        trainer = MAPPO(policy, core, ppo, 0)
        if args.autocast_update:
            trainer.update = bfloat16_update(trainer.update)
        logs: dict = {}
        sps, roll, upd = [], [], []
        flops: dict = {}
        try:
            for it in range(args.iterations):
                t0 = time.perf_counter()
                ro = col.collect()
                t1 = time.perf_counter()
                trainer.update(ro, args.from_iteration + it, lambda k, v, i: logs.__setitem__(k, v))
                t2 = time.perf_counter()
                if it == 0:
                    continue
                sps.append(ro.reward.numel() / (t2 - t0))
                roll.append(t1 - t0)
                upd.append(t2 - t1)
            if args.flops and backend == "direct":
                flops = count_flops(trainer, col, args.iterations)
        finally:
            col.shutdown()
        frames = ppo.envs * ppo.rollout_steps
        if flops:
            peak = matmul_gflops()
            flops.update(matmul_gflops=peak, achieved_update_gflops=flops["update_gflop"] / statistics.median(upd),
                         sps_ceiling=frames / ((flops["rollout_gflop"] + flops["update_gflop"]) / peak))
        rows.append({"layout": layout, "backend": backend, "collectors": n, "sync": sync, "envs": ppo.envs,
                     "from_iteration": args.from_iteration, "kl_weight": trainer.kl_weight(args.from_iteration),
                     "rollout_steps": ppo.rollout_steps, "epochs": ppo.epochs,
                     "autocast_update": args.autocast_update, "env_steps_per_iteration": frames,
                     "sps_median": statistics.median(sps), "rollout_wait_s_median": statistics.median(roll),
                     "update_s_median": statistics.median(upd), "iterations_timed": len(sps), **flops})
        print(json.dumps(rows[-1]), flush=True)
    result = {"benchmark": "MAPPO training throughput, env-steps/s end to end, per collector backend",
              "threads": exp.train.threads, "cpus": os.cpu_count(), "loadavg_1min_at_end": os.getloadavg()[0],
              "rows": rows, "when": time.strftime("%Y-%m-%d %H:%M")}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
