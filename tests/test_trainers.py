"""Training: checkpoints (atomic, checksummed, weights_only), resume with the same numbers, bad input."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from hmars_rl.config import from_dict
from hmars_rl.errors import CheckpointError, ConfigError
from hmars_rl.experiment import ExperimentConfig
from hmars_rl.policies.checkpoint import load_checkpoint, save_checkpoint
from hmars_rl.trainers.run import checkpoint_files, latest_good
from hmars_rl.policies.checkpoint import load_policy
from hmars_rl.trainers.train import train


def tiny(runs_dir, name="t", **ppo) -> ExperimentConfig:
    return from_dict(ExperimentConfig, {
        "env": {"map": {"height": 24, "width": 24}, "observation": {"global_size": 12}, "max_steps": 30},
        "train": {"name": name, "runs_dir": str(runs_dir), "train_maps": 1, "checkpoint_every": 2,
                  "teacher": {"envs": 1, "steps": 12, "bc_epochs": 1, "dagger_rounds": 0, "workers": 1},
                  "ppo": {"iterations": 4, "envs": 2, "rollout_steps": 8, "minibatch_size": 16,
                          "critic_warmup_iterations": 1, **ppo}},
    })


def final_state(result):
    payload = load_checkpoint(result["checkpoint"])
    return payload["policy"], {k: v for k, v in payload["counters"].items() if k != "wall_s"}


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    return train(tiny(tmp_path_factory.mktemp("a")), progress=False, say=lambda m: None)


def test_resume_continues_with_the_same_counters_and_numbers(straight, tmp_path):
    exp = tiny(tmp_path)
    first = train(exp, progress=False, say=lambda m: None, stop_after=2)
    assert load_checkpoint(first["checkpoint"])["counters"]["iteration"] == 2
    resumed = train(exp, resume=True, progress=False, say=lambda m: None)
    want_params, want_counters = final_state(straight)
    got_params, got_counters = final_state(resumed)
    assert got_counters == want_counters and got_counters["iteration"] == 4
    assert want_params.keys() == got_params.keys()
    for k in want_params:
        assert torch.equal(want_params[k], got_params[k]), k


def test_resume_continues_an_annealed_learning_rate(straight, tmp_path):
    exp = tiny(tmp_path / "straight", lr_schedule="linear")
    straight_run = train(exp, progress=False, say=lambda m: None)
    split = tiny(tmp_path / "split", lr_schedule="linear")
    train(split, progress=False, say=lambda m: None, stop_after=2)
    resumed = train(split, resume=True, progress=False, say=lambda m: None)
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
    from hmars_rl.trainers.train import start_from_imitation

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
    from hmars_rl.trainers.train import start_from_imitation

    exp = tiny(tmp_path, name="b")
    imitation = Path(straight["run"]) / "imitation.pt"
    start_from_imitation(imitation, tmp_path / "b", to_dict(exp))
    result = train(exp, resume=True, progress=False, say=lambda m: None)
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
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_checkpoint(bad)
    bad.with_name(bad.name + ".sha256").unlink()
    with pytest.raises(CheckpointError, match="truncated"):
        load_checkpoint(bad)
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
    train(exp, progress=False, say=lambda m: None, stop_after=1)
    exp.env.targets.n_targets = 3
    with pytest.raises(CheckpointError, match="another 'env' config"):
        train(exp, resume=True, progress=False, say=lambda m: None)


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
