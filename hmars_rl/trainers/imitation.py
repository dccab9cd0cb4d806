"""The imitation phase: teacher data from tabular H-MARS, behaviour cloning, then DAgger rounds.

The critic warm-up that follows is the first ``ppo.critic_warmup_iterations`` iterations of
:class:`~hmars_rl.trainers.mappo.MAPPO` (the actors frozen), since it trains on MAPPO's own rollouts.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable, Optional

import numpy as np
import torch

from hmars_rl.envs.config import EnvConfig
from hmars_rl.errors import ConfigError
from hmars_rl.policies.team import TeamPolicy
from hmars_rl.trainers import bc, teacher
from hmars_rl.trainers.config import TrainConfig


@dataclasses.dataclass
class ImitationResult:
    teacher_samples: int  #: cell-level samples cloned on (the teacher's rollout and every DAgger round's)
    agreement: dict[str, float]  #: the last epoch's agreement with the teacher, per ``group/level``


class Imitation:
    """Clone the tabular teacher into ``policy``: its own rollout, then ``dagger_rounds`` rounds
    in which the learner's team drives and the teacher labels, each followed by cloning on all
    the data so far.

    :param pools: what the training maps' region policy reads per map
        (:func:`~hmars_rl.policies.team.region_structure`).
    """

    def __init__(self, env_cfg: EnvConfig, cfg: TrainConfig, pools: torch.Tensor):
        self.env_cfg, self.cfg, self.pools = env_cfg, cfg, pools

    def _settings(self, epochs: int, seed: int, step0: int = 0, epoch_fraction: float = 1.0) -> bc.CloneSettings:
        tc = self.cfg.teacher
        if self.cfg.policy.region_arch == "graph" and tc.augment_regions:
            raise ConfigError("train.teacher.augment_regions: the image symmetries are the cnn region policy's; "
                              "the graph policy's tokens have none (set it false, or policy.region_arch: cnn)")
        return bc.CloneSettings(epochs, tc.batch_size, tc.lr, seed, step0, epoch_fraction, tc.augmented_levels)

    def run(self, policy: TeamPolicy, log: Callable[[str, float, int], None],
            on_epoch: Optional[Callable[[int], None]] = None) -> ImitationResult:
        """Train ``policy``; ``log`` receives the metrics, ``on_epoch`` each cloning epoch's end."""
        cfg, tc = self.cfg, self.cfg.teacher
        t0 = time.perf_counter()
        data = teacher.collect(self.env_cfg, teacher.TeacherJob.of(cfg, cfg.seed))
        log("timers/teacher_s", time.perf_counter() - t0, 0)
        acc = bc.clone(policy, data, self.pools, self._settings(tc.bc_epochs, cfg.seed), log=log, on_epoch=on_epoch)
        for r in range(tc.dagger_rounds):
            learner = {"spec": policy.spec, "cfg": cfg.policy, "state": policy.state_dict()}
            new = teacher.collect(self.env_cfg, teacher.TeacherJob.of(cfg, cfg.seed + 1 + r, learner))
            data = {k: np.concatenate([data[k], new[k]]) for k in data}
            rounds_held = r + 2  # the teacher's own rollout and r + 1 DAgger rounds, each the same size
            fraction = 1.0 / rounds_held if tc.dagger_epoch_size == "round" else 1.0
            settings = self._settings(tc.dagger_epochs, cfg.seed + 1 + r, tc.bc_epochs + r * tc.dagger_epochs, fraction)
            acc = bc.clone(policy, data, self.pools, settings, log=log, on_epoch=on_epoch)
        return ImitationResult(int(len(data["cell_action"])), acc)
