"""``report.md`` and ``report.json`` of ``hmars replicate``: one paragraph per hypothesis with the
statistic that decides it, the sections' tables and the plots beside the Markdown.

Every number in the Markdown is formatted by :func:`num` or :func:`pval` from a value held in
``report.json`` (the verdicts) or in the section files it names, so a reader (or a test) can
check one against the other.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import markdown
import numpy as np

from hmars_rl.guidance.compare import comparison_markdown
from hmars_rl.guidance.render import new_figure, save_figure
from hmars_rl.study.stats import study_markdown

PLANNER_NAMES = {"oracle": "oracle", "hmars": "H-MARS", "mars": "MARS", "lhmoa": "LH-MOA*", "greedy": "greedy",
                 "lawnmower": "lawnmower", "random": "random"}
CLAIMS = {
    "4.1-time": "H-MARS plans significantly faster than MARS, particularly as the number of states grows",
    "4.1-targets": "H-MARS outpaces LH-MOA* in targets found within the time window",
    "4.2-load": "the dynamic PMF (type 4) rates better than types 1-3 (workload, interpretability, usefulness)",
    "4.3-leadership": "the participant is measured leading (Granger) more while it has the heatmap (C1, C3) "
                      "than while it has arrows only (C2, C3)",
    "4.3-performance": "condition 3 outperforms conditions 1 and 2 on mines defused and team fluency",
    "4.3-workload": "workload is highest in condition 1, then 2, then 3",
}


def num(x: float | None, digits: int = 2) -> str:
    """A number of the report: ``n/a`` for None or NaN, thousands separated from 1,000 on."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:,.0f}" if abs(x) >= 1000 else f"{x:.{digits}f}"


def pval(p: float | None) -> str:
    """A p-value of the report (3 significant digits)."""
    if p is None or (isinstance(p, float) and not math.isfinite(p)):
        return "n/a"
    return f"{p:.3g}"


def interval(ci: list | None, digits: int = 2) -> str:
    return "[n/a]" if not ci else f"[{num(ci[0], digits)}, {num(ci[1], digits)}]"


def _planners(task: dict) -> list[str]:
    """The task's planners in the paper's order (oracle, H-MARS, MARS, LH-MOA*, then the rest)."""
    order = list(PLANNER_NAMES)
    return sorted({e["planner"] for e in task["episodes"]}, key=lambda p: (order.index(p) if p in order else len(order), p))


def plot_targets(task: dict, path: str | Path) -> Path:
    """Mines defused per planner and map, mean and 95% CI over seeds (the seeds at the foot of the bars)."""
    rows = task["rows"]
    maps = list(dict.fromkeys(r["map"] for r in rows))
    planners = _planners(task)
    by = {(r["map"], r["planner"]): r for r in rows}
    fig = new_figure((max(5.5, 1.8 + 1.3 * len(maps) * len(planners) / 3), 3.8))
    ax = fig.add_subplot()
    width = 0.8 / len(planners)
    x = np.arange(len(maps))
    for j, p in enumerate(planners):
        cells = [by.get((m, p)) for m in maps]
        mean = np.array([c["defused"]["mean"] if c else np.nan for c in cells], float)
        lo = np.array([c["defused"]["ci95"][0] if c else np.nan for c in cells], float)
        hi = np.array([c["defused"]["ci95"][1] if c else np.nan for c in cells], float)
        pos = x + (j - (len(planners) - 1) / 2) * width
        ax.bar(pos, np.nan_to_num(mean), width, yerr=np.nan_to_num(np.abs([mean - lo, hi - mean])), capsize=2,
               label=PLANNER_NAMES.get(p, p), edgecolor="0.2", linewidth=0.4)
        for xp, c in zip(pos, cells):
            if c:
                ax.text(xp, 0.02, str(c["seeds"]), ha="center", va="bottom", fontsize=6, color="white")
    ax.set_xticks(x)
    ax.set_xticklabels(maps, fontsize=8)
    ax.set_ylim(bottom=0)
    ax.set_ylabel(f"mines defused in {task['steps']} steps")
    ax.set_title("Mines defused: mean, 95% CI over seeds (seeds at the foot)", fontsize=8)
    ax.grid(axis="y", alpha=0.3, linewidth=0.5)
    ax.legend(fontsize=7, frameon=False, ncol=len(planners))
    fig.tight_layout()
    return save_figure(fig, path, 140)


# ------------------------------------------------------------------------------- paragraphs


