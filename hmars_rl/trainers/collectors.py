"""Where MAPPO's rollouts come from: this process, worker processes, or Ray actors.

One class per backend behind :class:`Collector` (the shape of TorchRL's
``collectors/_base.py``): ``collect`` a rollout, ``update_weights`` (push the learner's
weights), ``shutdown``, and ``state_dict`` / ``load_state_dict`` for ``--resume``.
:func:`make_collector` picks the class once from ``train.collector.backend``.

Every backend runs the same :class:`RolloutWorker`: its own shard of the environments (a
:class:`SearchCore` over the training maps), its own copy of the team and its own generators
(worker ``k`` is seeded ``seed + WORKER_SEED_STRIDE * k``, so one worker of any backend gives
the numbers of ``direct``). The learner pushes its weights to every worker before each
collection and gets back one :class:`Rollout`, the workers' shards stacked along the
environment axis.

- ``direct``: one worker in the learner's process, sharing the learner's networks.
- ``process``: ``num_collectors`` worker processes (``multiprocessing``, spawned), one pipe each.
- ``ray``: ``num_collectors`` Ray actors, on a local instance or the cluster at ``ray_address``.

``sync: false`` (process, ray) overlaps collection with the update: the workers collect
iteration ``i + 1`` with the weights of iteration ``i`` while the learner updates on iteration
``i``'s rollout (PPO's ratio uses the log-probabilities stored at collection, so the data is one
update old, not wrong).

Why not TorchRL's ``Collector`` / ``MultiSyncCollector`` / ``RayCollector``: they collect
fixed-shape frames from an ``EnvBase`` with a stateless policy module. Here the policy writes
its region goal into the simulator (the window's goal-progress channel is computed from it)
before the cell level observes, and region decisions are a variable number of large images per
step (docs/SCALING.md). The worker owns both, and the engines below only move work and weights.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import multiprocessing as mp
import os
import traceback
from typing import Any, Optional

import torch

from hmars_rl.envs.core import SearchCore
from hmars_rl.envs.factory import MapPool
from hmars_rl.errors import CheckpointError, ConfigError
from hmars_rl.policies.checkpoint import build_policy, spec_from_dict
from hmars_rl.policies.team import TeamController, region_mask

#: Worker k's seed is ``seed + WORKER_SEED_STRIDE * k``.
WORKER_SEED_STRIDE = 10_007


@dataclasses.dataclass
class Rollout:
    """What one rollout produced (time-major lists stacked to (B, T, ...))."""

    state: torch.Tensor  # (B, T + 1, C, G, G) images (cnn) or (B, T + 1, R, E) region features (graph)
    window: torch.Tensor  # (B, T, A, C, K, K) float16
    mask: torch.Tensor  # (B, T, A, n_actions)
    action: torch.Tensor  # (B, T, A)
    action_logp: torch.Tensor  # (B, T, A)
    reward: torch.Tensor  # (B, T)
    done: torch.Tensor  # (B, T) bool
    due: torch.Tensor  # (B, T, A) bool
    goal: torch.Tensor  # (B, T, A)
    goal_logp: torch.Tensor  # (B, T, A)
    images: torch.Tensor  # (D, C, G, G) images or (D, R, F) tokens, float16, the decisions in (b, t, a) order of due
    decision_world: torch.Tensor  # (D,)
    decision_rmask: torch.Tensor  # (D, R)
    episodes: list  # finished episodes: dicts of confirmed, defused, return
    worker: Optional[torch.Tensor] = None  # (B,) which collector ran each environment
    weights: Optional[list] = None  # per collector: the digest of the weights it acted with


_PER_ENV = ("state", "window", "mask", "action", "action_logp", "reward", "done", "due", "goal", "goal_logp")
_PER_DECISION = ("images", "decision_world", "decision_rmask")


def concat_rollouts(parts: list[Rollout]) -> Rollout:
    """Shards stacked along the environment axis; decisions stay in global (b, t, a) order."""
    if len(parts) == 1:
        return parts[0]
    out = {k: torch.cat([getattr(p, k) for p in parts]) for k in _PER_ENV + _PER_DECISION + ("worker",)}
    return Rollout(episodes=[e for p in parts for e in p.episodes], weights=[w for p in parts for w in p.weights],
                   **out)


def weights_digest(module: torch.nn.Module) -> str:
    """A short fingerprint of a module's parameters and buffers (which weights a worker used)."""
    h = hashlib.sha256()
    for k, v in module.state_dict().items():
        h.update(k.encode())
        h.update(v.detach().contiguous().cpu().numpy().tobytes())
    return h.hexdigest()[:16]


