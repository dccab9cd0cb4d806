"""What ``cell_capacity.py`` and ``region_channels.py`` share: two teacher rollouts (one to clone
on, one to measure on), a cloning loop, and their report (a table and a JSON file)."""

from __future__ import annotations

import argparse
import json
import time
from typing import Callable

import torch


def study_parser(doc: str, val_envs: int) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("--config", default="configs/default.yaml")
    ap.add_argument("--train-envs", type=int, default=32)
    ap.add_argument("--val-envs", type=int, default=val_envs)
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--json", default=None)
    return ap


def teacher_rollouts(args, level: str, region_every: int = 1):
    """The experiment of ``--config`` and its two teacher rollouts (``parts["train"]``, ``parts["val"]``)."""
    from hmars_rl.experiment import load_config
    from hmars_rl.trainers import teacher

    exp = load_config(args.config)
    torch.set_num_threads(exp.train.threads)
    return exp, teacher.two_rollouts(exp, args.train_envs, args.val_envs, level, region_every)


def clone(opt, gen: torch.Generator, rows: torch.Tensor, batch_size: int, epochs: int, loss_of: Callable) -> None:
    """``epochs`` passes of ``opt`` over ``rows`` in random minibatches drawn from ``gen``;
    ``loss_of(batch_rows)`` is the loss of one minibatch."""
    for _ in range(epochs):
        for idx in torch.randperm(rows.numel(), generator=gen).split(batch_size):
            loss = loss_of(rows[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()


def report(args, results: list[dict], label: str, label_of: Callable[[dict], str], **fields) -> None:
    """The agreement table (one row per result) and, with ``--json``, the results with ``fields``."""
    print(f"| {label} | group | agreement, training rollout | agreement, other rollout |")
    print("|---|---|---|---|")
    for r in results:
        print(f"| {label_of(r)} | {r['group']} | {r['train_agreement']:.3f} | {r['val_agreement']:.3f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"config": args.config, "train_envs": args.train_envs, "val_envs": args.val_envs, **fields,
                       "results": results, "when": time.strftime("%Y-%m-%d %H:%M")}, f, indent=1)
