"""The MAPPO update alone: seconds per ``update()`` of the default config's team on one rollout
(32 envs x 64 steps), with the KL to the clone in the loss (iteration 1) and after its decay
(iteration ``ppo.kl_decay_iterations + 1``), alternated in one process, median of ``--repeats``.

CPU time of the process (``time.process_time``), which on this noisy machine varies less than
the wall clock; with ``--threads 1`` (the async layout's learner) the two agree. For an A/B of
two commits, alternate processes, and compare ratios within each pair::

    git worktree add /tmp/before COMMIT
    for i in 1 2 3; do
      PYTHONPATH=/tmp/before .venv/bin/python benchmarks/bench_update.py --threads 1
      .venv/bin/python benchmarks/bench_update.py --threads 1
    done
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default=None)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: the config's train.threads)")
    ap.add_argument("--repeats", type=int, default=8)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if args.repeats < 1 or (args.threads is not None and args.threads < 1):
        ap.error(f"--repeats and --threads: need at least 1, got {args.repeats} and {args.threads}")

    import hmars_rl
    from hmars_rl.envs.core import SearchCore

    from hmars_rl.experiment import load_config
    from hmars_rl.policies.team import TeamSpec
    from hmars_rl.trainers.collectors import CollectionJob, make_collector
    from hmars_rl.trainers.config import CollectorConfig
    from hmars_rl.trainers.mappo import MAPPO
    from hmars_rl.policies.checkpoint import build_policy

    exp = load_config(args.config)
    threads = args.threads or exp.train.threads
    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)
    ppo = exp.train.ppo
    ppo.critic_warmup_iterations = 0
    worlds = exp.train.map_pool().worlds(exp.env)
    core = SearchCore(exp.env, worlds, ppo.envs)
    policy = build_policy(TeamSpec.of(core), exp.train.policy, 0)
    col = make_collector(CollectorConfig(), CollectionJob(exp.env, exp.train.map_pool(), ppo.rollout_steps, 0), policy, core)
    trainer = MAPPO(policy, core, ppo, 0)
    rollout = col.collect()
    phases = {"kl_on": 1, "kl_off": ppo.kl_decay_iterations + 1}
    trainer.update(rollout, phases["kl_on"], lambda *a: None)  # warm-up: lazy tables, allocator
    times: dict[str, list[float]] = {k: [] for k in phases}
    for _ in range(args.repeats):
        for name, iteration in phases.items():
            t0 = time.process_time()
            trainer.update(rollout, iteration, lambda *a: None)
            times[name].append(time.process_time() - t0)
    result = {"benchmark": "one MAPPO update, CPU seconds, median", "package": hmars_rl.__file__,
              "threads": threads, "env_steps": rollout.reward.numel(), "repeats": args.repeats,
              **{f"update_s_{k}": statistics.median(v) for k, v in times.items()},
              "when": time.strftime("%Y-%m-%d %H:%M")}
    print(json.dumps(result), flush=True)
    if args.json:
        with open(args.json, "a") as f:  # one line per run: alternated runs gather in one file
            f.write(json.dumps(result) + "\n")


if __name__ == "__main__":
    main()