def collect(ctl, steps: int, stats: dict) -> Rollout:
    """Run ``steps`` steps of every environment of ``ctl.core`` (resetting finished ones)."""

    core = ctl.core
    keep: dict[str, list] = {k: [] for k in _PER_ENV}
    images, worlds, rmasks, episodes = [], [], [], []
    for _ in range(steps):
        pooled = ctl.observer.shared()  # shared by the critics' state and the region inputs
        keep["state"].append(ctl.observer.state(pooled))
        act = ctl.act(pooled)
        if act.images is not None:
            b, a = torch.nonzero(act.due, as_tuple=True)
            images.append((act.images.half(), b, a, len(keep["due"])))
            worlds.append(core.world_of_env[b])
            rmasks.append(region_mask(core)[b])
        res = core.step(act.action)
        done = res.terminated | res.truncated
        stats["confirmed"] += res.confirmed
        stats["defused"] += res.defused
        stats["return"] += res.reward
        for k, v in (("window", act.window.half()), ("mask", act.mask), ("action", act.action),
                     ("action_logp", act.action_logp), ("reward", res.reward), ("done", done), ("due", act.due),
                     ("goal", act.goal), ("goal_logp", act.goal_logp)):
            keep[k].append(v)
        if bool(done.any()):
            for b in torch.nonzero(done).reshape(-1).tolist():
                episodes.append({k: float(stats[k][b]) for k in ("confirmed", "defused", "return")})
                for k in ("confirmed", "defused", "return"):
                    stats[k][b] = 0
            core.reset(mask=done)
            ctl.options.end(done)
    keep["state"].append(ctl.observer.state())
    out = {k: torch.stack(v, 1) for k, v in keep.items()}
    # Decisions in (b, t, a) order, to line up with torch.nonzero(due).
    order_keys, imgs = [], []
    for img, b, a, t in images:
        order_keys.append((b * steps + t) * core.A + a)
        imgs.append(img)
    perm = torch.argsort(torch.cat(order_keys))
    return Rollout(images=torch.cat(imgs)[perm], decision_world=torch.cat(worlds)[perm],
                   decision_rmask=torch.cat(rmasks)[perm], episodes=episodes, **out)


@dataclasses.dataclass(frozen=True)
class CollectionJob:
    """What every collector of a run builds and runs (picklable: it travels to worker processes and Ray actors)."""

    env_cfg: Any  #: the simulator's EnvConfig
    maps: MapPool  #: the training maps
    steps: int  #: steps per environment per rollout
    seed: int  #: the run's seed (worker k: seed + WORKER_SEED_STRIDE * k)
    spec: dict = dataclasses.field(default_factory=dict)  #: the team's TeamSpec as a dict (workers build their copy)
    policy_cfg: Any = None  #: the team's PolicyConfig


