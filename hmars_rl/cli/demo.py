"""``make demo``: build the map, partition it, run a short batched random simulation, draw it."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from tqdm import tqdm

from hmars_rl.cli.common import add_common, check_output_dir, check_outputs, env_config_for_map, positive_int, write_json
from hmars_rl.cli.world import world_summary
from hmars_rl.envs.core import SearchCore, sample_legal_actions
from hmars_rl.envs.factory import build_grid, build_world, check_start_cells
from hmars_rl.envs.view import planner_view
from hmars_rl.experiment import ExperimentConfig
from hmars_rl.guidance.render import render_belief_from_view, render_partition


def run_demo(cfg: ExperimentConfig, *, progress: bool = True) -> dict:
    """Run the demo job of ``cfg`` and return its summary (also printed)."""

    out = Path(cfg.demo.out)
    out.mkdir(parents=True, exist_ok=True)
    grid = build_grid(cfg.env.map)
    t0 = time.perf_counter()
    world = build_world(grid, cfg.env.hierarchy)
    summary = {"world": world_summary(world, time.perf_counter() - t0)}
    check_start_cells(cfg.env, [world])
    print(f"map {grid.name}: {grid.height}x{grid.width}, {grid.n_free} free cells, "
          f"{world.finest.n_regions} regions, edge cut {world.finest.cut}")
    core = SearchCore(cfg.env, [world], cfg.demo.batch_size)
    core.reset(seed=cfg.env.seed)
    gen = torch.Generator().manual_seed(cfg.env.seed)
    episodes = confirmed = defused = 0
    returns = torch.zeros(core.B)
    finished_returns: list[float] = []
    t0 = time.perf_counter()
    for _ in tqdm(range(cfg.demo.steps), desc="simulating", unit="step", disable=not progress):
        res = core.step(sample_legal_actions(core.action_mask(), gen))
        returns += res.reward
        confirmed += int(res.confirmed.sum())
        defused += int(res.defused.sum())
        done = res.terminated | res.truncated
        if done.any():
            episodes += int(done.sum())
            finished_returns += returns[done].tolist()
            returns[done] = 0
            core.reset(done)
    sim_s = time.perf_counter() - t0
    view = planner_view(core, 0)
    pictures = {
        "partition": str(render_partition(world, out / "partition.png")),
        "belief": str(render_belief_from_view(view, out / "belief.png",
                                              title=f"belief after {int(view.t[0])} steps (env 0, random team)")),
    }
    summary["simulation"] = {
        "batch_size": core.B,
        "steps": cfg.demo.steps,
        "env_steps": core.B * cfg.demo.steps,
        "env_steps_per_s": round(core.B * cfg.demo.steps / sim_s, 1),
        "episodes_finished": episodes,
        "mines_confirmed": confirmed,
        "mines_defused": defused,
        "mean_belief_entropy_nats": round(float(core.entropy().mean()), 3),
    }
    summary["pictures"] = pictures
    sim = summary["simulation"]
    print(f"simulated {sim['env_steps']} env-steps ({sim['env_steps_per_s']:.0f}/s): "
          f"{confirmed} mines confirmed, {defused} defused, {episodes} episodes finished")
    for name, path in pictures.items():
        print(f"{name}: {path}")
    return summary


def run(args: argparse.Namespace) -> int:
    check_outputs(args, files=("json",), folders=("out",))
    cfg = env_config_for_map(args)
    if args.out:
        cfg.demo.out = args.out
    if args.steps is not None:
        cfg.demo.steps = args.steps
    cfg.demo.validate()
    check_output_dir(cfg.demo.out, "demo.out")
    summary = run_demo(cfg, progress=not args.quiet)
    write_json(args.json or str(Path(cfg.demo.out) / "summary.json"), summary)
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="the main job for now: map, partition, batched random simulation, pictures")
    p.add_argument("--map", default=None, help="a named/file map instead of the config's procedural one")
    p.add_argument("--out", default=None, help="output folder (default: demo.out of the config)")
    p.add_argument("--steps", type=positive_int, default=None, help="steps to simulate")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_common(p)
    p.set_defaults(func=run)
