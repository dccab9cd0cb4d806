"""The batched search simulator and its faces.

- :func:`make_parallel_env`: PettingZoo ``ParallelEnv`` (one environment);
- :func:`make_torchrl_env`: TorchRL ``EnvBase`` of any batch size with groups drones/humans;
- :func:`~hmars_rl.envs.view.planner_view`: numpy arrays of one environment, zero-copy.
"""

from __future__ import annotations

from typing import Optional, Sequence

from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.factory import make_core, make_worlds
from hmars_rl.envs.pettingzoo_env import SearchParallelEnv
from hmars_rl.envs.torchrl_env import SearchTorchRLEnv
from hmars_rl.envs.view import PlannerView, planner_view
from hmars_rl.world import World


def make_parallel_env(config: Optional[EnvConfig] = None, *, worlds: Optional[Sequence[World]] = None):
    """The PettingZoo face over a one-environment core."""

    return SearchParallelEnv(make_core(config or EnvConfig(), 1, worlds=worlds))


def make_torchrl_env(config: Optional[EnvConfig] = None, batch_size: int = 1, *,
                     worlds: Optional[Sequence[World]] = None, device: str = "cpu"):
    """The TorchRL face over a core of ``batch_size`` environments."""

    return SearchTorchRLEnv(make_core(config or EnvConfig(), batch_size, worlds=worlds, device=device))


__all__ = ["EnvConfig", "PlannerView", "make_core", "make_parallel_env", "make_torchrl_env", "make_worlds", "planner_view"]
