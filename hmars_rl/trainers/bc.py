"""Behaviour cloning of the tabular teacher: cross-entropy of the masked policies on its choices."""

from __future__ import annotations

import dataclasses
from typing import Callable, Optional

import numpy as np
import torch
import torch.nn.functional as F

from hmars_rl.envs.symmetry import augment_cells, augment_regions, transform_pools
from hmars_rl.policies.team import TeamPolicy


def _batches(n: int, size: int, gen: torch.Generator, visit: Optional[int] = None):
    """Minibatches of a random permutation of ``range(n)``, its first ``visit`` entries (all by default)."""
    order = torch.randperm(n, generator=gen)[:visit]
    for i in range(0, order.numel(), size):
        yield order[i : i + size]


def _to(device: torch.device, *tensors: torch.Tensor) -> list[torch.Tensor]:
    """``tensors`` on ``device``: to a GPU through pinned memory (torch caches the pinned blocks),
    asynchronously; on the CPU as they are."""
    if device.type != "cuda":
        return list(tensors)
    return [t.pin_memory().to(device, non_blocking=True) for t in tensors]


def cell_logits(policy: TeamPolicy, group: str, window: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return policy.groups[group].cell(window.float(), mask)


def region_logits(policy: TeamPolicy, group: str, images: torch.Tensor, world: torch.Tensor, n_regions: torch.Tensor,
                  pools: torch.Tensor) -> torch.Tensor:
    """Masked (N, R) region logits for samples of several maps (regions past ``n_regions`` masked)."""
    valid = torch.arange(pools.shape[1], device=n_regions.device)[None] < n_regions[:, None]
    return policy.groups[group].region.logits(images.float(), valid, pools, world)


def group_rows(data: dict[str, np.ndarray], prefix: str, agents: list[int]) -> np.ndarray:
    return np.flatnonzero(np.isin(data[f"{prefix}_agent"], agents))


@dataclasses.dataclass(frozen=True)
class CloneSettings:
    """One cloning round: its epochs, minibatches, optimiser and draws."""

    epochs: int
    batch_size: int
    lr: float  #: Adam's learning rate (a fresh optimiser per round)
    seed: int  #: of the minibatches' (and the symmetries') generator
    #: the step of the round's first epoch in the logged metrics (rounds log one after another)
    step0: int = 0
    #: an epoch visits a fresh random ``epoch_fraction`` of each group's and level's rows (1: all of
    #: them), so an epoch over aggregated DAgger data can cost one round's worth of steps however
    #: many rounds came before
    epoch_fraction: float = 1.0
    #: the levels (``"cell"``, ``"region"``) whose minibatches are cloned with each sample under one
    #: of the square's eight symmetries, drawn per sample (:mod:`hmars_rl.envs.symmetry`); the
    #: accuracies are then those on the transformed samples
    augment: tuple[str, ...] = ()

    def __post_init__(self):
        if not 0.0 < self.epoch_fraction <= 1.0:
            raise ValueError(f"epoch_fraction: must lie in (0, 1], got {self.epoch_fraction}")
        if not set(self.augment) <= {"cell", "region"}:
            raise ValueError(f"augment: levels are 'cell' and 'region', got {tuple(self.augment)}")


def clone(policy: TeamPolicy, data: dict[str, np.ndarray], pools: torch.Tensor, settings: CloneSettings, *,
          log: Optional[Callable[[str, float, int], None]] = None,
          on_epoch: Optional[Callable[[int], None]] = None) -> dict[str, float]:
    """Fit both levels of every group to the teacher's labels; returns the final training accuracies
    (over the rows each epoch visited).

    :param log: ``log(tag, value, step)`` receives ``losses/<group>/bc_{cell,region}`` and
        ``charts/<group>/teacher_agreement_{cell,region}`` per epoch.
    :param on_epoch: called with each epoch's step (``settings.step0 + epoch``) when it ends.
    """
    epochs, batch_size, seed = settings.epochs, settings.batch_size, settings.seed
    step0, epoch_fraction, augment = settings.step0, settings.epoch_fraction, settings.augment
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(policy.parameters(), lr=settings.lr)
    device = next(policy.parameters()).device
    # The teacher's data stays on the CPU (it is drawn there); each minibatch travels alone (_to).
    tensors = {k: torch.from_numpy(v) for k, v in data.items()}
    pools = pools.to(device)
    turned_pools = transform_pools(pools) if "region" in augment else None
    acc: dict[str, float] = {}
    for epoch in range(epochs):
        for g in policy.spec.groups:
            agents = policy.spec.agents(g)
            for level in ("cell", "region"):
                rows = torch.from_numpy(group_rows(data, level, agents))
                if rows.numel() == 0:
                    continue
                total, right, loss_sum = 0, 0, 0.0
                visit = max(1, round(epoch_fraction * rows.numel()))
                for idx in _batches(rows.numel(), batch_size, gen, visit):
                    r = rows[idx]
                    if level == "cell":
                        window, mask, target = tensors["cell_window"][r], tensors["cell_mask"][r], tensors["cell_action"][r]
                        if "cell" in augment:
                            window, mask, target = augment_cells(window, mask, target, policy.spec.n_actions - 1, gen)
                        window, mask, target = _to(device, window, mask, target)
                        logits = cell_logits(policy, g, window, mask)
                        target = target.long()
                    else:
                        images, world, pool = tensors["region_images"][r], tensors["region_world"][r].long(), pools
                        if "region" in augment:
                            images, world = augment_regions(images, world, pools.shape[0], gen)
                            pool = turned_pools
                        images, world, n_regions, target = _to(device, images, world, tensors["region_n_regions"][r].long(),
                                                                tensors["region_target"][r].long())
                        logits = region_logits(policy, g, images, world, n_regions, pool)
                    loss = F.cross_entropy(logits, target)
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                    loss_sum += float(loss.detach()) * r.numel()
                    right += int((logits.argmax(-1) == target).sum())
                    total += r.numel()
                acc[f"{g}/{level}"] = right / total
                if log is not None:
                    log(f"losses/{g}/bc_{level}", loss_sum / total, step0 + epoch)
                    log(f"charts/{g}/teacher_agreement_{level}", right / total, step0 + epoch)
        if on_epoch is not None:
            on_epoch(step0 + epoch)
    return acc
