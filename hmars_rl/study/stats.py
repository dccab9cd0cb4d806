"""Statistics of the simulated leader-follower study: per-condition summaries and paired tests.

Every dyad plays every condition (within subjects), so conditions are compared by paired tests
over dyads (:func:`paired_test`): the Wilcoxon signed-rank test (default) or the paired t test,
with the mean difference and its 95% Student-t CI
(:func:`~hmars_rl.evaluation.bench_task.mean_ci` of the differences), Cohen's ``d_z`` (mean
difference over the SD of the differences) and the matched-pairs rank-biserial correlation
``r = (R+ - R-) / (R+ + R-)`` over the non-zero differences. Dyads where either value is
undefined (NaN, e.g. no window with the heatmap) are left out of that test, and ``n`` says how
many remain. Within each hypothesis the p-values are Holm-adjusted (:func:`holm`).

The hypotheses of paper 4.3.2, as this simulation can measure them (:data:`HYPOTHESES`):

- **H1** the participant is measured leading (Granger) in a larger share of the windows in
  which it holds the heatmap (conditions 1 and 3) than of those in which it does not
  (conditions 2 and 3); also the same for the *net* share (participant leads less confederate
  leads, the role as a whole), and condition 1 vs 2 on the share of all windows.
- **H2** condition 3 beats 1 and 2 on mines defused in the time window and on Hoffman's
  objective fluency (more concurrent activity, less human idle time, less functional delay).
  The paper's subjective fluency and contribution ratings have no simulated counterpart.
- **H3** workload, highest in condition 1, then 2, then 3. The paper asks participants; here the
  proxy is the visual load of the heatmaps shown to the participant (items to read per step,
  0 while it sees arrows only).

An outcome is ``supported`` when the Holm-adjusted p is below 0.05 in the expected direction,
``opposite`` when it is below 0.05 the other way, ``not significant`` otherwise, and
``untestable`` when fewer than 2 dyads have both values.
"""

from __future__ import annotations

import math
from typing import Iterable, Optional, Sequence

import numpy as np

from hmars_rl.stats import mean_ci

ALPHA = 0.05

#: Per-round measures summarised for every condition, with a short label.
MEASURES: dict[str, str] = {
    "defused": "mines defused",
    "confirmed": "mines confirmed",
    "participant_leads": "participant leads (share of windows)",
    "confederate_leads": "confederate leads (share of windows)",
    "no_leader": "no leader (share of windows)",
    "leads_with_heatmap": "participant leads | participant has heatmap",
    "leads_without_heatmap": "participant leads | participant has arrows only",
    "balance": "leadership balance (1 = equal)",
    "switches": "heatmap switches",
    "participant_heatmap_share": "participant holds heatmap (share of time)",
    "participant_items": "participant visual load (items per step)",
    "participant_entropy_bits": "participant visual load (bits per step)",
    "team_items": "team visual load (items per step)",
    "human_idle": "H-IDLE",
    "participant_idle": "participant idle (share of time)",
    "robot_idle": "R-IDLE",
    "concurrent_activity": "C-ACT",
    "functional_delay": "F-DEL (share of time)",
}

#: (hypothesis, measure, condition a, condition b, expected sign of a - b), a and b being
#: condition numbers, or 'with'/'without' for H1's pooled windows.
HYPOTHESES: tuple[tuple[str, str, object, object, int], ...] = (
    ("H1", "leads", "with", "without", +1),
    ("H1", "net_leads", "with", "without", +1),
    ("H1", "participant_leads", 1, 2, +1),
    ("H2", "defused", 3, 1, +1),
    ("H2", "defused", 3, 2, +1),
    ("H2", "concurrent_activity", 3, 1, +1),
    ("H2", "concurrent_activity", 3, 2, +1),
    ("H2", "human_idle", 3, 1, -1),
    ("H2", "human_idle", 3, 2, -1),
    ("H2", "functional_delay", 3, 1, -1),
    ("H2", "functional_delay", 3, 2, -1),
    ("H3", "participant_items", 1, 2, +1),
    ("H3", "participant_items", 2, 3, +1),
)


def describe(xs: Iterable[float]) -> dict:
    """Mean, 95% Student-t CI and count of the finite values of ``xs`` (None when there are none)."""
    x = [float(v) for v in xs if v is not None and math.isfinite(float(v))]
    if not x:
        return {"mean": None, "ci95": None, "n": 0}
    m, lo, hi = mean_ci(x)
    return {"mean": m, "ci95": [lo, hi], "n": len(x)}


