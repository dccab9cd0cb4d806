"""The guidance comparison of paper section 4.2, algorithmic part.

Seeded episodes of the interaction loop with H-MARS (or any planner) guiding simulated
humans; at every step, for every human, the recommendation shown to it (after hysteresis) is
put beside each of the four descriptive types, and each type's visual load (cells or regions
to read, entropy of what is shown) and what it shows of the recommended target (coverage,
salience) are recorded (definitions in :mod:`hmars_rl.guidance.heatmap`). The four types are
measured on the same steps, so they differ only in what they show. Per type: the mean over
all human-steps, split by the recommendation's phase, and a 95% Student-t interval over the
episodes' means. The stability of the recommendations (switches and path changes per minute,
with and without hysteresis) comes from the same episodes.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from hmars_rl.guidance.config import HEATMAP_TYPES, GuidanceConfig
from hmars_rl.guidance.heatmap import CELL_PHASES, build_heatmap, visual_load
from hmars_rl.guidance.render import new_figure, save_figure
from hmars_rl.guidance.streams import TeamGuidance
from hmars_rl.rollout.episode import make_episode, run_episode
from hmars_rl.stats import mean_ci

METRICS = ("items", "entropy_bits", "coverage", "salience")
PHASE_GROUPS = ("all", "phase 2", "phases 1/3")


def _phase_group(phase) -> str:
    return "phase 2" if phase == 2 else ("phases 1/3" if phase in CELL_PHASES else "flat")


def compare_episode(world, env_config, planner_name: str, seed: int, *, steps: int,
                    guidance: Optional[GuidanceConfig] = None, compliance: float = 1.0) -> dict:
    """One seeded episode; per type and phase group, the sums and counts of every metric."""

    cfg = dataclasses.replace(env_config, seed=seed, max_steps=steps)
    gcfg = guidance or GuidanceConfig()
    ep = make_episode(cfg, planner_name, world=world, compliance=compliance, human_seed=seed * 7)
    core, planner = ep.core, ep.planner
    team = TeamGuidance(gcfg, cfg, world, core.agent_names, core.agent_group)
    sums = {t: {g: {m: 0.0 for m in METRICS} for g in PHASE_GROUPS} for t in HEATMAP_TYPES}
    counts = {t: {g: {m: 0 for m in METRICS} for g in PHASE_GROUPS} for t in HEATMAP_TYPES}

    def sink(view, messages) -> None:
        p_free = np.asarray(view.belief, dtype=np.float64)[world.grid.free]
        for s in team.streams.values():
            rec = s.last.event.shown
            pos = (int(view.positions[s.index][0]), int(view.positions[s.index][1]))
            target = team.target_of(rec)
            group = _phase_group(rec.phase)
            for t in HEATMAP_TYPES:
                hm = build_heatmap(world, p_free, t, phase=rec.phase, position=pos, target_cell=rec.target_cell,
                                   horizon_cells=gcfg.horizon_cells, level=gcfg.level)
                load = visual_load(world, hm, p_free, target)
                for g in ("all", group):
                    if g not in sums[t]:
                        continue
                    for m, v in load.items():
                        if np.isfinite(v):
                            sums[t][g][m] += v
                            counts[t][g][m] += 1

    t0 = time.perf_counter()
    log = run_episode(core, planner, humans=ep.humans, seed=seed, max_steps=steps, on_step=team.hook(sink))
    summary = team.summary()
    stab = {k: sum(h[k] for h in summary["humans"].values())
            for k in ("switches", "raw_switches", "path_changes", "raw_path_changes", "held_steps")}
    human_minutes = sum(s.stabiliser.steps for s in team.streams.values()) * gcfg.step_seconds / 60.0
    return {"seed": seed, "seconds": time.perf_counter() - t0, "episode": log.summary(), "sums": sums,
            "counts": counts, "stability": stab, "human_minutes": human_minutes}


def _mean_ci(xs: Sequence[float]) -> dict:
    xs = [x for x in xs if np.isfinite(x)]
    if not xs:
        return {"mean": None, "ci95": None}
    m, lo, hi = mean_ci(xs)
    return {"mean": m, "ci95": [lo, hi]}


def summarise(episodes: list[dict]) -> dict:
    """Per type and phase group: pooled means and 95% CIs over the episodes' own means."""
    out: dict = {}
    for t, name in HEATMAP_TYPES.items():
        row: dict = {"type": t, "name": name}
        for g in PHASE_GROUPS:
            cell: dict = {}
            for m in METRICS:
                s = sum(e["sums"][t][g][m] for e in episodes)
                n = sum(e["counts"][t][g][m] for e in episodes)
                per_ep = [e["sums"][t][g][m] / e["counts"][t][g][m] for e in episodes if e["counts"][t][g][m]]
                cell[m] = {"mean": s / n if n else None, "n": n, "ci95": _mean_ci(per_ep)["ci95"]}
            row[g] = cell
        out[name] = row
    return out


