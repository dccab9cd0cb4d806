"""The training loop on a device: ``train.device`` carries the simulator, the team and the update.

The CUDA cases skip (not fail) without a CUDA device; the CPU cases always run.
"""

from __future__ import annotations

import pytest
import torch

from hmars_rl.cli import main
from hmars_rl.config import from_dict
from hmars_rl.envs.core import SearchCore, sample_legal_actions
from hmars_rl.errors import ConfigError
from hmars_rl.experiment import ExperimentConfig
from hmars_rl.policies.checkpoint import load_checkpoint
from hmars_rl.trainers.callbacks import Callback
from tests.test_trainers import tiny, train

CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
DEVICES = ["cpu", pytest.param("cuda", marks=CUDA)]


class Where(Callback):
    """Notes where the trainer's simulator and team live at the end of every iteration."""

    def __init__(self):
        self.seen: set[str] = set()

    def on_iteration_end(self, trainer, info):
        self.seen |= {trainer.core.belief.device.type, trainer.core.pos.device.type,
                      next(trainer.policy.parameters()).device.type, info["worker"].device.type}


@pytest.mark.parametrize("device", DEVICES)
def test_a_tiny_loop_runs_on_the_device_with_everything_there(device, tmp_path):
    exp = tiny(tmp_path, iterations=2)
    exp.train.device = device
    where = Where()
    out = train(exp, where)
    assert where.seen == {device}
    c = out["counters"]
    assert c["iteration"] == 2 and c["frames"] == 2 * exp.train.ppo.envs * exp.train.ppo.rollout_steps
    weights = load_checkpoint(out["checkpoint"])["policy"]
    assert all(v.device.type == "cpu" and bool(torch.isfinite(v.float()).all()) for v in weights.values())


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is present")
def test_cuda_without_a_cuda_device_is_refused_in_one_line(tmp_path, capsys):
    with pytest.raises(ConfigError, match="device: 'cuda' asked for, but torch sees no CUDA device"):
        from_dict(ExperimentConfig, {"train": {"device": "cuda"}})
    assert main(["train", "--device", "cuda", "--iterations", "0", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no CUDA device" in err[0]


@CUDA
def test_the_simulator_steps_and_observes_on_cuda(small_world):
    core = SearchCore(tiny("unused").env, [small_world], 4, device="cuda")
    core.reset(seed=0)
    gen = torch.Generator(device="cuda").manual_seed(0)
    for _ in range(5):
        core.step(sample_legal_actions(core.action_mask(), gen))
        obs = core.observe()
    assert {v.device.type for v in obs.values()} == {"cuda"}
    assert float(core.belief.sum()) > 0 and not core.check_goals
