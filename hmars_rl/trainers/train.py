"""``hmars train``: imitation of tabular H-MARS, critic warm-up, MAPPO, held-out evaluation.

The run folder ``runs/<name>/`` holds ``config.yaml``, TensorBoard events (``charts/``,
``losses/``, ``timers/``, per group), ``checkpoints/ckpt_<frames>.pt`` (the last
``keep_checkpoints``) and ``eval.json``. A checkpoint is written after imitation and every
``checkpoint_every`` MAPPO iterations; it holds the networks, the cloned teacher, the
optimiser and value normalisers, the simulator's episodes and every random generator, so
``--resume`` continues from the newest readable checkpoint with the same counters and, on a
CPU, the same numbers as an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import torch

from hmars_rl.config import dump_yaml, to_dict
from hmars_rl.envs.config import EnvConfig
from hmars_rl.errors import CheckpointError, ConfigError
from hmars_rl.policies.checkpoint import build_policy, check_layouts, load_checkpoint, save_checkpoint
from hmars_rl.trainers.config import TrainConfig
from hmars_rl.trainers.run import checkpoint_files, latest_good, prune


def start_from_imitation(imitation: str | Path, run: Path, config: dict) -> Path:
    """Put imitation checkpoint ``imitation`` (``RUN/imitation.pt`` of ``hmars train``) into the
    empty run folder ``run`` under ``config`` (a dict of the experiment: the same env and networks,
    checked on resume; other MAPPO settings free), so ``--resume`` starts MAPPO from it."""
    payload = load_checkpoint(imitation)
    check_layouts(payload["spec"], imitation)
    if payload["counters"]["phase"] != "imitation":
        raise CheckpointError(f"{imitation}: phase {payload['counters']['phase']!r}, need an imitation checkpoint")
    payload["config"] = config
    return save_checkpoint(run / "checkpoints" / f"ckpt_{payload['counters']['teacher_samples']}.pt",
                           {k: v for k, v in payload.items() if k != "versions"})


class Logger:
    """TensorBoard scalars (and the last value of each, for the progress bar and tests)."""

    def __init__(self, folder: Path):
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(str(folder))
        self.last: dict[str, float] = {}

    def __call__(self, tag: str, value: float, step: int) -> None:
        self.writer.add_scalar(tag, float(value), int(step))
        self.last[tag] = float(value)

    def close(self) -> None:
        self.writer.close()


def _check_against_run(cfg: dict, payload: dict, path: Path) -> None:
    """Resuming needs the same env and networks; other fields (iterations, eval) may change."""
    for section in ("env",):
        if payload["config"].get(section) != cfg.get(section):
            raise CheckpointError(f"{path}: written with another '{section}' config than this run's; "
                                  "resume with the run's own config.yaml")
    if payload["config"]["train"]["policy"] != cfg["train"]["policy"]:
        raise CheckpointError(f"{path}: written with other train.policy sizes "
                              f"({payload['config']['train']['policy']}) than this config's ({cfg['train']['policy']})")


class _StopOnSigint:
    """SIGINT (Ctrl-C) asks the loop to stop after the current iteration instead of killing it."""

    def __init__(self):
        import signal
        import threading

        self.requested = False
        self._old = None
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)

    def _handle(self, signum, frame) -> None:
        self.requested = True

    def restore(self) -> None:
        import signal

        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            self._old = None


def train(exp, *, resume: bool = False, progress: bool = True, say: Callable[[str], None] = print,
          stop_after: Optional[int] = None) -> dict[str, Any]:
    """Run the whole job of ``exp.train`` on ``exp.env``; returns the counters and the evaluation.

    :param stop_after: stop after this many MAPPO iterations of this call (tests of resuming).
    """
    cfg: TrainConfig = exp.train
    env_cfg: EnvConfig = exp.env
    if env_cfg.map.source != "procedural":
        raise ConfigError(f"env.map.source: training uses procedural maps, got {env_cfg.map.source!r} "
                          "(evaluate street maps with hmars eval --map)")
    torch.set_num_threads(cfg.threads)
    torch.set_flush_denormal(True)  # denormal floats in late gradients slow CPU kernels many times over
    try:
        return _train(exp, cfg, env_cfg, resume=resume, progress=progress, say=say, stop_after=stop_after)
    finally:
        torch.set_flush_denormal(False)  # a process-wide CPU mode: give it back to the caller


def _train(exp, cfg: TrainConfig, env_cfg: EnvConfig, *, resume: bool, progress: bool, say: Callable[[str], None],
           stop_after: Optional[int]) -> dict[str, Any]:
    from tqdm import tqdm

    from hmars_rl.envs.core import SearchCore
    from hmars_rl.envs.factory import make_worlds
    from hmars_rl.policies.team import TeamSpec, region_pools
    from hmars_rl.trainers import bc, teacher
    from hmars_rl.trainers.collectors import Collectors
    from hmars_rl.trainers.mappo import MAPPOTrainer

    run = Path(cfg.runs_dir) / cfg.name
    ckdir = run / "checkpoints"
    run.mkdir(parents=True, exist_ok=True)
    config_dict = to_dict(exp)
    (run / "config.yaml").write_text(dump_yaml(exp))
    log = Logger(run)

    worlds = make_worlds(env_cfg, cfg.train_maps)
    core = SearchCore(env_cfg, worlds, cfg.ppo.envs)
    spec = TeamSpec.of(core)
    policy = build_policy(spec, cfg.policy, cfg.seed)
    counters = {"phase": "start", "iteration": 0, "frames": 0, "teacher_samples": 0, "wall_s": 0.0}
    saved: Optional[dict] = None
    if resume:
        found = latest_good(ckdir, warn=lambda m: say(f"warning: {m}"))
        if found is None:
            raise CheckpointError(f"{ckdir}: no readable checkpoint to resume from")
        path, saved = found
        _check_against_run(config_dict, saved, path)
        check_layouts(saved["spec"], path)
        policy.load_state_dict(saved["policy"])
        counters = dict(saved["counters"])
        say(f"resuming {path.name}: phase {counters['phase']}, iteration {counters['iteration']}, "
            f"frames {counters['frames']}")

    def checkpoint(trainer: Optional["MAPPOTrainer"]) -> Path:
        counters["wall_s"] = counters.get("wall_s", 0.0) + time.perf_counter() - t_mark[0]
        t_mark[0] = time.perf_counter()
        payload = {"policy": policy.state_dict(), "spec": dataclasses.asdict(spec), "config": config_dict,
                   "counters": dict(counters)}
        if trainer is not None:
            payload["trainer"] = trainer.state_dict()
        path = save_checkpoint(ckdir / f"ckpt_{counters['frames'] + counters['teacher_samples']}.pt", payload)
        prune(ckdir, cfg.keep_checkpoints)
        return path

    t_mark = [time.perf_counter()]
    if counters["phase"] == "start":
        pools = region_pools(core)
        tc = cfg.teacher
        bar = tqdm(total=tc.bc_epochs + tc.dagger_epochs * tc.dagger_rounds, desc="imitation (epochs)",
                   disable=not progress)
        t0 = time.perf_counter()
        data = teacher.collect(env_cfg, cfg.train_maps, tc.envs, tc.steps, cfg.seed, tc.region_every, tc.workers)
        log("timers/teacher_s", time.perf_counter() - t0, 0)
        acc = bc.clone(policy, data, pools, epochs=tc.bc_epochs, batch_size=tc.batch_size, lr=tc.lr, seed=cfg.seed,
                       log=log, progress=bar, augment=tc.augmented_levels)
        for r in range(tc.dagger_rounds):
            learner = {"spec": spec, "cfg": cfg.policy, "state": policy.state_dict()}
            new = teacher.collect(env_cfg, cfg.train_maps, tc.envs, tc.steps, cfg.seed + 1 + r, tc.region_every,
                                  tc.workers, learner=learner, beta=tc.dagger_beta)
            data = {k: np.concatenate([data[k], new[k]]) for k in data}
            rounds_held = r + 2  # the teacher's own rollout and r + 1 DAgger rounds, each the same size
            acc = bc.clone(policy, data, pools, epochs=tc.dagger_epochs, batch_size=tc.batch_size, lr=tc.lr,
                           seed=cfg.seed + 1 + r, log=log, step0=tc.bc_epochs + r * tc.dagger_epochs, progress=bar,
                           epoch_fraction=1.0 / rounds_held if tc.dagger_epoch_size == "round" else 1.0,
                           augment=tc.augmented_levels)
        bar.close()
        counters.update(phase="imitation", teacher_samples=int(len(data["cell_action"])), teacher_agreement=acc)
        say("imitation: teacher agreement " + ", ".join(f"{k} {v:.3f}" for k, v in acc.items()))
        del data
        path = checkpoint(None)
        # Kept apart from the pruned series: the cloned team is the baseline MAPPO is measured against.
        save_checkpoint(run / "imitation.pt", load_checkpoint(path))

    collectors = Collectors(cfg.collector, env_cfg, cfg.train_maps, policy, core, cfg.ppo.rollout_steps, cfg.seed)
    try:
        return _mappo(cfg, policy, core, collectors, counters, saved, checkpoint, log, ckdir, run, progress, say,
                      stop_after)
    finally:
        collectors.close()


def _mappo(cfg: TrainConfig, policy, core, collectors, counters: dict, saved: Optional[dict], checkpoint: Callable,
           log: Logger, ckdir: Path, run: Path, progress: bool, say: Callable[[str], None],
           stop_after: Optional[int]) -> dict[str, Any]:
    from tqdm import tqdm

    from hmars_rl.trainers.mappo import MAPPOTrainer

    trainer = MAPPOTrainer(policy, core, cfg.ppo, cfg.seed, collectors)
    if saved is not None and "trainer" in saved:
        trainer.load_state_dict(saved["trainer"])
    counters["phase"] = "mappo"
    bar = tqdm(total=cfg.ppo.iterations, initial=counters["iteration"], desc="MAPPO (iterations)",
               disable=not progress)
    done_here = 0
    stop = _StopOnSigint()
    while counters["iteration"] < cfg.ppo.iterations and not stop.requested:
        out = trainer.iterate(counters["iteration"], log)
        counters["iteration"] += 1
        counters["frames"] += out["frames"]
        bar.update(1)
        bar.set_postfix(sps=f"{out['sps']:.0f}", defused=f"{log.last.get('charts/episode_defused', 0):.2f}")
        if counters["iteration"] % cfg.checkpoint_every == 0 or counters["iteration"] == cfg.ppo.iterations:
            checkpoint(trainer)
        done_here += 1
        if stop_after is not None and done_here >= stop_after:
            break
    bar.close()
    stop.restore()
    if counters["iteration"] % cfg.checkpoint_every and counters["iteration"] < cfg.ppo.iterations:
        checkpoint(trainer)
    if stop.requested:
        say(f"interrupted: checkpoint written at iteration {counters['iteration']}; continue with --resume")
    log.close()
    return {"run": str(run), "counters": counters, "last": dict(log.last), "interrupted": stop.requested,
            "checkpoint": str(checkpoint_files(ckdir)[-1])}
