"""The imitation phase: teacher data from tabular H-MARS, behaviour cloning, then DAgger rounds.

The phase runs in **stages**: stage 0 is the teacher's own rollout and the first cloning, stage
``k`` (1 .. ``dagger_rounds``) the k-th DAgger round and the cloning after it. Each stage ends
in a state a run can continue from (the team's weights and the data so far), which
:class:`~hmars_rl.trainers.trainer.Trainer` checkpoints, so a stopped imitation loses at most
the stage under way. A stage's cloning depends only on the weights, the data and the stage's
seeds (a fresh optimiser per round), so continuing from a stage gives the numbers of a run
that never stopped.

The critic warm-up that follows is the first ``ppo.critic_warmup_iterations`` iterations of
:class:`~hmars_rl.trainers.mappo.MAPPO` (the actors frozen), since it trains on MAPPO's own rollouts.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable, Optional, Sequence

import numpy as np
import torch

from hmars_rl.envs.config import EnvConfig
from hmars_rl.policies.team import TeamPolicy
from hmars_rl.trainers import bc, teacher
from hmars_rl.trainers.config import TeacherConfig, TrainConfig


@dataclasses.dataclass
class ImitationResult:
    teacher_samples: int  #: cell-level samples cloned on (the teacher's rollout and every DAgger round's)
    agreement: dict[str, float]  #: the last epoch's agreement with the teacher, per ``group/level``


def stages(tc: TeacherConfig) -> int:
    """Stages of the imitation phase: the teacher's rollout, then one per DAgger round."""
    return 1 + tc.dagger_rounds


def epochs_before(tc: TeacherConfig, stage: int) -> int:
    """Cloning epochs of the stages before ``stage`` (the logged step of its first epoch)."""
    return 0 if stage == 0 else tc.bc_epochs + (stage - 1) * tc.dagger_epochs


#: ``on_stage(stage, new_data, agreement, teacher_samples)``: stage ``stage`` ended, having
#: added ``new_data`` (its teacher samples) to the data.
StageHook = Callable[[int, dict[str, np.ndarray], dict[str, float], int], None]


class Imitation:
    """Clone the tabular teacher into ``policy``: its own rollout, then ``dagger_rounds`` rounds
    in which the learner's team drives and the teacher labels, each followed by cloning on all
    the data so far.

    :param pools: what the training maps' region policy reads per map
        (:func:`~hmars_rl.policies.team.region_structure`).
    """

    def __init__(self, env_cfg: EnvConfig, cfg: TrainConfig, pools: torch.Tensor):
        self.env_cfg, self.cfg, self.pools = env_cfg, cfg, pools

    def _settings(self, stage: int, rounds_held: int) -> bc.CloneSettings:
        tc, seed = self.cfg.teacher, self.cfg.seed + stage
        epochs = tc.bc_epochs if stage == 0 else tc.dagger_epochs
        fraction = 1.0 / rounds_held if stage > 0 and tc.dagger_epoch_size == "round" else 1.0
        return bc.CloneSettings(epochs, tc.batch_size, tc.lr, seed, epochs_before(tc, stage), fraction,
                                tc.augmented_levels)

    def _collect(self, policy: TeamPolicy, stage: int) -> dict[str, np.ndarray]:
        cfg = self.cfg
        if stage == 0:
            return teacher.collect(self.env_cfg, teacher.TeacherJob.of(cfg, cfg.seed))
        # The teacher's workers run on the CPU: they get the weights there.
        state = {k: v.cpu() for k, v in policy.state_dict().items()}
        learner = {"spec": policy.spec, "cfg": cfg.policy, "state": state}
        return teacher.collect(self.env_cfg, teacher.TeacherJob.of(cfg, cfg.seed + stage, learner))

    def run(self, policy: TeamPolicy, log: Callable[[str, float, int], None],
            on_epoch: Optional[Callable[[int], None]] = None, *, done: Sequence[dict[str, np.ndarray]] = (),
            agreement: Optional[dict[str, float]] = None, on_stage: Optional[StageHook] = None) -> ImitationResult:
        """Train ``policy``; ``log`` receives the metrics, ``on_epoch`` each cloning epoch's end,
        ``on_stage`` each stage's end.

        :param done: to continue a stopped phase, the new data of each stage already done (in
            order), with ``policy`` holding the weights the last of them ended with and
            ``agreement`` that stage's agreement.
        """
        tc = self.cfg.teacher
        data = {k: np.concatenate([d[k] for d in done]) for k in done[0]} if done else None
        acc = dict(agreement or {})
        for stage in range(len(done), stages(tc)):
            t0 = time.perf_counter()
            new = self._collect(policy, stage)
            if stage == 0:
                log("timers/teacher_s", time.perf_counter() - t0, 0)
            data = new if data is None else {k: np.concatenate([data[k], new[k]]) for k in data}
            # each stage's rollout is the same size: the teacher's own and ``stage`` DAgger rounds so far
            acc = bc.clone(policy, data, self.pools, self._settings(stage, stage + 1), log=log, on_epoch=on_epoch)
            if on_stage is not None:
                on_stage(stage, new, acc, int(len(data["cell_action"])))
        return ImitationResult(int(len(data["cell_action"])), acc)
