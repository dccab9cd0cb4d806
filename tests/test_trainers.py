"""Training: checkpoints (atomic, checksummed, weights_only), resume with the same numbers, bad input."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from hmars_rl.config import from_dict
from hmars_rl.errors import CheckpointError, ConfigError
from hmars_rl.experiment import ExperimentConfig
from hmars_rl.policies.checkpoint import load_checkpoint, save_checkpoint
from hmars_rl.trainers.run import checkpoint_files, latest_good, start_from_imitation
from hmars_rl.policies.checkpoint import load_policy
from hmars_rl.trainers.callbacks import Callback, StopAfter
from hmars_rl.trainers.trainer import RunOptions, Trainer


def tiny(runs_dir, name="t", **ppo) -> ExperimentConfig:
    return from_dict(ExperimentConfig, {
        "env": {"map": {"height": 24, "width": 24}, "observation": {"global_size": 12}, "max_steps": 30},
        "train": {"name": name, "runs_dir": str(runs_dir), "train_maps": 1, "checkpoint_every": 2,
                  "teacher": {"envs": 1, "steps": 12, "bc_epochs": 1, "dagger_rounds": 0, "workers": 1},
                  "ppo": {"iterations": 4, "envs": 2, "rollout_steps": 8, "minibatch_size": 16,
                          "critic_warmup_iterations": 1, **ppo}},
    })


def train(exp, *callbacks, **options):
    """A quiet run of ``exp`` with ``callbacks`` after the trainer's own; ``options``: of :class:`RunOptions`."""
    return Trainer(exp, callbacks=callbacks, options=RunOptions(progress=False, **options), say=lambda m: None).run()


def final_state(result):
    payload = load_checkpoint(result["checkpoint"])
    return payload["policy"], {k: v for k, v in payload["counters"].items() if k != "wall_s"}


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    return train(tiny(tmp_path_factory.mktemp("a")))


def test_resume_continues_with_the_same_counters_and_numbers(straight, tmp_path):
    exp = tiny(tmp_path)
    first = train(exp, StopAfter(2))
    assert load_checkpoint(first["checkpoint"])["counters"]["iteration"] == 2
    resumed = train(exp, resume=True)
    want_params, want_counters = final_state(straight)
    got_params, got_counters = final_state(resumed)
    assert got_counters == want_counters and got_counters["iteration"] == 4
    assert want_params.keys() == got_params.keys()
    for k in want_params:
        assert torch.equal(want_params[k], got_params[k]), k


def test_resume_continues_an_annealed_learning_rate(straight, tmp_path):
    exp = tiny(tmp_path / "straight", lr_schedule="linear")
    straight_run = train(exp)
    split = tiny(tmp_path / "split", lr_schedule="linear")
    train(split, StopAfter(2))
    resumed = train(split, resume=True)
    want_params, want_counters = final_state(straight_run)
    got_params, got_counters = final_state(resumed)
    assert got_counters == want_counters
    assert all(torch.equal(want_params[k], got_params[k]) for k in want_params)
    # and the schedule did change the numbers: the constant rate (``straight``) ends elsewhere
    constant_params, _ = final_state(straight)
    assert any(not torch.equal(want_params[k], constant_params[k]) for k in want_params)


def test_saved_policy_loads_with_equal_parameters(straight):
    policy = load_policy(straight["checkpoint"])
    saved = load_checkpoint(straight["checkpoint"])["policy"]
    for k, v in policy.state_dict().items():
        assert torch.equal(v, saved[k])


def test_checkpoint_from_before_cell_channels_loads_with_the_old_width(straight, tmp_path):
    import dataclasses

    from hmars_rl.policies.config import PolicyConfig
    from hmars_rl.policies.checkpoint import build_policy, spec_from_dict

    payload = load_checkpoint(straight["checkpoint"])
    sizes = dict(payload["config"]["train"]["policy"], cell_channels=8)
    old = build_policy(spec_from_dict(payload["spec"]), from_dict(PolicyConfig, sizes), 1)
    del sizes["cell_channels"]  # what a checkpoint of the earlier version says
    payload["config"]["train"]["policy"] = sizes
    payload["policy"] = old.state_dict()
    path = save_checkpoint(tmp_path / "old.pt", {k: v for k, v in payload.items() if k != "versions"})
    loaded = load_policy(path)
    assert loaded.cfg.cell_channels == 8 and dataclasses.asdict(loaded.cfg) != dataclasses.asdict(PolicyConfig())
    assert sizes.get("region_draws") == "shared_by_humans"  # written by this version
    del sizes["region_draws"]  # a checkpoint from before shared draws: its team drew independently
    assert load_policy(save_checkpoint(tmp_path / "older.pt", {k: v for k, v in payload.items() if k != "versions"}
                                       )).cfg.region_draws == "independent"
    for k, v in old.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k]), k


