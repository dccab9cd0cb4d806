"""``hmars run``: play one episode with a planner in the MARS interaction loop."""

from __future__ import annotations

import argparse

from hmars_rl.cli.common import (
    add_common,
    check_outputs,
    env_config_for_map,
    nonneg_int,
    positive_int,
    print_summary,
    probability,
    write_json,
)
from hmars_rl.guidance.frames import frame, save_gif
from hmars_rl.rollout.episode import make_episode, run_episode


def run(args: argparse.Namespace) -> int:
    check_outputs(args, files=("json", "render"))
    cfg = env_config_for_map(args)
    if args.seed is not None:
        cfg.env.seed = args.seed
    ep = make_episode(cfg.env, args.planner, compliance=args.compliance, human_seed=cfg.env.seed)
    core, planner, humans = ep.core, ep.planner, ep.humans
    frames = []
    every = args.frame_every

    def draw(view, decisions):
        if args.render and int(view.t[0]) % every == 0:
            n_conf = int(view.mine_confirmed.sum())
            n_def = int(view.mine_defused.sum())
            frames.append(frame(view, decisions, caption=f"{args.planner}  t={int(view.t[0])}  "
                                                         f"confirmed {n_conf}  defused {n_def}"))

    log = run_episode(core, planner, humans=humans, seed=cfg.env.seed, max_steps=args.steps, on_step=draw)
    summary = {"planner": args.planner, "map": core.worlds[0].grid.name, "seed": cfg.env.seed,
               "compliance": args.compliance, **log.summary()}
    print_summary(summary)
    if args.render:
        print(f"episode drawn to {save_gif(frames, args.render)} ({len(frames)} frames)")
    write_json(args.json, summary)
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="play one episode with a planner in the MARS interaction loop")
    p.add_argument("--planner", default="hmars", help="hmars, mars, lhmoa, greedy, lawnmower, random, oracle")
    p.add_argument("--map", default=None, help="a named/file map instead of the config's procedural one")
    p.add_argument("--seed", type=nonneg_int, default=None, help="episode seed (default: env.seed of the config)")
    p.add_argument("--steps", type=positive_int, default=None, help="step budget (default: env.max_steps)")
    p.add_argument("--compliance", type=probability, default=0.9, help="probability a simulated human follows its guidance")
    p.add_argument("--render", default=None, metavar="PATH", help="draw the episode as a GIF")
    p.add_argument("--frame-every", type=positive_int, default=2, help="draw every k-th step")
    add_common(p)
    p.set_defaults(func=run)
