"""Collection backends: direct, worker processes and a local Ray cluster give the learner the same data."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

from hmars_rl.config import from_dict, to_dict
from hmars_rl.envs.core import SearchCore

from hmars_rl.errors import CheckpointError, ConfigError
from hmars_rl.experiment import ExperimentConfig
from hmars_rl.policies.team import TeamSpec
from hmars_rl.policies.checkpoint import load_checkpoint
from hmars_rl.trainers.collectors import CollectionJob, import_ray, make_collector, weights_digest
from hmars_rl.trainers.config import CollectorConfig
from hmars_rl.trainers.mappo import MAPPO
from hmars_rl.trainers.trainer import RunOptions
from hmars_rl.policies.checkpoint import build_policy

from .test_trainers import StopAfter, tiny, train


def with_collector(exp: ExperimentConfig, **collector) -> ExperimentConfig:
    d = to_dict(exp)
    d["train"]["threads"] = 1  # a collector runs one thread: the learner too, so the numbers match bit for bit
    d["train"]["collector"] = collector
    return from_dict(ExperimentConfig, d)


def params_of(result) -> dict:
    return load_checkpoint(result["checkpoint"])["policy"]


def assert_same_params(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def quiet(exp, *callbacks, **kw):
    return train(exp, *callbacks, **kw)


@pytest.fixture(scope="module")
def direct_run(tmp_path_factory):
    return quiet(with_collector(tiny(tmp_path_factory.mktemp("direct")), backend="direct"))


def test_one_worker_process_trains_exactly_like_the_learners_own_process(direct_run, tmp_path):
    proc = quiet(with_collector(tiny(tmp_path), backend="process", num_collectors=1))
    assert_same_params(params_of(direct_run), params_of(proc))


def test_async_process_run_resumes_with_the_same_numbers(tmp_path_factory):
    exp = with_collector(tiny(tmp_path_factory.mktemp("straight")), backend="process", num_collectors=2, sync=False)
    straight = quiet(exp)
    exp2 = with_collector(tiny(tmp_path_factory.mktemp("resumed")), backend="process", num_collectors=2, sync=False)
    first = quiet(exp2, StopAfter(2))
    assert load_checkpoint(first["checkpoint"])["counters"]["iteration"] == 2
    resumed = quiet(exp2, resume=True)
    assert_same_params(params_of(straight), params_of(resumed))
    # The workers' simulators were checkpointed too: resuming with another layout is refused.
    other = with_collector(tiny(exp2.train.runs_dir), backend="process", num_collectors=1)
    other.train.ppo.iterations = 6
    with pytest.raises(CheckpointError, match="num_collectors|2 workers"):
        quiet(other, resume=True)


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, object_store_memory=200 * 2**20)
    yield ray
    ray.shutdown()


def make_trainer(exp, collectors_cfg: CollectorConfig):
    env = exp.env
    core = SearchCore(env, exp.train.map_pool().worlds(env), exp.train.ppo.envs)
    policy = build_policy(TeamSpec.of(core), exp.train.policy, 0)
    col = make_collector(collectors_cfg, CollectionJob(env, exp.train.map_pool(), exp.train.ppo.rollout_steps, 0),
                         policy, core)
    return MAPPO(policy, core, exp.train.ppo, 0), col


@pytest.mark.parametrize("sync", [True, False])
def test_ray_collectors_on_a_local_cluster_get_the_learners_weights(local_ray, tmp_path, sync):
    exp = tiny(tmp_path)
    exp.train.ppo.envs, exp.train.ppo.critic_warmup_iterations = 4, 0
    trainer, col = make_trainer(exp, CollectorConfig(backend="ray", num_collectors=2, sync=sync))
    try:
        pushed = []
        for it in range(3):
            pushed.append(weights_digest(trainer.policy))
            ro = col.collect()
            trainer.update(ro, it, lambda *a: None)
            # Frames came from both workers, half of the environments each.
            assert ro.worker.tolist() == [0, 0, 1, 1]
            assert ro.reward.numel() == 4 * exp.train.ppo.rollout_steps
            # Sync: the weights the learner had before this collection; async: those of one update earlier.
            want = pushed[-1] if sync else pushed[max(0, it - 1)]
            assert ro.weights == [want, want], it
        assert pushed[0] != pushed[-1]  # the learner did update, so the check above can fail
    finally:
        col.shutdown()


def test_ray_and_process_collectors_give_the_same_training(local_ray, tmp_path_factory):
    runs = {}
    for backend in ("ray", "process"):
        exp = with_collector(tiny(tmp_path_factory.mktemp(backend)), backend=backend, num_collectors=2)
        runs[backend] = quiet(exp)
    assert_same_params(params_of(runs["ray"]), params_of(runs["process"]))


def test_ray_backend_without_ray_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(ConfigError, match=r"pip install 'hmars_rl\[ray\]'"):
        import_ray()


@pytest.mark.parametrize("collector, needle", [
    ({"backend": "direct", "num_collectors": 2}, "num_collectors 2"),
    ({"backend": "direct", "sync": False}, "sync: false"),
    ({"backend": "process", "num_collectors": 3}, "ppo.envs 2 must be a multiple of collector.num_collectors 3"),
    ({"backend": "spark"}, "spark"),
])
def test_inconsistent_collector_configs_name_the_values(tmp_path, collector, needle):
    with pytest.raises(ConfigError, match=needle):
        with_collector(tiny(tmp_path), **collector)


def sweep_config(runs_dir, **collector) -> ExperimentConfig:
    exp = with_collector(tiny(runs_dir, name="sw"), **collector)
    exp.train.ppo.iterations = 2
    exp.train.eval.maps, exp.train.eval.steps = 2, 40
    exp.train.teacher.workers = 1
    return exp


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    from hmars_rl.experiment import train_seeds

    folder = tmp_path_factory.mktemp("sweep")
    return folder, train_seeds(sweep_config(folder), [0, 1], RunOptions(progress=False), say=lambda m: None)


def test_seed_sweep_trains_each_seed_and_aggregates_across_seeds(sweep):
    import json

    tmp_path, out = sweep
    assert [p.rsplit("/", 1)[-1] for p in out["runs"]] == ["sw_seed0", "sw_seed1"]
    a, b = (load_checkpoint(c)["policy"] for c in out["checkpoints"])
    assert any(not torch.equal(a[k], b[k]) for k in a)  # two seeds, two different teams
    report = json.loads((tmp_path / "sw_seeds.json").read_text())
    per_seed = [report["per_seed"][c]["learned"]["confirmed"]["mean"] for c in out["checkpoints"]]
    across = report["across_seeds"]["confirmed"]
    assert report["across_seeds"]["seeds"] == 2
    assert across["mean"] == pytest.approx(sum(per_seed) / 2)
    assert across["ci95"][0] <= across["mean"] <= across["ci95"][1]
    assert set(report["summary"]) == {"hmars", "oracle"}  # the tabular planners, played once for all seeds


def test_seed_sweep_on_ray_runs_seeds_as_parallel_tasks(local_ray, tmp_path):
    from hmars_rl.experiment import train_seeds

    exp = sweep_config(tmp_path, backend="ray", num_collectors=1)
    exp.train.eval.maps = 0
    out = train_seeds(exp, [3, 4], RunOptions(progress=False), say=lambda m: None)
    t3, t4 = out["tasks"]
    assert t3["pid"] != t4["pid"]
    assert t3["started"] < t4["ended"] and t4["started"] < t3["ended"]  # they overlapped in time
    assert all(load_checkpoint(c)["counters"]["iteration"] == 2 for c in out["checkpoints"])


def test_hmars_eval_aggregates_checkpoints_across_seeds(sweep, tmp_path, capsys):
    import json

    from hmars_rl.cli import main

    _, out = sweep
    path = tmp_path / "e.json"
    assert main(["eval", *out["checkpoints"], "--episodes", "2", "--steps", "30", "--workers", "1", "--quiet",
                 "--planners", "learned", "hmars", "--json", str(path)]) == 0
    text = capsys.readouterr().out
    assert "mean of 2 runs (seeds)" in text
    report = json.loads(path.read_text())
    assert len(report["per_seed"]) == 2 and report["across_seeds"]["seeds"] == 2
    first, second = out["checkpoints"]
    diff = report["versus_first"][second]["defused"]
    means = [report["per_seed"][c]["learned"]["defused"]["mean"] for c in (first, second)]
    assert diff["n"] == 2 and diff["mean"] == pytest.approx(means[1] - means[0])  # same episodes: paired
    assert f"{second} - {first}, defused" in text


def test_only_seeds_of_one_config_get_a_mean_across_seeds(sweep, tmp_path):
    from hmars_rl.evaluation.evaluate import format_seeds_table
    from hmars_rl.policies.checkpoint import save_checkpoint
    from hmars_rl.experiment import why_not_seeds

    _, out = sweep
    first, second = out["checkpoints"]
    assert why_not_seeds([first, second]) is None
    assert "train.seed repeats" in why_not_seeds([first, first])
    clone = str(Path(first).parent.parent / "imitation.pt")
    assert "phase, iteration" in why_not_seeds([first, clone])  # one run's clone and its MAPPO team
    other = load_checkpoint(second)
    other["config"]["train"]["ppo"]["epochs"] += 1
    changed = save_checkpoint(tmp_path / "other.pt", other)
    assert "train.ppo.epochs" in why_not_seeds([first, str(changed)])
    row = {"mean": 1.0, "ci95": [0.5, 1.5]}
    per_seed = {c: {"learned": {"confirmed": row, "defused": row}} for c in (first, str(changed))}
    across = {"seeds": 2, "confirmed": row, "defused": row}
    assert "mean of 2 runs" in format_seeds_table(per_seed, across)
    table = format_seeds_table(per_seed, across, why_not_seeds([first, str(changed)]))
    assert "mean of" not in table and "not the seeds of one config" in table


def test_bad_seed_lists_are_refused_by_the_cli(capsys):
    from hmars_rl.cli import main

    for bad in ("0,a", "1,1", "-1"):
        assert main(["train", "--seeds", bad]) == 2
        assert capsys.readouterr().err.startswith("hmars: error: --seeds:")


def test_cli_collector_flags_are_validated_like_the_config(capsys):
    from hmars_rl.cli import main

    assert main(["train", "--backend", "direct", "--collectors", "2"]) == 2
    err = capsys.readouterr().err
    assert "num_collectors 2" in err and "Traceback" not in err
