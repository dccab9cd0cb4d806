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

import copy
import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import torch

from hmars_rl.config import dump_yaml, from_dict, to_dict
from hmars_rl.envs.config import EnvConfig
from hmars_rl.errors import CheckpointError, ConfigError
from hmars_rl.trainers.checkpoint import checkpoint_files, latest_good, load_checkpoint, prune, save_checkpoint
from hmars_rl.trainers.config import PolicyConfig, TrainConfig


def build_policy(spec, cfg: PolicyConfig, seed: int):
    """A freshly initialised team, its weights drawn from a generator seeded by ``seed``."""
    from hmars_rl.policies.team import TeamPolicy

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return TeamPolicy(spec, cfg)


#: The image channels of checkpoints saved before the layout was recorded (schema 1 of the export).
FIRST_IMAGE_LAYOUT = ("belief", "obstacles", "drones", "humans", "self",
                      "region_expected_mines", "region_entropy", "obstacles", "self")


#: The window channels of checkpoints saved before the window's layout was recorded.
FIRST_WINDOW_LAYOUT = ("belief", "blocked", "searched", "teammates", "goal_region", "goal_progress")


def spec_from_dict(d: dict):
    from hmars_rl.policies.team import TeamSpec

    return TeamSpec(**{**d, "agent_groups": tuple(d["agent_groups"]),
                       "image_layout": tuple(d.get("image_layout", FIRST_IMAGE_LAYOUT)),
                       "window_layout": tuple(d.get("window_layout", FIRST_WINDOW_LAYOUT))})


def check_layouts(spec: dict, path: str | Path) -> None:
    """:class:`CheckpointError` naming both layouts when a checkpoint's team (its saved ``spec``)
    observes other image or window channels than this version builds."""
    from hmars_rl.envs.core import SearchCore

    for what, first, built in (("image", FIRST_IMAGE_LAYOUT, SearchCore.IMAGE_LAYOUT),
                               ("window", FIRST_WINDOW_LAYOUT, SearchCore.WINDOW_LAYOUT)):
        layout = tuple(spec.get(f"{what}_layout", first))
        if layout != built:
            raise CheckpointError(f"{path}: the team observes {what} channels {list(layout)}, this version "
                                  f"of hmars_rl builds {list(built)}: retrain it (hmars train)")


def policy_config_of(payload: dict) -> PolicyConfig:
    """The network sizes (and the controller's region draws) a checkpoint was trained with.
    Checkpoints written before ``cell_channels`` existed had the cell convolutions' old fixed
    width, 8; those written before ``region_draws`` drew every agent's region independently."""
    sizes = dict(payload["config"]["train"]["policy"])
    sizes.setdefault("cell_channels", 8)
    sizes.setdefault("region_draws", "independent")
    return from_dict(PolicyConfig, sizes)


def load_policy(path: str | Path):
    """The team of a checkpoint (``weights_only`` load; a clear error for a damaged or foreign file)."""
    payload = load_checkpoint(path)
    try:
        check_layouts(payload["spec"], path)  # a CheckpointError of its own, not caught below
        spec = spec_from_dict(payload["spec"])
        policy = build_policy(spec, policy_config_of(payload), 0)
        policy.load_state_dict(payload["policy"])
    except (KeyError, TypeError, AttributeError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: not a team checkpoint of this version ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0][:200]})") from None
    return policy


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


def env_of_checkpoint(path: str | Path) -> EnvConfig:
    return from_dict(EnvConfig, load_checkpoint(path)["config"]["env"])


_PER_SEED = ("seed", "name", "runs_dir")  # the fields seed_run changes


def why_not_seeds(paths: list[str | Path]) -> Optional[str]:
    """Why the checkpoints are not the seeds of one run config, or None when they are: the same
    config but for :func:`seed_run`'s fields, distinct ``train.seed`` and the same phase and
    iteration. Only then is a mean across them, with its interval over seeds, meaningful."""
    loaded = [load_checkpoint(p) for p in paths]

    def shared(payload: dict) -> dict:
        cfg = copy.deepcopy(payload["config"])
        for k in _PER_SEED:
            cfg["train"].pop(k, None)
        return cfg

    def stage(payload: dict) -> tuple:
        return payload["counters"]["phase"], payload["counters"]["iteration"]

    first = loaded[0]
    for path, payload in zip(paths[1:], loaded[1:]):
        if shared(payload) != shared(first):
            differ = sorted(_differences(shared(first), shared(payload)))
            return f"{path} differs from {paths[0]} in {', '.join(differ[:4])}"
        if stage(payload) != stage(first):
            return f"{path} is at {stage(payload)}, {paths[0]} at {stage(first)} (phase, iteration)"
    seeds = [payload["config"]["train"]["seed"] for payload in loaded]
    if len(set(seeds)) != len(seeds):
        return f"train.seed repeats among the checkpoints: {seeds}"
    return None


