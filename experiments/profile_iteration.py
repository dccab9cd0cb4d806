"""Where one MAPPO iteration of a config spends its time: rollout and update seconds of a few
iterations from a fresh team (imitation skipped), then cProfile's top functions of the last::

    python experiments/profile_iteration.py configs/streets.yaml --iterations 3

(what located the graph team's per-token cost on the 256 x 256 maps, docs/BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

import torch

from hmars_rl.envs.core import SearchCore
from hmars_rl.experiment import load_config
from hmars_rl.policies.checkpoint import build_policy
from hmars_rl.policies.team import TeamSpec
from hmars_rl.trainers.collectors import CollectionJob, make_collector
from hmars_rl.trainers.mappo import MAPPO


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("config")
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--envs", type=int, default=8, help="ppo.envs (the config's rollout_steps are kept)")
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args()
    exp = load_config(args.config)
    cfg = exp.train
    cfg.ppo.envs = args.envs
    torch.set_num_threads(cfg.threads)
    core = SearchCore(exp.env, cfg.map_pool().worlds(exp.env), cfg.ppo.envs)
    policy = build_policy(TeamSpec.of(core), cfg.policy, cfg.seed)
    collector = make_collector(cfg.collector, CollectionJob(exp.env, cfg.map_pool(), cfg.ppo.rollout_steps, cfg.seed),
                               policy, core)
    algorithm = MAPPO(policy, core, cfg.ppo, cfg.seed)
    for it in range(args.iterations):
        prof = cProfile.Profile()
        prof.enable()
        t0 = time.perf_counter()
        rollout = collector.collect()
        t1 = time.perf_counter()
        # past the critic warm-up, so that the actors' update is timed too
        algorithm.update(rollout, cfg.ppo.critic_warmup_iterations + it, lambda *a: None)
        t2 = time.perf_counter()
        prof.disable()
        print(f"iteration {it}: {rollout.reward.numel()} env-steps, rollout {t1 - t0:.1f} s, update {t2 - t1:.1f} s",
              flush=True)
    pstats.Stats(prof).sort_stats("tottime").print_stats(args.top)


if __name__ == "__main__":
    main()
