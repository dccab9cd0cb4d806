"""The pictures of ``hmars study``: leadership share per window and condition, outcomes per condition."""

from __future__ import annotations

import math
from pathlib import Path

from hmars_rl.guidance.render import new_figure, save_figure

COLOURS = {"participant": "#1f77b4", "confederate": "#ff7f0e", "heatmap": "0.45"}


def _figure(size):
    return new_figure(size)


def _save(fig, path) -> Path:
    return save_figure(fig, path, 140)


def plot_leadership(result: dict, path: str | Path) -> Path:
    """Share of rounds in which participant / confederate leads, window by window, per condition;
    the participant's heatmap share drawn grey."""
    import numpy as np

    s = result["summary"]
    conds = list(s["timeline"])
    fig = _figure((4.2 * len(conds), 3.6))
    axes = np.atleast_1d(fig.subplots(1, len(conds), sharey=True))
    half = result["config"]["granger"]["window_s"] / 2.0
    for ax, c in zip(axes, conds):
        tl = s["timeline"][c]
        x = (np.asarray(tl["start_s"]) + half) / 60.0
        ax.fill_between(x, 0, tl["heatmap"], step="mid", color=COLOURS["heatmap"], alpha=0.18, linewidth=0,
                        label="participant holds heatmap (share)")
        ax.plot(x, tl["participant"], color=COLOURS["participant"], lw=1.6, label="participant leads")
        ax.plot(x, tl["confederate"], color=COLOURS["confederate"], lw=1.6, label="confederate leads")
        ax.set_title(f"C{c}: {result['conditions'][c]}", fontsize=9)
        ax.set_xlabel("window centre (min)", fontsize=9)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3, linewidth=0.5)
        ax.tick_params(labelsize=8)
    axes[0].set_ylabel("share of rounds", fontsize=9)
    axes[0].legend(fontsize=7.5, frameon=False, loc="upper left")
    n = max(s["conditions"][c]["rounds"] for c in conds)
    fig.suptitle(f"SIMULATION (model teammates, not human data): Granger leadership over time, {n} dyads, "
                 f"{result['map']}", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


#: Panels of the outcome plot: (measure, title).
OUTCOME_PANELS = (
    ("defused", "mines defused"),
    ("participant_leads", "participant leads (share)"),
    ("confederate_leads", "confederate leads (share)"),
    ("balance", "leadership balance"),
    ("participant_items", "participant visual load (items/step)"),
    ("concurrent_activity", "concurrent activity (C-ACT)"),
    ("human_idle", "human idle (H-IDLE)"),
)


def plot_outcomes(result: dict, path: str | Path) -> Path:
    """Per-condition means with 95% CIs of the main measures; H1's pooled shares in the last panel."""
    import numpy as np

    s = result["summary"]
    conds = list(s["conditions"])
    fig = _figure((13.0, 5.6))
    axes = fig.subplots(2, 4).ravel()
    x = np.arange(len(conds))
    for ax, (key, title) in zip(axes, OUTCOME_PANELS):
        cells = [s["conditions"][c][key] for c in conds]
        _bars(ax, x, cells, [f"C{c}" for c in conds], "#4c72b0")
        ax.set_title(title, fontsize=9)
    ax = axes[len(OUTCOME_PANELS)]
    pl = s["pooled_leadership"]
    x = np.arange(2)
    _bars(ax, x - 0.18, [pl["leads_with"], pl["leads_without"]], None, COLOURS["participant"], 0.34,
          "participant leads")
    _bars(ax, x + 0.18, [pl["conf_with"], pl["conf_without"]], None, COLOURS["confederate"], 0.34,
          "confederate leads")
    ax.set_xticks(x)
    ax.set_xticklabels(["participant has\nheatmap", "participant has\narrows only"], fontsize=8)
    ax.set_title("H1: who leads (share of windows)", fontsize=9)
    for a in axes:  # every measure is >= 0: a CI reaching below 0 says only that it is wide
        a.set_ylim(0, a.get_ylim()[1] * (1.35 if a is ax else 1.0))
    ax.legend(fontsize=7, frameon=False, loc="upper center", ncol=2)
    n = max(s["conditions"][c]["rounds"] for c in conds)
    fig.suptitle(f"SIMULATION (model teammates, not human data): {n} dyads on {result['map']}, "
                 "mean and 95% CI over dyads", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _bars(ax, x, cells, labels, colour, width: float = 0.6, label=None) -> None:
    """Bars of ``cells`` (``describe`` dicts) at ``x`` with their 95% CIs as error bars."""
    import numpy as np

    means = np.array([c["mean"] if c["mean"] is not None else math.nan for c in cells], dtype=float)
    lo = np.array([c["ci95"][0] if c["ci95"] else m for c, m in zip(cells, means)], dtype=float)
    hi = np.array([c["ci95"][1] if c["ci95"] else m for c, m in zip(cells, means)], dtype=float)
    err = np.abs(np.vstack([means - lo, hi - means]))
    ax.bar(x, np.nan_to_num(means), width, yerr=np.nan_to_num(err), color=colour, capsize=3, edgecolor="0.2",
           linewidth=0.4, alpha=0.85, label=label)
    if labels is not None:
        ax.set_xticks(x)
        ax.set_xticklabels(labels, fontsize=8)
    ax.tick_params(axis="y", labelsize=8)
    ax.grid(axis="y", alpha=0.3, linewidth=0.5)
