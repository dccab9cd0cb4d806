"""A real training subprocess: SIGINT and SIGTERM stop it cleanly, SIGKILL loses at most one
checkpoint interval; a run folder belongs to one run; checkpoints carry their digest."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional

import pytest
import torch
import yaml

from hmars_rl.policies.checkpoint import load_checkpoint
from hmars_rl.trainers.run import checkpoint_files

TINY = {
    "env": {"map": {"height": 24, "width": 24}, "observation": {"global_size": 12}, "max_steps": 30},
    "train": {"name": "f", "train_maps": 1, "checkpoint_every": 1,
              "teacher": {"envs": 1, "steps": 12, "bc_epochs": 1, "dagger_rounds": 0, "workers": 1},
              "ppo": {"iterations": 40, "envs": 2, "rollout_steps": 8, "minibatch_size": 16,
                      "critic_warmup_iterations": 1},
              "eval": {"maps": 0}},
}


def start(tmp_path: Path, *extra: str, env: Optional[dict] = None) -> subprocess.Popen:
    """``hmars train`` of TINY into ``tmp_path/runs`` (``env``: changes to TINY's env section)."""
    cfg = dict(TINY, env=dict(TINY["env"], **(env or {})), train=dict(TINY["train"], runs_dir=str(tmp_path / "runs")))
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg))
    cmd = [sys.executable, "-m", "hmars_rl.cli", "train", "--config", str(path), "--quiet", *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for_iteration(folder: Path, at_least: int, proc: subprocess.Popen, timeout: float = 240.0) -> int:
    t0 = time.time()
    while time.time() - t0 < timeout:
        files = checkpoint_files(folder) if folder.is_dir() else []
        if files:
            try:
                it = load_checkpoint(files[-1])["counters"]["iteration"]
            except Exception:  # being written
                it = -1
            if it >= at_least:
                return it
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    raise AssertionError("training made no progress")


def test_sigkill_loses_nothing_written_and_sigint_stops_cleanly(tmp_path):
    """Kill -9 a real run, resume it, then Ctrl-C the resumed run: one subprocess pair, both signals."""
    ck = tmp_path / "runs" / "f" / "checkpoints"
    proc = start(tmp_path)
    seen = wait_for_iteration(ck, 2, proc)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    last = load_checkpoint(checkpoint_files(ck)[-1])["counters"]["iteration"]
    assert last >= seen  # nothing written before the kill was lost
    resumed = start(tmp_path, "--resume")
    wait_for_iteration(ck, last + 1, resumed)
    resumed.send_signal(signal.SIGINT)
    stdout, stderr = resumed.communicate(timeout=120)
    assert resumed.returncode == 130, stderr
    assert f"resuming ckpt_" in stdout and f"iteration {last}" in stdout
    assert "interrupted by SIGINT: checkpoint written at iteration" in stdout and "hmars train --resume --name f" in stdout
    it = int(stdout.split("checkpoint written at iteration ")[1].split(";")[0])
    assert it > last
    assert load_checkpoint(checkpoint_files(ck)[-1])["counters"]["iteration"] == it


def finish(proc: subprocess.Popen) -> tuple[int, str, str]:
    stdout, stderr = proc.communicate(timeout=240)
    return proc.returncode, stdout, stderr


@pytest.fixture(scope="module")
def stopped(tmp_path_factory):
    """A run stopped by SIGTERM after its first MAPPO iterations: (folder, exit code, stdout)."""
    tmp_path = tmp_path_factory.mktemp("term")
    proc = start(tmp_path)
    wait_for_iteration(tmp_path / "runs" / "f" / "checkpoints", 1, proc)
    proc.send_signal(signal.SIGTERM)
    code, stdout, stderr = finish(proc)
    return tmp_path, code, stdout + stderr


def copy_of(stopped, tmp_path: Path) -> Path:
    shutil.copytree(stopped[0] / "runs", tmp_path / "runs")
    return tmp_path / "runs" / "f"


def test_sigterm_checkpoints_and_exits_143_saying_how_to_resume(stopped):
    folder, code, out = stopped
    assert code == 143, out
    assert "interrupted by SIGTERM: checkpoint written at iteration" in out and "--resume --name f" in out
    it = int(out.split("checkpoint written at iteration ")[1].split(";")[0])
    assert load_checkpoint(checkpoint_files(folder / "runs" / "f" / "checkpoints")[-1])["counters"]["iteration"] == it


def test_a_new_run_into_a_used_run_folder_is_refused_up_front_and_overwrite_empties_it(stopped, tmp_path):
    run = copy_of(stopped, tmp_path)
    before = sorted(p.name for p in (run / "checkpoints").iterdir())
    code, _, err = finish(start(tmp_path))
    assert code == 2 and all(k in err for k in ("--resume", "--name", "--overwrite")), err
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == before  # nothing trained, nothing pruned
    # The old run's checkpoints hold more frames than the new run's: pruning must not keep them over the new ones.
    code, _, err = finish(start(tmp_path, "--overwrite", "--iterations", "1"))
    assert code == 0, err
    files = checkpoint_files(run / "checkpoints")
    assert [load_checkpoint(p)["counters"]["iteration"] for p in files] == [0, 1]  # the new run's, none of the old


def test_run_names_are_plain_folder_names(tmp_path):
    code, _, err = finish(start(tmp_path, "--name", ".."))
    assert code == 2 and "plain folder name" in err, err
    assert not (tmp_path / "runs").exists()


def test_a_refused_resume_leaves_the_runs_config(stopped, tmp_path):
    run = copy_of(stopped, tmp_path)
    config = (run / "config.yaml").read_bytes()
    code, _, err = finish(start(tmp_path, "--resume", env={"max_steps": 31}))
    assert code == 2 and "another 'env' config" in err, err
    assert (run / "config.yaml").read_bytes() == config


def test_a_checkpoint_without_its_digest_is_refused_unless_no_verify(stopped, tmp_path):
    run = copy_of(stopped, tmp_path)
    newest = checkpoint_files(run / "checkpoints")[-1]
    torch.save(torch.load(newest, weights_only=True), newest)  # the earlier layout, copied without its .sha256
    it = load_checkpoint(newest, verify=False)["counters"]["iteration"]
    from hmars_rl.cli import main

    assert main(["eval", str(newest), "--episodes", "1", "--steps", "5", "--workers", "1", "--quiet",
                 "--planners", "learned"]) == 2
    code, out, err = finish(start(tmp_path, "--resume", "--iterations", str(it + 1)))
    assert code == 0 and f"skipping {newest}: no digest inside the file" in out and f"resuming {newest.name}" not in out
    shutil.rmtree(tmp_path / "runs")
    run = copy_of(stopped, tmp_path)
    torch.save(torch.load(newest, weights_only=True), newest)
    code, out, err = finish(start(tmp_path, "--resume", "--no-verify", "--iterations", str(it + 1)))
    assert code == 0 and f"resuming {newest.name}: phase mappo, iteration {it}" in out, out + err


def test_a_signal_during_imitation_keeps_its_finished_stages(tmp_path):
    """SIGINT after the first imitation stage's checkpoint: exit 130 naming the checkpoint, and
    ``--resume`` goes on from there (no new teacher rollout for the stages done)."""
    slow = {"teacher": {"envs": 2, "steps": 60, "bc_epochs": 1, "dagger_rounds": 4, "dagger_epochs": 1, "workers": 1}}
    cfg = dict(TINY, train=dict(TINY["train"], runs_dir=str(tmp_path / "runs"), **slow,
                                ppo=dict(TINY["train"]["ppo"], iterations=1)))
    path = tmp_path / "slow.yaml"
    path.write_text(yaml.safe_dump(cfg))
    cmd = [sys.executable, "-m", "hmars_rl.cli", "train", "--config", str(path), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ck = tmp_path / "runs" / "f" / "checkpoints"
    t0 = time.time()
    while not (ck.is_dir() and checkpoint_files(ck)) and time.time() - t0 < 240:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    code, out, err = finish(proc)
    assert code == 130, out + err
    assert "SIGINT during imitation: the work since the last checkpoint is lost; continue from" in out + err
    assert "hmars train --resume --name f" in out + err
    done = load_checkpoint(checkpoint_files(ck)[-1])["counters"]["stages_done"]
    assert 1 <= done < 5 and not list((tmp_path / "runs" / "f" / "teacher").glob("*.tmp"))
    code, out, err = finish(subprocess.Popen(cmd + ["--resume"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                             text=True))
    assert code == 0, out + err
    assert f"resuming ckpt_" in out and "phase cloning" in out
    assert load_checkpoint(tmp_path / "runs" / "f" / "imitation.pt")["counters"]["phase"] == "imitation"