class RolloutWorker:
    """One collector: a shard of the environments, a copy of the team, its own generators.

    Built either from the job alone (in a worker process or a Ray actor) or around the learner's
    own ``policy`` and ``core`` (the ``direct`` backend, no copy).
    """

    def __init__(self, job: CollectionJob, n_envs: int, index: int = 0, *, policy=None, core=None):
        if core is None:
            torch.set_num_threads(1)  # one core per collector: the learner and the other workers have the rest
            core = SearchCore(job.env_cfg, job.maps.worlds(job.env_cfg), n_envs)
        if policy is None:
            policy = build_policy(spec_from_dict(job.spec), job.policy_cfg, job.seed)
        self.index, self.core, self.policy, self.steps = index, core, policy, job.steps
        seed = job.seed + WORKER_SEED_STRIDE * index
        self.ctl = TeamController(policy, core, seed=seed)
        self.stats = {k: torch.zeros(core.B, device=core.device) for k in ("confirmed", "defused", "return")}
        self.digest = weights_digest(policy)
        core.reset(seed=seed)

    def set_weights(self, state: dict) -> str:
        self.policy.load_state_dict(state)
        self.digest = weights_digest(self.policy)
        return self.digest

    def collect(self) -> Rollout:
        ro = collect(self.ctl, self.steps, self.stats)
        ro.worker = torch.full((self.core.B,), self.index, dtype=torch.long, device=self.core.device)
        ro.weights = [self.digest]
        return ro

    def state_dict(self) -> dict:
        opts = self.ctl.options
        return {"core": self.core.state_dict(),
                "options": {"goal": opts.goal.clone(), "start_region": opts.start_region.clone(), "age": opts.age.clone()},
                "rng": self.ctl.generator.get_state(), "stats": {k: v.clone() for k, v in self.stats.items()}}

    def load_state_dict(self, state: dict) -> None:
        self.core.load_state_dict(state["core"])
        opts = self.ctl.options
        for k in ("goal", "start_region", "age"):
            getattr(opts, k).copy_(state["options"][k])
        self.ctl.generator.set_state(state["rng"])
        for k, v in state["stats"].items():
            self.stats[k].copy_(v)


# ---------------------------------------------------------------------- backends


def _serve(conn, kwargs: dict) -> None:
    """A worker process: build one RolloutWorker, then answer (method, args) calls until told to close."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the learner's: it finishes the iteration and closes us
    try:
        worker = RolloutWorker(**kwargs)
        conn.send(("ok", None))
    except Exception:  # noqa: BLE001  (reported to the learner, which raises it)
        conn.send(("error", traceback.format_exc()))
        return
    while True:
        try:
            name, args = conn.recv()
        except EOFError:  # the learner is gone
            return
        if name == "close":
            return
        try:
            conn.send(("ok", getattr(worker, name)(*args)))
        except Exception:  # noqa: BLE001
            conn.send(("error", traceback.format_exc()))


class _ProcessHandle:
    """One spawned worker process and its pipe; ``call`` sends, ``result`` waits."""

    def __init__(self, ctx, kwargs: dict):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, args=(child, kwargs), daemon=True)
        self.proc.start()
        child.close()
        self.result()  # construction errors surface here

    def call(self, name: str, *args) -> None:
        self.conn.send((name, args))

    def result(self) -> Any:
        try:
            status, value = self.conn.recv()
        except EOFError:
            raise RuntimeError(f"collector process {self.proc.pid} died (exit code {self.proc.exitcode})") from None
        if status == "error":
            raise RuntimeError(f"collector process {self.proc.pid} failed:\n{value}")
        return value

    def close(self) -> None:
        try:
            self.conn.send(("close", ()))
        except (BrokenPipeError, OSError):
            pass
        self.proc.join(timeout=10)
        if self.proc.is_alive():
            self.proc.kill()


def import_ray():
    """``ray``, or a ConfigError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ConfigError("train.collector.backend: 'ray' needs Ray, which is not installed; "
                          "install it with  pip install 'hmars_rl[ray]'  (or choose backend direct or process)") from None
    return ray


