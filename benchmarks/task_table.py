"""The table of a (resumable) task benchmark's episodes file:
`python benchmarks/task_table.py results/bench_task_streets.jsonl --json results/bench_task_streets.json`.

Reads the JSONL that `hmars bench task --episodes FILE` appends to (a run may still be going,
or have been stopped), summarises it with the benchmark's own `summarise` (mean and 95% Student-t
CI over seeds; fractions of the oracle on the same seeds) and prints one Markdown row per
planner: defused mines per map with the seeds behind each, and the median replan time; then
H-MARS less each other planner on the same (map, seed) with a Wilcoxon test (``paired``).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from hmars_rl.evaluation.bench_task import EpisodeFile, summarise
from hmars_rl.replicate.verdicts import paired_planners


def cell(row: dict | None, key: str) -> str:
    if row is None:
        return "-"
    m = row.get(key)
    if m is None:
        return "-"
    lo, hi = m["ci95"]
    ci = "" if math.isnan(lo) else f" [{lo:.2f}, {hi:.2f}]"  # NaN for one seed
    return f"{m['mean']:.2f}{ci} ({m.get('seeds', row['seeds'])})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("episodes", type=Path)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--compliance", type=float, default=0.9)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    episodes = EpisodeFile(args.episodes, args.steps, args.compliance).episodes
    rows = summarise(episodes)
    maps = sorted({r["map"] for r in rows})
    planners = list(dict.fromkeys(r["planner"] for r in rows))
    by = {(r["map"], r["planner"]): r for r in rows}
    print("| planner | " + " | ".join(f"{m}: defused (seeds)" for m in maps) + " | "
          + " | ".join(f"{m}: of the oracle's" for m in maps) + " | replan ms (median) |")
    print("|---" * (2 * len(maps) + 2) + "|")
    for p in planners:
        ms = [by[(m, p)]["replan_ms_median"] for m in maps if (m, p) in by]
        print(f"| {p} | " + " | ".join(cell(by.get((m, p)), "defused") for m in maps) + " | "
              + " | ".join(cell(by.get((m, p)), "defused_vs_oracle") for m in maps) + " | "
              + ", ".join(f"{x:.0f}" for x in ms) + " |")
    secs = {}
    for e in episodes:
        secs.setdefault((e["map"], e["planner"]), []).append(e["seconds"])
    for (m, p), s in sorted(secs.items()):
        print(f"{m} {p}: {len(s)} episodes, {sum(s) / len(s):.0f} s each on average")
    # H-MARS against each other planner on the same (map, seed): hmars replicate's test of 4.1.
    paired = [paired_planners(episodes, "hmars", p) for p in planners if p not in ("hmars", "oracle")] \
        if "hmars" in planners else []
    for t in paired:
        ci = t["diff_ci95"] or [math.nan, math.nan]
        print(f"hmars - {t['b']}: {t['diff_mean']:.2f} [{ci[0]:.2f}, {ci[1]:.2f}] defused over {t['n']} (map, seed) "
              f"pairs, Wilcoxon p {t['p']:.3g}; per map " + "; ".join(
                  f"{m['map']} {m['diff_mean']:.2f} [{m['diff_ci95'][0]:.2f}, {m['diff_ci95'][1]:.2f}] ({m['n']})"
                  for m in t["per_map"]))
    if args.json:
        args.json.write_text(json.dumps({"benchmark": "targets found within a time budget", "steps": args.steps,
                                         "compliance": args.compliance, "rows": rows, "paired": paired,
                                         "episodes": episodes}, indent=1) + "\n")


if __name__ == "__main__":
    main()
