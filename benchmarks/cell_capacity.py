"""Does the cell policy's width limit its agreement with the teacher, or its data?

Teacher data (tabular H-MARS, no DAgger) from two rollouts of the default task with different
seeds: one to train on, one to measure on. Cell policies of several widths are cloned on the
first and their agreement with the teacher's moves is reported on both, per group::

    .venv/bin/python benchmarks/cell_capacity.py --train-envs 32 --val-envs 8 --json docs/cell_capacity.json

A large gap between the two with no gain from width means more data, not a wider net, is what
the cell level needs.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
import torch.nn.functional as F


def agreement(policy, group: str, data: dict, rows: torch.Tensor) -> float:
    from hmars_rl.trainers import bc

    with torch.no_grad():
        logits = bc.cell_logits(policy, group, data["cell_window"][rows], data["cell_mask"][rows])
    return float((logits.argmax(-1) == data["cell_action"][rows].long()).float().mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="configs/default.yaml")
    ap.add_argument("--train-envs", type=int, default=32)
    ap.add_argument("--val-envs", type=int, default=8)
    ap.add_argument("--widths", nargs="+", default=["8:64", "16:128", "32:256"], help="cell_channels:cell_hidden")
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    from hmars_rl.envs.core import SearchCore
    from hmars_rl.envs.factory import make_worlds
    from hmars_rl.experiment import load_config
    from hmars_rl.policies.team import TeamPolicy, TeamSpec
    from hmars_rl.trainers import bc, teacher
    from hmars_rl.trainers.config import PolicyConfig

    exp = load_config(args.config)
    env, tc = exp.env, exp.train.teacher
    torch.set_num_threads(exp.train.threads)
    parts = teacher.two_rollouts(exp, args.train_envs, args.val_envs, "cell")
    spec = TeamSpec.of(SearchCore(env, make_worlds(env, 1), 1))
    results = []
    for width in args.widths:
        channels, hidden = (int(x) for x in width.split(":"))
        torch.manual_seed(0)
        policy = TeamPolicy(spec, PolicyConfig(cell_channels=channels, cell_hidden=hidden))
        opt = torch.optim.Adam(policy.parameters(), lr=tc.lr)
        gen = torch.Generator().manual_seed(0)
        for g in spec.groups:
            rows = {s: torch.from_numpy(np.flatnonzero(np.isin(parts[s]["cell_agent"].numpy(), spec.agents(g))))
                    for s in parts}
            t0 = time.perf_counter()
            for _ in range(args.epochs):
                for idx in torch.randperm(rows["train"].numel(), generator=gen).split(tc.batch_size):
                    r = rows["train"][idx]
                    d = parts["train"]
                    loss = F.cross_entropy(bc.cell_logits(policy, g, d["cell_window"][r], d["cell_mask"][r]),
                                           d["cell_action"][r].long())
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
            row = {"cell_channels": channels, "cell_hidden": hidden, "group": g, "epochs": args.epochs,
                   "train_samples": int(rows["train"].numel()), "val_samples": int(rows["val"].numel()),
                   "train_agreement": agreement(policy, g, parts["train"], rows["train"]),
                   "val_agreement": agreement(policy, g, parts["val"], rows["val"]),
                   "seconds": time.perf_counter() - t0}
            results.append(row)
            print(json.dumps(row), flush=True)
    print("| width (channels / hidden) | group | agreement, training rollout | agreement, other rollout |")
    print("|---|---|---|---|")
    for r in results:
        print(f"| {r['cell_channels']} / {r['cell_hidden']} | {r['group']} | {r['train_agreement']:.3f} | "
              f"{r['val_agreement']:.3f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"config": args.config, "train_envs": args.train_envs, "val_envs": args.val_envs,
                       "results": results, "when": time.strftime("%Y-%m-%d %H:%M")}, f, indent=1)


if __name__ == "__main__":
    main()
