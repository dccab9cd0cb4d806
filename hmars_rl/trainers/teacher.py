"""Teacher data: tabular H-MARS decisions on the training maps, in parallel processes.

Each worker runs a batched core over the training maps; at every step H-MARS plans every
environment (one planner per environment: its region sums are incremental per belief), and
the step is recorded twice:

- **cell samples** (every step, every agent): the window observed with the *teacher's* goal
  region given to the core (``core.set_goals``), the action mask, the teacher's action;
- **region samples** (one step in ``region_every``): the agent's ``global`` + ``regional``
  images (float16; a graph team's region tokens, padded to the largest region count of the
  training maps), its map, and the teacher's target region (its decision's
  ``target_region``; the region of the target cell in phases 1 and 3). The images are taken
  before the step's goals are written, so their mates' goal channel shows the goals held so far
  (those of whoever drove the step before: the teacher, or in DAgger rounds the learner where it
  drove), as when the controller decides.

In a DAgger round the *learner's whole team* acts (with probability ``1 - beta`` per
environment and step; the teacher otherwise): its region options and its cell moves, through a
:class:`~hmars_rl.policies.team.TeamController`, so both levels drift into the states their own
mistakes lead to, and the teacher labels those states. The labels are the teacher's as above
(cell samples are observed with the teacher's goal written to the simulator, so a window's goal
channel and its label agree); the learner's goals are restored before it acts.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import multiprocessing.pool
import signal
import threading
from typing import Optional

import numpy as np
import torch

from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.core import SearchCore
from hmars_rl.envs.factory import MapPool
from hmars_rl.envs.view import planner_view
from hmars_rl.planning import make_planner
from hmars_rl.policies.config import PolicyConfig
from hmars_rl.policies.team import (
    TeamController,
    TeamPolicy,
    agent_regions,
    region_mask,
    region_observer,
)


def _teacher_regions(decisions: list[dict], core, here: torch.Tensor) -> torch.Tensor:
    """(B, A) target region of every decision (the agent's own region when the decision has none)."""
    out = here.clone()
    for b, dec in enumerate(decisions):
        for a, name in enumerate(core.agent_names):
            d = dec.get(name)
            if d is not None and d.target_region is not None:
                out[b, a] = int(d.target_region)
    return out


def rollout(env_config: EnvConfig, maps: MapPool, positions: list[int], n_envs: int, steps: int, seed: int, region_every: int,
            learner: Optional[dict] = None, beta: float = 1.0, policy_cfg: Optional[PolicyConfig] = None
            ) -> dict[str, np.ndarray]:
    """One teacher rollout (a worker's job) over the maps at ``positions`` of ``maps``; ``learner``: the state dict and config of a TeamPolicy;
    ``policy_cfg``: the team's config, whose region policy decides what a region sample observes."""

    torch.set_num_threads(1)
    core = SearchCore(env_config, maps.worlds(env_config, positions), n_envs)
    core.reset(seed=seed)
    ctl = TeamController(_learner(learner), core, seed=seed) if learner is not None else None
    observer = region_observer(core, policy_cfg or PolicyConfig())
    rng = np.random.default_rng(seed)
    planners = [make_planner("hmars", env_config) for _ in range(n_envs)]
    views = [planner_view(core, b) for b in range(n_envs)]
    cell = {"window": [], "mask": [], "action": [], "agent": []}
    region = {"images": [], "world": [], "target": [], "agent": [], "n_regions": []}
    for t in range(steps):
        decisions = [planners[b].plan(views[b]) for b in range(n_envs)]
        teacher_action = torch.tensor([[decisions[b][n].action for n in core.agent_names] for b in range(n_envs)])
        goals = _teacher_regions(decisions, core, agent_regions(core))
        if t % region_every == 0:
            # Observed before this step's goals are written: a mate's goal channel shows the goals
            # held when the region is chosen, as the controller's images do.
            b, a = torch.nonzero(goals >= 0, as_tuple=True)
            region["images"].append(observer.decisions(b, a).numpy().astype(np.float16))
            region["world"].append(core.world_of_env[b].numpy())
            region["target"].append(goals[b, a].numpy())
            region["agent"].append(a.numpy())
            region["n_regions"].append(region_mask(core)[b].sum(1).numpy())
        core.set_goals(goals)
        window, mask = core.observe_windows()
        # The label is the action the simulator executes: a masked one (the teacher's lone defuse
        # under defuse.mask_idle) is a stay.
        teacher_action = torch.where(mask.gather(-1, teacher_action[..., None])[..., 0], teacher_action,
                                     torch.zeros_like(teacher_action))
        cell["window"].append(window.numpy().astype(np.float16))
        cell["mask"].append(mask.numpy())
        cell["action"].append(teacher_action.numpy())
        action = teacher_action
        if ctl is not None:
            core.set_goals(ctl.options.goal)  # the learner acts towards its own goals
            learner_action = ctl.act().action
            use_learner = torch.from_numpy(rng.random(n_envs) >= beta)[:, None]
            action = torch.where(use_learner, learner_action, teacher_action)
            # The goals held in the next state (its mates' goal channel) are the driver's.
            core.set_goals(torch.where(use_learner, ctl.options.goal, goals))
        res = core.step(action)
        done = res.terminated | res.truncated
        if bool(done.any()):
            core.reset(mask=done)
            if ctl is not None:
                ctl.options.end(done)
            for b in torch.nonzero(done).reshape(-1).tolist():
                views[b] = planner_view(core, b)  # the reset may have drawn another map
    a_ids = np.arange(core.A)
    out = {f"cell_{k}": np.concatenate(v) for k, v in cell.items() if k != "agent"}
    out["cell_agent"] = np.broadcast_to(a_ids, out["cell_action"].shape).copy()
    out = {k: v.reshape(-1, *v.shape[2:]) for k, v in out.items()}
    out.update({f"region_{k}": np.concatenate(v) for k, v in region.items()})
    return out


def _learner(blob: dict):
    """The learner's TeamPolicy from its spec, config and state dict."""

    policy = TeamPolicy(blob["spec"], blob["cfg"])
    policy.load_state_dict(blob["state"])
    return policy.eval()


@dataclasses.dataclass(frozen=True)
class TeacherJob:
    """One teacher rollout over the training maps, split between worker processes."""

    maps: MapPool  #: the training maps
    n_envs: int  #: environments in all
    steps: int
    seed: int  #: worker k's rollout is seeded ``seed * 1000 + k``
    region_every: int  #: keep the region samples of one step in this many
    workers: int = 1
    #: a DAgger round's learner (the state dict, spec and config of a TeamPolicy), which acts with
    #: probability ``1 - beta`` per environment and step; None: the teacher alone
    learner: Optional[dict] = None
    beta: float = 1.0
    #: the team's PolicyConfig (its region_arch decides what a region sample observes); None: the default
    policy: Optional[PolicyConfig] = None

    @classmethod
    def of(cls, train, seed: int, learner: Optional[dict] = None) -> "TeacherJob":
        """The job of a run's ``train`` config (its ``teacher`` section) with ``seed``."""
        tc = train.teacher
        return cls(train.map_pool(), tc.envs, tc.steps, seed, tc.region_every, tc.workers, learner,
                   tc.dagger_beta if learner is not None else 1.0, train.policy)


def _new_pool(workers: int) -> multiprocessing.pool.Pool:
    """Worker processes that ignore Ctrl-C, which is the learner's (it stops and terminates them),
    from their start: a spawned interpreter keeps an ignored SIGINT ignored while it imports."""
    if threading.current_thread() is not threading.main_thread():
        return multiprocessing.Pool(workers)
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        return multiprocessing.Pool(workers)
    finally:
        signal.signal(signal.SIGINT, old)


def collect(env_config: EnvConfig, job: TeacherJob) -> dict[str, np.ndarray]:
    """Teacher data from ``job.workers`` processes, each over its share of the maps and environments.

    The world of each sample is reported as its map offset (``region_world`` indexes the
    training maps ``0 .. len(job.maps) - 1``).
    """
    n_maps, n_envs, workers = len(job.maps), job.n_envs, job.workers
    workers = max(1, min(workers, n_envs))
    shares = np.array_split(np.arange(n_maps), workers) if n_maps >= workers else [np.arange(n_maps)] * workers
    envs = [len(x) for x in np.array_split(np.arange(n_envs), workers)]
    jobs = [(env_config, job.maps, [int(i) for i in share], e, job.steps, job.seed * 1000 + k, job.region_every, job.learner,
             job.beta, job.policy)
            for k, (share, e) in enumerate(zip(shares, envs))]
    if workers == 1:
        threads = torch.get_num_threads()
        try:
            parts = [rollout(*jobs[0])]
        finally:
            torch.set_num_threads(threads)  # the rollout sets 1 (a worker's share); the trainer's own stays
    else:
        # a Pool, not a ProcessPoolExecutor: leaving it terminates the workers, so a signal stops the
        # run at once instead of waiting for every worker's rollout to end
        with _new_pool(workers) as pool:
            parts = pool.starmap(rollout, jobs)
    for share, part in zip(shares, parts):
        part["region_world"] = np.asarray(share)[part["region_world"]]
    if parts[0]["region_images"].ndim == 3:  # tokens (n, R, F): R is the largest region count of a worker's maps
        r = max(p["region_images"].shape[1] for p in parts)  # that of all the maps: the workers' shares cover them
        for part in parts:  # padding regions are all zeros: not valid, masked
            x = part["region_images"]
            part["region_images"] = np.pad(x, ((0, 0), (0, r - x.shape[1]), (0, 0)))
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def two_rollouts(exp, train_envs: int, val_envs: int, level: str, region_every: Optional[int] = None
                 ) -> dict[str, dict[str, torch.Tensor]]:
    """One level's teacher data (``level``: ``cell`` or ``region``) from two rollouts of experiment
    ``exp``'s task, seeded 0 and 99: ``train`` to clone on, ``val`` to measure on."""
    env, tc = exp.env, exp.train.teacher
    every = tc.region_every if region_every is None else region_every
    out = {}
    for split, envs, seed in (("train", train_envs, 0), ("val", val_envs, 99)):
        raw = collect(env, TeacherJob(exp.train.map_pool(), envs, tc.steps, seed, every, tc.workers,
                                      policy=exp.train.policy))
        out[split] = {k: torch.from_numpy(v) for k, v in raw.items() if k.startswith(f"{level}_")}
    return out
