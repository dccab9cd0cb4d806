"""``hmars train``: imitation of tabular H-MARS, then MAPPO, then the held-out evaluation."""

from __future__ import annotations

import argparse

from hmars_rl.cli.common import add_common, add_no_verify, check_outputs, nonneg_int, positive_int, write_json
from hmars_rl.config import from_dict, to_dict
from hmars_rl.experiment import ExperimentConfig, load_config, train_and_evaluate, train_seeds
from hmars_rl.trainers.trainer import RunOptions


def seed_list(text: str) -> list[int]:
    try:
        seeds = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers such as 0,1,2, got {text!r}") from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"expected distinct seeds >= 0 such as 0,1,2, got {text!r}")
    return seeds


def run(args: argparse.Namespace) -> int:
    check_outputs(args)
    exp = load_config(args.config)
    if args.name:
        exp.train.name = args.name
    if args.iterations is not None:
        exp.train.ppo.iterations = args.iterations
    if args.eval_maps is not None:
        exp.train.eval.maps = args.eval_maps
    if args.backend is not None:
        exp.train.collector.backend = args.backend
    if args.collectors is not None:
        exp.train.collector.num_collectors = args.collectors
    if args.device is not None:
        exp.train.device = args.device
    exp = from_dict(ExperimentConfig, to_dict(exp))  # the overrides are validated like the file
    options = RunOptions(resume=args.resume, overwrite=args.overwrite, verify=not args.no_verify, progress=not args.quiet)
    if args.seeds is not None:
        result = train_seeds(exp, args.seeds, options)
    else:
        result = train_and_evaluate(exp, options)
    write_json(args.json, result)
    return result["exit_code"]  # 130 after SIGINT, 143 after SIGTERM (checkpointed: --resume continues)


def add_parser(sub) -> None:
    p = sub.add_parser("train", help="imitate tabular H-MARS, then MAPPO; ends with the held-out eval table")
    p.add_argument("--name", default=None, help="run name (default: train.name of the config)")
    p.add_argument("--iterations", type=nonneg_int, default=None, help="MAPPO iterations (default: train.ppo.iterations)")
    p.add_argument("--eval-maps", type=nonneg_int, default=None, help="held-out maps of the final evaluation")
    p.add_argument("--resume", action="store_true", help="continue runs/<name>/ from its newest readable checkpoint")
    p.add_argument("--overwrite", action="store_true",
                   help="start runs/<name>/ afresh, deleting what it holds (a new run into a used folder is refused)")
    add_no_verify(p, "with --resume: ")
    p.add_argument("--seeds", type=seed_list, default=None, metavar="0,1,2",
                   help="one run per seed (runs/<name>_seed<k>/; in parallel on Ray), evaluated across seeds")
    p.add_argument("--backend", choices=["direct", "process", "ray"], default=None,
                   help="where rollouts are collected (default: train.collector.backend)")
    p.add_argument("--collectors", type=positive_int, default=None, help="collector workers (default: train.collector.num_collectors)")
    p.add_argument("--device", choices=["cpu", "cuda", "auto"], default=None,
                   help="where the simulator, the team and the update run (default: train.device)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_common(p)
    p.set_defaults(func=run)
