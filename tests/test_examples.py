"""The examples run as a user runs them: a fresh interpreter, on a budget of seconds."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_training_script_trains_on_a_tiny_budget(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, str(ROOT / "examples" / "train_script.py"), "--tiny", "--runs-dir",
                          str(tmp_path)], capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    assert out.returncode == 0, out.stderr
    assert [line.split()[1] for line in out.stdout.splitlines() if line.startswith("iteration")] == ["1", "2", "3"]
    assert "final checkpoint" in out.stdout and (tmp_path / "script" / "config.yaml").is_file()


def test_the_service_client_plays_an_episode_against_a_local_service(tmp_path):
    pytest.importorskip("websockets")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, str(ROOT / "examples" / "service_client.py"), "--local", "--map",
                          "maze-32-32-2", "--steps", "12"], capture_output=True, text=True, timeout=300, cwd=tmp_path,
                         env=env)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout[: out.stdout.rindex("}") + 1])
    assert summary["steps"] == 12 and summary["truncated"] is True
    assert "over 12 ticks" in out.stdout