def rank_biserial(d: np.ndarray) -> float:
    """Matched-pairs rank-biserial correlation of the differences ``d`` (zeros dropped); NaN if none."""
    from scipy.stats import rankdata

    d = d[d != 0]
    if d.size == 0:
        return math.nan
    r = rankdata(np.abs(d))
    plus, minus = r[d > 0].sum(), r[d < 0].sum()
    return float((plus - minus) / (plus + minus))


def paired_test(a: Sequence[float], b: Sequence[float], test: str = "wilcoxon") -> dict:
    """Paired comparison of ``a`` and ``b`` (one pair per dyad; pairs with a NaN are dropped).

    :param test: ``wilcoxon`` (signed-rank, two-sided) or ``t`` (paired t, two-sided).
    :return: ``n``, means, the mean difference ``a - b`` with its 95% CI, the statistic and
        p-value, ``d_z`` and ``rank_biserial``; NaN statistics when fewer than 2 pairs remain.
    """
    from scipy import stats

    if test not in ("wilcoxon", "t"):
        raise ValueError(f"test: unknown paired test {test!r} (known: wilcoxon, t)")
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.shape != y.shape:
        raise ValueError(f"paired_test: a and b differ in length ({x.size} vs {y.size})")
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    d = x - y
    out = {"n": int(d.size), "test": test, "mean_a": float(x.mean()) if x.size else math.nan,
           "mean_b": float(y.mean()) if y.size else math.nan, "diff_mean": math.nan, "diff_ci95": None,
           "statistic": math.nan, "p": math.nan, "d_z": math.nan, "rank_biserial": math.nan}
    if d.size < 2:
        return out
    m, lo, hi = mean_ci(d)
    sd = float(d.std(ddof=1))
    out.update(diff_mean=m, diff_ci95=[lo, hi], d_z=m / sd if sd > 0 else math.nan, rank_biserial=rank_biserial(d))
    if not np.any(d != 0):  # identical pairs: no evidence of a difference
        out.update(statistic=0.0, p=1.0)
    elif test == "wilcoxon":
        res = stats.wilcoxon(x, y)
        out.update(statistic=float(res.statistic), p=float(res.pvalue))
    else:
        res = stats.ttest_rel(x, y)
        out.update(statistic=float(res.statistic), p=float(res.pvalue) if sd > 0 else 1.0)
    return out


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values (NaN stays NaN and is not counted)."""
    p = np.asarray(p_values, dtype=float)
    out = np.full(p.shape, np.nan)
    idx = np.flatnonzero(np.isfinite(p))
    order = idx[np.argsort(p[idx], kind="stable")]
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(order) - rank) * p[i]))
        out[i] = running
    return out.tolist()


def _share(labels: Sequence[Optional[str]], who: str, mask: Optional[np.ndarray] = None) -> tuple[int, int]:
    """(windows ``who`` leads, windows) among the windows where ``mask`` holds (all when None)."""
    lab = np.array([x or "none" for x in labels], dtype=object)
    if mask is not None:
        lab = lab[mask]
    return int(np.sum(lab == who)), int(lab.size)


def _ratio(k: int, n: int) -> float:
    return k / n if n else math.nan


def round_metrics(r: dict, heatmap_window_share: float = 0.5) -> dict[str, float]:
    """The per-round measures of :data:`MEASURES` (and the window counts) of one round's record."""
    w = r["windows"]
    heat = np.asarray(w["participant_heatmap"], dtype=float) > heatmap_window_share
    lp, n = _share(w["leader"], "participant")
    lc, _ = _share(w["leader"], "confederate")
    lw, nw = _share(w["leader"], "participant", heat)
    lo, no = _share(w["leader"], "participant", ~heat)
    cw, _ = _share(w["leader"], "confederate", heat)
    co, _ = _share(w["leader"], "confederate", ~heat)
    led = lp + lc
    fl = r["fluency"]
    return {
        "defused": float(r["defused"]), "confirmed": float(r["confirmed"]),
        "participant_leads": _ratio(lp, n), "confederate_leads": _ratio(lc, n), "no_leader": _ratio(n - led, n),
        "leads_with_heatmap": _ratio(lw, nw), "leads_without_heatmap": _ratio(lo, no),
        "balance": 1.0 - abs(lp - lc) / led if led else math.nan,
        "switches": float(r["switching"]["switches"]),
        "participant_heatmap_share": r["participant_heatmap_share"],
        "participant_items": r["workload"]["participant_items"],
        "participant_entropy_bits": r["workload"]["participant_entropy_bits"],
        "team_items": r["workload"]["team_items"],
        "human_idle": fl["human_idle"], "robot_idle": fl["robot_idle"],
        "participant_idle": r["participant_idle"],
        "concurrent_activity": fl["concurrent_activity"], "functional_delay": fl["functional_delay"],
        "_leads_with": lw, "_windows_with": nw, "_leads_without": lo, "_windows_without": no,
        "_conf_with": cw, "_conf_without": co,
    }


