"""The rollout alone: seconds per ``collect()`` of the default config's team (32 envs x 64 steps,
direct collection, no update in between), median of ``--repeats`` after one warm-up. For an
A/B of two commits on a noisy machine, alternate them::

    git worktree add /tmp/before 925c337
    for i in 1 2 3; do
      PYTHONPATH=/tmp/before .venv/bin/python benchmarks/bench_rollout.py
      .venv/bin/python benchmarks/bench_rollout.py
    done

``--profile N`` instead runs three rollouts under cProfile and prints the N functions with the
most time of their own (what located the pooling cost of 2026-12-17).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=None)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--profile", type=int, default=0, metavar="N", help="print cProfile's top N functions instead")
    args = ap.parse_args()

    import hmars_rl
    from hmars_rl.envs.core import SearchCore

    from hmars_rl.experiment import load_config
    from hmars_rl.policies.team import TeamSpec
    from hmars_rl.trainers.collectors import CollectionJob, make_collector
    from hmars_rl.trainers.config import CollectorConfig
    from hmars_rl.policies.checkpoint import build_policy

    exp = load_config(args.config)
    torch.set_num_threads(exp.train.threads)
    torch.set_flush_denormal(True)
    ppo = exp.train.ppo
    worlds = exp.train.map_pool().worlds(exp.env)
    core = SearchCore(exp.env, worlds, ppo.envs)
    policy = build_policy(TeamSpec.of(core), exp.train.policy, 0)
    col = make_collector(CollectorConfig(), CollectionJob(exp.env, exp.train.map_pool(), ppo.rollout_steps, 0), policy, core)
    try:
        col.collect()  # warm-up: lazy tables
        if args.profile:
            import cProfile
            import pstats

            with cProfile.Profile() as prof:
                for _ in range(3):
                    col.collect()
            pstats.Stats(prof).sort_stats("tottime").print_stats(args.profile)
            return
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            col.collect()
            times.append(time.perf_counter() - t0)
    finally:
        col.shutdown()
    print(json.dumps({"package": hmars_rl.__file__, "rollout_s_median": statistics.median(times),
                      "env_steps": ppo.envs * ppo.rollout_steps, "repeats": args.repeats}))


if __name__ == "__main__":
    main()
