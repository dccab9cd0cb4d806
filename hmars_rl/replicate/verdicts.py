"""What the simulation says about each hypothesis of the paper's section 4, and how strongly.

Every hypothesis gets one verdict, decided by a stated statistic at ``ALPHA`` = 0.05:

- ``supported``: the decisive tests all go the hypothesis's way at the level;
- ``not supported``: a decisive test goes the other way at the level;
- ``inconclusive``: neither (an interval that holds 0, too few pairs, a mix).

The hypotheses as this simulation can measure them:

- **4.1 time** (H-MARS faster than MARS, more so as the states grow): per map the ratio of
  median replan times MARS / H-MARS and a Mann-Whitney test of the two samples of replan times
  (Holm over the maps), and the slope of log10(ratio) against log10(states) with its 95%
  Student-t interval. Supported when H-MARS is faster at the level on every map of at least
  ``MIN_STATES`` states where both ran and the slope's interval lies above 0.
- **4.1 targets** (H-MARS ahead of LH-MOA* in mines within the time window): the paired
  difference of mines defused over (map, seed), Wilcoxon signed-rank; MARS against H-MARS and
  the oracle's share are reported beside it.
- **4.2 load** (the dynamic heatmap, type 4, better than types 1-3): the paper asks experts; the
  proxy here is the visual load, items read per step (fewer is better), paired over episodes
  (the four types are measured on the same steps), Wilcoxon, Holm over the three pairs.
  Salience of the recommended target is reported beside it.
- **4.3** the study's hypotheses H1-H3 (:mod:`hmars_rl.study.stats`), each decided from its
  Holm-adjusted paired tests: supported when all are ``supported``, not supported when any is
  ``opposite``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import scipy.stats

from hmars_rl.stats import mean_ci
from hmars_rl.study.stats import ALPHA, holm, paired_test

#: Maps smaller than this are reported but do not decide 4.1 time: on the 45-state game both
#: planners take milliseconds and the hypothesis is about large state spaces.
MIN_STATES = 1000


def _finite(x) -> float | None:
    return float(x) if x is not None and math.isfinite(float(x)) else None


def slope_ci(x: Sequence[float], y: Sequence[float]) -> dict:
    """Least-squares slope of ``y`` on ``x`` with its 95% Student-t interval (n - 2 degrees of freedom)."""
    n = len(x)
    if n < 3:
        return {"slope": None, "ci95": None, "n": n}
    fit = scipy.stats.linregress(x, y)
    h = float(scipy.stats.t.ppf(0.975, n - 2) * fit.stderr)
    return {"slope": float(fit.slope), "ci95": [float(fit.slope) - h, float(fit.slope) + h], "n": n}


def planning_time(planners: dict) -> dict:
    """4.1 time from ``run_planner_benchmark``'s result (module docstring)."""
    rows = {(r["map"], r["planner"]): r for r in planners["rows"]}
    maps = list(dict.fromkeys(r["map"] for r in planners["rows"]))
    per_map = []
    for m in maps:
        h, k = rows.get((m, "hmars")), rows.get((m, "mars"))
        if h is None:
            continue
        entry = {"map": m, "states": h["states"], "hmars_ms": 1000 * h["median_s"]}
        if k is None or k["replans"] < planners["replans"]:
            entry.update(mars_ms=None, note=planners.get("skipped", {}).get("mars", "MARS not run"))
        else:
            entry.update(mars_ms=1000 * k["median_s"], ratio=k["median_s"] / h["median_s"],
                         p=float(scipy.stats.mannwhitneyu(k["times_s"], h["times_s"]).pvalue))
        per_map.append(entry)
    both = [e for e in per_map if e.get("ratio") is not None]
    for e, p in zip(both, holm([e["p"] for e in both])):
        e["p_holm"] = p
    fit = slope_ci([math.log10(e["states"]) for e in both], [math.log10(e["ratio"]) for e in both])
    large = [e for e in both if e["states"] >= MIN_STATES]
    faster = [e for e in large if e["ratio"] > 1 and e["p_holm"] < ALPHA]
    slower = [e for e in large if e["ratio"] < 1 and e["p_holm"] < ALPHA]
    grows = fit["ci95"] is not None and fit["ci95"][0] > 0
    if large and len(faster) == len(large) and grows:
        verdict = "supported"
    elif slower or (fit["ci95"] is not None and fit["ci95"][1] < 0):
        verdict = "not supported"
    else:
        verdict = "inconclusive"
    return {"id": "4.1-time", "verdict": verdict, "maps": per_map, "slope": fit, "decided_on": len(large),
            "faster_on": len(faster), "slower_on": len(slower)}


