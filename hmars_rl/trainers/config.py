"""``hmars train``: the typed config of the hierarchical MAPPO trainer (DESIGN.md section 6)."""

from __future__ import annotations

import dataclasses
from typing import Literal

import torch

from hmars_rl.config import check, check_at_least, fld
from hmars_rl.envs.factory import TRAINING_STREET_MAPS, MapPool, check_training_street_maps
from hmars_rl.policies.config import PolicyConfig


@dataclasses.dataclass
class TeacherConfig:
    """Imitation of the tabular H-MARS teacher: behaviour cloning, then DAgger rounds."""

    envs: int = fld(64, "environments per teacher rollout (one H-MARS replan per env and step)")
    steps: int = fld(300, "steps per teacher rollout (one episode at the default max_steps)")
    region_every: int = fld(4, "keep the region-level sample of one step in this many (images are large: they dominate cloning time)")
    bc_epochs: int = fld(8, "passes over the data per cloning round")
    dagger_rounds: int = fld(4, "rounds where the learner's team drives (both levels) and the teacher labels what it visits")
    dagger_beta: float = fld(0.5, "probability the teacher, not the learner, acts in a DAgger round")
    dagger_epochs: int = fld(4, "epochs after each DAgger round (over what dagger_epoch_size says)")
    dagger_epoch_size: Literal["aggregate", "round"] = fld(
        "aggregate", "what a DAgger epoch visits: all the aggregated data (its cost grows with every round), "
                     "or a random sample of one round's size from it (the same cost every round)")
    augment_cells: bool = fld(False, "clone the cell level on the egocentric window's eight symmetries (rotations and "
                                     "mirrors, the moves permuted with them): one random symmetry per sample and minibatch")
    augment_regions: bool = fld(False, "clone the region level on the images' eight symmetries (the pooling matrices "
                                       "turned with them; a region's label is unchanged)")
    batch_size: int = fld(256, "minibatch size of cloning")
    lr: float = fld(1e-3, "Adam learning rate of cloning")
    workers: int = fld(2, "processes generating teacher data in parallel")

    @property
    def augmented_levels(self) -> tuple[str, ...]:
        """The levels cloned under the eight symmetries (:func:`hmars_rl.trainers.bc.clone`'s ``augment``)."""
        return tuple(level for level, on in (("cell", self.augment_cells), ("region", self.augment_regions)) if on)

    def validate(self) -> None:
        check_at_least(self, 1, "envs", "steps", "region_every", "bc_epochs", "dagger_epochs", "batch_size", "workers")
        check(self.dagger_rounds >= 0, f"dagger_rounds: must be >= 0, got {self.dagger_rounds}")
        check(0.0 <= self.dagger_beta <= 1.0, f"dagger_beta: must lie in [0, 1], got {self.dagger_beta}")
        check(self.lr > 0, f"lr: must be > 0, got {self.lr}")


