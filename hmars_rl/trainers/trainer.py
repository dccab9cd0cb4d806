"""One training run from parts: the run folder, the team, the imitation phase, then an algorithm
(MAPPO) on a collector's rollouts, with callbacks for everything else (after BenchMARL's
``Experiment``).

A training script::

    from hmars_rl.experiment import load_config
    from hmars_rl.trainers.callbacks import Callback
    from hmars_rl.trainers.trainer import Trainer

    class Report(Callback):
        def on_iteration_end(self, trainer, info):
            print(trainer.counters["iteration"], trainer.last.get("charts/episode_defused"))

    exp = load_config("configs/default.yaml")
    exp.train.ppo.iterations = 10
    result = Trainer(exp, callbacks=[Report()]).run()

(``examples/train_script.py`` is a complete one.)

The run folder ``runs/<name>/`` holds ``config.yaml``, TensorBoard events (``charts/``,
``losses/``, ``timers/``, per group), ``checkpoints/ckpt_<frames>.pt`` (the last
``keep_checkpoints``) and ``imitation.pt``. A checkpoint is written after each imitation stage
(the teacher's rollout, each DAgger round; phase ``cloning`` until the last, whose checkpoint is
phase ``imitation``) and every ``checkpoint_every`` MAPPO iterations; it holds the networks, the cloned teacher, the optimiser
and value normalisers, the simulator's episodes and every random generator, so ``resume``
continues from the newest readable checkpoint with the same counters and, on a CPU, the same
numbers as an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable, Iterable, Optional

import torch

from hmars_rl.config import dump_yaml, to_dict
from hmars_rl.envs.core import SearchCore
from hmars_rl.errors import ConfigError, TrainingDivergedError
from hmars_rl.policies.checkpoint import build_policy, team_payload
from hmars_rl.policies.team import TeamSpec, region_structure
from hmars_rl.trainers.callbacks import Callback, CallbackList, default_callbacks
from hmars_rl.trainers.collectors import CollectionJob, make_collector
from hmars_rl.trainers.config import TrainConfig
from hmars_rl.trainers.imitation import Imitation, stages
from hmars_rl.trainers.mappo import MAPPO
from hmars_rl.trainers.run import RunFolder, check_resumable


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """How a run starts and what it shows."""

    resume: bool = False  #: continue the run folder from its newest readable checkpoint
    overwrite: bool = False  #: empty a run folder that holds another run first (else it is refused)
    verify: bool = True  #: refuse a checkpoint to resume from without a valid digest
    progress: bool = True  #: draw progress bars


class Trainer:
    """Train ``exp.train`` on ``exp.env`` (``exp``: an experiment config with ``env`` and ``train``
    sections, e.g. :class:`hmars_rl.experiment.ExperimentConfig`).

    :param callbacks: the user's, called after the trainer's own (:func:`default_callbacks`).
    :param options: resume, overwrite, verify, progress bars.
    :param say: where messages go (resuming, the teacher agreement, an interruption).
    :param algorithm: the class of the RL algorithm, built as ``algorithm(policy, core, train.ppo,
        train.seed)``; it needs ``update(rollout, iteration, log)``, ``state_dict`` and ``load_state_dict``.
    """

    def __init__(self, exp: Any, *, callbacks: Iterable[Callback] = (), options: RunOptions = RunOptions(),
                 say: Callable[[str], None] = print, algorithm: type = MAPPO):
        self.exp, self.env, self.train = exp, exp.env, exp.train
        self.train: TrainConfig
        self.options, self.say, self.algorithm_class = options, say, algorithm
        self.callbacks = CallbackList(default_callbacks(options.progress, say) + list(callbacks))
        self.run_folder = RunFolder(self.train.runs_dir, self.train.name)
        self.config = to_dict(exp)
        self.counters: dict[str, Any] = {"phase": "start", "iteration": 0, "frames": 0, "teacher_samples": 0,
                                         "wall_s": 0.0}
        self.last: dict[str, float] = {}  #: the last value of every logged metric
        self.policy = self.core = self.algorithm = self.collector = None
        self.stop_signal: Optional[int] = None  #: the signal that stopped the run, if one did
        self._stop = False
        self._t_mark = 0.0

    # ------------------------------------------------------------------ what callbacks call

    def log(self, tag: str, value: float, step: int) -> None:
        """Record a scalar metric and hand it to every callback's ``on_log``."""
        self.last[tag] = float(value)
        self.callbacks.on_log(self, tag, value, step)

    def request_stop(self, signal: Optional[int] = None) -> None:
        """End MAPPO after the current iteration (``signal``: the signal that asked, reported by the run)."""
        self._stop = True
        if signal is not None:
            self.stop_signal = signal

    def save_checkpoint(self):
        """Write a checkpoint of the team and counters (and in MAPPO the algorithm's and
        collectors' state), prune older ones; returns its path."""
        now = time.perf_counter()
        self.counters["wall_s"] = self.counters.get("wall_s", 0.0) + now - self._t_mark
        self._t_mark = now
        state = None
        if self.algorithm is not None:
            state = {**self.algorithm.state_dict(), "collectors": self.collector.state_dict()}
        c = self.counters
        path = self.run_folder.save(team_payload(self.policy, self.config, c, state),
                                    c["frames"] + c["teacher_samples"], self.train.keep_checkpoints)
        self.callbacks.on_checkpoint(self, path)
        return path

    # ------------------------------------------------------------------ the run

    def run(self) -> dict[str, Any]:
        """Imitation (new runs), then MAPPO; returns the run folder, the counters, the last
        metrics, the newest checkpoint and whether (``interrupted``, ``exit_code``) a signal stopped it."""
        if self.env.map.source != "procedural":
            raise ConfigError(f"env.map.source: training uses procedural maps, got {self.env.map.source!r} "
                              "(evaluate street maps with hmars eval --map)")
        torch.set_num_threads(self.train.threads)
        torch.set_flush_denormal(True)  # denormal floats in late gradients slow CPU kernels many times over
        try:
            return self._run()
        finally:
            torch.set_flush_denormal(False)  # a process-wide CPU mode: give it back to the caller

    def _run(self) -> dict[str, Any]:
        cfg, opts = self.train, self.options
        device = cfg.torch_device()
        # The maps first: one the config cannot have (a street map of another shape) leaves no run folder.
        self.core = SearchCore(self.env, cfg.map_pool().worlds(self.env), cfg.ppo.envs, device)
        self.run_folder.claim(resume=opts.resume, overwrite=opts.overwrite)
        # Built on the CPU, then moved: the same initial weights on every device.
        self.policy = build_policy(TeamSpec.of(self.core), cfg.policy, cfg.seed).to(device)
        saved = self._resume() if opts.resume else None
        self.run_folder.write_config(dump_yaml(self.exp))  # after the resume checks: a refused resume leaves it
        self._t_mark = time.perf_counter()
        try:
            self.callbacks.on_start(self)
            if self.counters["phase"] in ("start", "cloning"):
                self._imitation()
            self._mappo(saved)
            result = {"run": str(self.run_folder.path), "counters": self.counters, "last": dict(self.last),
                      "interrupted": self.stop_signal is not None,
                      "exit_code": 0 if self.stop_signal is None else 128 + self.stop_signal,
                      "checkpoint": str(self.run_folder.newest())}
            self.callbacks.on_end(self, result)
            return result
        finally:
            self.callbacks.close(self)

    def _resume(self) -> dict[str, Any]:
        path, saved = self.run_folder.latest(lambda m: self.say(f"warning: {m}"), verify=self.options.verify)
        check_resumable(self.config, saved, path)
        self.policy.load_state_dict(saved["policy"])
        self.counters = dict(saved["counters"])
        c = self.counters
        self.say(f"resuming {path.name}: phase {c['phase']}, iteration {c['iteration']}, frames {c['frames']}")
        return saved

    def _imitation(self) -> None:
        c = self.counters
        done = (self.run_folder.load_teacher_data(c["stages_done"], verify=self.options.verify)
                if c["phase"] == "cloning" else [])
        self.callbacks.on_phase_start(self, "imitation")
        out = Imitation(self.env, self.train, region_structure(self.core, self.train.policy)).run(
            self.policy, self.log, lambda epoch: self.callbacks.on_epoch_end(self, epoch),
            done=done, agreement=c.get("teacher_agreement"), on_stage=self._stage_done)
        c.update(phase="imitation", teacher_samples=out.teacher_samples, teacher_agreement=out.agreement)
        c.pop("stages_done", None)
        self.say("imitation: teacher agreement " + ", ".join(f"{k} {v:.3f}" for k, v in out.agreement.items()))
        self.callbacks.on_phase_end(self, "imitation")  # writes the imitation checkpoint
        self.run_folder.drop_teacher_data()

    def _stage_done(self, stage: int, new: dict, agreement: dict[str, float], samples: int) -> None:
        """Checkpoint an imitation stage but the last (the imitation checkpoint follows it at once)."""
        if stage + 1 == stages(self.train.teacher):
            return
        self.run_folder.save_teacher_data(stage, new)
        self.counters.update(phase="cloning", stages_done=stage + 1, teacher_samples=samples,
                             teacher_agreement=agreement)
        self.save_checkpoint()

    def _mappo(self, saved: Optional[dict]) -> None:
        cfg = self.train
        job = CollectionJob(self.env, cfg.map_pool(), cfg.ppo.rollout_steps, cfg.seed)
        self.collector = make_collector(cfg.collector, job, self.policy, self.core)
        try:
            self.algorithm = self.algorithm_class(self.policy, self.core, cfg.ppo, cfg.seed)
            if saved is not None and "trainer" in saved:
                self.algorithm.load_state_dict(saved["trainer"])
                self.collector.load_state_dict(saved["trainer"]["collectors"])
            self.counters["phase"] = "mappo"
            self.callbacks.on_phase_start(self, "mappo")
            while self.counters["iteration"] < cfg.ppo.iterations and not self._stop:
                try:
                    info = self._iterate(self.counters["iteration"])
                except TrainingDivergedError as exc:
                    # No checkpoint of this state is written: the newest on disk is the last good one.
                    raise TrainingDivergedError(
                        f"{exc}; the last good checkpoint is {self.run_folder.newest()}: continue from it with "
                        f"hmars train --resume --name {cfg.name} (perhaps with a lower train.ppo.lr)") from None
                self.counters["iteration"] += 1
                self.counters["frames"] += info["frames"]
                self.callbacks.on_iteration_end(self, info)
            self.callbacks.on_phase_end(self, "mappo")
        finally:
            self.collector.shutdown()

    def _iterate(self, iteration: int) -> dict[str, Any]:
        """One MAPPO iteration: collect, update, log the timers and the finished episodes."""
        t0 = time.perf_counter()
        ro = self.collector.collect()
        t1 = time.perf_counter()
        self.callbacks.on_rollout(self, ro)
        self.algorithm.update(ro, iteration, self.log)
        t2 = time.perf_counter()
        frames = ro.reward.numel()
        self.log("timers/rollout_s", t1 - t0, iteration)
        self.log("timers/update_s", t2 - t1, iteration)
        self.log("charts/SPS", frames / (t2 - t0), iteration)
        if ro.episodes:
            for k in ("confirmed", "defused", "return"):
                self.log(f"charts/episode_{k}", sum(e[k] for e in ro.episodes) / len(ro.episodes), iteration)
        return {"frames": frames, "sps": frames / (t2 - t0), "episodes": ro.episodes, "worker": ro.worker,
                "weights": ro.weights}