def _differences(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted paths where two nested dicts differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in set(a) | set(b) for d in _differences(a.get(k), b.get(k), f"{prefix}{k}.")]
    return [] if a == b else [prefix.rstrip(".") or "the config"]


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


def train_and_evaluate(exp, *, resume: bool = False, progress: bool = True, say: Callable[[str], None] = print) -> dict:
    """``hmars train``: train, then evaluate on the held-out maps and print the table."""
    from hmars_rl.evaluation.evaluate import evaluate, format_table

    result = train(exp, resume=resume, progress=progress, say=say)
    if result["interrupted"] or exp.train.eval.maps == 0:
        return result
    ev = exp.train.eval
    t0 = time.perf_counter()
    report = evaluate(exp.env, result["checkpoint"], n_maps=ev.maps, heldout_seed=ev.heldout_seed, steps=ev.steps,
                      workers=exp.train.teacher.workers, progress=progress)
    report["eval_s"] = time.perf_counter() - t0
    report["checkpoint"] = result["checkpoint"]
    Path(result["run"], "eval.json").write_text(json.dumps(report, indent=1))
    say(format_table(report["summary"]))
    result["eval"] = report["summary"]
    return result


def seed_run(exp, seed: int):
    """The experiment of one seed of a sweep: ``train.seed = seed``, run ``<name>_seed<seed>``."""
    out = copy.deepcopy(exp)
    out.train.seed = seed
    out.train.name = f"{exp.train.name}_seed{seed}"
    out.train.runs_dir = str(Path(exp.train.runs_dir).resolve())  # a Ray worker may run in another folder
    return out


def _train_in_ray_task(exp, resume: bool) -> dict:
    """One seed's whole training as a Ray task: the learner and its collector in the task's process."""
    t0 = time.time()
    result = train(exp, resume=resume, progress=False, say=lambda m: None)
    return result | {"pid": os.getpid(), "started": t0, "ended": time.time()}


def train_seeds(exp, seeds: list[int], *, resume: bool = False, progress: bool = True,
                say: Callable[[str], None] = print) -> dict:
    """``hmars train --seeds 0,1,2``: one run per seed, then one evaluation of every final
    checkpoint on the same held-out maps, aggregated across seeds (mean and 95% CI over seeds).

    Locally the seeds run in turn, each with the configured collectors. With
    ``train.collector.backend: ray`` each seed is one Ray task of ``train.threads`` CPUs that
    collects in its own process (``direct``): seeds are what is spread over the cluster, and
    a task never waits for actors that the other tasks' CPUs keep from starting.
    """
    from hmars_rl.evaluation.evaluate import evaluate, format_seeds_table, format_table

    if len(set(seeds)) != len(seeds) or not seeds:
        raise ConfigError(f"--seeds: need distinct seeds, got {seeds}")
    runs = [seed_run(exp, s) for s in seeds]
    col = exp.train.collector
    if col.backend == "ray":
        from hmars_rl.trainers.collectors import ensure_ray

        ray = ensure_ray(col.ray_address, max(os.cpu_count() or 1, len(seeds) * exp.train.threads))
        for r in runs:
            r.train.collector = dataclasses.replace(r.train.collector, backend="direct", num_collectors=1, sync=True)
        task = ray.remote(num_cpus=exp.train.threads)(_train_in_ray_task)
        say(f"training {len(seeds)} seeds as Ray tasks")
        results = ray.get([task.remote(r, resume) for r in runs])
    else:
        results = []
        for r in runs:
            say(f"seed {r.train.seed}: runs/{r.train.name}")
            results.append(train(r, resume=resume, progress=progress, say=say))
    out: dict[str, Any] = {"seeds": seeds, "runs": [r["run"] for r in results],
                           "checkpoints": [r["checkpoint"] for r in results],
                           "tasks": [{k: r[k] for k in ("pid", "started", "ended")} for r in results if "pid" in r]}
    if exp.train.eval.maps == 0 or any(r["interrupted"] for r in results):
        return out
    ev = exp.train.eval
    report = evaluate(exp.env, out["checkpoints"], n_maps=ev.maps, heldout_seed=ev.heldout_seed, steps=ev.steps,
                      workers=exp.train.teacher.workers, progress=progress)
    path = Path(exp.train.runs_dir) / f"{exp.train.name}_seeds.json"
    path.write_text(json.dumps({k: v for k, v in report.items() if k != "episodes"} | {"seeds": seeds}, indent=1))
    say(format_table(report["summary"]))
    say(format_seeds_table(report["per_seed"], report["across_seeds"]))
    out["eval"] = report["across_seeds"]
    out["eval_json"] = str(path)
    return out
