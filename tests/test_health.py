"""Reliability: a diverged update stops the run before its checkpoint, a full disk leaves no half
checkpoint, eval and export refuse a checkpoint without its digest unless --no-verify."""

from __future__ import annotations

import errno
import shutil

import pytest
import torch
import yaml

from hmars_rl.cli import main
from hmars_rl.errors import CheckpointError, TrainingDivergedError
from hmars_rl.policies.checkpoint import load_checkpoint, save_checkpoint
from hmars_rl.trainers.callbacks import Callback
from hmars_rl.trainers.run import checkpoint_files
from tests.test_trainers import tiny, train

BAD = "groups.drones.cell.net.0.weight"


class Poison(Callback):
    """At MAPPO iteration 2, a NaN into the gradient of ``BAD`` (``grad``) or into the cell critic's weights."""

    def __init__(self, grad: bool):
        self.grad = grad

    def on_rollout(self, trainer, rollout):
        if trainer.counters["iteration"] != 2:
            return
        params = dict(trainer.policy.named_parameters())
        if self.grad:
            params[BAD].register_hook(lambda g: torch.full_like(g, float("nan")))
        else:
            with torch.no_grad():
                params["groups.drones.cell_critic.head.2.weight"].fill_(float("nan"))


def newest_is_good(run_dir, iteration):
    payload = load_checkpoint(checkpoint_files(run_dir / "checkpoints")[-1])  # verified, finite on load
    assert payload["counters"]["iteration"] == iteration
    assert all(bool(torch.isfinite(v).all()) for v in payload["policy"].values() if v.is_floating_point())


def test_a_non_finite_loss_stops_the_run_naming_the_term_and_keeps_the_last_good_checkpoint(tmp_path):
    exp = tiny(tmp_path)
    with pytest.raises(TrainingDivergedError, match=r"iteration 2, drones/cell update, minibatch 0: non-finite "
                                                    r"loss \(.*loss_critic = nan.*the optimiser did not step"
                                                    r".*ckpt_\d+\.pt: continue from it with hmars train --resume"):
        train(exp, Poison(grad=False))
    newest_is_good(tmp_path / "t", 2)


def test_a_non_finite_gradient_exits_2_naming_the_parameter(tmp_path, monkeypatch, capsys):
    import hmars_rl.trainers.trainer as trainer_module

    defaults = trainer_module.default_callbacks
    monkeypatch.setattr(trainer_module, "default_callbacks", lambda *a: defaults(*a) + [Poison(grad=True)])
    cfg = tiny(tmp_path)
    config = tmp_path / "tiny.yaml"
    from hmars_rl.config import to_dict

    d = to_dict(cfg)
    d["train"]["eval"]["maps"] = 0
    config.write_text(yaml.safe_dump(d))
    assert main(["train", "--config", str(config), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hmars: error: iteration 2, drones/cell update, minibatch 0: "
                                               f"non-finite gradient of {BAD}; the optimiser did not step"), err
    assert "--resume --name t" in err[0]
    newest_is_good(tmp_path / "t", 2)


def test_a_full_disk_leaves_no_temporary_file_and_the_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "a.pt"
    save_checkpoint(path, {"policy": {"w": torch.ones(3)}})
    before = path.read_bytes()

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("hmars_rl.policies.checkpoint.os.fsync", full)
    with pytest.raises(CheckpointError, match=r"a\.pt: cannot be written \(No space left on device\)"):
        save_checkpoint(path, {"policy": {"w": torch.zeros(3)}})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.pt"]
    assert path.read_bytes() == before and bool((load_checkpoint(path)["policy"]["w"] == 1).all())


def test_eval_and_export_refuse_a_checkpoint_without_its_digest_unless_no_verify(tmp_path):
    alone = tmp_path / "default.pt"
    shutil.copy("checkpoints/default.pt", alone)  # the earlier layout, copied without its .sha256
    ev = ["eval", str(alone), "--episodes", "1", "--steps", "5", "--workers", "1", "--quiet", "--planners", "learned"]
    assert main(ev) == 2
    assert main(ev + ["--no-verify"]) == 0
    ex = ["export", str(alone), "--out", str(tmp_path / "out")]
    assert main(ex) == 2 and not (tmp_path / "out").exists()
    assert main(ex + ["--no-verify"]) == 0
