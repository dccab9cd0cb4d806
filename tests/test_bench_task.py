"""The task benchmark's resumable episodes file: appended per episode, skipped on a rerun."""

from __future__ import annotations

import json

import pytest

from hmars_rl.errors import ConfigError
from hmars_rl.evaluation import bench_task
from hmars_rl.evaluation.bench_task import EpisodeFile, run_task_benchmark

KW = {"maps": ["random32"], "planners": ["random", "greedy"], "steps": 6, "workers": 1, "progress": False}


def lines(path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines()]


def untimed(ep: dict) -> dict:
    return {k: v for k, v in ep.items() if k != "seconds" and not k.startswith("replan_ms")}


def test_a_rerun_skips_the_episodes_the_file_holds_and_summarises_all(tmp_path):
    path = tmp_path / "eps.jsonl"
    first = run_task_benchmark(seeds=2, episodes=path, **KW)
    assert len(lines(path)) == 4 and first["resumed"] == 0
    more = run_task_benchmark(seeds=3, episodes=path, **KW)
    assert len(lines(path)) == 6 and more["resumed"] == 4  # only seed 2 of each planner ran
    fresh = run_task_benchmark(seeds=3, **KW)  # the same episodes in one go, in memory
    assert [untimed(e) for e in more["episodes"]] == [untimed(e) for e in fresh["episodes"]]
    key = ("confirmed", "defused")
    assert [[r[k] for k in key] for r in more["rows"]] == [[r[k] for k in key] for r in fresh["rows"]]
    again = run_task_benchmark(seeds=3, episodes=path, **KW)
    assert again["resumed"] == 6 and len(lines(path)) == 6  # nothing left to run


def test_a_cut_last_line_is_dropped_and_runs_again(tmp_path):
    path = tmp_path / "eps.jsonl"
    run_task_benchmark(seeds=1, episodes=path, **KW)
    text = path.read_text()
    path.write_text(text[: len(text) - 10])  # killed in the middle of the second line
    assert len(EpisodeFile(path, 6, 0.9).episodes) == 1 and path.read_text().endswith("\n")
    out = run_task_benchmark(seeds=1, episodes=path, **KW)
    assert out["resumed"] == 1 and len(lines(path)) == 2


def test_a_file_of_another_setting_is_refused(tmp_path):
    path = tmp_path / "eps.jsonl"
    run_task_benchmark(seeds=1, episodes=path, **KW)
    with pytest.raises(ConfigError, match=r"holds episodes of steps 6, compliance 0.9; this run asks steps 7"):
        run_task_benchmark(seeds=1, episodes=path, **{**KW, "steps": 7})
    path.write_text('{"map": 1}\n')
    with pytest.raises(ConfigError, match="line 1 is not an episode"):
        EpisodeFile(path, 6, 0.9)


def test_one_worker_records_each_episode_before_the_next_starts(tmp_path, monkeypatch):
    path = tmp_path / "eps.jsonl"
    real, calls = bench_task._episode, []

    def dies_on_the_fourth(job):
        calls.append(job)
        if len(calls) == 4:
            raise KeyboardInterrupt("stopped")
        return real(job)

    monkeypatch.setattr(bench_task, "_episode", dies_on_the_fourth)
    with pytest.raises(KeyboardInterrupt):
        run_task_benchmark(seeds=2, episodes=path, **KW)
    assert [(e["planner"], e["seed"]) for e in lines(path)] == [("random", 0), ("greedy", 0), ("random", 1)]