def _per_dyad(rounds: Sequence[dict], heatmap_window_share: float) -> dict[int, dict[int, dict]]:
    out: dict[int, dict[int, dict]] = {}
    for r in rounds:
        out.setdefault(r["dyad"], {})[r["condition"]] = round_metrics(r, heatmap_window_share)
    return out


def _pooled_leading(by_cond: dict[int, dict]) -> dict[str, float]:
    """Over all of a dyad's rounds, among the windows with the participant's heatmap and among
    those without: the share the participant leads (``leads_*``) and that share less the
    confederate's (``net_*``, > 0: the participant leads more often than it follows)."""
    tot = {k: sum(m[k] for m in by_cond.values())
           for k in ("_leads_with", "_windows_with", "_leads_without", "_windows_without", "_conf_with", "_conf_without")}
    nw, no = tot["_windows_with"], tot["_windows_without"]
    return {"leads_with": _ratio(tot["_leads_with"], nw), "leads_without": _ratio(tot["_leads_without"], no),
            "conf_with": _ratio(tot["_conf_with"], nw), "conf_without": _ratio(tot["_conf_without"], no),
            "net_with": _ratio(tot["_leads_with"] - tot["_conf_with"], nw),
            "net_without": _ratio(tot["_leads_without"] - tot["_conf_without"], no)}


def _outcome(res: dict, sign: int, p_adj: float) -> str:
    if res["n"] < 2 or not math.isfinite(p_adj):
        return "untestable"
    if p_adj >= ALPHA or not math.isfinite(res["diff_mean"]) or res["diff_mean"] == 0:
        return "not significant"
    return "supported" if np.sign(res["diff_mean"]) == sign else "opposite"


def hypothesis_tests(rounds: Sequence[dict], conditions: Sequence[int], test: str = "wilcoxon",
                     heatmap_window_share: float = 0.5) -> list[dict]:
    """The paired tests of :data:`HYPOTHESES` that the played conditions allow, Holm-adjusted per hypothesis."""
    dyads = _per_dyad(rounds, heatmap_window_share)
    rows = []
    for hyp, measure, a, b, sign in HYPOTHESES:
        if measure in ("leads", "net_leads"):
            if not ({1, 3} & set(conditions) and {2, 3} & set(conditions)):
                continue
            pooled = [_pooled_leading(by) for by in dyads.values()]
            key = "leads" if measure == "leads" else "net"
            x, y = [p[f"{key}_with"] for p in pooled], [p[f"{key}_without"] for p in pooled]
            what = "participant leads" if measure == "leads" else "participant leads - confederate leads"
            label = f"{what} (share of windows): with heatmap vs arrows only (C1+C3 vs C2+C3)"
        else:
            if a not in conditions or b not in conditions:
                continue
            x = [by[a][measure] if a in by else math.nan for by in dyads.values()]
            y = [by[b][measure] if b in by else math.nan for by in dyads.values()]
            label = f"{MEASURES[measure]}: C{a} vs C{b}"
        res = paired_test(x, y, test)
        rows.append({"hypothesis": hyp, "measure": measure, "label": label, "a": a, "b": b,
                     "expected": "a > b" if sign > 0 else "a < b", **res})
    for hyp in sorted({r["hypothesis"] for r in rows}):
        sel = [r for r in rows if r["hypothesis"] == hyp]
        for r, p in zip(sel, holm([r["p"] for r in sel])):
            r["p_holm"] = p
            r["outcome"] = _outcome(r, 1 if r["expected"] == "a > b" else -1, p)
    return rows


def timeline(rounds: Sequence[dict], condition: int) -> dict:
    """Per window start, over a condition's rounds: share in which the participant / the
    confederate leads, and the participant's mean heatmap share (for the plots)."""
    sel = [r for r in rounds if r["condition"] == condition]
    longest = max(sel, key=lambda r: len(r["windows"]["start_s"]), default=None)
    if longest is None:
        return {"start_s": [], "participant": [], "confederate": [], "heatmap": [], "rounds": []}
    starts = longest["windows"]["start_s"]
    out: dict = {"start_s": starts, "participant": [], "confederate": [], "heatmap": [], "rounds": []}
    for k in range(len(starts)):
        have = [r for r in sel if len(r["windows"]["leader"]) > k]
        lead = [r["windows"]["leader"][k] for r in have]
        out["participant"].append(lead.count("participant") / len(have))
        out["confederate"].append(lead.count("confederate") / len(have))
        out["heatmap"].append(float(np.nanmean([r["windows"]["participant_heatmap"][k] for r in have])))
        out["rounds"].append(len(have))
    return out


