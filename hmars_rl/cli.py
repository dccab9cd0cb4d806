"""The ``hmars`` command: ``hmars <verb> --help`` for each verb.

A user's mistake (bad map, bad config value) prints one ``hmars: error: ...`` line and exits
with code 2; results go to stdout and, with ``--json PATH``, to a machine-readable file.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any, Optional, Sequence

from hmars_rl.errors import ConfigError, HmarsError


def write_json(path: Optional[str], payload: Any) -> None:
    """Write ``payload`` as indented JSON to ``path`` (creating folders), when a path is given."""
    if path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(payload, indent=2, sort_keys=False) + "\n")


def _env_config_for_map(args: argparse.Namespace):
    """The config of --config, with --map / --maps-dir applied."""
    from hmars_rl.experiment import load_config

    cfg = load_config(args.config)
    if getattr(args, "map", None):
        cfg.env.map = dataclasses.replace(cfg.env.map, source="file", name=args.map)
    if getattr(args, "maps_dir", None):
        cfg.env.map = dataclasses.replace(cfg.env.map, maps_dir=args.maps_dir)
    return cfg


# ------------------------------------------------------------------------------- world


def world_summary(world, build_s: float) -> dict:
    """The figures ``hmars world`` prints, as a dict."""
    grid, h = world.grid, world.hierarchy
    return {
        "map": grid.name,
        "height": grid.height,
        "width": grid.width,
        "cells": grid.height * grid.width,
        "free_cells": grid.n_free,
        "dropped_cells": grid.dropped,
        "cell_size_m": grid.cell_size_m,
        "connectivity": grid.connectivity,
        "levels": h.n_levels,
        "regions": [lvl.n_regions for lvl in h.levels],
        "edge_cut": [int(lvl.cut) for lvl in h.levels],
        "build_s": round(build_s, 4),
    }


def cmd_world(args: argparse.Namespace) -> int:
    from hmars_rl.envs.factory import build_grid, build_world

    cfg = _env_config_for_map(args)
    if args.levels is not None:
        cfg.env.hierarchy.levels = args.levels
    if args.regions is not None:
        cfg.env.hierarchy.n_regions = args.regions
    if args.no_cache:
        cfg.env.hierarchy.cache = False
    cfg.env.hierarchy.validate()
    grid = build_grid(cfg.env.map)
    t0 = time.perf_counter()
    world = build_world(grid, cfg.env.hierarchy)
    summary = world_summary(world, time.perf_counter() - t0)
    width = max(len(k) for k in summary)
    for k, v in summary.items():
        print(f"{k:<{width}}  {v}")
    if grid.dropped:
        print(f"note: {grid.dropped} free cells outside the largest connected component were dropped")
    if args.render:
        from hmars_rl.guidance.render import render_partition

        print(f"partition drawn to {render_partition(world, args.render)}")
    write_json(args.json, summary)
    return 0


# ------------------------------------------------------------------------------- demo


def cmd_demo(args: argparse.Namespace) -> int:
    from hmars_rl.evaluation.demo import run_demo

    cfg = _env_config_for_map(args)
    if args.out:
        cfg.demo.out = args.out
    if args.steps is not None:
        cfg.demo.steps = args.steps
    cfg.demo.validate()
    summary = run_demo(cfg, progress=not args.quiet)
    write_json(args.json or str(Path(cfg.demo.out) / "summary.json"), summary)
    return 0


# ------------------------------------------------------------------------------- run


def cmd_run(args: argparse.Namespace) -> int:
    from hmars_rl.envs.factory import make_core
    from hmars_rl.envs.humans import FollowerHuman
    from hmars_rl.evaluation.episode import run_episode
    from hmars_rl.planning import make_planner
    import hmars_rl.planning.registry  # noqa: F401  (registers every planner)

    cfg = _env_config_for_map(args)
    if args.seed is not None:
        cfg.env.seed = args.seed
    core = make_core(cfg.env, 1)
    planner = make_planner(args.planner, cfg.env)
    if hasattr(planner, "attach"):  # the oracle reads the hidden mines from the core
        planner.attach(core, 0)
    humans = {i: FollowerHuman(args.compliance, seed=cfg.env.seed + i)
              for i, g in enumerate(core.agent_group) if g == "humans"}
    frames = []
    every = max(1, args.frame_every)

    def draw(view, decisions):
        if args.render and int(view.t[0]) % every == 0:
            from hmars_rl.guidance.frames import frame

            n_conf = int(view.mine_confirmed.sum())
            n_def = int(view.mine_defused.sum())
            frames.append(frame(view, decisions, caption=f"{args.planner}  t={int(view.t[0])}  "
                                                         f"confirmed {n_conf}  defused {n_def}"))

    log = run_episode(core, planner, humans=humans, seed=cfg.env.seed, max_steps=args.steps, on_step=draw)
    summary = {"planner": args.planner, "map": core.worlds[0].grid.name, "seed": cfg.env.seed,
               "compliance": args.compliance, **log.summary()}
    for k, v in summary.items():
        print(f"{k:<18} {v}")
    if args.render:
        from hmars_rl.guidance.frames import save_gif

        print(f"episode drawn to {save_gif(frames, args.render)} ({len(frames)} frames)")
    write_json(args.json, summary)
    return 0


# ------------------------------------------------------------------------------- bench


def cmd_bench(args: argparse.Namespace) -> int:
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    if args.what == "env":
        from hmars_rl.evaluation.bench_env import run_env_benchmark

        result = run_env_benchmark(batch_sizes=args.batch_sizes, steps=args.steps, repeats=args.repeats,
                                   maps=args.maps, maps_dir=args.maps_dir, progress=not args.quiet)
    elif args.what == "planners":
        from hmars_rl.evaluation.bench_planners import DEFAULT_MAPS, plot_planner_times, run_planner_benchmark

        maps = args.maps if args.maps != _DEFAULT_ENV_MAPS else list(DEFAULT_MAPS)
        kw = {"planners": args.planners} if args.planners else {}
        result = run_planner_benchmark(maps=maps, replans=args.replans, cap_s=args.cap_s, maps_dir=args.maps_dir,
                                       progress=not args.quiet, **kw)
        if args.plot:
            result["plot"] = str(plot_planner_times(result, args.plot))
    elif args.what == "task":
        from hmars_rl.evaluation.bench_task import TASK_MAPS, TASK_PLANNERS, run_task_benchmark

        maps = args.maps if args.maps != _DEFAULT_ENV_MAPS else list(TASK_MAPS)
        planners = args.planners or list(TASK_PLANNERS)
        result = run_task_benchmark(maps=maps, planners=planners, seeds=args.seeds, steps=args.steps, maps_dir=args.maps_dir,
                                    planner_budget_s=args.planner_budget_s, workers=args.workers, progress=not args.quiet)
    else:  # argparse restricts the choices
        raise HmarsError(f"unknown benchmark {args.what!r}")
    write_json(args.json, result)
    return 0


# ------------------------------------------------------------------------------- train / eval / export


def cmd_train(args: argparse.Namespace) -> int:
    from hmars_rl.config import from_dict, to_dict
    from hmars_rl.experiment import ExperimentConfig, load_config
    from hmars_rl.trainers.train import train_and_evaluate, train_seeds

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
    exp = from_dict(ExperimentConfig, to_dict(exp))  # the overrides are validated like the file
    if args.seeds is not None:
        result = train_seeds(exp, args.seeds, resume=args.resume, progress=not args.quiet)
    else:
        result = train_and_evaluate(exp, resume=args.resume, progress=not args.quiet)
    write_json(args.json, result)
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from hmars_rl.evaluation.evaluate import evaluate, format_comparison, format_seeds_table, format_table
    from hmars_rl.experiment import load_config
    from hmars_rl.trainers.train import env_of_checkpoint, why_not_seeds

    envs = [env_of_checkpoint(c) for c in args.checkpoint]
    for c, e in zip(args.checkpoint[1:], envs[1:]):
        if e != envs[0]:
            raise ConfigError(f"{c}: trained on another env config than {args.checkpoint[0]}; "
                              "seeds are aggregated only over runs of one config")
    env = envs[0]
    if args.maps_dir:
        env.map = dataclasses.replace(env.map, maps_dir=args.maps_dir)
    ev = load_config(args.config).train.eval if args.config else None
    steps = args.steps or (ev.steps if ev else 300)
    report = evaluate(env, args.checkpoint, maps=args.map, n_maps=args.episodes, steps=steps,
                      heldout_seed=ev.heldout_seed if ev else 100000, workers=args.workers, greedy=args.greedy,
                      temperature=args.temperature, region_temperature=args.region_temperature, repeats=args.repeats,
                      planners=args.planners, progress=not args.quiet)
    if report["summary"]:
        print(format_table(report["summary"]))
    if "across_seeds" in report:
        not_seeds = why_not_seeds(args.checkpoint)
        if not_seeds:
            report["across_seeds"]["not_seeds_of_one_config"] = not_seeds
        print(format_seeds_table(report["per_seed"], report["across_seeds"], not_seeds))
        print(format_comparison(args.checkpoint[0], report["versus_first"]))
    write_json(args.json, report)
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from hmars_rl.export.onnx_export import export_checkpoint

    summary = export_checkpoint(args.checkpoint, args.out, map_name=args.map, maps_dir=args.maps_dir)
    print(json.dumps(summary, indent=1))
    write_json(args.json, summary)
    return 0


def _seed_list(text: str) -> list[int]:
    try:
        seeds = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers such as 0,1,2, got {text!r}") from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"expected distinct seeds such as 0,1,2, got {text!r}")
    return seeds


def _add_learning_parsers(sub) -> None:
    p = sub.add_parser("train", help="imitate tabular H-MARS, then MAPPO; ends with the held-out eval table")
    p.add_argument("--name", default=None, help="run name (default: train.name of the config)")
    p.add_argument("--iterations", type=int, default=None, help="MAPPO iterations (default: train.ppo.iterations)")
    p.add_argument("--eval-maps", type=int, default=None, help="held-out maps of the final evaluation")
    p.add_argument("--resume", action="store_true", help="continue runs/<name>/ from its newest readable checkpoint")
    p.add_argument("--seeds", type=_seed_list, default=None, metavar="0,1,2",
                   help="one run per seed (runs/<name>_seed<k>/; in parallel on Ray), evaluated across seeds")
    p.add_argument("--backend", choices=["direct", "process", "ray"], default=None,
                   help="where rollouts are collected (default: train.collector.backend)")
    p.add_argument("--collectors", type=int, default=None, help="collector workers (default: train.collector.num_collectors)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    _common(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("eval", help="a checkpoint against the tabular teacher and the oracle")
    p.add_argument("checkpoint", nargs="+",
                   help="a ckpt_*.pt file written by hmars train; several are aggregated across seeds and each "
                        "compared with the first, pair by pair on the same episodes")
    p.add_argument("--map", nargs="+", default=None,
                   help="named maps (default: held-out procedural maps like the training ones)")
    p.add_argument("--episodes", type=int, default=50, help="episodes (maps, or seeds per named map)")
    p.add_argument("--repeats", type=int, default=1,
                   help="episodes per held-out procedural map (other mines each time; tighter paired comparisons)")
    p.add_argument("--steps", type=int, default=None, help="time budget per episode (default: train.eval.steps)")
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.add_argument("--greedy", action="store_true",
                   help="the learned team takes its most probable choices (default: sampled, seeded per episode)")
    p.add_argument("--temperature", type=float, default=1.0,
                   help="temperature of the learned team's sampled choices (default 1: the policy as trained)")
    p.add_argument("--region-temperature", type=float, default=None,
                   help="temperature of its region choices alone (default: --temperature)")
    p.add_argument("--planners", nargs="+", default=["learned", "hmars", "oracle"],
                   help="what to play: learned (the checkpoint) and any tabular planner")
    p.add_argument("--quiet", action="store_true")
    _common(p)
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("export", help="ONNX models + metadata + hierarchy arrays for a study simulator")
    p.add_argument("checkpoint", help="a ckpt_*.pt file written by hmars train")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--map", default=None, help="the map whose hierarchy arrays to export (default: the training map)")
    _common(p)
    p.set_defaults(func=cmd_export)


# ------------------------------------------------------------------------------- main


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="YAML config (default: configs/default.yaml)")
    p.add_argument("--json", default=None, metavar="PATH", help="also write the results as JSON")
    p.add_argument("--maps-dir", default=None, help="folder searched first for named maps")


_DEFAULT_ENV_MAPS = ["procedural64", "Boston_0_256"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hmars", description="H-MARS: hierarchical multi-agent search teams")
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB")

    p = sub.add_parser("world", help="load or generate a map, partition it, print/draw the regions")
    p.add_argument("map", nargs="?", default=None, help="map name (e.g. Boston_0_256) or file; default: the config's map")
    p.add_argument("--levels", type=int, default=None, help="hierarchy levels including cells (default 2)")
    p.add_argument("--regions", type=int, default=None, help="regions at the finest region level")
    p.add_argument("--render", default=None, metavar="PATH", help="draw the partition (PNG) like the paper's Fig. 1")
    p.add_argument("--no-cache", action="store_true", help="rebuild the hierarchy instead of reading the cache")
    _common(p)
    p.set_defaults(func=cmd_world)

    p = sub.add_parser("demo", help="the main job for now: map, partition, batched random simulation, pictures")
    p.add_argument("--map", default=None, help="a named/file map instead of the config's procedural one")
    p.add_argument("--out", default=None, help="output folder (default: demo.out of the config)")
    p.add_argument("--steps", type=int, default=None, help="steps to simulate")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _common(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("run", help="play one episode with a planner in the MARS interaction loop")
    p.add_argument("--planner", default="hmars", help="hmars, mars, lhmoa, greedy, lawnmower, random, oracle")
    p.add_argument("--map", default=None, help="a named/file map instead of the config's procedural one")
    p.add_argument("--seed", type=int, default=None, help="episode seed (default: env.seed of the config)")
    p.add_argument("--steps", type=int, default=None, help="step budget (default: env.max_steps)")
    p.add_argument("--compliance", type=float, default=0.9, help="probability a simulated human follows its guidance")
    p.add_argument("--render", default=None, metavar="PATH", help="draw the episode as a GIF")
    p.add_argument("--frame-every", type=int, default=2, help="draw every k-th step")
    _common(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("bench", help="benchmarks (results with --json)")
    p.add_argument("what", choices=["env", "planners", "task"],
                   help="env: simulator throughput; planners: replan time vs map size; task: targets found per planner")
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 64, 256, 1024])
    p.add_argument("--maps", nargs="+", default=_DEFAULT_ENV_MAPS,
                   help="env: procedural64 and/or named maps; planners: grid9x5 random32 random100 city200 and named maps")
    p.add_argument("--replans", type=int, default=20, help="planners: timed replans per map")
    p.add_argument("--cap-s", type=float, default=30.0, help="planners: skip a planner after a replan slower than this")
    p.add_argument("--plot", default=None, metavar="PNG", help="planners: write the log-log plot")
    p.add_argument("--seeds", type=int, default=20, help="task: seeds per planner and map")
    p.add_argument("--planners", nargs="+", default=None,
                   help="planners, task: planners to compare (default: all; task: oracle first)")
    p.add_argument("--planner-budget-s", type=float, default=900.0,
                   help="task: a planner slower than this per map runs on fewer seeds (reported)")
    p.add_argument("--steps", type=int, default=200, help="env: timed steps per repeat; task: steps per episode (the time budget)")
    p.add_argument("--repeats", type=int, default=5, help="repeats (the median is reported)")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's choice)")
    p.add_argument("--workers", type=int, default=2, help="task: worker processes")
    p.add_argument("--quiet", action="store_true")
    _common(p)
    p.set_defaults(func=cmd_bench)
    _add_learning_parsers(sub)
    from hmars_rl.guidance.cli import add_guide_parser  # the guide verb lives with guidance
    add_guide_parser(sub)
    from hmars_rl.study.cli import add_study_parser  # the study verb lives with the study
    add_study_parser(sub)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except HmarsError as exc:
        print(f"hmars: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hmars: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