def test_checkpoint_observing_other_image_channels_is_refused_naming_both_layouts(straight, tmp_path):
    """Same channel count, other meaning (a checkpoint of the first layout): refused, not loaded silently."""

    from hmars_rl.config import to_dict
    from hmars_rl.envs.core import SearchCore
    from hmars_rl.policies.checkpoint import FIRST_IMAGE_LAYOUT

    payload = load_checkpoint(straight["checkpoint"])
    del payload["spec"]["image_layout"]  # what a checkpoint of the earlier version says
    path = save_checkpoint(tmp_path / "old.pt", {k: v for k, v in payload.items() if k != "versions"})
    assert len(FIRST_IMAGE_LAYOUT) == len(SearchCore.IMAGE_LAYOUT)
    with pytest.raises(CheckpointError, match="region_entropy") as err:
        load_policy(path)
    assert "region_information" in str(err.value) and "retrain" in str(err.value)
    imitation = load_checkpoint(Path(straight["run"]) / "imitation.pt")
    del imitation["spec"]["image_layout"]
    old = save_checkpoint(tmp_path / "old_imitation.pt", {k: v for k, v in imitation.items() if k != "versions"})
    with pytest.raises(CheckpointError, match="region_entropy"):
        start_from_imitation(old, tmp_path / "d", to_dict(tiny(tmp_path, name="d")))


def test_checkpoint_of_the_six_channel_window_is_refused_naming_both_layouts(straight, tmp_path):
    """A team saved before the window's mate_progress channel (no ``window_layout``, 6 channels):
    one error naming both layouts, not a state-dict size mismatch."""
    from hmars_rl.envs.core import SearchCore
    from hmars_rl.policies.checkpoint import FIRST_WINDOW_LAYOUT

    payload = load_checkpoint(straight["checkpoint"])
    del payload["spec"]["window_layout"]
    payload["spec"]["window_channels"] = len(FIRST_WINDOW_LAYOUT)
    path = save_checkpoint(tmp_path / "six.pt", {k: v for k, v in payload.items() if k != "versions"})
    with pytest.raises(CheckpointError, match="window channels") as err:
        load_policy(path)
    assert str(list(FIRST_WINDOW_LAYOUT)) in str(err.value) and str(list(SearchCore.WINDOW_LAYOUT)) in str(err.value)


def test_mappo_starts_from_an_imitation_checkpoint_in_a_new_run(straight, tmp_path):

    from hmars_rl.config import to_dict

    exp = tiny(tmp_path, name="b")
    imitation = Path(straight["run"]) / "imitation.pt"
    start_from_imitation(imitation, tmp_path / "b", to_dict(exp))
    result = train(exp, resume=True)
    counters = load_checkpoint(result["checkpoint"])["counters"]
    assert counters["iteration"] == exp.train.ppo.iterations
    assert counters["teacher_samples"] == load_checkpoint(imitation)["counters"]["teacher_samples"]  # no new imitation
    with pytest.raises(CheckpointError, match="need an imitation checkpoint"):
        start_from_imitation(straight["checkpoint"], tmp_path / "c", to_dict(exp))


def test_training_logs_the_named_metrics(straight):
    last = straight["last"]
    for tag in ("charts/SPS", "timers/rollout_s", "losses/humans/cell_loss_critic", "charts/humans/cell_clip_fraction",
                "charts/drones/cell_explained_variance", "losses/humans/bc_cell", "charts/humans/teacher_agreement_cell",
                "charts/humans/cell_approx_kl", "losses/humans/region_kl_teacher"):
        assert tag in last, tag


def test_truncated_or_corrupt_checkpoints_are_refused_and_skipped(tmp_path):
    good = save_checkpoint(tmp_path / "ckpt_1.pt", {"x": torch.ones(3)})
    bad = save_checkpoint(tmp_path / "ckpt_2.pt", {"x": torch.ones(3)})
    data = bad.read_bytes()
    altered = bytearray(data)
    altered[len(data) // 2] ^= 1
    bad.write_bytes(bytes(altered))
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_checkpoint(bad)
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="no digest inside the file.*truncated"):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match="cannot be read.*truncated"):
        load_checkpoint(bad, verify=False)
    warnings = []
    path, payload = latest_good(tmp_path, warn=warnings.append)
    assert path == good and torch.equal(payload["x"], torch.ones(3)) and len(warnings) == 1
    assert [p.name for p in checkpoint_files(tmp_path)] == ["ckpt_1.pt", "ckpt_2.pt"]


