"""Tune H-MARS (window, thresholds, travel penalties) on procedural maps only (issue 3).

    python experiments/tune_hmars.py --json results/tune_hmars.json

Every setting plays the episodes of the task benchmark (:mod:`hmars_rl.evaluation.bench_task`:
the default team and task, 200 steps, simulated followers with compliance 0.9) on the
procedural maps ``random100`` and ``city200`` only, never on the street maps, with mine-layout
seeds ``--seed-start`` (100) onwards: disjoint from the evaluation seeds 0-19 of
docs/BENCHMARKS.md. A setting is scored as that benchmark scores a planner: defused mines as a
fraction of the oracle's on the same seed (mean of per-seed ratios, 95% Student-t CI), per map
and pooled over both maps (one ratio per map and seed). Besides the ratio, each setting's gain
over the starting point is the mean and CI of the per-(map, seed) difference in mines defused
(paired: same mines, same simulated humans).

The search starts from the planner's defaults (or ``--base``) and goes coarse then fine:

1. **Coarse**: one parameter at a time over :data:`COARSE`, the others at the start values
   (the start is in every line, so each parameter's line is read against the same base).
2. **Combine**: every parameter at its best coarse value (pooled mean; ties keep the start).
3. **Refine**: from the combined setting, the values next to the best coarse value
   (:func:`between`), for the ``--refine`` parameters whose coarse lines moved the score
   most; each refined value is kept for the next parameter.
4. **Ablation**: the design switches (:data:`SWITCHES`) flipped one at a time at the chosen
   setting. They are not chosen here, only measured.
5. **Checks** (``--check``): the chosen setting with given overrides, e.g. to see whether a
   parameter at the edge of its grid would gain from going further.

The oracle and greedy episodes are played once (greedy as the reference to beat).
``--resume`` reuses the episodes of an earlier result, so that adding checks replays nothing
else. Episodes are deterministic: the same command gives the same table.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import inspect
import json
import math
import platform
import time
from pathlib import Path
from typing import Any, Optional, Sequence

from hmars_rl.evaluation.bench_task import _episode, summarise
from hmars_rl.stats import mean_ci
from hmars_rl.planning import hmars as hm

MAPS = ("random100", "city200")
COMPLIANCE = 0.9  # the task benchmark's simulated followers

#: Coarse values per parameter. Keys name HMARS keyword arguments; ``x.drones`` / ``x.humans``
#: set one group of a per-group parameter.
COARSE: dict[str, list] = {
    "window_radius": [3, 5, 8],
    "local_threshold.humans": [0.25, 0.5, 1.0],
    "local_threshold.drones": [0.25, 0.5, 1.0],
    "travel_penalty.humans": [0.001, 0.003, 0.01, 0.03],
    "travel_penalty.drones": [0.0005, 0.002, 0.008],
}

#: Design switches, not tuned: each is flipped once at the chosen setting (an ablation).
SWITCHES = ("team_regions", "commit")


def defaults() -> dict[str, Any]:
    """The planner's current default of every swept parameter."""
    from hmars_rl.envs.config import EnvConfig

    sig = inspect.signature(hm.HMARS).parameters
    out: dict[str, Any] = {}
    for key in (*COARSE, *SWITCHES):
        name, _, group = key.partition(".")
        if group:
            per_group = {"local_threshold": hm.DEFAULT_LOCAL_THRESHOLD, "travel_penalty": hm.DEFAULT_TRAVEL_PENALTY}
            out[key] = per_group[name][group]
        else:
            out[key] = sig[name].default
    if out["window_radius"] is None:  # the planner's fallback: the config's window
        out["window_radius"] = EnvConfig().observation.window_radius
    return out


def planner_kwargs(setting: dict[str, Any]) -> dict[str, Any]:
    """A flat setting as HMARS keyword arguments (``a.b`` keys grouped into ``{a: {b: ...}}``)."""
    out: dict[str, Any] = {}
    for key, v in setting.items():
        name, _, group = key.partition(".")
        if group:
            out.setdefault(name, {})[group] = float(v)
        else:
            out[name] = v
    return out


def label(setting: dict[str, Any], base: dict[str, Any]) -> str:
    """The parameters where ``setting`` differs from ``base``, e.g. ``window_radius=8``."""
    diff = [f"{k}={setting[k]}" for k in setting if setting[k] != base[k]]
    return ", ".join(diff) or "defaults"


