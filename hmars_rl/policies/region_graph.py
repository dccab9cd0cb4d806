"""The region policy over the region graph (``policy.region_arch: graph``, DESIGN.md section 6).

Each decision reads one token per finest region (:mod:`hmars_rl.envs.region_tokens`): a
``4 x P x P`` patch, encoded by a small CNN shared across regions, and a few scalars, encoded
by an MLP. ``layers`` rounds of message passing mix each token with the mean of its neighbours'
(the region adjacency) and with the agent's own token (the region it stands in); the agent's
token then attends over every valid region once, and a head scores each region against it: one
logit per region, masked. A linear path on the scalars sits beside the deep one (the teacher's
rule, expected targets minus travel, is linear in them).

The adjacency enters as one row-normalised ``(R, R)`` matrix per map
(:func:`adjacency_matrices`), the counterpart of the CNN policy's pooling matrices: the same
weights serve any region count, padding regions are masked.

:class:`GraphCritic` is the centralised critic over the same per-region features (without the
agent's): a per-region encoder, masked mean and max pooling, a head per agent.
"""

from __future__ import annotations

import torch
from torch import nn

from hmars_rl.envs.region_tokens import AGENT_SCALARS, PATCH_CHANNELS, REGION_SCALARS
from hmars_rl.policies.region import MASKED_LOGIT, masked_logits

#: Index of the ``valid`` scalar among the region scalars (padding regions are 0).
VALID = REGION_SCALARS.index("valid")
#: Index of the ``here`` scalar among the agent scalars.
HERE = AGENT_SCALARS.index("here")


def adjacency_matrices(neighbours: torch.Tensor) -> torch.Tensor:
    """(M, R, R) row-normalised adjacency (mean over neighbours) from (M, R, K) neighbour lists
    (-1 padded); rows of regions without neighbours are zero."""
    m, r, _ = neighbours.shape
    out = torch.zeros(m, r, r + 1, dtype=torch.float32, device=neighbours.device)
    slot = torch.where(neighbours >= 0, neighbours, torch.full_like(neighbours, r))
    out.scatter_(2, slot, 1.0)
    out = out[..., :r]
    return out / out.sum(-1, keepdim=True).clamp_min(1.0)


def mix_by_world(h: torch.Tensor, world: torch.Tensor | None, adjacency: torch.Tensor) -> torch.Tensor:
    """(N, R, d) neighbour means: ``adjacency[world[n]] @ h[n]`` (one map: ``adjacency`` (R, R))."""
    if world is None:
        return torch.matmul(adjacency, h)
    out = torch.empty_like(h)
    for w in torch.unique(world).tolist():
        rows = torch.nonzero(world == w).reshape(-1)
        out[rows] = torch.matmul(adjacency[w], h[rows])
    return out


class TokenEncoder(nn.Module):
    """(N, R, 4 P^2 + S) features -> (N, R, hidden): a CNN over each patch plus an MLP on the scalars."""

    def __init__(self, patch: int, n_scalars: int, hidden: int):
        super().__init__()
        self.patch, c = patch, len(PATCH_CHANNELS)
        side = (patch + 1) // 2
        self.cnn = nn.Sequential(
            nn.Conv2d(c, 16, 3, padding=1), nn.ReLU(),
            nn.Conv2d(16, 16, 3, stride=2, padding=1), nn.ReLU(),
            nn.Flatten(), nn.Linear(16 * side * side, hidden),
        )
        self.scalars = nn.Linear(n_scalars, hidden)
        self.norm = nn.LayerNorm(hidden)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        n, r, _ = features.shape
        pp = self.patch * self.patch
        patches = features[..., : len(PATCH_CHANNELS) * pp].reshape(n * r, len(PATCH_CHANNELS), self.patch, self.patch)
        h = self.cnn(patches).view(n, r, -1) + self.scalars(features[..., len(PATCH_CHANNELS) * pp :])
        return self.norm(torch.relu(h))