@dataclasses.dataclass
class PPOConfig:
    """MAPPO fine-tuning of both levels (TorchRL's MAPPOLoss, GAE, value normalisation)."""

    iterations: int = fld(80, "collect-then-update iterations")
    envs: int = fld(32, "environments per rollout")
    rollout_steps: int = fld(64, "steps per environment per iteration")
    epochs: int = fld(1, "passes over a rollout per update")
    minibatch_size: int = fld(1024, "transitions per gradient step (per group; the cell level)")
    lr: float = fld(3e-4, "Adam learning rate")
    lr_schedule: Literal["constant", "linear"] = fld(
        "constant", "constant: lr throughout; linear: lr * (1 - i / iterations) at iteration i (CleanRL's anneal_lr)")
    gamma: float = fld(0.99, "discount per step (the region level discounts gamma^tau)")
    lmbda: float = fld(0.95, "GAE lambda")
    clip_epsilon: float = fld(0.2, "PPO ratio clip (<= 0.2)")
    entropy_coef: float = fld(0.005, "entropy bonus weight")
    critic_coef: float = fld(0.5, "critic loss weight")
    max_grad_norm: float = fld(1.0, "gradient clipping")
    kl_coef: float = fld(0.5, "initial weight of the KL to the cloned teacher (decays linearly to 0)")
    kl_decay_iterations: int = fld(60, "iterations over which the KL weight decays to 0")
    critic_warmup_iterations: int = fld(3, "first iterations train the critics only (actors frozen)")
    train_levels: Literal["both", "cell", "region"] = fld("both", "which levels MAPPO fine-tunes")
    region_samples: int = fld(512, "at most this many region decisions per group and iteration enter the update (a random subset)")

    def validate(self) -> None:
        check_at_least(self, 1, "envs", "rollout_steps", "epochs", "minibatch_size", "region_samples")
        check(self.iterations >= 0, f"iterations: must be >= 0, got {self.iterations}")
        check(0.0 < self.clip_epsilon <= 0.2, f"clip_epsilon: must lie in (0, 0.2], got {self.clip_epsilon}")
        check(0.0 <= self.gamma < 1.0, f"gamma: must lie in [0, 1), got {self.gamma}")
        check(0.0 <= self.lmbda <= 1.0, f"lmbda: must lie in [0, 1], got {self.lmbda}")
        check(self.lr > 0, f"lr: must be > 0, got {self.lr}")
        check(self.kl_coef >= 0 and self.kl_decay_iterations >= 1,
              f"kl_coef, kl_decay_iterations: need >= 0 and >= 1, got {self.kl_coef}, {self.kl_decay_iterations}")
        check(self.critic_warmup_iterations >= 0, f"critic_warmup_iterations: must be >= 0, got {self.critic_warmup_iterations}")
        n = self.envs * self.rollout_steps
        check(self.minibatch_size <= n * 4,
              f"minibatch_size: {self.minibatch_size} exceeds the rollout's transitions per group "
              f"(envs {self.envs} x rollout_steps {self.rollout_steps} x agents)")


@dataclasses.dataclass
class CollectorConfig:
    """Where rollouts are collected (hmars_rl/trainers/collectors.py, docs/SCALING.md)."""

    backend: Literal["direct", "process", "ray"] = fld(
        "direct", "direct: in the learner's process; process: worker processes; ray: Ray actors (pip install 'hmars_rl[ray]')")
    num_collectors: int = fld(1, "workers; ppo.envs is split evenly between them (direct: exactly 1)")
    sync: bool = fld(True, "false: workers collect the next rollout during the update, with weights one update old")
    ray_address: str = fld("", "Ray cluster to join ('auto' or 'ray://host:10001'); empty starts a local instance")
    ray_cpus_per_collector: float = fld(1.0, "CPUs Ray reserves for each collector actor")

    def validate(self) -> None:
        check(self.num_collectors >= 1, f"num_collectors: must be >= 1, got {self.num_collectors}")
        check(self.backend != "direct" or self.num_collectors == 1,
              f"backend 'direct' runs one collector in the learner's process, got num_collectors {self.num_collectors}; "
              "choose backend process or ray for more")
        check(self.backend != "direct" or self.sync,
              "sync: false needs workers to overlap with the learner; backend 'direct' has none (choose process or ray)")
        check(self.ray_cpus_per_collector > 0, f"ray_cpus_per_collector: must be > 0, got {self.ray_cpus_per_collector}")


@dataclasses.dataclass
class EvalConfig:
    """Held-out evaluation at the end of training and in ``hmars eval``."""

    maps: int = fld(50, "held-out procedural maps (seeds disjoint from the training maps); 0 skips the evaluation")
    steps: int = fld(300, "time budget per episode in steps")
    heldout_seed: int = fld(100000, "first seed of the held-out maps (training maps use map.seed + i)")

    def validate(self) -> None:
        check(self.maps >= 0 and self.steps >= 1, f"maps, steps: need >= 0 and >= 1, got {self.maps}, {self.steps}")