def episode_means(episode: dict) -> dict:
    """One episode's mean of every metric per type over all its human-steps (None where it has
    none): the pairs of a paired comparison of the types, which are measured on the same steps."""
    out = {}
    for t, name in HEATMAP_TYPES.items():
        s, n = episode["sums"][t]["all"], episode["counts"][t]["all"]
        out[name] = {m: s[m] / n[m] if n[m] else None for m in METRICS}
    return out


def stability_summary(episodes: list[dict]) -> dict:
    """Switches and path changes per human-minute, shown (hysteresis) vs raw decisions."""
    minutes = sum(e["human_minutes"] for e in episodes)
    out = {"human_minutes": minutes}
    for k in ("switches", "raw_switches", "path_changes", "raw_path_changes", "held_steps"):
        total = sum(e["stability"][k] for e in episodes)
        out[k] = total
        if k != "held_steps":
            out[f"{k}_per_min"] = total / minutes if minutes else 0.0
            out[f"{k}_per_min_ci95"] = _mean_ci(
                [e["stability"][k] / e["human_minutes"] for e in episodes if e["human_minutes"]])["ci95"]
    return out


def run_guidance_comparison(world, env_config, *, planner: str = "hmars", episodes: int = 20, steps: int = 200,
                            seed: int = 0, guidance: Optional[GuidanceConfig] = None, compliance: float = 1.0,
                            progress: bool = True) -> dict:
    """The comparison over ``episodes`` seeds ``seed, seed + 1, ...`` (see the module docstring)."""
    from tqdm import tqdm

    gcfg = guidance or GuidanceConfig()
    eps = []
    t0 = time.perf_counter()
    for i in tqdm(range(episodes), desc=f"guidance {world.grid.name}", disable=not progress, unit="episode"):
        eps.append(compare_episode(world, env_config, planner, seed + i, steps=steps, guidance=gcfg,
                                   compliance=compliance))
    grid = world.grid
    return {
        "map": grid.name, "free_cells": grid.n_free, "regions": world.hierarchy.levels[gcfg.level].n_regions,
        "planner": planner, "episodes": episodes, "steps": steps, "seeds": [seed, seed + episodes - 1],
        "humans": env_config.humans.count, "compliance": compliance, "horizon_cells": gcfg.horizon_cells,
        "hysteresis": {"enabled": gcfg.hysteresis, "switch_margin": gcfg.switch_margin,
                       "switch_margin_abs": gcfg.switch_margin_abs, "step_seconds": gcfg.step_seconds},
        "seconds": time.perf_counter() - t0,
        "types": summarise(eps),
        "stability": stability_summary(eps),
        "outcome": {k: _mean_ci([e["episode"][k] for e in eps]) for k in ("confirmed", "defused")},
        "per_episode": [{**{k: e[k] for k in ("seed", "seconds", "episode", "stability")}, "types": episode_means(e)}
                        for e in eps],
    }


def _fmt(x: Optional[float], digits: int = 3) -> str:
    if x is None:
        return "n/a"
    return f"{x:,.0f}" if abs(x) >= 100 else f"{x:.{digits}g}"


