"""Which image channels the region level needs: agreement with the teacher's regions, channels ablated.

Teacher data (tabular H-MARS, no DAgger) from two rollouts of the default task with different
seeds: one to clone on, one to measure on. Region policies are cloned on the first with all
channels, and with ``region_information`` (the drones' phase-2 objective) or ``mates_goals``
(the regions the agent's group mates head for, which the teacher's claims depend on) set to 0;
their agreement with the teacher's target regions is reported on both rollouts, per group::

    .venv/bin/python experiments/region_channels.py --json out/region_channels.json

A channel the teacher's choice depends on shows as a drop in agreement on the other rollout
when it is removed.
"""

from __future__ import annotations

import json
import time

import torch
import torch.nn.functional as F
from _clone_study import clone, report, study_parser, teacher_rollouts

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
    ap = study_parser(__doc__, val_envs=32)
    ap.add_argument("--region-every", type=int, default=2)
    ap.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS), metavar="VARIANT",
                    help=f"channel sets to clone ({', '.join(repr(v) for v in VARIANTS)})")
    ap.add_argument("--augment", nargs="+", choices=["off", "on"], default=["off"],
                    help="clone without and/or with the images' eight symmetries (train.teacher.augment_regions)")
    args = ap.parse_args()

    from hmars_rl.envs.core import SearchCore

    from hmars_rl.envs.symmetry import augment_regions, transform_pools
    from hmars_rl.policies.team import TeamPolicy, TeamSpec, region_pools
    from hmars_rl.trainers import bc

    exp, parts = teacher_rollouts(args, "region", args.region_every)
    env, tc = exp.env, exp.train.teacher
    core = SearchCore(env, exp.train.map_pool().worlds(env), 1)
    spec, pools = TeamSpec.of(core), region_pools(core)
    results = []
    turned = transform_pools(pools)

    def loss_of(policy, g: str, d: dict, off: list[int], gen: torch.Generator, augment: bool):
        def loss(r: torch.Tensor) -> torch.Tensor:
            images, world, pool = ablate(d["region_images"][r], off), d["region_world"][r].long(), pools
            if augment:
                images, world = augment_regions(images, world, pools.shape[0], gen)
                pool = turned
            logits = bc.region_logits(policy, g, images, world, d["region_n_regions"][r].long(), pool)
            return F.cross_entropy(logits, d["region_target"][r].long())
        return loss

    for variant in args.variants:
        off = [spec.image_layout.index(n) for n in VARIANTS[variant]]
        for augment in (a == "on" for a in args.augment):
            torch.manual_seed(0)
            policy = TeamPolicy(spec, exp.train.policy)
            opt = torch.optim.Adam(policy.parameters(), lr=tc.lr)
            gen = torch.Generator().manual_seed(0)
            for g in spec.groups:
                rows = {s: torch.from_numpy(bc.group_rows({"region_agent": parts[s]["region_agent"].numpy()}, "region",
                                                          spec.agents(g))) for s in parts}
                t0 = time.perf_counter()
                clone(opt, gen, rows["train"], tc.batch_size, args.epochs, loss_of(policy, g, parts["train"], off, gen, augment))
                row = {"variant": variant, "augment": augment, "group": g, "epochs": args.epochs,
                       "region_hidden": exp.train.policy.region_hidden,
                       "train_samples": int(rows["train"].numel()), "val_samples": int(rows["val"].numel()),
                       "train_agreement": agreement(policy, g, parts["train"], rows["train"], pools, off),
                       "val_agreement": agreement(policy, g, parts["val"], rows["val"], pools, off),
                       "seconds": time.perf_counter() - t0}
                results.append(row)
                print(json.dumps(row), flush=True)
    report(args, results, "image channels, symmetries",
           lambda r: f"{r['variant']}, {'augmented' if r['augment'] else 'none'}", region_every=args.region_every)


if __name__ == "__main__":
    main()