def test_checkpoint_of_another_format_is_refused(tmp_path):
    from hmars_rl.policies.checkpoint import FORMAT

    path = save_checkpoint(tmp_path / "ckpt_1.pt", {"x": 1})
    with pytest.raises(CheckpointError, match=f"format {FORMAT}, this hmars_rl reads format {FORMAT + 1}"):
        load_checkpoint(path, expect_format=FORMAT + 1)
    with pytest.raises(CheckpointError, match="not a team checkpoint"):
        load_policy(path)


def test_resume_with_another_env_config_is_refused(straight, tmp_path):
    exp = tiny(tmp_path)
    train(exp, StopAfter(1))
    exp.env.targets.n_targets = 3
    with pytest.raises(CheckpointError, match="another 'env' config"):
        train(exp, resume=True)


def test_inconsistent_batch_sizes_name_both_values():
    with pytest.raises(ConfigError, match="minibatch_size: 4096 exceeds.*envs 2 x rollout_steps 8"):
        from_dict(ExperimentConfig, {"train": {"ppo": {"envs": 2, "rollout_steps": 8, "minibatch_size": 4096}}})


def test_shipped_copy_keeps_the_team_and_drops_the_trainer(straight, tmp_path):
    from hmars_rl.trainers.run import ship

    path = ship(straight["checkpoint"], tmp_path / "team.pt")
    payload = load_checkpoint(path)
    assert "trainer" not in payload and "trainer" in load_checkpoint(straight["checkpoint"])
    for k, v in load_policy(path).state_dict().items():
        assert torch.equal(v, payload["policy"][k])


def test_the_digest_is_inside_the_file_and_torch_load_still_reads_it(tmp_path):
    path = save_checkpoint(tmp_path / "a.pt", {"policy": {"w": torch.ones(2)}})
    assert not path.with_name("a.pt.sha256").exists()
    assert torch.equal(torch.load(path, weights_only=True)["policy"]["w"], torch.ones(2))
    copied = tmp_path / "elsewhere" / "a.pt"
    copied.parent.mkdir()
    copied.write_bytes(path.read_bytes())  # copied alone: the check travels with it
    assert torch.equal(load_checkpoint(copied)["policy"]["w"], torch.ones(2))


def test_the_shipped_checkpoint_of_the_earlier_layout_loads_with_its_sha256_and_not_without(tmp_path):
    shipped = Path(__file__).resolve().parents[1] / "checkpoints" / "default.pt"
    want = load_checkpoint(shipped)["policy"]
    alone = tmp_path / "default.pt"
    alone.write_bytes(shipped.read_bytes())
    with pytest.raises(CheckpointError, match="no digest inside the file and no default.pt.sha256"):
        load_checkpoint(alone)
    got = load_checkpoint(alone, verify=False)["policy"]
    assert all(torch.equal(want[k], got[k]) for k in want)
    alone.with_name("default.pt.sha256").write_text("0" * 64)
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_checkpoint(alone)


def test_non_finite_parameters_are_refused_on_save_and_on_load(straight, tmp_path, capsys):
    from hmars_rl.cli import main
    from hmars_rl.policies.checkpoint import _with_digest
    import io

    payload = load_checkpoint(straight["checkpoint"])
    key = next(iter(payload["policy"]))
    payload["policy"][key] = payload["policy"][key].clone().fill_(float("nan"))
    with pytest.raises(CheckpointError, match=f"non-finite parameters .*{key}.*diverged"):
        save_checkpoint(tmp_path / "nan.pt", payload)
    assert not (tmp_path / "nan.pt").exists()
    buf = io.BytesIO()
    torch.save(payload, buf)  # written by other code: a valid digest, diverged weights
    (tmp_path / "nan.pt").write_bytes(_with_digest(buf.getvalue()))
    assert main(["eval", str(tmp_path / "nan.pt"), "--episodes", "1", "--quiet"]) == 2
    assert "non-finite parameters" in capsys.readouterr().err