def _defused(episodes: Sequence[dict], planner: str) -> dict:
    return {(e["map"], e["seed"]): e["defused"] for e in episodes if e["planner"] == planner}


def paired_planners(episodes: Sequence[dict], a: str, b: str) -> dict:
    """Mines defused by ``a`` less ``b`` on the same (map, seed): pooled Wilcoxon test, and per map
    the mean paired difference with its 95% interval."""
    da, db = _defused(episodes, a), _defused(episodes, b)
    keys = sorted(set(da) & set(db))
    test = paired_test([da[k] for k in keys], [db[k] for k in keys], "wilcoxon")
    per_map = []
    for m in sorted({k[0] for k in keys}):
        d = [da[k] - db[k] for k in keys if k[0] == m]
        mean, lo, hi = mean_ci(d)
        per_map.append({"map": m, "n": len(d), "diff_mean": mean, "diff_ci95": [lo, hi]})
    return {"a": a, "b": b, **test, "per_map": per_map}


def targets(task: dict) -> dict:
    """4.1 targets from ``run_task_benchmark``'s result (module docstring)."""
    eps = task["episodes"]
    main = paired_planners(eps, "hmars", "lhmoa")
    if main["n"] < 2 or not math.isfinite(main["p"]):
        verdict = "inconclusive"
    elif main["p"] < ALPHA:
        verdict = "supported" if main["diff_mean"] > 0 else "not supported"
    else:
        verdict = "inconclusive"
    planners = {e["planner"] for e in eps}
    beside = [paired_planners(eps, "hmars", p) for p in ("mars", "greedy") if p in planners]
    oracle = [{"map": r["map"], "planner": r["planner"], **r["defused_vs_oracle"]} for r in task["rows"]
              if "defused_vs_oracle" in r and r["planner"] != "oracle"]
    return {"id": "4.1-targets", "verdict": verdict, "test": main, "beside": beside, "of_oracle": oracle}


def guidance_load(guidance: dict) -> dict:
    """4.2 load from ``run_guidance_comparison``'s result (module docstring)."""
    per = guidance["per_episode"]
    names = list(guidance["types"])
    dynamic = names[-1]
    rows = []
    for other in names[:-1]:
        row = {"other": other}
        for metric in ("items", "salience"):
            a = [e["types"][dynamic][metric] for e in per]
            b = [e["types"][other][metric] for e in per]
            row[metric] = paired_test([math.nan if x is None else x for x in a],
                                      [math.nan if x is None else x for x in b], "wilcoxon")
        rows.append(row)
    for row, p in zip(rows, holm([r["items"]["p"] for r in rows])):
        row["items"]["p_holm"] = p
    lower = [r for r in rows if _finite(r["items"]["p_holm"]) is not None and r["items"]["p_holm"] < ALPHA
             and r["items"]["diff_mean"] < 0]
    higher = [r for r in rows if _finite(r["items"]["p_holm"]) is not None and r["items"]["p_holm"] < ALPHA
              and r["items"]["diff_mean"] > 0]
    verdict = "supported" if len(lower) == len(rows) else ("not supported" if higher else "inconclusive")
    return {"id": "4.2-load", "verdict": verdict, "type": dynamic, "pairs": rows,
            "lower_than": [r["other"] for r in lower], "higher_than": [r["other"] for r in higher]}


STUDY_HYPOTHESES = {
    "H1": "4.3-leadership",
    "H2": "4.3-performance",
    "H3": "4.3-workload",
}


def study(result: dict) -> list[dict]:
    """4.3: one verdict per study hypothesis from its Holm-adjusted tests (module docstring)."""
    out = []
    tests = result["summary"]["tests"]
    for hyp, ident in STUDY_HYPOTHESES.items():
        sel = [t for t in tests if t["hypothesis"] == hyp]
        outcomes = [t["outcome"] for t in sel]
        if sel and all(o == "supported" for o in outcomes):
            verdict = "supported"
        elif "opposite" in outcomes:
            verdict = "not supported"
        else:
            verdict = "inconclusive"
        out.append({"id": ident, "study_hypothesis": hyp, "verdict": verdict, "tests": sel,
                    "supported": outcomes.count("supported"), "opposite": outcomes.count("opposite"),
                    "of": len(sel)})
    return out


def all_verdicts(sections: dict) -> list[dict]:
    """Every hypothesis whose section ran, in the paper's order."""
    out = []
    if "planners" in sections:
        out.append(planning_time(sections["planners"]))
    if "task" in sections:
        out.append(targets(sections["task"]))
    if "guidance" in sections:
        out.append(guidance_load(sections["guidance"]))
    if "study" in sections:
        out += study(sections["study"])
    return out

