"""``hmars eval``: checkpoints against the tabular teacher and the oracle."""

from __future__ import annotations

import argparse
import dataclasses

from hmars_rl.cli.common import PartialJsonl, add_common, add_no_verify, check_outputs, positive_float, positive_int, write_json
from hmars_rl.errors import ConfigError
from hmars_rl.evaluation.evaluate import evaluate, format_comparison, format_seeds_table, format_table
from hmars_rl.experiment import load_config, why_not_seeds
from hmars_rl.policies.checkpoint import env_of_checkpoint


def run(args: argparse.Namespace) -> int:
    check_outputs(args)
    envs = [env_of_checkpoint(c, verify=not args.no_verify) for c in args.checkpoint]
    for c, e in zip(args.checkpoint[1:], envs[1:]):
        if e != envs[0]:
            raise ConfigError(f"{c}: trained on another env config than {args.checkpoint[0]}; "
                              "seeds are aggregated only over runs of one config")
    env = envs[0]
    if args.maps_dir:
        env.map = dataclasses.replace(env.map, maps_dir=args.maps_dir)
    ev = load_config(args.config).train.eval if args.config else None
    steps = args.steps or (ev.steps if ev else 300)
    partial = PartialJsonl(args.json)  # each episode as it finishes: a crash keeps them
    report = evaluate(env, args.checkpoint, maps=args.map, n_maps=args.episodes, steps=steps,
                      heldout_seed=ev.heldout_seed if ev else 100000, workers=args.workers, greedy=args.greedy,
                      temperature=args.temperature, region_temperature=args.region_temperature, repeats=args.repeats,
                      planners=args.planners, progress=not args.quiet, on_episode=partial,
                      verify=not args.no_verify)
    if report["summary"]:
        print(format_table(report["summary"]))
    if "across_seeds" in report:
        not_seeds = why_not_seeds(args.checkpoint)
        if not_seeds:
            report["across_seeds"]["not_seeds_of_one_config"] = not_seeds
        print(format_seeds_table(report["per_seed"], report["across_seeds"], not_seeds))
        print(format_comparison(args.checkpoint[0], report["versus_first"]))
    write_json(args.json, report)
    partial.done()
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("eval", help="a checkpoint against the tabular teacher and the oracle")
    p.add_argument("checkpoint", nargs="+",
                   help="a ckpt_*.pt file written by hmars train; several are aggregated across seeds and each "
                        "compared with the first, pair by pair on the same episodes")
    p.add_argument("--map", nargs="+", default=None,
                   help="named maps (default: held-out procedural maps like the training ones)")
    p.add_argument("--episodes", type=positive_int, default=50, help="episodes (maps, or seeds per named map)")
    p.add_argument("--repeats", type=positive_int, default=1,
                   help="episodes per held-out procedural map (other mines each time; tighter paired comparisons)")
    p.add_argument("--steps", type=positive_int, default=None, help="time budget per episode (default: train.eval.steps)")
    p.add_argument("--workers", type=positive_int, default=2, help="worker processes")
    p.add_argument("--greedy", action="store_true",
                   help="the learned team takes its most probable choices (default: sampled, seeded per episode)")
    p.add_argument("--temperature", type=positive_float, default=1.0,
                   help="temperature of the learned team's sampled choices (default 1: the policy as trained)")
    p.add_argument("--region-temperature", type=positive_float, default=None,
                   help="temperature of its region choices alone (default: --temperature)")
    p.add_argument("--planners", nargs="+", default=["learned", "hmars", "oracle"],
                   help="what to play: learned (the checkpoint) and any tabular planner")
    p.add_argument("--quiet", action="store_true")
    add_no_verify(p)
    p.epilog = ("With --json PATH, every episode is appended to PATH.partial.jsonl as it finishes; "
                "the file is removed once PATH is written.")
    add_common(p)
    p.set_defaults(func=run)