class Recorder(Callback):
    """Every hook's call with the counters it saw."""

    def __init__(self):
        self.calls = []

    def _note(self, trainer, hook, *extra):
        c = trainer.counters
        self.calls.append((hook, c["phase"], c["iteration"], c["frames"], *extra))

    def on_start(self, trainer):
        self._note(trainer, "start")

    def on_phase_start(self, trainer, phase):
        self._note(trainer, "phase_start", phase)

    def on_epoch_end(self, trainer, epoch):
        self._note(trainer, "epoch", epoch)

    def on_rollout(self, trainer, rollout):
        self._note(trainer, "rollout", rollout.reward.numel())

    def on_iteration_end(self, trainer, info):
        self._note(trainer, "iteration_end", info["frames"])

    def on_checkpoint(self, trainer, path):
        self._note(trainer, "checkpoint")

    def on_phase_end(self, trainer, phase):
        self._note(trainer, "phase_end", phase)

    def on_end(self, trainer, result):
        self._note(trainer, "end", result["counters"]["iteration"])

    def close(self, trainer):
        self._note(trainer, "close")


def test_a_user_callbacks_hooks_are_called_in_order_with_the_counters(tmp_path):
    exp = tiny(tmp_path, iterations=3)  # checkpoint_every 2: at iteration 2 and the last, 3
    exp.train.teacher.dagger_rounds, exp.train.teacher.dagger_epochs = 1, 1
    rec = Recorder()
    train(exp, rec)
    f = exp.train.ppo.envs * exp.train.ppo.rollout_steps  # frames per iteration
    assert rec.calls == [
        ("start", "start", 0, 0),
        ("phase_start", "start", 0, 0, "imitation"),
        ("epoch", "start", 0, 0, 0),  # bc_epochs 1, then the DAgger round's epoch
        ("checkpoint", "cloning", 0, 0),  # the first stage's (the last stage's is the imitation checkpoint)
        ("epoch", "cloning", 0, 0, 1),
        ("checkpoint", "imitation", 0, 0),  # the trainer's own callbacks run first
        ("phase_end", "imitation", 0, 0, "imitation"),
        ("phase_start", "mappo", 0, 0, "mappo"),
        ("rollout", "mappo", 0, 0, f), ("iteration_end", "mappo", 1, f, f),
        ("rollout", "mappo", 1, f, f), ("checkpoint", "mappo", 2, 2 * f), ("iteration_end", "mappo", 2, 2 * f, f),
        ("rollout", "mappo", 2, 2 * f, f), ("checkpoint", "mappo", 3, 3 * f), ("iteration_end", "mappo", 3, 3 * f, f),
        ("phase_end", "mappo", 3, 3 * f, "mappo"),
        ("end", "mappo", 3, 3 * f, 3),
        ("close", "mappo", 3, 3 * f),
    ]
    # Resumed with nothing left to do: no imitation, no iteration, the same counters.
    again = Recorder()
    train(exp, again, resume=True)
    assert [c[0] for c in again.calls] == ["start", "phase_start", "phase_end", "end", "close"]
    assert again.calls[0][1:] == ("mappo", 3, 3 * f)


def test_a_callback_can_stop_the_run_and_the_algorithm_is_a_part(tmp_path):
    from hmars_rl.trainers.mappo import MAPPO

    updates = []

    class Counting(MAPPO):
        def update(self, ro, iteration, log):
            updates.append(iteration)
            super().update(ro, iteration, log)

    exp = tiny(tmp_path)
    out = Trainer(exp, callbacks=[StopAfter(1)], options=RunOptions(progress=False), say=lambda m: None,
                  algorithm=Counting).run()
    assert updates == [0] and out["counters"]["iteration"] == 1 and not out["interrupted"] and out["exit_code"] == 0
    assert load_checkpoint(out["checkpoint"])["counters"]["iteration"] == 1  # stopped early: checkpointed there


def test_a_run_folder_without_checkpoints_is_taken_by_a_new_run_and_one_with_them_is_refused(tmp_path):
    from hmars_rl.trainers.run import RunFolder

    folder = RunFolder(tmp_path, "r")
    folder.path.mkdir(parents=True)
    (folder.path / "config.yaml").write_text("stale: true\n")  # a run stopped before its first checkpoint
    folder.claim(resume=False, overwrite=False)
    assert not (folder.path / "config.yaml").exists()
    folder.checkpoints.mkdir(parents=True)
    (folder.checkpoints / "ckpt_64.pt").write_bytes(b"x")
    with pytest.raises(ConfigError, match="holds another run"):
        folder.claim(resume=False, overwrite=False)
    assert (folder.checkpoints / "ckpt_64.pt").exists()