def comparison_markdown(result: dict) -> str:
    """The comparison as a Markdown table (per type, all steps and by phase) and a stability line."""
    lines = [
        f"{result['episodes']} episodes of {result['steps']} steps on {result['map']} "
        f"({result['free_cells']:,} cells, {result['regions']} regions), {result['planner']} guiding "
        f"{result['humans']} simulated humans (compliance {result['compliance']:g}), horizon "
        f"{result['horizon_cells']:g} cells. Means over all human-steps (95% CI over episodes in brackets).",
        "",
        "| descriptive type | items read | entropy (bits) | coverage | salience | items, phase 2 | items, phases 1/3 "
        "| coverage, phase 2 | coverage, phases 1/3 |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in result["types"].values():
        a = row["all"]

        def ci(m: str) -> str:
            c = a[m]["ci95"]
            return f"{_fmt(a[m]['mean'])} [{_fmt(c[0])}, {_fmt(c[1])}]" if c else _fmt(a[m]["mean"])

        lines.append(
            f"| {row['type']}. {row['name'].replace('_', ' ')} | {ci('items')} | {ci('entropy_bits')} | "
            f"{ci('coverage')} | {ci('salience')} | {_fmt(row['phase 2']['items']['mean'])} | "
            f"{_fmt(row['phases 1/3']['items']['mean'])} | {_fmt(row['phase 2']['coverage']['mean'])} | "
            f"{_fmt(row['phases 1/3']['coverage']['mean'])} |")
    st = result["stability"]
    lines += ["", (f"Stability (same episodes): {st['switches_per_min']:.2f} switches and "
                   f"{st['path_changes_per_min']:.2f} path changes per human-minute shown with hysteresis "
                   f"(margin {result['hysteresis']['switch_margin']:g} relative, "
                   f"{result['hysteresis']['switch_margin_abs']:g} absolute), against "
                   f"{st['raw_switches_per_min']:.2f} and {st['raw_path_changes_per_min']:.2f} in the raw decisions "
                   f"({result['hysteresis']['step_seconds']:g} s per step).")]
    return "\n".join(lines)


def plot_comparison(result: dict, path: str | Path) -> Path:
    """Bars per descriptive type: items read (log), entropy, coverage and salience, by phase."""
    from matplotlib import colormaps

    fig = new_figure((12.5, 3.6))
    axes = fig.subplots(1, 4)
    names = [f"{r['type']}. {r['name'].replace('_', ' ')}" for r in result["types"].values()]
    rows = list(result["types"].values())
    x = np.arange(len(rows))
    colours = colormaps["viridis"]([0.15, 0.55, 0.85])
    width = 0.27
    titles = {"items": "cells / regions read per step", "entropy_bits": "entropy of what is shown (bits)",
              "coverage": "share of the target's value shown", "salience": "target value / top value shown"}
    for ax, m in zip(axes, METRICS):
        for j, g in enumerate(PHASE_GROUPS):
            vals = [r[g][m]["mean"] if r[g][m]["mean"] is not None else np.nan for r in rows]
            err = None
            if g == "all":
                lo = [v - r[g][m]["ci95"][0] if r[g][m]["ci95"] else 0 for v, r in zip(vals, rows)]
                hi = [r[g][m]["ci95"][1] - v if r[g][m]["ci95"] else 0 for v, r in zip(vals, rows)]
                err = np.abs(np.array([lo, hi]))
            ax.bar(x + (j - 1) * width, vals, width, yerr=err, color=colours[j], label=g, capsize=2,
                   edgecolor="0.2", linewidth=0.4)
        ax.set_xticks(x)
        ax.set_xticklabels(names, rotation=30, ha="right", fontsize=8)
        ax.set_title(titles[m], fontsize=9)
        ax.tick_params(axis="y", labelsize=8)
        if m == "items":
            ax.set_yscale("log")
            ax.set_ylim(bottom=10)
        if m in ("coverage", "salience"):
            ax.set_ylim(0, 1.05)
        ax.grid(axis="y", alpha=0.3, linewidth=0.5)
    axes[0].legend(fontsize=8, frameon=False)
    fig.suptitle(f"Descriptive guidance types (paper 4.2) on {result['map']}: {result['episodes']} episodes x "
                 f"{result['steps']} steps, {result['planner']}, {result['humans']} humans", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, 150)