def _time(v: dict) -> list[str]:
    lines = ["| map | states | H-MARS ms (median) | MARS ms (median) | MARS / H-MARS | Holm p (Mann-Whitney) |",
             "|---|---:|---:|---:|---:|---:|"]
    for e in v["maps"]:
        if e.get("ratio") is None:
            lines.append(f"| {e['map']} | {e['states']:,} | {num(e['hmars_ms'])} | - | - | {e['note']} |")
        else:
            lines.append(f"| {e['map']} | {e['states']:,} | {num(e['hmars_ms'])} | {num(e['mars_ms'])} | "
                         f"{num(e['ratio'])} | {pval(e['p_holm'])} |")
    s = v["slope"]
    growth = (f"the slope of log10(MARS / H-MARS) against log10(states) is {num(s['slope'])} "
              f"{interval(s['ci95'])} over {s['n']} maps" if s["slope"] is not None
              else f"too few maps ({s['n']}) for the slope")
    text = (f"H-MARS is faster at the 5% level (Holm) on {v['faster_on']} of the {v['decided_on']} maps of at least "
            f"1,000 states where both planners ran, slower on {v['slower_on']}; {growth} "
            "(above 0: the gap widens with the states). Verdict: "
            f"**{v['verdict']}** (decided by the Holm p of every such map and the slope's 95% interval).")
    return [text, ""] + lines


def _pair(t: dict) -> str:
    return (f"{PLANNER_NAMES[t['a']]} - {PLANNER_NAMES[t['b']]} = {num(t['diff_mean'])} {interval(t['diff_ci95'])} "
            f"mines over {t['n']} (map, seed) pairs, Wilcoxon p {pval(t['p'])}")


def _targets(v: dict, task: dict) -> list[str]:
    t = v["test"]
    per_map = "; ".join(f"{m['map']} {num(m['diff_mean'])} {interval(m['diff_ci95'])} ({m['n']})" for m in t["per_map"])
    beside = " ".join(f"Beside it: {_pair(b)}." for b in v["beside"])
    text = (f"Mines defused in {task['steps']} steps (compliance {task['compliance']:g}): {_pair(t)}; per map "
            f"{per_map}. Verdict: **{v['verdict']}** (decided by the Wilcoxon p of the pooled pairs). {beside}")
    maps = list(dict.fromkeys(r["map"] for r in task["rows"]))
    planners = _planners(task)
    by = {(r["map"], r["planner"]): r for r in task["rows"]}
    lines = ["| planner | " + " | ".join(f"{m}: defused [95% CI] (seeds)" for m in maps) + " | "
             + " | ".join(f"{m}: of the oracle's" for m in maps) + " |",
             "|---" * (2 * len(maps) + 1) + "|"]
    for p in planners:
        cells, ratios = [], []
        for m in maps:
            r = by.get((m, p))
            cells.append("-" if r is None else f"{num(r['defused']['mean'])} {interval(r['defused']['ci95'])} ({r['seeds']})")
            o = (r or {}).get("defused_vs_oracle")
            ratios.append("-" if o is None else f"{num(o['mean'])} {interval(o['ci95'])} ({o['seeds']})")
        lines.append(f"| {PLANNER_NAMES.get(p, p)} | " + " | ".join(cells) + " | " + " | ".join(ratios) + " |")
    if task.get("reduced"):
        lines += [""] + [f"- {k}: {why}" for k, why in task["reduced"].items()]
    return [text, ""] + lines


def _load(v: dict, guidance: dict) -> list[str]:
    parts = []
    for r in v["pairs"]:
        i, s = r["items"], r["salience"]
        parts.append(f"against {r['other'].replace('_', ' ')} {num(i['diff_mean'])} {interval(i['diff_ci95'])} items "
                     f"(Holm p {pval(i['p_holm'])}; salience {num(s['diff_mean'])} {interval(s['diff_ci95'])})")
    text = (f"The paper asks experts to rate videos; the simulation has the visual load of what each type shows "
            f"the simulated humans on the same steps ({guidance['episodes']} episodes of {guidance['steps']} steps on "
            f"{guidance['map']}). Type 4 ({v['type']}) less the other type, items read per step: " + "; ".join(parts)
            + f". Verdict on the workload proxy: **{v['verdict']}** (decided by the Holm p of the three paired "
            "Wilcoxon tests: supported only when type 4 shows fewer items than every other type). Interpretability "
            "and usefulness have no simulated counterpart; salience (the target's value over the top value shown) "
            "is the nearest.")
    return [text, "", comparison_markdown(guidance)]