@dataclasses.dataclass
class TrainConfig:
    """Everything ``hmars train`` does: imitation, critic warm-up, MAPPO, evaluation."""

    name: str = fld("default", "run name: output goes to runs/<name>/")
    runs_dir: str = fld("runs", "parent folder of run folders")
    train_maps: int = fld(32, "procedural training maps, seeds map.seed .. map.seed + n - 1")
    street_maps: list[str] = fld([], "street maps added to the training maps, each drawn as often as one procedural "
                                     f"map; only {', '.join(TRAINING_STREET_MAPS)} (the others are kept for "
                                     "zero-shot tests), of env.map's height and width")
    seed: int = fld(0, "seed of the trainer (networks, rollouts)")
    threads: int = fld(2, "torch CPU threads")
    device: Literal["cpu", "cuda", "auto"] = fld(
        "cpu", "where the simulator, the team, MAPPO's update and its rollouts run (auto: cuda when present); "
               "the tabular teacher always runs on the CPU")
    checkpoint_every: int = fld(5, "MAPPO iterations between checkpoints (and one after imitation)")
    keep_checkpoints: int = fld(3, "checkpoints kept (oldest deleted)")
    policy: PolicyConfig = fld(PolicyConfig(), "network sizes and options")
    teacher: TeacherConfig = fld(TeacherConfig(), "imitation of tabular H-MARS")
    ppo: PPOConfig = fld(PPOConfig(), "MAPPO fine-tuning")
    collector: CollectorConfig = fld(CollectorConfig(), "where MAPPO's rollouts are collected")
    eval: EvalConfig = fld(EvalConfig(), "held-out evaluation")

    def validate(self) -> None:
        check(self.train_maps >= 0, f"train_maps: must be >= 0, got {self.train_maps}")
        check(self.train_maps + len(self.street_maps) >= 1,
              "train_maps: 0 with no street_maps leaves no training map (set train_maps >= 1 or name street_maps)")
        check_training_street_maps(self.street_maps, "street_maps")
        check(self.threads >= 1, f"threads: must be >= 1, got {self.threads}")
        check(self.device != "cuda" or torch.cuda.is_available(),
              "device: 'cuda' asked for, but torch sees no CUDA device (choose cpu or auto)")
        check(self.torch_device().type == "cpu" or self.collector.backend == "direct",
              f"device: {self.device} runs the rollouts in the learner's process; collector.backend "
              f"{self.collector.backend!r} collects on CPU workers (choose backend direct)")
        check(self.checkpoint_every >= 1 and self.keep_checkpoints >= 1,
              f"checkpoint_every, keep_checkpoints: must be >= 1, got {self.checkpoint_every}, {self.keep_checkpoints}")
        check(self.ppo.envs % self.collector.num_collectors == 0,
              f"ppo.envs {self.ppo.envs} must be a multiple of collector.num_collectors {self.collector.num_collectors}")
        check(self.policy.region_arch != "graph" or not self.teacher.augment_regions,
              "teacher.augment_regions: true needs policy.region_arch cnn (the image symmetries are the cnn "
              "region policy's; the graph policy's tokens have none), got region_arch graph")
        check(bool(self.name) and not {"/", "\\"} & set(self.name) and self.name not in (".", ".."),
              f"name: a run name is a plain folder name such as 'long_seed0' (no '/', not '.' or '..'), got {self.name!r}")

    def map_pool(self) -> MapPool:
        """The training maps: :attr:`train_maps` procedural ones, then :attr:`street_maps`."""
        return MapPool(self.train_maps, tuple(self.street_maps))

    def torch_device(self) -> torch.device:
        """The device :attr:`device` names (``auto``: the first CUDA device when there is one)."""
        if self.device == "auto":
            return torch.device("cuda" if torch.cuda.is_available() else "cpu")
        return torch.device(self.device)
