"""Centralised critics (MAPPO): the global state plus the agent's identity -> a value.

One convolutional trunk reads the critic state (B, 7, G, G) once; a head per agent reads the
trunk's features with the agent's one-hot id, so one call values every agent of a group:
``(N, 7, G, G) -> (N, n_agents, 1)``.
"""

from __future__ import annotations

import torch
from torch import nn

from hmars_rl.envs.core import block_mean

#: The side the critic trunk pools the state to before its convolutions.
POOLED_SIZE = 16


def pooled_state(state: torch.Tensor) -> torch.Tensor:
    """(..., C, G, G) -> (..., C, 16, 16): the trunk's first step. Pooling a pooled state again is
    the identity, so a trainer pools a rollout's states once for all its critics and epochs."""
    if tuple(state.shape[-2:]) == (POOLED_SIZE, POOLED_SIZE):
        return state  # pooling it again is the identity, and as slow as the first pooling
    h, w = state.shape[-2:]
    if h % POOLED_SIZE == 0 and w % POOLED_SIZE == 0:
        # The same means as adaptive_avg_pool2d (bit for bit for the default 2 x 2 blocks), faster
        return block_mean(state, h // POOLED_SIZE, w // POOLED_SIZE)
    lead = state.shape[:-3]
    return nn.functional.adaptive_avg_pool2d(state.flatten(0, -4) if lead else state, POOLED_SIZE).view(
        *lead, state.shape[-3], POOLED_SIZE, POOLED_SIZE)


def _trunk_without_pooling_layer(module, state_dict, prefix, *args) -> None:
    """Read a state dict saved while the trunk began with a parameterless pooling layer (its
    convolutions at ``trunk.1`` and ``trunk.3``, its linear layer at ``trunk.6``): the same
    tensors, one index lower."""
    first = state_dict.get(f"{prefix}trunk.1.weight")
    if first is None or first.dim() != 4:
        return
    for key in [k for k in state_dict if k.startswith(f"{prefix}trunk.")]:
        index, rest = key[len(f"{prefix}trunk."):].split(".", 1)
        state_dict[f"{prefix}trunk.{int(index) - 1}.{rest}"] = state_dict.pop(key)


class CentralCritic(nn.Module):
    """State trunk + per-agent head.

    :param state_channels: channels of the critic state (7).
    :param agent_ids: the team-wide indices of the agents this critic values (its group).
    :param n_team: agents in the team (length of the one-hot id).
    :param hidden: width of the trunk's output.
    """

    def __init__(self, state_channels: int, agent_ids: list[int], n_team: int, hidden: int = 128):
        super().__init__()
        self.trunk = nn.Sequential(
            nn.Conv2d(state_channels, 16, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.Flatten(), nn.Linear(32 * 4 * 4, hidden), nn.ReLU(),
        )
        self.head = nn.Sequential(nn.Linear(hidden + n_team, 64), nn.ReLU(), nn.Linear(64, 1))
        ids = torch.eye(n_team)[torch.as_tensor(agent_ids, dtype=torch.long)]
        self.register_buffer("ids", ids, persistent=False)
        self.register_load_state_dict_pre_hook(_trunk_without_pooling_layer)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """(N, C, G, G) -> (N, n_agents, 1) values of the group's agents."""
        feat = self.trunk(pooled_state(state))
        n, a = feat.shape[0], self.ids.shape[0]
        both = torch.cat([feat[:, None].expand(n, a, feat.shape[1]), self.ids[None].expand(n, a, -1)], -1)
        return self.head(both)

    def value_of(self, state: torch.Tensor, agent: torch.Tensor) -> torch.Tensor:
        """(N, 1) value of one agent per sample (``agent``: (N,) index into this group)."""
        return self.forward(state).gather(1, agent.view(-1, 1, 1)).view(-1, 1)