class RegionGraphPolicy(nn.Module):
    """Region tokens -> masked region logits (see the module docstring).

    :param patch: the tokens' patch side P.
    :param hidden: token width.
    :param layers: rounds of message passing.
    """

    def __init__(self, patch: int = 8, hidden: int = 64, layers: int = 2):
        super().__init__()
        self.patch, n_scalars = patch, len(REGION_SCALARS) + len(AGENT_SCALARS)
        self.scalar_start = len(PATCH_CHANNELS) * patch * patch
        self.encoder = TokenEncoder(patch, n_scalars, hidden)
        self.rounds = nn.ModuleList(nn.Sequential(nn.Linear(3 * hidden, hidden), nn.ReLU(), nn.Linear(hidden, hidden))
                                    for _ in range(layers))
        self.norms = nn.ModuleList(nn.LayerNorm(hidden) for _ in range(layers))
        self.query, self.key, self.value = (nn.Linear(hidden, hidden) for _ in range(3))
        self.head = nn.Sequential(nn.Linear(3 * hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))
        self.linear = nn.Linear(n_scalars, 1)
        self.hidden = hidden

    @property
    def n_features(self) -> int:
        """Features per token this policy reads."""
        return self.scalar_start + len(REGION_SCALARS) + len(AGENT_SCALARS)

    def region_logits(self, tokens: torch.Tensor, adjacency: torch.Tensor, world: torch.Tensor | None) -> torch.Tensor:
        """(N, R) unmasked logits of (N, R, F) tokens (padding regions at :data:`MASKED_LOGIT`)."""
        scalars = tokens[..., self.scalar_start :]
        valid = scalars[..., VALID] > 0.5  # (N, R)
        here = scalars[..., len(REGION_SCALARS) + HERE]  # (N, R) one-hot
        h = self.encoder(tokens) * valid[..., None]
        for mlp, norm in zip(self.rounds, self.norms):
            own = torch.einsum("nr,nrd->nd", here, h)[:, None].expand_as(h)
            h = norm(h + mlp(torch.cat([h, mix_by_world(h, world, adjacency), own], -1))) * valid[..., None]
        own = torch.einsum("nr,nrd->nd", here, h)  # (N, d)
        score = torch.einsum("nd,nrd->nr", self.query(own), self.key(h)) / self.hidden ** 0.5
        attn = torch.softmax(torch.where(valid, score, torch.full_like(score, MASKED_LOGIT)), -1)
        context = torch.einsum("nr,nrd->nd", attn, self.value(h))
        both = torch.cat([h, own[:, None].expand_as(h), context[:, None].expand_as(h)], -1)
        logits = self.head(both)[..., 0] + self.linear(scalars)[..., 0]
        return torch.where(valid, logits, torch.full_like(logits, MASKED_LOGIT))

    def logits(self, tokens: torch.Tensor, mask: torch.Tensor, adjacency: torch.Tensor,
               world: torch.Tensor | None = None) -> torch.Tensor:
        """Masked region logits (N, R): the signature of :meth:`RegionPolicy.logits`, with the maps'
        adjacency matrices (:func:`adjacency_matrices`) where that one takes pooling matrices.

        :param tokens: (N, R, F) float tokens.
        :param mask: (N, R) the regions each row may choose.
        :param adjacency: one map's (R, R) or, with ``world``, several maps' (M, R, R).
        :param world: (N,) the map of each row; None: one map.
        """
        return masked_logits(self.region_logits(tokens.float(), adjacency, world), mask)

    def forward(self, tokens: torch.Tensor, adjacency: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Masked region logits (N, R) of one map: tokens (N, R, F), adjacency (R, R), mask (N, R)."""
        return self.logits(tokens, mask, adjacency)


class GraphCritic(nn.Module):
    """Per-region features (N, R, 4 P^2 + 8) -> (N, n_agents, 1) values of the group's agents.

    :param patch: the features' patch side.
    :param agent_ids: the team-wide indices of the agents this critic values.
    :param n_team: agents in the team (length of the one-hot id).
    :param hidden: token width (the pooled state is twice as wide).
    """

    def __init__(self, patch: int, agent_ids: list[int], n_team: int, hidden: int = 64):
        super().__init__()
        self.encoder = TokenEncoder(patch, len(REGION_SCALARS), hidden)
        self.valid_index = len(PATCH_CHANNELS) * patch * patch + VALID
        self.head = nn.Sequential(nn.Linear(2 * hidden + n_team, 64), nn.ReLU(), nn.Linear(64, 1))
        ids = torch.eye(n_team)[torch.as_tensor(agent_ids, dtype=torch.long)]
        self.register_buffer("ids", ids, persistent=False)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        state = state.float()
        valid = (state[..., self.valid_index] > 0.5)[..., None]
        h = self.encoder(state)
        mean = (h * valid).sum(1) / valid.sum(1).clamp_min(1)
        top = torch.where(valid, h, torch.full_like(h, -1e4)).amax(1)
        feat = torch.cat([mean, top], -1)
        n, a = feat.shape[0], self.ids.shape[0]
        both = torch.cat([feat[:, None].expand(n, a, feat.shape[1]), self.ids[None].expand(n, a, -1)], -1)
        return self.head(both)

    def value_of(self, state: torch.Tensor, agent: torch.Tensor) -> torch.Tensor:
        """(N, 1) value of one agent per sample (``agent``: (N,) index into this group)."""
        return self.forward(state).gather(1, agent.view(-1, 1, 1)).view(-1, 1)