class Runner:
    """Plays episodes in a process pool and keeps them, by setting label."""

    def __init__(self, maps: Sequence[str], seeds: Sequence[int], steps: int, workers: int):
        self.maps, self.seeds, self.steps = tuple(maps), tuple(seeds), steps
        self.pool = cf.ProcessPoolExecutor(max_workers=workers)
        self.episodes: list[dict] = []
        self.seconds: dict[str, float] = {}

    def resume(self, path: str) -> None:
        """Keep the episodes (and their seconds) of an earlier run on the same maps and seeds."""
        old = json.loads(Path(path).read_text())
        if (tuple(old["maps"]), tuple(old["seeds"]), old["steps"]) != (self.maps, self.seeds, self.steps):
            raise SystemExit(f"--resume {path}: maps {old['maps']}, seeds {old['seeds']}, steps {old['steps']} "
                             f"differ from this run's {list(self.maps)}, {list(self.seeds)}, {self.steps}")
        self.episodes = list(old["episodes"])
        self.seconds = dict(old["seconds"])

    def play(self, planner: str, tag: str, params: Optional[dict] = None) -> None:
        """All (map, seed) episodes of ``planner`` with ``params``, tagged ``tag`` as their planner
        (nothing to do when ``tag`` has been played, or resumed)."""
        if tag in self.seconds:
            return
        t0 = time.perf_counter()
        jobs = [(m, planner, s, self.steps, COMPLIANCE, None, {planner: params or {}})
                for m in self.maps for s in self.seeds]
        eps = [dict(e, planner=tag) for e in self.pool.map(_episode, jobs)]
        self.episodes.extend(eps)
        self.seconds[tag] = time.perf_counter() - t0

    def score(self, tag: str) -> dict[str, dict]:
        """Defused / oracle of ``tag`` per map and pooled (``"pooled"``), from bench_task.summarise."""
        mine = [e for e in self.episodes if e["planner"] in (tag, "oracle")]
        pooled = [dict(e, map="pooled", seed=(e["map"], e["seed"])) for e in mine]
        rows = summarise(mine) + summarise(pooled)
        return {r["map"]: {"defused": r["defused"], "defused_vs_oracle": r.get("defused_vs_oracle")}
                for r in rows if r["planner"] == tag}


def pooled_mean(scores: dict[str, dict]) -> float:
    ratio = scores["pooled"]["defused_vs_oracle"]
    return ratio["mean"] if ratio else 0.0


def paired_gain(episodes: list[dict], tag: str, base: str) -> dict:
    """Mean and 95% CI over (map, seed) of defused by ``tag`` minus defused by ``base``."""
    ref = {(e["map"], e["seed"]): e["defused"] for e in episodes if e["planner"] == base}
    d = [e["defused"] - ref[(e["map"], e["seed"])] for e in episodes if e["planner"] == tag]
    m, lo, hi = mean_ci(d)
    return {"mean": m, "ci95": [lo, hi]}


def between(values: list, best: Any) -> list:
    """Refined values next to ``best`` among the coarse ``values``: the midpoints to its
    neighbours, or one step past the grid's edge where ``best`` lies on it. Geometric for
    positive numbers (the grids are roughly logarithmic), arithmetic otherwise; rounded for
    integers."""
    vs = sorted(set(values) | {best})
    i = vs.index(best)
    out = []
    for step in (-1, 1):
        if 0 <= i + step < len(vs):  # halfway to the neighbour
            other = vs[i + step]
            v = math.sqrt(best * other) if best > 0 and other > 0 else (best + other) / 2
        elif 0 <= i - step < len(vs):  # on the grid's edge: as far again past it
            other = vs[i - step]
            v = best * best / other if best > 0 and other > 0 else 2 * best - other
        else:
            continue
        out.append(int(round(v)) if isinstance(best, int) else round(v, 6))
    return [v for v in dict.fromkeys(out) if v not in vs and v >= 0]


