"""Which image channels the region level needs: agreement with the teacher's regions, channels ablated.

Teacher data (tabular H-MARS, no DAgger) from two rollouts of the default task with different
seeds: one to clone on, one to measure on. Region policies are cloned on the first with all
channels, and with ``region_information`` (the drones' phase-2 objective) or ``mates_goals``
(the regions the agent's group mates head for, which the teacher's claims depend on) set to 0;
their agreement with the teacher's target regions is reported on both rollouts, per group::

    .venv/bin/python benchmarks/region_channels.py --json docs/region_channels.json

A channel the teacher's choice depends on shows as a drop in agreement on the other rollout
when it is removed.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
import torch.nn.functional as F

VARIANTS = {"all channels": (), "without region_information": ("region_information",),
            "without mates_goals": ("mates_goals",),
            "without both": ("region_information", "mates_goals")}


def agreement(policy, group: str, data: dict, rows: torch.Tensor, pools: torch.Tensor, off: list[int]) -> float:
    from hmars_rl.trainers import bc

    right = 0
    with torch.no_grad():
        for r in rows.split(1024):
            logits = bc.region_logits(policy, group, ablate(data["region_images"][r], off), data["region_world"][r].long(),
                                      data["region_n_regions"][r].long(), pools)
            right += int((logits.argmax(-1) == data["region_target"][r].long()).sum())
    return right / max(1, rows.numel())


def ablate(images: torch.Tensor, off: list[int]) -> torch.Tensor:
    """The images with channels ``off`` set to 0 (a copy; float32)."""
    out = images.float()
    if off:
        out[:, off] = 0.0
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="configs/default.yaml")
    ap.add_argument("--train-envs", type=int, default=32)
    ap.add_argument("--val-envs", type=int, default=32)
    ap.add_argument("--region-every", type=int, default=2)
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    from hmars_rl.envs.core import SearchCore
    from hmars_rl.envs.factory import make_worlds
    from hmars_rl.experiment import load_config
    from hmars_rl.policies.team import TeamPolicy, TeamSpec, region_pools
    from hmars_rl.trainers import bc, teacher

    exp = load_config(args.config)
    env, tc = exp.env, exp.train.teacher
    torch.set_num_threads(exp.train.threads)
    parts = teacher.two_rollouts(exp, args.train_envs, args.val_envs, "region", args.region_every)
    core = SearchCore(env, make_worlds(env, exp.train.train_maps), 1)
    spec, pools = TeamSpec.of(core), region_pools(core)
    results = []
    for variant, names in VARIANTS.items():
        off = [spec.image_layout.index(n) for n in names]
        torch.manual_seed(0)
        policy = TeamPolicy(spec, exp.train.policy)
        opt = torch.optim.Adam(policy.parameters(), lr=tc.lr)
        gen = torch.Generator().manual_seed(0)
        for g in spec.groups:
            rows = {s: torch.from_numpy(bc.group_rows({"region_agent": parts[s]["region_agent"].numpy()}, "region",
                                                      spec.agents(g))) for s in parts}
            d, t0 = parts["train"], time.perf_counter()
            for _ in range(args.epochs):
                for idx in torch.randperm(rows["train"].numel(), generator=gen).split(tc.batch_size):
                    r = rows["train"][idx]
                    logits = bc.region_logits(policy, g, ablate(d["region_images"][r], off), d["region_world"][r].long(),
                                              d["region_n_regions"][r].long(), pools)
                    loss = F.cross_entropy(logits, d["region_target"][r].long())
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
            row = {"variant": variant, "group": g, "epochs": args.epochs, "region_hidden": exp.train.policy.region_hidden,
                   "train_samples": int(rows["train"].numel()), "val_samples": int(rows["val"].numel()),
                   "train_agreement": agreement(policy, g, parts["train"], rows["train"], pools, off),
                   "val_agreement": agreement(policy, g, parts["val"], rows["val"], pools, off),
                   "seconds": time.perf_counter() - t0}
            results.append(row)
            print(json.dumps(row), flush=True)
    print("| image channels | group | agreement, training rollout | agreement, other rollout |")
    print("|---|---|---|---|")
    for r in results:
        print(f"| {r['variant']} | {r['group']} | {r['train_agreement']:.3f} | {r['val_agreement']:.3f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"config": args.config, "train_envs": args.train_envs, "val_envs": args.val_envs,
                       "region_every": args.region_every, "results": results,
                       "when": time.strftime("%Y-%m-%d %H:%M")}, f, indent=1)


if __name__ == "__main__":
    main()