def ensure_ray(address: str, num_cpus: Optional[int] = None):
    """Connect to the cluster at ``address`` ("" starts a local instance of ``num_cpus``), once per process."""
    ray = import_ray()
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address:
            kwargs["address"] = address
        elif num_cpus is not None:
            kwargs["num_cpus"] = num_cpus
        ray.init(**kwargs)
    return ray


class Collector:
    """The learner's side of one backend: push weights, collect, checkpoint the workers' state.

    Subclasses say how a call reaches every worker (:meth:`_call_all`) and how a rollout is
    collected; the learner only calls the public methods.
    """

    backend = ""

    def __init__(self, policy):
        """:param policy: the learner's team (its weights are what :meth:`update_weights` pushes)."""
        self.policy = policy
        self.workers: list = []

    def collect(self) -> Rollout:
        """One rollout of every environment, the workers' shards stacked along the environment axis."""
        raise NotImplementedError

    def update_weights(self) -> None:
        """Give every worker the learner's current weights (done before each collection)."""
        raise NotImplementedError

    def _call_all(self, name: str, per_worker: list[tuple]) -> list:
        """``worker.name(*args)`` on every worker, its own args each; the results in worker order."""
        raise NotImplementedError

    def _weights(self) -> dict:
        return {k: v.detach().clone() for k, v in self.policy.state_dict().items()}

    def state_dict(self) -> dict:
        """The workers' simulators, options, generators and episode sums."""
        return {"backend": self.backend, "workers": self._call_all("state_dict", [()] * len(self.workers))}

    def load_state_dict(self, state: dict) -> None:
        have = (state.get("backend"), len(state.get("workers", [])))
        if have != (self.backend, len(self.workers)):
            raise CheckpointError(f"the checkpoint's collectors (backend {have[0]!r}, {have[1]} workers) differ from "
                                  f"this config's (backend {self.backend!r}, {len(self.workers)} workers)")
        self._call_all("load_state_dict", [(s,) for s in state["workers"]])

    def shutdown(self) -> None:
        """Stop the workers (nothing to do in the learner's own process)."""
        self.workers = []


class DirectCollector(Collector):
    """One worker in the learner's process, acting with the learner's own networks on its own simulator."""

    backend = "direct"

    def __init__(self, cfg, job: CollectionJob, policy, core):
        """:param core: the learner's simulator, which this collector steps."""
        super().__init__(policy)
        if cfg.num_collectors != 1:
            raise ConfigError(f"train.collector: backend 'direct' runs one collector, got num_collectors {cfg.num_collectors}")
        self.workers = [RolloutWorker(job, core.B, policy=policy, core=core)]

    def collect(self) -> Rollout:
        return self.workers[0].collect()

    def update_weights(self) -> None:
        """Nothing to push: the worker acts with the learner's networks."""

    def _call_all(self, name: str, per_worker: list[tuple]) -> list:
        return [getattr(self.workers[0], name)(*per_worker[0])]


