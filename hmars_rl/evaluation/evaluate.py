"""``hmars eval``: a trained team against its tabular teacher and the oracle, episode by episode.

Every (map, seed) is played once by each planner in the interaction loop (compliant humans:
they do what their guidance says), with the same mines for all planners. Reported: per
planner mean and 95% CI of mines confirmed and defused, the learned team's totals as a
fraction of the teacher's (ratio of sums, 95% CI from a paired bootstrap over procedural maps,
or over the episodes of each named map), and
decision latency (median and p95 of one call planning all agents). Episodes run in worker
processes, one torch thread each.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import time
from typing import Callable, Optional, Sequence

import numpy as np

from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.factory import build_grid, build_world
from hmars_rl.errors import ConfigError
from hmars_rl.evaluation.bench_planners import make_bench_world
from hmars_rl.policies.planner import check_temperatures
from hmars_rl.rollout.episode import Episode, make_episode, run_episode
from hmars_rl.stats import mean_ci, paired_difference, paired_ratio

EVAL_PLANNERS = ("learned", "hmars", "oracle")


def _world(env_config: EnvConfig, map_name: Optional[str], offset: int):
    if map_name is None:
        return build_world(build_grid(env_config.map, seed_offset=offset), env_config.hierarchy)

    return make_bench_world(map_name, env_config.map.maps_dir)


_CACHE: dict = {}


def _episode(args: tuple) -> dict:
    """One episode in a worker: (env_config, map name or None, map offset, planner, seed, steps, checkpoint,
    temperature of the learned team's choices, 0 for greedy, of its region choices, None for the same,
    and whether the checkpoint's digest is checked)."""
    import torch

    torch.set_num_threads(1)
    env_config, map_name, offset, planner_name, seed, steps, checkpoint, temperature, region_temperature, verify = args
    ep = episode_setup(*args[:-2], region_temperature=region_temperature, verify=verify)
    t0 = time.perf_counter()
    log = run_episode(ep.core, ep.planner, humans=ep.humans, seed=seed, max_steps=steps)
    return {"map": map_name or f"procedural+{offset}", "planner": planner_name, "seed": seed,
            "seconds": time.perf_counter() - t0, **log.summary()}


def episode_setup(env_config: EnvConfig, map_name: Optional[str], offset: int, planner_name: str, seed: int,
                  steps: int, checkpoint: Optional[str], temperature: float, *,
                  region_temperature: Optional[float] = None, verify: bool = True) -> Episode:
    """The :class:`Episode` of one evaluation episode (the arguments of :func:`_episode`), humans
    following their guidance; the world is cached per process."""
    key = (map_name, offset, env_config.map.seed)
    world = _CACHE.get(key) or _CACHE.setdefault(key, _world(env_config, map_name, offset))
    params = {"checkpoint": checkpoint, "paths": False, "greedy": temperature == 0, "temperature": temperature or 1.0,
              "region_temperature": region_temperature, "seed": seed, "verify": verify} if planner_name == "learned" else {}
    return make_episode(env_config, planner_name, world=world, seed=seed, max_steps=steps, planner_params=params)


def sampling_unit(episode: dict) -> str:
    """What the intervals treat as one independent draw: a procedural map with all its episodes
    (``repeats`` share the map), or one episode of a named map (the map is fixed, its mines and
    choices are drawn). Episodes recorded before this field existed count by map."""
    return episode.get("unit", episode["map"])


def sampling_stratum(episode: dict) -> str:
    """Where the bootstrap draws an episode's unit from: the procedural maps are one pool, each
    named map is its own (it keeps its share of the episodes)."""
    return episode["map"] if sampling_unit(episode) != episode["map"] else ""


def compare_to_first(episodes: list[dict], checkpoints: Sequence[str]) -> dict:
    """Each learned checkpoint after the first against the first, pair by pair on the same
    (map, seed) episodes: same map, mines and seed, so a map's difficulty cancels out (e.g.
    MAPPO against the imitation checkpoint it started from).

    The interval is over maps: with several episodes per map (``repeats``) each map's differences
    are averaged first, because episodes on one map are not independent of each other. ``n`` is
    the number of paired episodes, ``maps`` the number of maps the interval is over."""
    learned = [e for e in episodes if e["planner"] == "learned"]
    by = {c: {(e["map"], e["seed"]): e for e in learned if e.get("checkpoint") == c} for c in checkpoints}
    base = by[checkpoints[0]]
    out: dict = {}
    for c in checkpoints[1:]:
        keys = sorted(set(base) & set(by[c]))
        out[c] = {}
        named = any(sampling_stratum(base[k]) for k in keys)
        for m in ("confirmed", "defused"):
            per_unit: dict[str, list[float]] = {}
            for k in keys:
                per_unit.setdefault(sampling_unit(base[k]), []).append(by[c][k][m] - base[k][m])
            means = [float(np.mean(v)) for v in per_unit.values()]
            out[c][m] = {**paired_difference(means, [0.0] * len(means)), "n": len(keys),
                         "maps": len({k[0] for k in keys}), "units": len(means), "unit": "episode" if named else "map"}
    return out


def evaluate(env_config: EnvConfig, checkpoint: str | Sequence[str], *, maps: Optional[Sequence[str]] = None,
             n_maps: int = 50, heldout_seed: int = 100000, steps: int = 300, planners: Sequence[str] = EVAL_PLANNERS,
             workers: int = 2, greedy: bool = False, temperature: float = 1.0,
             region_temperature: Optional[float] = None, repeats: int = 1, progress: bool = True,
             on_episode: Optional[Callable[[dict], None]] = None, verify: bool = True) -> dict:
    """Evaluate ``checkpoint`` on named maps (``maps``, one episode each per seed 0..n_maps-1) or on
    ``n_maps`` held-out procedural maps (map seeds ``heldout_seed + i``, episode seeds
    ``i + n_maps * j`` for ``j < repeats``: other mines and choices on the same map).

    Several checkpoints (the runs of ``hmars train --seeds``) each play the learned team on the
    same episodes, the tabular planners play them once; the summary then also holds
    ``across_seeds`` (:func:`summarise_seeds`).

    :param greedy: the learned team takes its most probable choices; by default it samples them
        (seeded by the episode seed): the argmax of a cloned policy can lock into a loop, and
        the shipped checkpoint defuses fewer mines greedy than sampled (docs/BENCHMARKS.md).
    :param temperature: of the learned team's sampled choices (1: the policy as trained).
    :param region_temperature: of its region choices alone (default: ``temperature``; ignored when
        greedy).
    :param repeats: episodes per procedural map; the ratios' bootstrap resamples maps, each with
        all its episodes, and the paired differences' interval is over maps.
    :param on_episode: called with each episode's record as it finishes, in order (e.g. to keep
        it on disk before the whole evaluation is done).
    :param verify: refuse a checkpoint without a valid digest (see :func:`~hmars_rl.policies.checkpoint.load_checkpoint`).
    """
    from tqdm import tqdm

    checkpoints = [checkpoint] if isinstance(checkpoint, str) else list(checkpoint)
    runs = [(p, c) for p in planners for c in (checkpoints if p == "learned" else checkpoints[:1])]
    if repeats < 1 or (maps and repeats != 1):
        raise ConfigError(f"repeats: {repeats} episodes per procedural map; must be >= 1, and 1 with named maps "
                          f"(their --episodes are already seeds per map), got maps {list(maps or [])}")

    check_temperatures(temperature, region_temperature)
    if maps:
        episodes = [(env_config, m, 0, s) for m in maps for s in range(n_maps)]
    else:
        held = dataclasses.replace(env_config, map=dataclasses.replace(env_config.map, seed=heldout_seed))
        episodes = [(held, None, i, i + n_maps * j) for i in range(n_maps) for j in range(repeats)]
    t = 0.0 if greedy else float(temperature)
    rt = None if greedy or region_temperature is None else float(region_temperature)
    jobs = [(env, m, off, p, s, steps, c, t, rt, verify) for env, m, off, s in episodes for p, c in runs]
    played = []
    with cf.ProcessPoolExecutor(max_workers=workers) as pool:
        for job, ep in zip(jobs, tqdm(pool.map(_episode, jobs), total=len(jobs), desc="eval", disable=not progress)):
            ep["checkpoint"] = job[6] if job[3] == "learned" else None
            ep["unit"] = f"{ep['map']}#{ep['seed']}" if maps else ep["map"]
            played.append(ep)
            if on_episode is not None:
                on_episode(ep)
    # the learned team's sampling, so that files of one checkpoint at several temperatures say which is which
    head = {"steps": steps, "sampling": {"temperature": t, "region_temperature": t if rt is None else rt}}
    if len(checkpoints) == 1:
        return {**head, "episodes": played, "summary": summarise(played)}
    return {**head, "episodes": played, **summarise_seeds(played, checkpoints)}


def summarise(episodes: list[dict]) -> dict:
    out: dict = {}
    by = {}
    for e in episodes:
        by.setdefault(e["planner"], {})[(e["map"], e["seed"])] = e
    for p, eps in by.items():
        row = {"episodes": len(eps)}
        for metric in ("confirmed", "defused"):
            m, lo, hi = mean_ci([e[metric] for e in eps.values()])
            row[metric] = {"mean": m, "ci95": [lo, hi]}
        if all("stalled_defuse_steps" in e for e in eps.values()):
            m, lo, hi = mean_ci([e["stalled_defuse_steps"] for e in eps.values()])
            row["stalled_defuse_steps"] = {"mean": m, "ci95": [lo, hi]}
        row["latency_ms_median"] = float(np.median([e["replan_ms_median"] for e in eps.values()]))
        row["latency_ms_p95"] = float(np.median([e["replan_ms_p95"] for e in eps.values()]))
        out[p] = row
    for ref in ("hmars", "oracle"):
        if "learned" in by and ref in by:
            keys = sorted(set(by["learned"]) & set(by[ref]))
            for metric in ("confirmed", "defused"):
                out["learned"][f"{metric}_vs_{ref}"] = paired_ratio([by["learned"][k][metric] for k in keys],
                                                                    [by[ref][k][metric] for k in keys],
                                                                    groups=[sampling_unit(by["learned"][k]) for k in keys],
                                                                    strata=[sampling_stratum(by["learned"][k]) for k in keys])
    return out


def summarise_seeds(episodes: list[dict], checkpoints: Sequence[str]) -> dict:
    """One summary per checkpoint (the tabular planners' episodes shared), then across seeds:
    the mean of the per-seed figures and its 95% Student-t CI over seeds (n = len(checkpoints)).
    ``summary`` keeps the tabular planners alone."""
    refs = [e for e in episodes if e["planner"] != "learned"]
    per_seed = {c: summarise([e for e in episodes if e.get("checkpoint") == c] + refs) for c in checkpoints}
    across: dict = {"seeds": len(checkpoints)}
    learned = [per_seed[c]["learned"] for c in checkpoints]
    for metric in ("confirmed", "defused"):
        m, lo, hi = mean_ci([row[metric]["mean"] for row in learned])
        across[metric] = {"mean": m, "ci95": [lo, hi]}
        for ref in ("hmars", "oracle"):
            key = f"{metric}_vs_{ref}"
            if key in learned[0]:
                m, lo, hi = mean_ci([row[key]["ratio"] for row in learned])
                across[key] = {"ratio": m, "ci95": [lo, hi]}
    return {"summary": summarise(refs) if refs else {}, "per_seed": per_seed, "across_seeds": across,
            "versus_first": compare_to_first(episodes, checkpoints)}


def format_seeds_table(per_seed: dict, across: dict, not_seeds: Optional[str] = None) -> str:
    """Learned team per checkpoint and, when they are the seeds of one config (``not_seeds`` is
    None), their mean across seeds, as a Markdown table; otherwise a line saying why not."""
    ratio = "defused_vs_hmars" if "defused_vs_hmars" in across else None
    lines = ["| run | confirmed | defused | defused / teacher |", "|---|---|---|---|"]
    fmt = lambda v, key="mean": f"{v[key]:.2f} [{v['ci95'][0]:.2f}, {v['ci95'][1]:.2f}]"  # noqa: E731
    for c, s in per_seed.items():
        r = s["learned"]
        lines.append(f"| {c} | {fmt(r['confirmed'])} | {fmt(r['defused'])} | "
                     f"{fmt(r[ratio], 'ratio') if ratio else '-'} |")
    if not_seeds:
        lines.append(f"\nno mean across the checkpoints: they are not the seeds of one config ({not_seeds})")
    else:
        lines.append(f"| **mean of {across['seeds']} runs (seeds)** | {fmt(across['confirmed'])} | "
                     f"{fmt(across['defused'])} | {fmt(across[ratio], 'ratio') if ratio else '-'} |")
    return "\n".join(lines)


def format_comparison(first: str, versus: dict) -> str:
    """The paired differences of :func:`compare_to_first`, one line per checkpoint and metric."""
    lines = []
    for c, metrics in versus.items():
        for metric, v in metrics.items():
            over = (f"the interval over {v['n']} episodes of {v['maps']} fixed maps" if v.get("unit") == "episode"
                    else f"the interval over {v.get('maps', v['n'])} maps")
            lines.append(f"{c} - {first}, {metric}: {v['mean']:+.2f} [{v['ci95'][0]:+.2f}, {v['ci95'][1]:+.2f}] "
                         f"(paired over {v['n']} episodes; {over})")
    return "\n".join(lines)


def format_table(summary: dict) -> str:
    """The evaluation as a Markdown table."""
    lines = ["| planner | episodes | confirmed | defused | stalled defuse steps | decision ms (median / p95) |",
             "|---|---|---|---|---|---|"]
    for p, r in summary.items():
        c, d = r["confirmed"], r["defused"]
        stalled = f"{r['stalled_defuse_steps']['mean']:.1f}" if "stalled_defuse_steps" in r else "-"
        lines.append(f"| {p} | {r['episodes']} | {c['mean']:.2f} [{c['ci95'][0]:.2f}, {c['ci95'][1]:.2f}] | "
                     f"{d['mean']:.2f} [{d['ci95'][0]:.2f}, {d['ci95'][1]:.2f}] | {stalled} | "
                     f"{r['latency_ms_median']:.2f} / {r['latency_ms_p95']:.2f} |")
    learned = summary.get("learned", {})
    for ref in ("hmars", "oracle"):
        for metric in ("confirmed", "defused"):
            k = f"{metric}_vs_{ref}"
            if k in learned:
                v = learned[k]
                lines.append(f"\nlearned / {ref}, {metric}: {v['ratio']:.3f} [{v['ci95'][0]:.3f}, {v['ci95'][1]:.3f}]")
    return "\n".join(lines)
