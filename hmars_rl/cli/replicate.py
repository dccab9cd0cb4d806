"""``hmars replicate``: every comparison of the paper's section 4 in simulation, one report.

Writes ``--out``/report.md (the plots as PNG beside it, the CIs, one paragraph per hypothesis
with its verdict) and report.json, and every section's raw JSON (docs/REPLICATE.md). The same
command again continues a stopped run; ``--quick`` is the small run of a few minutes.
"""

from __future__ import annotations

import argparse
import dataclasses

from hmars_rl.cli.common import (
    add_common,
    check_outputs,
    env_config_for_map,
    positive_int,
    write_json,
)
from hmars_rl.config import load_yaml
from hmars_rl.replicate.runner import QUICK, ReplicateConfig, run_replicate


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``replicate`` verb on the ``hmars`` subparsers."""
    p = subparsers.add_parser("replicate", help="every comparison of the paper's section 4 in simulation: one report")
    p.add_argument("--out", required=True, help="output folder: report.md, report.json, the plots, the sections' JSON")
    p.add_argument("--quick", action="store_true", help="small sizes, a few minutes (the intervals are wide)")
    p.add_argument("--settings", default=None, metavar="YAML",
                   help="the sizes as a YAML of ReplicateConfig's fields (docs/REPLICATE.md); --quick replaces those it sets")
    p.add_argument("--overwrite", action="store_true", help="run again into a folder that holds a report")
    p.add_argument("--task-episodes", default=None, metavar="JSONL",
                   help="the task benchmark's resumable episodes file (default OUT/task_episodes.jsonl)")
    p.add_argument("--workers", type=positive_int, default=None, help="worker processes (default 2)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_common(p)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``hmars replicate`` (module docstring); returns the exit code."""
    check_outputs(args, files=("json", "task_episodes"), folders=("out",))
    cfg = load_yaml(ReplicateConfig, args.settings) if args.settings else ReplicateConfig()
    if args.quick:
        cfg = dataclasses.replace(cfg, **QUICK)
    if args.workers is not None:
        cfg = dataclasses.replace(cfg, workers=args.workers)
    exp = env_config_for_map(argparse.Namespace(config=args.config, maps_dir=args.maps_dir))
    report = run_replicate(cfg, exp.env, exp.guidance, args.out, study_base=exp.study, task_episodes=args.task_episodes,
                           overwrite=args.overwrite, maps_dir=args.maps_dir, quick=args.quick,
                           progress=not args.quiet)
    write_json(args.json, report)
    return 0