class Crash(Exception):
    pass


class CrashAtEpoch(Callback):
    """A crash (like kill -9) at the end of cloning epoch ``epoch``, in the middle of a stage."""

    def __init__(self, epoch: int):
        self.epoch = epoch

    def on_epoch_end(self, trainer, epoch):
        if epoch == self.epoch:
            raise Crash


class CountStages(Callback):
    def __init__(self):
        self.epochs = []

    def on_epoch_end(self, trainer, epoch):
        self.epochs.append(epoch)


def dagger(runs_dir, name="d"):
    exp = tiny(runs_dir, name=name, iterations=1)
    exp.train.teacher.dagger_rounds, exp.train.teacher.dagger_epochs = 2, 1
    return exp


@pytest.fixture(scope="module")
def dagger_straight(tmp_path_factory):
    return train(dagger(tmp_path_factory.mktemp("dagger")))


def test_imitation_resumes_from_its_last_stage_with_the_numbers_of_an_unbroken_run(dagger_straight, tmp_path):
    straight_run = dagger_straight
    exp = dagger(tmp_path / "b")
    # epochs: 0 (stage 0: teacher + cloning), 1 (DAgger round 1), 2 (round 2): crash inside stage 2
    with pytest.raises(Crash):
        train(exp, CrashAtEpoch(2))
    run = Path(exp.train.runs_dir) / "d"
    saved = load_checkpoint(checkpoint_files(run / "checkpoints")[-1])
    assert saved["counters"]["phase"] == "cloning" and saved["counters"]["stages_done"] == 2
    assert sorted(p.name for p in (run / "teacher").iterdir()) == ["stage_0.pt", "stage_1.pt"]
    with pytest.raises(ConfigError, match="--resume"):  # the stopped run is not overwritten by a new one
        train(exp)
    counted = CountStages()
    resumed = train(exp, counted, resume=True)
    assert counted.epochs == [2]  # only the lost stage is done again
    want_params, want_counters = final_state(straight_run)
    got_params, got_counters = final_state(resumed)
    assert got_counters == want_counters
    assert all(torch.equal(want_params[k], got_params[k]) for k in want_params)
    imitation = load_checkpoint(run / "imitation.pt")
    assert imitation["counters"]["phase"] == "imitation" and "stages_done" not in imitation["counters"]
    assert not (run / "teacher").exists()  # the teacher data is dropped once the phase is checkpointed


def test_resuming_an_imitation_with_another_teacher_config_is_refused_naming_both(tmp_path):
    exp = dagger(tmp_path)
    with pytest.raises(Crash):
        train(exp, CrashAtEpoch(1))
    exp.train.teacher.steps = 13
    with pytest.raises(CheckpointError, match="stopped during imitation with train.teacher.steps 12, this config has 13"):
        train(exp, resume=True)


def test_damaged_teacher_data_is_refused_naming_the_stage(tmp_path):
    exp = dagger(tmp_path)
    with pytest.raises(Crash):
        train(exp, CrashAtEpoch(1))
    data = Path(exp.train.runs_dir) / "d" / "teacher" / "stage_0.pt"
    raw = bytearray(data.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    data.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="checksum mismatch.*imitation stage 0.*--overwrite"):
        train(exp, resume=True)


class CrashAtMappo(Callback):
    def on_phase_start(self, trainer, phase):
        if phase == "mappo":
            raise Crash


def test_a_damaged_imitation_checkpoint_resumes_from_its_copy(dagger_straight, tmp_path):
    """The stage checkpoints' teacher data is gone once imitation ends: ``imitation.pt`` stands in."""
    exp = dagger(tmp_path)
    with pytest.raises(Crash):
        train(exp, CrashAtMappo())
    run = Path(exp.train.runs_dir) / "d"
    newest = checkpoint_files(run / "checkpoints")[-1]
    assert load_checkpoint(newest)["counters"]["phase"] == "imitation" and not (run / "teacher").exists()
    newest.write_bytes(newest.read_bytes()[:1000])
    said = []
    resumed = Trainer(exp, options=RunOptions(progress=False, resume=True), say=said.append).run()
    assert any("skipping" in m and newest.name in m for m in said) and any("resuming imitation.pt" in m for m in said)
    want, got = final_state(dagger_straight), final_state(resumed)
    assert got[1] == want[1] and all(torch.equal(want[0][k], got[0][k]) for k in want[0])