def _study(v: dict) -> list[str]:
    parts = [f"{t['label']}: {num(t['diff_mean'], 3)} {interval(t['diff_ci95'], 3)} (n {t['n']}, Holm p "
             f"{pval(t.get('p_holm'))}, {t['outcome']})" for t in v["tests"]]
    text = (f"Study {v['study_hypothesis']}, a - b with its 95% CI over dyads: " + "; ".join(parts)
            + f". Verdict: **{v['verdict']}** ({v['supported']} of {v['of']} comparisons supported, {v['opposite']} "
            "the other way, at Holm-adjusted 5%).")
    if v["id"] == "4.3-workload":
        text += " The paper asks participants; the proxy is the visual load of the heatmaps the participant is shown."
    return [text]


def report_markdown(report: dict, sections: dict) -> str:
    """The report as Markdown (module docstring)."""
    cfg = report["config"]
    head = ["# The paper's section 4, replicated in simulation", "", f"**{report['label']}.**", ""]
    if report["quick"]:
        head += [(f"**Quick run** (`--quick`): {cfg['seeds']} seeds of {cfg['steps']} steps on "
                  f"{', '.join(cfg['task_maps'])}, {cfg['dyads']} dyads of {cfg['study_steps']} steps: a check that "
                  "every comparison runs, with intervals too wide to settle most hypotheses; the full run is "
                  "`hmars replicate --out DIR`."), ""]
    walls = ", ".join(f"{k} {num(w, 0)} s" for k, w in report["wall_s"].items() if w is not None)
    head += [f"Finished {report['finished']}; wall time of the sections run by this invocation or an earlier one: "
             f"{walls}; load average at the end {', '.join(f'{x:.1f}' for x in report['load_average'])}. "
             "Raw results: " + ", ".join(f"`{f}`" for f in report["files"].values()) + ", `report.json`.", ""]
    head += ["| hypothesis | the paper's claim | verdict |", "|---|---|---|"]
    head += [f"| {v['id']} | {CLAIMS[v['id']]} | **{v['verdict']}** |" for v in report["hypotheses"]]
    body: list[str] = []
    by = {v["id"]: v for v in report["hypotheses"]}
    plots = report["plots"]
    if "4.1-time" in by:
        body += ["", "## 4.1 Planning time against the number of states", "", f"Claim: {CLAIMS['4.1-time']}.", ""]
        body += _time(by["4.1-time"]) + ["", f"![replan time vs states]({plots['planning_time']})"]
    if "4.1-targets" in by:
        body += ["", "## 4.1 Mines within the time window", "", f"Claim: {CLAIMS['4.1-targets']}.", ""]
        body += _targets(by["4.1-targets"], sections["task"]) + ["", f"![mines defused]({plots['targets']})"]
    if "4.2-load" in by:
        body += ["", "## 4.2 The four descriptive types", "", f"Claim: {CLAIMS['4.2-load']}.", ""]
        body += _load(by["4.2-load"], sections["guidance"]) + ["", f"![descriptive types]({plots['guidance']})"]
    study_ids = [i for i in ("4.3-leadership", "4.3-performance", "4.3-workload") if i in by]
    if study_ids:
        body += ["", "## 4.3 The leader-follower study, conditions 1-3", ""]
        for i in study_ids:
            body += [f"**{i}.** Claim: {CLAIMS[i]}.", ""] + _study(by[i]) + [""]
        body += [study_markdown(sections["study"], sections["study"].get("parameters", ())), "",
                 f"![leadership per window]({plots['study_leadership']})", "",
                 f"![outcomes per condition]({plots['study_outcomes']})"]
    return "\n".join(head + body) + "\n"


HTML_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>body{{font-family:sans-serif;max-width:80em;margin:2em auto;padding:0 1em;line-height:1.45}}
table{{border-collapse:collapse;font-size:90%}}td,th{{border:1px solid #bbb;padding:2px 6px}}
img{{max-width:100%}}</style></head><body>
{body}
</body></html>
"""


def write_report(report: dict, sections: dict, out: Path) -> None:
    """``out/report.md``, the same as ``out/report.html`` (a browser opens it with its pictures)
    and ``out/report.json``."""
    text = report_markdown(report, sections)
    (out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    (out / "report.md").write_text(text)
    body = markdown.markdown(text, extensions=["tables"], output_format="html")
    (out / "report.html").write_text(HTML_PAGE.format(title="H-MARS section 4 in simulation", body=body))
