"""Time per full replan (all agents) of every planner on maps of growing size (paper 4.1).

For each map an episode is driven by H-MARS (the teacher) with compliant simulated humans; at
each of ``replans`` consecutive steps after a warm-up every planner plans on the same view (a
realistic mid-episode belief) and its wall time is recorded. A planner whose first replan on a
map exceeds ``cap_s`` is skipped on that map and every larger one, and reported so.
"""

from __future__ import annotations

import platform
import statistics
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch
from tqdm import tqdm

from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.core import SearchCore
from hmars_rl.envs.view import planner_view
from hmars_rl.humans.follower import FollowerHuman
from hmars_rl.planning import make_planner
from hmars_rl.world import World
from hmars_rl.world.generators import generate
from hmars_rl.world.grid import GridMap
from hmars_rl.world.hierarchy import build_hierarchy
from hmars_rl.world.maps import load_map

PLANNER_NAMES = ("hmars", "mars", "lhmoa", "greedy", "lawnmower", "random")
STREET_256 = ("Berlin_0_256", "Berlin_1_256", "Boston_0_256", "NewYork_0_256", "Paris_0_256", "Paris_1_256")
STREET_1024 = ("Berlin_0_1024", "Boston_0_1024", "NewYork_0_1024", "Paris_0_1024", "Paris_1_1024")
DEFAULT_MAPS = ("grid9x5", "random32", "random100", "city200") + STREET_256 + STREET_1024


def bench_grid(name: str, maps_dir: str | None = None) -> tuple[GridMap, int | None]:
    """The grid of a benchmark world and the regions asked of its hierarchy (None: the default):
    the paper's 45-state game, procedural maps, street maps. Cheap (no hierarchy), so a missing
    map is refused (MapError) before any work."""

    n_regions = None
    if name == "grid9x5":  # the 45-state Minesweeper game of MARS
        grid = GridMap.from_occupancy(np.ones((9, 5), dtype=bool), name="grid9x5")
    elif name == "random32":
        grid = generate("random", 32, 32, seed=0, density=0.2)
    elif name == "random100":  # about 10,000 cells in 100 regions, as the paper's Fig. 1
        grid = generate("random", 100, 100, seed=0, density=0.1)
        n_regions = 100
    elif name == "city200":  # the study map's size, about 40,000 cells
        grid = generate("city", 200, 200, seed=0)
    else:
        grid = load_map(name, maps_dir=maps_dir)
    return grid, n_regions


def make_bench_world(name: str, maps_dir: Optional[str] = None) -> World:
    """The worlds of the benchmark (:func:`bench_grid`) with their hierarchies."""
    grid, n_regions = bench_grid(name, maps_dir)
    return World(grid, build_hierarchy(grid, n_regions=n_regions))


def _percentile(xs: Sequence[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q))


def run_planner_benchmark(*, maps: Sequence[str] = DEFAULT_MAPS, planners: Sequence[str] = PLANNER_NAMES,
                          replans: int = 20, warmup: int = 10, cap_s: float = 30.0, seed: int = 0,
                          maps_dir: Optional[str] = None, progress: bool = True) -> dict:
    """Run the benchmark; rows of median/p95 seconds per (map, planner)."""

    rows, capped = [], {}
    for name in tqdm(maps, desc="maps", disable=not progress):
        world = make_bench_world(name, maps_dir)
        n_targets = min(8, max(1, world.grid.n_free // 10))
        cfg_map = EnvConfig()
        cfg_map.targets.n_targets = n_targets
        cfg_map.max_steps = warmup + replans + 1
        core = SearchCore(cfg_map, [world], 1)
        core.reset(seed=seed)
        view = planner_view(core, 0)
        driver = make_planner("hmars", cfg_map)
        humans = {i: FollowerHuman(1.0, seed=i) for i, g in enumerate(core.agent_group) if g == "humans"}
        timed = {p: make_planner(p, cfg_map) for p in planners if p not in capped}
        times: dict[str, list[float]] = {p: [] for p in timed}
        for step in range(warmup + replans):
            if step >= warmup:
                for p, planner in timed.items():
                    if p in capped:
                        continue
                    t0 = time.perf_counter()
                    planner.plan(view)
                    dt = time.perf_counter() - t0
                    times[p].append(dt)
                    if dt > cap_s:
                        capped[p] = f"first replan on {name} ({world.grid.n_free} states) took {dt:.1f} s > cap {cap_s} s"
            decisions = driver.plan(view)
            actions = np.array([humans[i].act(view, i, decisions[n], cfg_map) if i in humans else decisions[n].action
                                for i, n in enumerate(view.agent_names)])
            core.step(torch.from_numpy(actions)[None])
        for p, ts in times.items():
            if not ts:
                continue
            rows.append({"map": name, "states": world.grid.n_free, "regions": world.finest.n_regions, "planner": p,
                         "replans": len(ts), "median_s": statistics.median(ts), "p95_s": _percentile(ts, 95),
                         "times_s": ts,
                         "note": capped.get(p, "") if len(ts) < replans else ""})
        if progress:
            line = "  ".join(f"{r['planner']} {1000 * r['median_s']:.1f}ms" for r in rows if r["map"] == name)
            tqdm.write(f"{name:>16} N={world.grid.n_free:<7} {line}")
    return {"benchmark": "planner replan time", "agents": "2 drones + 2 humans", "replans": replans,
            "cap_s": cap_s, "skipped": capped, "machine": {"threads": torch.get_num_threads(),
                                                             "python": platform.python_version()},
            "rows": rows}


def plot_planner_times(result: dict, path: str | Path) -> Path:
    """Log-log plot of median replan time vs states, one line per planner."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 4.5))
    ax = fig.add_subplot()
    for p in sorted({r["planner"] for r in result["rows"]}):
        pts = sorted((r["states"], r["median_s"]) for r in result["rows"] if r["planner"] == p)
        ax.plot([x for x, _ in pts], [1000 * y for _, y in pts], marker="o", label=p)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("states (free cells)")
    ax.set_ylabel("median full replan, 4 agents (ms)")
    ax.set_title("Planner replan time vs map size")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    return path
