"""A real training subprocess: SIGINT stops it cleanly, SIGKILL loses at most one checkpoint interval."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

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


def start(tmp_path: Path, *extra: str) -> subprocess.Popen:
    cfg = dict(TINY, train=dict(TINY["train"], runs_dir=str(tmp_path / "runs")))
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
    assert resumed.returncode == 0, stderr
    assert f"resuming ckpt_" in stdout and f"iteration {last}" in stdout
    assert "interrupted: checkpoint written at iteration" in stdout
    it = int(stdout.split("checkpoint written at iteration ")[1].split(";")[0])
    assert it > last
    assert load_checkpoint(checkpoint_files(ck)[-1])["counters"]["iteration"] == it
