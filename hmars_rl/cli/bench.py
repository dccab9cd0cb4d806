"""``hmars bench``: simulator throughput, planner replan times, targets found per planner."""

from __future__ import annotations

import argparse

from hmars_rl.cli.common import add_common, check_outputs, positive_float, positive_int, write_json
from hmars_rl.errors import HmarsError
from hmars_rl.evaluation.bench_env import run_env_benchmark
from hmars_rl.evaluation.bench_planners import DEFAULT_MAPS, plot_planner_times, run_planner_benchmark
from hmars_rl.evaluation.bench_task import TASK_MAPS, TASK_PLANNERS, run_task_benchmark
from hmars_rl.planning.base import planner_class

DEFAULT_ENV_MAPS = ["procedural64", "Boston_0_256"]


def run(args: argparse.Namespace) -> int:
    check_outputs(args, files=("json", "plot", "episodes"))
    for name in args.planners or ():
        planner_class(name)  # an unknown one is refused before the others have run
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    if args.what == "env":
        result = run_env_benchmark(batch_sizes=args.batch_sizes, steps=args.steps, repeats=args.repeats,
                                   maps=args.maps, maps_dir=args.maps_dir, progress=not args.quiet)
    elif args.what == "planners":
        maps = args.maps if args.maps != DEFAULT_ENV_MAPS else list(DEFAULT_MAPS)
        kw = {"planners": args.planners} if args.planners else {}
        result = run_planner_benchmark(maps=maps, replans=args.replans, cap_s=args.cap_s, maps_dir=args.maps_dir,
                                       progress=not args.quiet, **kw)
        if args.plot:
            result["plot"] = str(plot_planner_times(result, args.plot))
    elif args.what == "task":
        maps = args.maps if args.maps != DEFAULT_ENV_MAPS else list(TASK_MAPS)
        planners = args.planners or list(TASK_PLANNERS)
        result = run_task_benchmark(maps=maps, planners=planners, seeds=args.seeds, steps=args.steps, maps_dir=args.maps_dir,
                                    planner_budget_s=args.planner_budget_s, workers=args.workers, progress=not args.quiet,
                                    episodes=args.episodes)
    else:  # argparse restricts the choices
        raise HmarsError(f"unknown benchmark {args.what!r}")
    write_json(args.json, result)
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks (results with --json)")
    p.add_argument("what", choices=["env", "planners", "task"],
                   help="env: simulator throughput; planners: replan time vs map size; task: targets found per planner")
    p.add_argument("--batch-sizes", type=positive_int, nargs="+", default=[1, 64, 256, 1024])
    p.add_argument("--maps", nargs="+", default=DEFAULT_ENV_MAPS,
                   help="env: procedural64 and/or named maps; planners: grid9x5 random32 random100 city200 and named maps")
    p.add_argument("--replans", type=positive_int, default=20, help="planners: timed replans per map")
    p.add_argument("--cap-s", type=positive_float, default=30.0, help="planners: skip a planner after a replan slower than this")
    p.add_argument("--plot", default=None, metavar="PNG", help="planners: write the log-log plot")
    p.add_argument("--seeds", type=positive_int, default=20, help="task: seeds per planner and map")
    p.add_argument("--planners", nargs="+", default=None,
                   help="planners, task: planners to compare (default: all; task: oracle first)")
    p.add_argument("--planner-budget-s", type=positive_float, default=900.0,
                   help="task: a planner slower than this per map runs on fewer seeds (reported)")
    p.add_argument("--steps", type=positive_int, default=200, help="env: timed steps per repeat; task: steps per episode (the time budget)")
    p.add_argument("--repeats", type=positive_int, default=5, help="repeats (the median is reported)")
    p.add_argument("--threads", type=positive_int, default=None, help="torch intra-op threads (default: torch's choice)")
    p.add_argument("--workers", type=positive_int, default=2, help="task: worker processes")
    p.add_argument("--episodes", default=None, metavar="JSONL",
                   help="task: resume from and append to this file, one episode a line (a rerun skips what it holds)")
    p.add_argument("--quiet", action="store_true")
    add_common(p)
    p.set_defaults(func=run)
