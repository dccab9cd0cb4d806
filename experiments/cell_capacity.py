"""Does the cell policy's width limit its agreement with the teacher, or its data?

Teacher data (tabular H-MARS, no DAgger) from two rollouts of the default task with different
seeds: one to train on, one to measure on. Cell policies of several widths are cloned on the
first and their agreement with the teacher's moves is reported on both, per group::

    .venv/bin/python experiments/cell_capacity.py --train-envs 32 --val-envs 8 --json out/cell_capacity.json

A large gap between the two with no gain from width means more data, not a wider net, is what
the cell level needs.
"""

from __future__ import annotations

import json
import time

import numpy as np
import torch
import torch.nn.functional as F
from _clone_study import clone, report, study_parser, teacher_rollouts


def agreement(policy, group: str, data: dict, rows: torch.Tensor) -> float:
    from hmars_rl.trainers import bc

    with torch.no_grad():
        logits = bc.cell_logits(policy, group, data["cell_window"][rows], data["cell_mask"][rows])
    return float((logits.argmax(-1) == data["cell_action"][rows].long()).float().mean())


def main() -> None:
    ap = study_parser(__doc__, val_envs=8)
    ap.add_argument("--widths", nargs="+", default=["8:64", "16:128", "32:256"], help="cell_channels:cell_hidden")
    ap.add_argument("--augment", nargs="+", choices=["off", "on"], default=["off"],
                    help="clone without and/or with the window's eight symmetries (train.teacher.augment_cells)")
    args = ap.parse_args()

    from hmars_rl.envs.core import SearchCore
    from hmars_rl.envs.factory import make_worlds
    from hmars_rl.envs.symmetry import augment_cells
    from hmars_rl.policies.team import TeamPolicy, TeamSpec
    from hmars_rl.trainers import bc
    from hmars_rl.policies.config import PolicyConfig

    exp, parts = teacher_rollouts(args, "cell")
    env, tc = exp.env, exp.train.teacher
    spec = TeamSpec.of(SearchCore(env, make_worlds(env, 1), 1))
    results = []
    def loss_of(policy, g: str, d: dict, gen: torch.Generator, augment: bool):
        def loss(r: torch.Tensor) -> torch.Tensor:
            window, mask, action = d["cell_window"][r].float(), d["cell_mask"][r], d["cell_action"][r]
            if augment:
                window, mask, action = augment_cells(window, mask, action, spec.n_actions - 1, gen)
            return F.cross_entropy(bc.cell_logits(policy, g, window, mask), action.long())
        return loss

    for width in args.widths:
        channels, hidden = (int(x) for x in width.split(":"))
        for augment in (a == "on" for a in args.augment):
            torch.manual_seed(0)
            policy = TeamPolicy(spec, PolicyConfig(cell_channels=channels, cell_hidden=hidden))
            opt = torch.optim.Adam(policy.parameters(), lr=tc.lr)
            gen = torch.Generator().manual_seed(0)
            for g in spec.groups:
                rows = {s: torch.from_numpy(np.flatnonzero(np.isin(parts[s]["cell_agent"].numpy(), spec.agents(g))))
                        for s in parts}
                t0 = time.perf_counter()
                clone(opt, gen, rows["train"], tc.batch_size, args.epochs, loss_of(policy, g, parts["train"], gen, augment))
                row = {"cell_channels": channels, "cell_hidden": hidden, "augment": augment, "group": g,
                       "epochs": args.epochs, "train_samples": int(rows["train"].numel()),
                       "val_samples": int(rows["val"].numel()),
                       "train_agreement": agreement(policy, g, parts["train"], rows["train"]),
                       "val_agreement": agreement(policy, g, parts["val"], rows["val"]),
                       "seconds": time.perf_counter() - t0}
                results.append(row)
                print(json.dumps(row), flush=True)
    report(args, results, "width (channels / hidden), symmetries",
           lambda r: f"{r['cell_channels']} / {r['cell_hidden']}, {'augmented' if r['augment'] else 'none'}")


if __name__ == "__main__":
    main()
