"""``hmars replicate``: a tiny run end to end, whose report says what its section files hold; the
verdict rules on made-up results; resuming, and the mistakes refused before any work."""

from __future__ import annotations

import json
import re
import statistics

import numpy as np
import pytest

from hmars_rl.cli.main import main
from hmars_rl.errors import ConfigError, MapError
from hmars_rl.experiment import load_config
from hmars_rl.replicate.report import interval, num, pval
from hmars_rl.replicate.runner import ReplicateConfig, run_replicate
from hmars_rl.replicate.verdicts import planning_time, targets

TINY = ReplicateConfig(planner_maps=["grid9x5", "random32"], replans=2, cap_s=5.0, task_maps=["random32"], seeds=3,
                       steps=10, guide_map="random32", guide_episodes=3, guide_steps=10, study_map="random32", dyads=3,
                       study_steps=50, workers=1)


def replicate(out, cfg=TINY, **kw):
    exp = load_config()
    said: list[str] = []
    report = run_replicate(cfg, exp.env, exp.guidance, out, study_base=exp.study, progress=False, say=said.append, **kw)
    return report, said


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("replicate")
    report, said = replicate(out)
    return out, report, said


def section(out, name):
    return json.loads((out / f"{name}.json").read_text())


def test_the_report_states_the_numbers_of_the_section_files(tiny):
    out, report, said = tiny
    md = (out / "report.md").read_text()
    assert json.loads((out / "report.json").read_text()) == report
    assert said[0].startswith("hmars replicate (full): expected about ")
    by = {v["id"]: v for v in report["hypotheses"]}
    assert list(by) == ["4.1-time", "4.1-targets", "4.2-load", "4.3-leadership", "4.3-performance", "4.3-workload"]
    for v in report["hypotheses"]:
        assert f"| {v['id']} |" in md and f"**{v['verdict']}**" in md

    # 4.1 time: the ratio of the medians of the raw replan times, per map
    rows = {(r["map"], r["planner"]): r for r in section(out, "planners")["rows"]}
    for e in by["4.1-time"]["maps"]:
        h, k = rows[(e["map"], "hmars")]["times_s"], rows[(e["map"], "mars")]["times_s"]
        ratio = statistics.median(k) / statistics.median(h)
        assert e["ratio"] == pytest.approx(ratio, rel=1e-12)
        assert f"| {e['map']} | {e['states']:,} | {num(1000 * statistics.median(h))} | " \
               f"{num(1000 * statistics.median(k))} | {num(ratio)} | {pval(e['p_holm'])} |" in md

    # 4.1 targets: H-MARS less LH-MOA* over the same (map, seed), from the episodes
    eps = section(out, "task")["episodes"]
    d = {(e["map"], e["seed"]): e["defused"] for e in eps if e["planner"] == "hmars"}
    diffs = [d[(e["map"], e["seed"])] - e["defused"] for e in eps if e["planner"] == "lhmoa"]
    assert len(diffs) == 3
    t = by["4.1-targets"]["test"]
    assert t["diff_mean"] == pytest.approx(sum(diffs) / len(diffs)) and t["n"] == 3
    assert f"H-MARS - LH-MOA* = {num(sum(diffs) / 3)} {interval(t['diff_ci95'])} mines over 3 (map, seed) pairs" in md
    for p, name in (("hmars", "H-MARS"), ("oracle", "oracle"), ("mars", "MARS")):
        defused = [e["defused"] for e in eps if e["planner"] == p]
        assert f"| {name} | {num(sum(defused) / len(defused))} [" in md

    # 4.2: type 4 less each other type, items per step, paired over episodes
    per = section(out, "guidance")["per_episode"]
    for pair in by["4.2-load"]["pairs"]:
        diff = np.mean([e["types"]["dynamic"]["items"] - e["types"][pair["other"]]["items"] for e in per])
        assert pair["items"]["diff_mean"] == pytest.approx(diff)
        assert f"against {pair['other'].replace('_', ' ')} {num(diff)} " in md

    # 4.3: the study's own tests, one paragraph per hypothesis
    tests = section(out, "study")["summary"]["tests"]
    assert [t for v in report["hypotheses"][3:] for t in v["tests"]] == tests
    for t in tests:
        assert f"{t['label']}: {num(t['diff_mean'], 3)} {interval(t['diff_ci95'], 3)} (n {t['n']}" in md


