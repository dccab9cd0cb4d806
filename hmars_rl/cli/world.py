"""``hmars world``: load or generate a map, partition it, print and draw the regions."""

from __future__ import annotations

import argparse
import time

from hmars_rl.cli.common import add_common, check_outputs, env_config_for_map, positive_int, print_summary, write_json
from hmars_rl.envs.factory import build_grid, build_world
from hmars_rl.guidance.render import render_partition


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


def run(args: argparse.Namespace) -> int:
    check_outputs(args, files=("json", "render"))

    cfg = env_config_for_map(args)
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
    print_summary(summary)
    if grid.dropped:
        print(f"note: {grid.dropped} free cells outside the largest connected component were dropped")
    if args.render:
        print(f"partition drawn to {render_partition(world, args.render)}")
    write_json(args.json, summary)
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("world", help="load or generate a map, partition it, print/draw the regions")
    p.add_argument("map", nargs="?", default=None, help="map name (e.g. Boston_0_256) or file; default: the config's map")
    p.add_argument("--levels", type=positive_int, default=None, help="hierarchy levels including cells (default 2)")
    p.add_argument("--regions", type=positive_int, default=None, help="regions at the finest region level")
    p.add_argument("--render", default=None, metavar="PATH", help="draw the partition (PNG) like the paper's Fig. 1")
    p.add_argument("--no-cache", action="store_true", help="rebuild the hierarchy instead of reading the cache")
    add_common(p)
    p.set_defaults(func=run)
