"""Time of one cloning step per level: forward, backward and Adam on a batch of the default sizes.

Region samples (the 9-channel global + regional images) and cell samples (the egocentric
windows) cost very different amounts per step; this is what ``train.teacher.region_every``
trades against::

    .venv/bin/python benchmarks/bench_bc_step.py --json results/bench_bc_step.json
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
import torch.nn.functional as F


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="configs/default.yaml")
    ap.add_argument("--steps", type=int, default=30, help="timed steps per level (after 5 untimed)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    from hmars_rl.envs.core import SearchCore
    from hmars_rl.envs.factory import make_worlds
    from hmars_rl.experiment import load_config
    from hmars_rl.policies.team import TeamPolicy, TeamSpec, region_pools
    from hmars_rl.trainers import bc

    exp = load_config(args.config)
    torch.set_num_threads(exp.train.threads)
    core = SearchCore(exp.env, make_worlds(exp.env, 1), 1)
    spec, n = TeamSpec.of(core), exp.train.teacher.batch_size
    policy = TeamPolicy(spec, exp.train.policy)
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)
    pools = region_pools(core)
    gen = torch.Generator().manual_seed(0)
    g = spec.global_size
    window = torch.rand(n, spec.window_channels, spec.window, spec.window, generator=gen).half()
    mask = torch.ones(n, spec.n_actions, dtype=torch.bool)
    images = torch.rand(n, spec.image_channels, g, g, generator=gen).half()
    world = torch.zeros(n, dtype=torch.long)
    n_regions = torch.full((n,), pools.shape[1])
    levels = {
        "cell": (lambda: bc.cell_logits(policy, "drones", window, mask), spec.n_actions),
        "region": (lambda: bc.region_logits(policy, "drones", images, world, n_regions, pools), pools.shape[1]),
    }
    out = {"batch_size": n, "threads": exp.train.threads, "policy": vars(exp.train.policy), "ms_per_step": {}}
    for level, (logits_of, k) in levels.items():
        target = torch.randint(0, k, (n,), generator=gen)
        times = []
        for i in range(5 + args.steps):
            t0 = time.perf_counter()
            loss = F.cross_entropy(logits_of(), target)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if i >= 5:
                times.append(time.perf_counter() - t0)
        out["ms_per_step"][level] = {"median": 1000 * float(np.median(times)), "p95": 1000 * float(np.percentile(times, 95))}
        print(f"{level}: {out['ms_per_step'][level]['median']:.1f} ms per step of {n} (median of {args.steps})")
    out["region_over_cell"] = out["ms_per_step"]["region"]["median"] / out["ms_per_step"]["cell"]["median"]
    out["load_avg_1m"] = __import__("os").getloadavg()[0]
    print(f"region / cell: {out['region_over_cell']:.1f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