def test_every_picture_the_report_names_is_a_png_beside_it_also_in_its_html(tiny):
    out, report, _ = tiny
    md = (out / "report.md").read_text()
    pictures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert sorted(pictures) == sorted(report["plots"].values()) and len(pictures) == 5
    for name in pictures:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    html = (out / "report.html").read_text()
    assert sorted(re.findall(r'<img alt="[^"]*" src="([^"]+)"', html)) == sorted(pictures)
    assert html.count("<table>") == md.count("\n|---") >= 6
    for v in report["hypotheses"]:
        assert f"<td>{v['id']}</td>" in html and f"<strong>{v['verdict']}</strong>" in html


def test_a_stopped_run_continues_and_other_settings_are_refused(tiny, tmp_path):
    out, report, _ = tiny
    target = tmp_path / "run"
    target.mkdir()
    for f in out.iterdir():
        (target / f.name).write_bytes(f.read_bytes())
    with pytest.raises(ConfigError, match="already holds a report"):
        replicate(target)
    (target / "report.md").unlink()
    (target / "study.json").unlink()  # stopped during the study
    episodes = (target / "task_episodes.jsonl").read_text()
    again, said = replicate(target)
    assert "continuing: planners, task, guidance done, 15 task episodes held" in said[0]
    assert [s for s in said if s.startswith("[")] == [said[1]] and said[1].startswith("[4/4]")
    assert (target / "task_episodes.jsonl").read_text() == episodes
    assert again["hypotheses"][:3] == report["hypotheses"][:3]
    assert again["hypotheses"][3:] == report["hypotheses"][3:]  # the study is seeded: the same rounds
    (target / "report.md").unlink()
    with pytest.raises(ConfigError, match=r"holds a stopped run with other settings \(replicate\)"):
        replicate(target, ReplicateConfig(**{**TINY.__dict__, "seeds": 4}))


def test_mistakes_are_refused_before_any_work(tmp_path, capsys):
    with pytest.raises(MapError, match="'NoSuchMap_256' not found"):
        replicate(tmp_path / "a", ReplicateConfig(**{**TINY.__dict__, "task_maps": ["NoSuchMap_256"]}))
    assert not (tmp_path / "a").exists()
    (tmp_path / "file").write_text("x")
    assert main(["replicate", "--out", str(tmp_path / "file"), "--quiet"]) == 2
    assert main(["replicate", "--quick", "--out", str(tmp_path / "b"), "--workers", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("hmars: error: ") for line in err)
    assert "is a file; give a folder" in err[0] and "--workers: must be >= 1" in err[1]


def _planners(ratios_by_states: dict[int, float]) -> dict:
    rows = []
    for i, (n, r) in enumerate(ratios_by_states.items()):
        h = [0.010 + 0.0001 * k for k in range(8)]
        rows += [{"map": f"m{i}", "states": n, "planner": "hmars", "replans": 8, "median_s": statistics.median(h),
                  "times_s": h},
                 {"map": f"m{i}", "states": n, "planner": "mars", "replans": 8,
                  "median_s": statistics.median([r * x for x in h]), "times_s": [r * x for x in h]}]
    return {"replans": 8, "rows": rows, "skipped": {}}


def test_the_time_verdict_needs_every_large_map_faster_and_a_growing_gap():
    assert planning_time(_planners({45: 0.8, 2000: 5.0, 20000: 50.0, 50000: 400.0}))["verdict"] == "supported"
    flat = planning_time(_planners({2000: 5.0, 20000: 4.0, 50000: 5.5}))
    assert flat["verdict"] == "inconclusive" and flat["faster_on"] == 3
    assert flat["slope"]["ci95"][0] < 0 < flat["slope"]["ci95"][1]
    assert planning_time(_planners({2000: 0.5, 20000: 5.0, 50000: 50.0}))["verdict"] == "not supported"


def test_the_targets_verdict_is_the_pooled_wilcoxon_test():
    def task(gain):
        eps = [{"map": m, "seed": s, "planner": p, "defused": base + (gain if p == "hmars" else 0) + (s % 3)}
               for m in ("a", "b") for s in range(10) for p, base in (("oracle", 5), ("hmars", 1), ("lhmoa", 1))]
        return {"episodes": eps, "rows": []}

    assert targets(task(1))["verdict"] == "supported" and targets(task(1))["test"]["diff_mean"] == 1
    assert targets(task(-1))["verdict"] == "not supported"
    assert targets(task(0))["verdict"] == "inconclusive"
