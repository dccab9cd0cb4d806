"""Benchmark of :func:`hmars_rl.world.hierarchy.build_hierarchy` (cache off, map loading excluded).

For each map and level count: the median over ``--repeats`` builds of the total time and of
each stage (METIS, fragment merge / connectivity check, level arrays, travel matrix), with the
cell, region and edge-cut counts. Usage::

    python benchmarks/bench_hierarchy.py [--repeats 3] [--json out.json]
    python benchmarks/bench_hierarchy.py --case Boston_0_1024:2 --case den312d:3
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import scipy

from hmars_rl.world.hierarchy import build_hierarchy
from hmars_rl.world.maps import load_map

#: (map, levels) pairs run by default.
DEFAULT_CASES: tuple[tuple[str, int], ...] = (
    ("Boston_0_256", 2),
    ("Boston_0_256", 3),
    ("Berlin_0_1024", 2),
    ("Boston_0_1024", 2),
    ("NewYork_0_1024", 2),
    ("Paris_0_1024", 2),
    ("Paris_1_1024", 2),
    ("Boston_0_1024", 3),
)
STAGES = ("metis", "connectivity", "levels", "travel")


def parse_case(text: str) -> tuple[str, int]:
    """``MAP:LEVELS`` (levels default 2)."""
    name, _, levels = text.partition(":")
    return name, int(levels or 2)


def bench_case(name: str, levels: int, repeats: int) -> dict:
    """Median timings of ``repeats`` uncached builds of one map."""
    t0 = time.perf_counter()
    grid = load_map(name)
    _ = grid.graph  # built once per map: part of loading, not of the hierarchy
    load_s = time.perf_counter() - t0
    totals, stages = [], {s: [] for s in STAGES}
    for _ in range(repeats):
        t = time.perf_counter()
        h = build_hierarchy(grid, levels=levels, cache_dir=None)
        totals.append(time.perf_counter() - t)
        for s in STAGES:
            stages[s].append(h.stage_seconds.get(s, 0.0))
    med = {s: statistics.median(v) for s, v in stages.items()}
    total = statistics.median(totals)
    return {
        "map": name,
        "levels": levels,
        "cells": grid.n_free,
        "regions": [lv.n_regions for lv in h.levels],
        "edge_cut": [lv.cut for lv in h.levels],
        "graph_edges": grid.graph.nnz // 2,
        "travel_mib": round(sum(lv.travel.nbytes for lv in h.levels) / 2**20, 1),
        "load_s": round(load_s, 3),
        "total_s": round(total, 3),
        "total_runs_s": [round(t, 3) for t in totals],
        "metis_s": round(med["metis"], 3),
        "rest_s": round(total - med["metis"], 3),
        "stages_s": {s: round(v, 3) for s, v in med.items()},
    }


def helper_start_s(repeats: int) -> float:
    """Median time of a METIS helper's first partition (a 4-cycle in 2 parts), the process start
    included: what the first build of a process pays on top (hmars_rl.world.metis_process)."""
    from hmars_rl.world import metis_process

    ring = (np.array([0, 2, 4, 6, 8]), np.array([1, 3, 0, 2, 1, 3, 0, 2]), 2, 0)
    times = []
    for _ in range(repeats):
        metis_process.close_helper()
        t = time.perf_counter()
        metis_process.parts([ring])
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def machine() -> dict:
    return {
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "pymetis": importlib.metadata.version("pymetis"),
    }


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", action="append", type=parse_case, help="MAP[:LEVELS], repeatable (default: the set above)")
    ap.add_argument("--repeats", type=int, default=3, help="builds per case; the median is reported")
    ap.add_argument("--json", type=Path, help="write the results here")
    args = ap.parse_args(argv)
    cases = args.case or list(DEFAULT_CASES)
    start = helper_start_s(args.repeats)
    print(f"METIS helper start (first partition of a new helper): {start:.3f} s")
    rows = []
    header = f"{'map':<16} {'L':>1} {'cells':>8} {'regions':>12} {'edge cut':>15} {'total s':>8} {'metis s':>8} {'rest s':>7}  stages"
    print(header)
    for name, levels in cases:
        row = bench_case(name, levels, args.repeats)
        rows.append(row)
        regions = "/".join(map(str, row["regions"]))
        cut = "/".join(map(str, row["edge_cut"]))
        stages = " ".join(f"{k}={v:.3f}" for k, v in row["stages_s"].items())
        print(
            f"{name:<16} {levels:>1} {row['cells']:>8} {regions:>12} {cut:>15} "
            f"{row['total_s']:>8.3f} {row['metis_s']:>8.3f} {row['rest_s']:>7.3f}  {stages}",
            flush=True,
        )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        payload = {"benchmark": "build_hierarchy", "repeats": args.repeats, "machine": machine(),
                   "helper_start_s": round(start, 3), "results": rows}
        args.json.write_text(json.dumps(payload, indent=2) + "\n")
        print(f"wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
