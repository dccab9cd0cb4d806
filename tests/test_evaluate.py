"""The evaluation's statistics: paired differences (against scipy's paired t-test), paired ratios,
and comparisons that pair episodes by (map, seed), not by their order."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from hmars_rl.evaluation.evaluate import compare_to_first, format_comparison, summarise
from hmars_rl.stats import paired_difference, paired_ratio


def test_paired_difference_matches_scipys_paired_t_interval():
    rng = np.random.default_rng(0)
    base = rng.poisson(5, 40).astype(float)
    other = base + rng.normal(0.3, 1.0, 40)
    got = paired_difference(other, base)
    ci = stats.ttest_rel(other, base).confidence_interval(0.95)
    assert got["mean"] == pytest.approx(float(np.mean(other - base)))
    assert got["ci95"] == pytest.approx([ci.low, ci.high])
    assert got["n"] == 40


def test_pairing_narrows_the_interval_when_maps_differ_in_difficulty():
    rng = np.random.default_rng(1)
    difficulty = rng.uniform(0, 8, 50)  # shared by both teams on a map
    a = difficulty + rng.normal(0, 0.3, 50)
    b = difficulty + 0.5 + rng.normal(0, 0.3, 50)
    paired = paired_difference(b, a)
    lo, hi = paired["ci95"]
    assert lo > 0  # the 0.5 gain is resolved once the maps cancel out ...
    unpaired = stats.ttest_ind(b, a).confidence_interval(0.95)
    assert unpaired.low < 0  # ... and not by two independent intervals
    assert hi - lo < (unpaired.high - unpaired.low) / 3


def test_paired_ratio_is_the_ratio_of_sums_inside_its_bootstrap_interval():
    num, den = [2.0, 4.0, 6.0, 1.0], [4.0, 4.0, 8.0, 2.0]
    got = paired_ratio(num, den)
    assert got["ratio"] == pytest.approx(13 / 18)
    assert got["ci95"][0] <= got["ratio"] <= got["ci95"][1]
    assert np.isnan(paired_ratio([1.0], [0.0])["ratio"])


def test_paired_ratio_with_groups_resamples_whole_maps():
    """With 4 episodes per map the bootstrap is the one over the maps' sums (same seed), and is
    wider than one that resampled the 80 correlated episodes as if independent."""
    rng = np.random.default_rng(3)
    maps = np.repeat(np.arange(20), 4)
    ability = rng.uniform(0.4, 1.2, 20)[maps]  # a map-level effect on the ratio itself
    den = rng.integers(5, 9, 80).astype(float)
    num = np.round(den * ability + rng.normal(0, 0.3, 80))
    grouped = paired_ratio(num, den, groups=[f"m{m:02d}" for m in maps])  # sorted as the sums are
    sums = paired_ratio(np.bincount(maps, weights=num), np.bincount(maps, weights=den))
    naive = paired_ratio(num, den)
    assert grouped == sums
    assert grouped["ratio"] == pytest.approx(num.sum() / den.sum()) == naive["ratio"]
    width = lambda r: r["ci95"][1] - r["ci95"][0]  # noqa: E731
    assert width(grouped) > 1.3 * width(naive)


def test_paired_ratio_on_two_named_maps_resamples_episodes_within_each_map():
    """Two fixed maps of 20 episodes each: resampling the two maps as units gives a degenerate
    interval (three possible ratios); the stratified bootstrap matches a loop that resamples
    each map's episodes apart, and keeps each map's share of the episodes."""
    rng = np.random.default_rng(5)
    maps = np.repeat(["Berlin", "Paris"], 20)
    den = rng.integers(1, 5, 40).astype(float)
    num = np.round(den * np.where(maps == "Berlin", 0.3, 0.7) + rng.normal(0, 0.5, 40)).clip(0)
    units = [f"{m}#{i}" for i, m in enumerate(maps)]
    got = paired_ratio(num, den, groups=units, strata=list(maps))
    by_map = paired_ratio(num, den, groups=list(maps))
    assert got["ratio"] == pytest.approx(num.sum() / den.sum()) == by_map["ratio"]
    loop_rng, boots = np.random.default_rng(9), []
    for _ in range(2000):
        take = np.concatenate([loop_rng.choice(np.flatnonzero(maps == m), 20) for m in ("Berlin", "Paris")])
        boots.append(num[take].sum() / den[take].sum())
    ref = np.percentile(boots, [2.5, 97.5])
    assert got["ci95"] == pytest.approx(list(ref), abs=0.03)
    only = {m: num[maps == m].sum() / den[maps == m].sum() for m in ("Berlin", "Paris")}
    degenerate = [only["Berlin"], got["ratio"], only["Paris"]]  # all a 2-map bootstrap can draw
    assert all(min(abs(b - d) for d in degenerate) < 1e-9 for b in by_map["ci95"])
    assert not any(min(abs(b - d) for d in degenerate) < 1e-9 for b in got["ci95"])


def test_comparison_on_named_maps_is_over_episodes_not_over_the_few_maps():
    def ep(ckpt, m, seed, defused):
        return {"planner": "learned", "checkpoint": ckpt, "map": m, "seed": seed, "unit": f"{m}#{seed}",
                "defused": defused, "confirmed": 0.0}

    rng = np.random.default_rng(4)
    gains = rng.normal(0.3, 1.0, 40)
    episodes = [ep("a", m, s, 2.0) for m in ("Berlin", "Paris") for s in range(20)]
    episodes += [ep("b", m, s, 2.0 + gains[20 * i + s]) for i, m in enumerate(("Berlin", "Paris")) for s in range(20)]
    diff = compare_to_first(episodes, ["a", "b"])["b"]["defused"]
    ci = stats.ttest_1samp(gains, 0.0).confidence_interval(0.95)
    assert diff["unit"] == "episode" and diff["units"] == 40 and diff["maps"] == 2
    assert diff["ci95"] == pytest.approx([ci.low, ci.high])
    assert "40 episodes of 2 fixed maps" in format_comparison("a", {"b": {"defused": diff}})


def _episodes(planner, maps, defused, unit):
    return [{"planner": planner, "checkpoint": "c" if planner == "learned" else None, "map": m, "seed": s,
             "unit": unit(m, s), "defused": d, "confirmed": d, "replan_ms_median": 1.0, "replan_ms_p95": 1.0}
            for (m, s), d in zip(maps, defused)]


def test_summary_ratio_intervals_resample_procedural_maps_as_one_pool_and_named_maps_apart():
    """Through ``summarise``, as ``hmars eval`` and the training job report: one episode on each
    of 30 procedural maps is the plain pair bootstrap; 2 named maps x 15 episodes resample
    episodes within each map. Neither interval may collapse to the ratio itself."""
    rng = np.random.default_rng(8)
    den = rng.integers(4, 9, 30).astype(float)
    num = np.clip(den - rng.integers(0, 3, 30), 0, None)
    procedural = [(f"procedural+{i}", i) for i in range(30)]
    eps = _episodes("learned", procedural, num, lambda m, s: m) + _episodes("hmars", procedural, den, lambda m, s: m)
    got = summarise(eps)["learned"]["defused_vs_hmars"]
    order = sorted(range(30), key=lambda i: procedural[i][0])  # the maps by name, as summarise keys them
    assert got == paired_ratio(num[order], den[order])  # resampled as one pool
    assert got["ci95"][0] < got["ratio"] < got["ci95"][1]
    named = [(m, s) for m in ("Berlin_0_256", "Paris_1_256") for s in range(15)]
    eps = (_episodes("learned", named, num, lambda m, s: f"{m}#{s}")
           + _episodes("hmars", named, den, lambda m, s: f"{m}#{s}"))
    got = summarise(eps)["learned"]["defused_vs_hmars"]
    assert got["ci95"][0] < got["ratio"] < got["ci95"][1]
    assert got["ratio"] == pytest.approx(num.sum() / den.sum())


def test_comparison_pairs_episodes_by_map_and_seed_not_by_order():
    def ep(ckpt, m, seed, defused):
        return {"planner": "learned", "checkpoint": ckpt, "map": m, "seed": seed, "defused": defused, "confirmed": 0.0}

    episodes = [ep("a", "m0", 0, 1.0), ep("a", "m1", 1, 5.0), ep("a", "m2", 2, 3.0),
                ep("b", "m2", 2, 4.0), ep("b", "m0", 0, 2.0), ep("b", "m1", 1, 6.0),  # shuffled, each +1
                {"planner": "hmars", "checkpoint": None, "map": "m0", "seed": 0, "defused": 9.0, "confirmed": 9.0}]
    diff = compare_to_first(episodes, ["a", "b"])["b"]["defused"]
    assert diff["mean"] == pytest.approx(1.0)
    assert diff["ci95"] == pytest.approx([1.0, 1.0])  # every pair differs by exactly 1
    assert diff["n"] == 3 and diff["maps"] == 3


def test_repeated_episodes_of_a_map_count_as_one_map_in_the_interval():
    """With 4 episodes per map, the interval is scipy's t-interval over the 20 maps' mean
    differences, wider than one that took the 80 correlated episodes as independent."""
    rng = np.random.default_rng(2)
    episodes, per_map = [], []
    for i in range(20):
        gain = rng.normal(0.5, 1.0)  # a map-level effect on the difference itself
        diffs = gain + rng.normal(0, 0.2, 4)
        per_map.append(diffs.mean())
        for j, d in enumerate(diffs):
            for ckpt, value in (("a", 3.0), ("b", 3.0 + d)):
                episodes.append({"planner": "learned", "checkpoint": ckpt, "map": f"m{i}", "seed": i + 20 * j,
                                 "defused": value, "confirmed": 0.0})
    diff = compare_to_first(episodes, ["a", "b"])["b"]["defused"]
    ci = stats.ttest_1samp(per_map, 0.0).confidence_interval(0.95)
    assert diff["n"] == 80 and diff["maps"] == 20
    assert diff["mean"] == pytest.approx(float(np.mean(per_map)))
    assert diff["ci95"] == pytest.approx([ci.low, ci.high])
    naive = paired_difference([e["defused"] for e in episodes if e["checkpoint"] == "b"],
                              [e["defused"] for e in episodes if e["checkpoint"] == "a"])
    assert diff["ci95"][1] - diff["ci95"][0] > 1.5 * (naive["ci95"][1] - naive["ci95"][0])


def test_a_bad_temperature_is_refused_with_its_value(capsys):
    from hmars_rl.cli import main

    assert main(["eval", "checkpoints/default.pt", "--temperature", "0", "--episodes", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "temperature: must be > 0" in err and "got 0.0" in err
    assert main(["eval", "checkpoints/default.pt", "--region-temperature", "-1", "--episodes", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--region-temperature: must be > 0" in err and "got -1.0" in err


def test_repeats_play_each_held_out_map_with_other_seeds_and_are_refused_on_named_maps():
    from hmars_rl.envs.config import EnvConfig
    from hmars_rl.errors import ConfigError
    from hmars_rl.evaluation.evaluate import evaluate

    env = EnvConfig()
    env.map.height = env.map.width = 24
    env.observation.global_size = 12
    report = evaluate(env, "unused.pt", n_maps=2, repeats=2, steps=3, planners=["random"], workers=1, progress=False)
    played = sorted((e["map"], e["seed"]) for e in report["episodes"])
    assert played == [("procedural+0", 0), ("procedural+0", 2), ("procedural+1", 1), ("procedural+1", 3)]
    assert report["sampling"] == {"temperature": 1.0, "region_temperature": 1.0}
    tempered = evaluate(env, "unused.pt", n_maps=1, steps=2, planners=["random"], workers=1, progress=False,
                        temperature=0.5, region_temperature=2.0)
    assert tempered["sampling"] == {"temperature": 0.5, "region_temperature": 2.0}
    with pytest.raises(ConfigError, match="repeats: 2"):
        evaluate(env, "unused.pt", maps=["Boston_0_256"], n_maps=1, repeats=2, planners=["random"], workers=1)


class _HoldDefuse:
    """Human ``lone`` holds the defuse action from ``start`` on, everyone else stays (a test planner)."""

    def __init__(self, core, lone, start):
        self.core, self.lone, self.start = core, lone, start

    def plan(self, view):
        from hmars_rl.planning.base import Decision

        t = int(view.t[0])
        return {n: Decision(n, view.agent_groups[a], self.core.defuse_action if a == self.lone and t >= self.start else 0,
                            3, None, None, np.zeros((1, 2), dtype=np.int64), 0.0)
                for a, n in enumerate(view.agent_names)}


@pytest.mark.parametrize("mode, stalled", [("dyadic", 10), ("single", 10 - 3)])
def test_stalled_defuse_steps_count_a_lone_defuser_of_a_dyadic_mine(small_world, mode, stalled):
    """A human on a confirmed mine holds defuse for 10 steps while its partner stays far away: all
    10 stall when the mine needs both, and only the 7 after the 3 steps of a single defusal."""
    import dataclasses

    import torch

    from hmars_rl.envs import EnvConfig, make_core
    from hmars_rl.rollout.episode import run_episode

    cfg = EnvConfig()
    cfg.defuse = dataclasses.replace(cfg.defuse, mode=mode)
    cfg.validate()
    core = make_core(cfg, 1, worlds=[small_world])
    lone, partner = [a for a, g in enumerate(core.agent_group) if g == "humans"]
    free = np.argwhere(small_world.grid.free)

    def put_the_lone_human_on_a_confirmed_mine(view, decisions):
        if int(view.t[0]) == 0:
            mine = divmod(int(core.mine_cell[0, 0]), core.W)
            far = max(free.tolist(), key=lambda c: abs(c[0] - mine[0]) + abs(c[1] - mine[1]))
            core.pos[0, lone] = torch.tensor(mine)
            core.pos[0, partner] = torch.tensor(far)
            core.mine_confirmed[0, 0] = True

    log = run_episode(core, _HoldDefuse(core, lone, start=1), seed=0, max_steps=11,
                      on_step=put_the_lone_human_on_a_confirmed_mine)
    assert log.summary()["stalled_defuse_steps"] == stalled
    assert log.defused[-1] == (mode == "single")
