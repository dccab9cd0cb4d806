"""Re-solve every Moving AI street-map scenario and compare with the file's optimal length.

For each ``NAME.map`` with a ``NAME.map.scen`` beside it (the five 1024x1024 and the
256x256 street maps by default), load the map 8-connected (octile steps, no corner cutting),
solve every scenario with :func:`hmars_rl.world.paths.scenario_distances` and report the
scenario count, how many lie outside the map's largest component (solved on the raw mask
instead), the largest absolute error, how many match to the tolerance, and the seconds.

    python benchmarks/bench_scen.py --json results/bench_scen.json

The maps and scenarios are by N. R. Sturtevant, "Benchmarks for Grid-Based Pathfinding",
IEEE TCIAIG 4(2), 2012 (https://movingai.com/benchmarks).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hmars_rl.world.grid import GridMap
from hmars_rl.world.maps import load_map, parse_movingai, search_path
from hmars_rl.world.paths import load_scenarios, scenario_distances

DEFAULT_PATTERNS = ("*_1024.map", "*_256.map")
TOLERANCE = 1e-6
#: Scenarios per progress step, taken in order of length so each step's searches are alike.
STEP = 64


def find_maps(maps_dirs: list[Path], patterns: tuple[str, ...]) -> list[tuple[Path, Path]]:
    """(map, scenario file) pairs under ``maps_dirs`` for the maps that have a ``.map.scen``;
    a map name found in several folders is taken from the first."""
    out, seen = [], set()
    for pattern in patterns:
        for folder in maps_dirs:
            for map_path in sorted(folder.glob(pattern)):
                scen = map_path.with_name(map_path.name + ".scen")
                if scen.is_file() and map_path.name not in seen:
                    seen.add(map_path.name)
                    out.append((map_path, scen))
    return out


def check_map(map_path: Path, scen_path: Path) -> dict:
    """Solve one map's scenarios; the figures of one row of the report."""
    t0 = time.perf_counter()
    grid = load_map(map_path, connectivity=8)
    scen = load_scenarios(scen_path)
    load_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    dist = np.full(len(scen), np.nan)
    order = np.argsort(scen["optimal_length"], kind="stable")
    with tqdm(total=len(scen), desc=map_path.stem, unit="scen") as bar:
        for lo in range(0, len(order), STEP):
            at = order[lo : lo + STEP]
            dist[at] = scenario_distances(grid, scen[at])
            bar.update(len(at))
    outside = np.isnan(dist)
    if outside.any():
        # Start or goal on an island the GridMap dropped: solve those on the raw mask.
        raw = GridMap(parse_movingai(map_path.read_text(), source=str(map_path)), name=grid.name, connectivity=8)
        dist[outside] = scenario_distances(raw, scen[outside])
    solve_s = time.perf_counter() - t0
    err = np.abs(dist - scen["optimal_length"])
    return {
        "map": map_path.stem,
        "scenarios": int(len(scen)),
        "free_cells": grid.n_free,
        "outside_largest_component": int(outside.sum()),
        "max_abs_error": float(np.nanmax(err)) if np.isfinite(err).any() else float("inf"),
        "matched": int((err <= TOLERANCE).sum()),
        "seconds": round(solve_s, 3),
        "load_seconds": round(load_s, 3),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--maps-dir", type=Path, default=None, help="folder of the Moving AI maps")
    parser.add_argument("--pattern", action="append", help="map file glob (repeatable); default the street maps")
    parser.add_argument("--json", type=Path, default=None, help="write the report here")
    args = parser.parse_args(argv)
    # Every folder of the search path (the shipped maps hold only the 256 ones with a .map.scen).
    maps_dirs = [args.maps_dir] if args.maps_dir else [d for d in search_path() if d.is_dir()]
    pairs = find_maps(maps_dirs, tuple(args.pattern or DEFAULT_PATTERNS))
    if not pairs:
        print(f"error: no map with a .map.scen in {maps_dirs} (searched {search_path(args.maps_dir)})", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    rows = [check_map(m, s) for m, s in pairs]
    report = {
        "benchmark": "Moving AI scenarios re-solved 8-connected (octile, no corner cutting)",
        "tolerance": TOLERANCE,
        "machine": {"python": platform.python_version(), "cpu_count": os.cpu_count(), "platform": platform.platform()},
        "total_seconds": round(time.perf_counter() - t0, 3),
        "maps": rows,
    }
    for r in rows:
        print(
            f"{r['map']:>16}: {r['matched']}/{r['scenarios']} matched, max |err| {r['max_abs_error']:.2e}, "
            f"{r['outside_largest_component']} outside largest component, {r['seconds']:.1f} s"
        )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0 if all(r["matched"] == r["scenarios"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