def summarise_study(rounds: Sequence[dict], study) -> dict:
    """Per condition, every measure's mean and CI over dyads; H1's pooled shares; the tests."""
    share = study.heatmap_window_share
    per_cond = {}
    for c in study.conditions:
        ms = [round_metrics(r, share) for r in rounds if r["condition"] == c]
        per_cond[c] = {k: describe(m[k] for m in ms) for k in MEASURES}
        per_cond[c]["rounds"] = len(ms)
    pooled = [_pooled_leading(by) for by in _per_dyad(rounds, share).values()]
    return {
        "conditions": per_cond,
        "pooled_leadership": {k: describe(p[k] for p in pooled) for k in pooled[0]} if pooled else {},
        "tests": hypothesis_tests(rounds, study.conditions, study.test, share),
        "timeline": {c: timeline(rounds, c) for c in study.conditions},
    }


# ------------------------------------------------------------------------------- report


def _fmt(x, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}f}"


def _cell(d: dict, digits: int = 2) -> str:
    if d["mean"] is None:
        return "n/a"
    lo, hi = d["ci95"]
    return f"{_fmt(d['mean'], digits)} [{_fmt(lo, digits)}, {_fmt(hi, digits)}]"


def _p(x) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    return f"{x:.3f}" if x >= 0.001 else f"{x:.1e}"


#: Rows of the per-condition table, with the digits shown.
TABLE_ROWS: tuple[tuple[str, int], ...] = (
    ("defused", 2), ("confirmed", 2), ("participant_leads", 3), ("confederate_leads", 3), ("no_leader", 3),
    ("balance", 2), ("participant_heatmap_share", 2), ("switches", 1), ("participant_items", 0),
    ("participant_entropy_bits", 2), ("team_items", 0), ("human_idle", 3), ("participant_idle", 3), ("robot_idle", 3),
    ("concurrent_activity", 3), ("functional_delay", 4),
)


def study_markdown(result: dict, parameters: Sequence[str] = ()) -> str:
    """The per-condition table, H1's pooled shares and the tests, as Markdown."""
    s = result["summary"]
    conds = list(s["conditions"])
    lines = [f"**{result['label']}.**", ""]
    if parameters:
        lines += ["Model parameters:", ""] + [f"- {p}" for p in parameters] + [""]
    n = max(s["conditions"][c]["rounds"] for c in conds)
    lines += ["| measure (mean [95% CI] over dyads) | " + " | ".join(f"C{c}" for c in conds) + " |",
              "|---|" + "---|" * len(conds)]
    for key, digits in TABLE_ROWS:
        lines.append(f"| {MEASURES[key]} | " + " | ".join(_cell(s["conditions"][c][key], digits) for c in conds) + " |")
    lines += ["", f"{n} dyads per condition. Granger windows pooled over each dyad's rounds "
                  "(participant holds the heatmap in more than half of a window: 'with heatmap'):", ""]
    pl = s["pooled_leadership"]
    lines += [f"- participant leads: {_cell(pl['leads_with'], 3)} with the heatmap, "
              f"{_cell(pl['leads_without'], 3)} with arrows only",
              f"- confederate leads: {_cell(pl['conf_with'], 3)} while the participant has the heatmap, "
              f"{_cell(pl['conf_without'], 3)} while it has arrows only",
              f"- participant leads less confederate leads: {_cell(pl['net_with'], 3)} with the heatmap, "
              f"{_cell(pl['net_without'], 3)} with arrows only", ""]
    lines += ["| hyp. | comparison | n | a | b | a - b [95% CI] | test p | Holm p | d_z | r_rb | expected | outcome |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for t in s["tests"]:
        ci = t["diff_ci95"]
        diff = f"{_fmt(t['diff_mean'], 3)} [{_fmt(ci[0], 3)}, {_fmt(ci[1], 3)}]" if ci else "n/a"
        lines.append(f"| {t['hypothesis']} | {t['label']} | {t['n']} | {_fmt(t['mean_a'], 3)} | {_fmt(t['mean_b'], 3)} | "
                     f"{diff} | {_p(t['p'])} | {_p(t.get('p_holm'))} | {_fmt(t['d_z'])} | {_fmt(t['rank_biserial'])} | "
                     f"{t['expected']} | {t['outcome']} |")
    lines += ["", f"Tests: {s['tests'][0]['test'] if s['tests'] else 'none'} (two-sided), Holm-adjusted within "
                  "each hypothesis; d_z = mean difference / SD of differences; r_rb = matched-pairs rank-biserial."]
    return "\n".join(lines)