class _RemoteCollector(Collector):
    """Workers outside the learner's process; with ``sync: false`` the next rollout is collected
    while the learner updates on this one."""

    def __init__(self, cfg, job: CollectionJob, policy, core):
        """:param core: the learner's simulator (only its batch size is read: the workers have their own)."""
        super().__init__(policy)
        n = cfg.num_collectors
        if core.B % n:
            raise ConfigError(f"train.ppo.envs {core.B} must be a multiple of train.collector.num_collectors {n}")
        self.sync, self._pending = cfg.sync, False
        self.workers = self._start_workers(cfg, dataclasses.replace(job, spec=dataclasses.asdict(policy.spec),
                                                                     policy_cfg=policy.cfg), core.B // n)

    def _start_workers(self, cfg, job: CollectionJob, n_envs: int) -> list:
        raise NotImplementedError

    def _launch(self) -> None:
        """Push the weights, then start every worker's rollout."""
        raise NotImplementedError

    def _gather(self) -> list[Rollout]:
        """The rollouts :meth:`_launch` started."""
        raise NotImplementedError

    def collect(self) -> Rollout:
        """Sync: with the current weights; async: with those of one update earlier."""
        if not self._pending:
            self._launch()
            self._pending = True
        parts = self._gather()
        self._pending = False
        if not self.sync:
            self._launch()  # the next rollout runs while the learner updates on this one
            self._pending = True
        return concat_rollouts(parts)

    def state_dict(self) -> dict:
        """With ``sync: false`` the rollout prefetched for the next iteration is dropped first (its
        frames were never counted), so a resumed run continues exactly like an uninterrupted one."""
        if self._pending:
            self._gather()
            self._pending = False
        return super().state_dict()


class ProcessCollector(_RemoteCollector):
    """``num_collectors`` spawned worker processes, one pipe each."""

    backend = "process"

    def _start_workers(self, cfg, job: CollectionJob, n_envs: int) -> list:
        ctx = mp.get_context("spawn")  # fork would copy the learner's torch threads and locks
        return [_ProcessHandle(ctx, {"job": job, "n_envs": n_envs, "index": k}) for k in range(cfg.num_collectors)]

    def _call_all(self, name: str, per_worker: list[tuple]) -> list:
        for w, a in zip(self.workers, per_worker):
            w.call(name, *a)
        return [w.result() for w in self.workers]

    def update_weights(self) -> None:
        self._call_all("set_weights", [(self._weights(),)] * len(self.workers))

    def _launch(self) -> None:
        self.update_weights()
        for w in self.workers:
            w.call("collect")

    def _gather(self) -> list[Rollout]:
        return [w.result() for w in self.workers]

    def shutdown(self) -> None:
        for w in self.workers:
            w.close()
        super().shutdown()


class RayCollector(_RemoteCollector):
    """``num_collectors`` Ray actors, on a local instance or the cluster at ``ray_address``."""

    backend = "ray"

    def _start_workers(self, cfg, job: CollectionJob, n_envs: int) -> list:
        need = math.ceil(cfg.num_collectors * cfg.ray_cpus_per_collector)
        ray = ensure_ray(cfg.ray_address, max(os.cpu_count() or 1, need))
        actor = ray.remote(num_cpus=cfg.ray_cpus_per_collector)(RolloutWorker)
        workers = [actor.remote(job, n_envs, index=k) for k in range(cfg.num_collectors)]
        ray.get([w.state_dict.remote() for w in workers])  # construction errors surface here
        return workers

    def _call_all(self, name: str, per_worker: list[tuple]) -> list:
        import ray

        return ray.get([getattr(w, name).remote(*a) for w, a in zip(self.workers, per_worker)])

    def update_weights(self) -> None:
        import ray

        ref = ray.put(self._weights())  # one copy in the object store for every actor
        for w in self.workers:  # an actor runs its calls in order: the weights land before the next collect
            w.set_weights.remote(ref)

    def _launch(self) -> None:
        self.update_weights()
        self._refs = [w.collect.remote() for w in self.workers]

    def _gather(self) -> list[Rollout]:
        import ray

        return ray.get(self._refs)

    def shutdown(self) -> None:
        import ray

        for w in self.workers:
            ray.kill(w)
        super().shutdown()


#: The collector class of each ``train.collector.backend``.
COLLECTORS: dict[str, type[Collector]] = {c.backend: c for c in (DirectCollector, ProcessCollector, RayCollector)}


def make_collector(cfg, job: CollectionJob, policy, core) -> Collector:
    """The collector of ``cfg.backend`` (a :class:`~hmars_rl.trainers.config.CollectorConfig`) for
    ``job``, acting with the learner's ``policy``; ``core`` is the learner's simulator."""
    if cfg.backend not in COLLECTORS:
        raise ConfigError(f"train.collector.backend: unknown {cfg.backend!r}; choose {', '.join(COLLECTORS)}")
    return COLLECTORS[cfg.backend](cfg, job, policy, core)