def parse_values(items: Sequence[str], option: str) -> dict[str, Any]:
    """``KEY=VALUE`` items as a setting's overrides, typed like the planner's defaults."""
    known, out = defaults(), {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or key not in known:
            raise SystemExit(f"{option} {item!r}: expected KEY=VALUE with KEY one of {sorted(known)}")
        kind = type(known[key])
        out[key] = text.lower() in ("1", "true", "yes") if kind is bool else kind(text)
    return out


def sweep(runner: Runner, base: dict[str, Any], n_refine: int, checks: Sequence[dict[str, Any]] = (),
          progress: bool = True) -> dict:
    """The coarse, combined and refined settings from ``base`` (see the module docstring), then
    the ablations and the ``checks`` (overrides of the chosen setting)."""
    rows: list[dict] = []

    def run(setting: dict[str, Any], stage: str) -> float:
        tag = label(setting, base)
        if all(r["label"] != tag for r in rows):
            runner.play("hmars", tag, planner_kwargs(setting))
            scores = runner.score(tag)
            gain = paired_gain(runner.episodes, tag, "defaults")
            rows.append({"stage": stage, "label": tag, "setting": dict(setting), "scores": scores,
                         "defused_gain_vs_defaults": gain, "seconds": runner.seconds[tag]})
            if progress:
                r = scores["pooled"]["defused_vs_oracle"]
                print(f"[{stage:>8}] {tag:<48} pooled {r['mean']:.3f} [{r['ci95'][0]:.3f}, {r['ci95'][1]:.3f}]"
                      f"  gain {gain['mean']:+.2f}  {runner.seconds[tag]:.0f} s", flush=True)
        return pooled_mean(next(r["scores"] for r in rows if r["label"] == tag))

    def best_of(key: str, values: list, around: dict[str, Any], stage: str) -> tuple[Any, float]:
        """The value of ``key`` with the best pooled score (the others as in ``around``; ties keep
        ``around``'s value) and the spread of the scores."""
        means = {v: run(dict(around, **{key: v}), stage) for v in [around[key], *values]}
        return max(means, key=lambda v: (means[v], v == around[key])), max(means.values()) - min(means.values())

    run(base, "coarse")
    best, spread = dict(base), {}
    for key, values in COARSE.items():
        best[key], spread[key] = best_of(key, values, base, "coarse")
    run(best, "combined")
    chosen = dict(best)
    for key in sorted(COARSE, key=spread.get, reverse=True)[:n_refine]:
        chosen[key], _ = best_of(key, between(COARSE[key], best[key]), chosen, "refine")
    for key in SWITCHES:
        run(dict(chosen, **{key: not chosen[key]}), "ablation")
    for check in checks:
        run(dict(chosen, **check), "check")
    return {"defaults": base, "best_coarse": best, "spread": spread, "chosen": chosen, "settings": rows}


def markdown_table(result: dict) -> str:
    """The settings as a Markdown table: defused / oracle per map and pooled, and the paired gain."""
    maps = [*result["maps"], "pooled"]
    head = "| stage | setting | " + " | ".join(f"{m} defused / oracle" for m in maps) + " | defused gain vs defaults |"
    lines = [head, "|" + "---|" * (len(maps) + 3)]

    def cell(x: Optional[dict]) -> str:
        return "-" if not x else f"{x['mean']:.2f} [{x['ci95'][0]:.2f}, {x['ci95'][1]:.2f}]"

    greedy = result["greedy"]
    lines.append("| reference | greedy | " + " | ".join(cell(greedy[m]["defused_vs_oracle"]) for m in maps) + " | |")
    for row in result["settings"]:
        ratios = " | ".join(cell(row["scores"][m]["defused_vs_oracle"]) for m in maps)
        g = row["defused_gain_vs_defaults"]
        gain = f"{g['mean']:+.2f} [{g['ci95'][0]:+.2f}, {g['ci95'][1]:+.2f}]"
        lines.append(f"| {row['stage']} | {row['label']} | {ratios} | {gain} |")
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--maps", nargs="+", default=list(MAPS), help="procedural maps of make_bench_world")
    p.add_argument("--seeds", type=int, default=10, help="mine layouts per map")
    p.add_argument("--seed-start", type=int, default=100, help="first seed (evaluation uses 0-19)")
    p.add_argument("--steps", type=int, default=200, help="steps per episode (the time budget)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--refine", type=int, default=1, help="parameters refined after the coarse sweep")
    p.add_argument("--base", nargs="*", default=[], metavar="KEY=VALUE",
                   help="start from these values instead of the planner's defaults (e.g. window_radius=5)")
    p.add_argument("--check", action="append", default=[], metavar="KEY=VALUE[,KEY=VALUE]",
                   help="after the sweep, also play the chosen setting with these overrides (repeatable)")
    p.add_argument("--resume", default=None, help="reuse the episodes of this earlier --json result")
    p.add_argument("--json", default=None, help="write the result here")
    args = p.parse_args(argv)
    street = [m for m in args.maps if m not in ("random32", "random100", "city200")]
    if street:
        p.error(f"tuning runs on procedural maps only, not {street}")
    if args.seed_start < 20:
        p.error(f"--seed-start {args.seed_start}: seeds 0-19 are the evaluation seeds")
    t0 = time.perf_counter()
    runner = Runner(args.maps, range(args.seed_start, args.seed_start + args.seeds), args.steps, args.workers)
    if args.resume:
        runner.resume(args.resume)
    base = dict(defaults(), **parse_values(args.base, "--base"))
    checks = [parse_values(c.split(","), "--check") for c in args.check]
    with runner.pool:
        runner.play("oracle", "oracle")
        runner.play("greedy", "greedy")
        result = sweep(runner, base, args.refine, checks)
        result["greedy"] = runner.score("greedy")
    result.update(benchmark="H-MARS tuning, procedural maps", maps=args.maps, seeds=list(runner.seeds),
                  steps=args.steps, compliance=COMPLIANCE, workers=args.workers, coarse=COARSE, switches=SWITCHES,
                  wall_s=time.perf_counter() - t0, machine={"python": platform.python_version()},
                  seconds=runner.seconds, played_s=sum(runner.seconds.values()), episodes=runner.episodes)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1, default=float))
    print(markdown_table(result))
    print(f"chosen: {label(result['chosen'], result['defaults'])}; wall {result['wall_s']:.0f} s")
    return result


if __name__ == "__main__":
    main()
