"""The hierarchical team policy: per group a region policy, a cell policy and their critics,
and the option logic that ties the two levels together in the simulator.

**Options** (semi-MDP, DESIGN.md section 6): an agent's region choice is an option. A new one
is decided when the agent has none, on *arrival* (it stands in its goal region, having
started outside it), or on *timeout* (``option_timeout`` steps; choosing the current region,
"stay", always ends this way). The goals go to the simulator through its one input for them,
``core.set_goals``; the cell policy sees them through its window's goal channels.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np
import torch
from torch import nn

from hmars_rl.envs.config import GROUPS
from hmars_rl.envs.core import SearchCore
from hmars_rl.envs.region_tokens import RegionTokens, max_degree, neighbour_lists
from hmars_rl.policies.cell import CellPolicy
from hmars_rl.policies.config import PolicyConfig
from hmars_rl.policies.critic import CentralCritic, pooled_state
from hmars_rl.policies.region import RegionPolicy, region_pool_matrix
from hmars_rl.policies.region_graph import (
    GraphCritic,
    RegionGraphPolicy,
    adjacency_matrices,
)


@dataclasses.dataclass(frozen=True)
class TeamSpec:
    """What the networks' shapes depend on; saved with checkpoints and checked on load."""

    agent_groups: tuple[str, ...]
    n_actions: int
    window_channels: int
    window: int
    image_channels: int
    state_channels: int
    global_size: int
    #: The names of the image channels (:attr:`SearchCore.IMAGE_LAYOUT`): the same count can mean
    #: other channels in another version.
    image_layout: tuple[str, ...] = SearchCore.IMAGE_LAYOUT
    #: The names of the window channels (:attr:`SearchCore.WINDOW_LAYOUT`).
    window_layout: tuple[str, ...] = SearchCore.WINDOW_LAYOUT

    @classmethod
    def of(cls, core: SearchCore) -> "TeamSpec":
        return cls(tuple(core.agent_group), core.n_actions, core.WINDOW_CHANNELS, core.window_size,
                   core.GLOBAL_CHANNELS + core.REGIONAL_CHANNELS, core.STATE_CHANNELS,
                   core.config.observation.global_size, tuple(core.IMAGE_LAYOUT), tuple(core.WINDOW_LAYOUT))

    def agents(self, group: str) -> list[int]:
        return [i for i, g in enumerate(self.agent_groups) if g == group]

    @property
    def groups(self) -> tuple[str, ...]:
        return tuple(g for g in GROUPS if g in self.agent_groups)


class GroupPolicies(nn.Module):
    """The four networks of one group (actors shared by the group's agents)."""

    def __init__(self, spec: TeamSpec, group: str, cfg: PolicyConfig):
        super().__init__()
        ids, n = spec.agents(group), len(spec.agent_groups)
        graph = cfg.region_arch == "graph"
        # Built in this order (region, cell, critics): the order draws the initial weights, so a cnn
        # team starts from the weights it always has for a seed.
        self.region = (RegionGraphPolicy(cfg.region_patch, cfg.graph_hidden, cfg.graph_layers) if graph
                       else RegionPolicy(spec.image_channels, cfg.region_hidden))
        self.cell = CellPolicy(spec.window_channels, spec.window, spec.n_actions, cfg.cell_hidden, cfg.cell_channels)
        if graph:
            self.region_critic = GraphCritic(cfg.region_patch, ids, n, cfg.graph_hidden)
            self.cell_critic = GraphCritic(cfg.region_patch, ids, n, cfg.graph_hidden)
        else:
            self.region_critic = CentralCritic(spec.state_channels, ids, n, cfg.critic_hidden)
            self.cell_critic = CentralCritic(spec.state_channels, ids, n, cfg.critic_hidden)


class TeamPolicy(nn.Module):
    """Both groups' networks. ``forward`` is not used: see :class:`TeamController`."""

    def __init__(self, spec: TeamSpec, cfg: PolicyConfig):
        super().__init__()
        self.spec, self.cfg = spec, cfg
        self.groups = nn.ModuleDict({g: GroupPolicies(spec, g, cfg) for g in spec.groups})

    def critic_state(self, state: torch.Tensor) -> torch.Tensor:
        """A rollout's critic states as the critics read them: images pooled once for every critic
        and epoch (cnn), region features as they are (graph)."""
        return state if self.cfg.region_arch == "graph" else pooled_state(state)


def region_pools(core: SearchCore) -> torch.Tensor:
    """(n_worlds, max_regions, G*G) pooling matrices of the core's worlds."""
    g = core.config.observation.global_size
    return torch.from_numpy(np.stack([region_pool_matrix(w, g, core.max_regions) for w in core.worlds])).to(core.device)


def region_adjacency(core: SearchCore) -> torch.Tensor:
    """(n_worlds, max_regions, max_regions) row-normalised region adjacency of the core's worlds."""
    degree = max_degree(core.worlds)
    lists = np.stack([neighbour_lists(w.finest.adjacency, w.finest.n_regions, core.max_regions, degree)
                      for w in core.worlds])
    return adjacency_matrices(torch.from_numpy(lists)).to(core.device)


def region_structure(core: SearchCore, cfg: PolicyConfig) -> torch.Tensor:
    """What the region policy of ``cfg.region_arch`` reads beside its observation, per map: the
    pooling matrices (cnn) or the adjacency matrices (graph)."""
    return region_adjacency(core) if cfg.region_arch == "graph" else region_pools(core)


class ImageObserver:
    """The cnn region policy's observations: PMF images per decision, the image state for the critics."""

    def __init__(self, core: SearchCore):
        self.core = core

    def shared(self) -> torch.Tensor:
        """What the decisions and the state of one step share (:meth:`SearchCore.pooled_maps`)."""
        return self.core.pooled_maps()

    def decisions(self, b: torch.Tensor, a: torch.Tensor, shared: Optional[torch.Tensor] = None) -> torch.Tensor:
        """(D, 9, G, G) the inputs of agent ``a[i]`` of environment ``b[i]``."""
        return self.core.region_inputs(b, a, shared)

    def state(self, shared: Optional[torch.Tensor] = None) -> torch.Tensor:
        """(B, 7, G, G) the critics' state."""
        return self.core.state(shared)


class TokenObserver(ImageObserver):
    """The graph region policy's observations: region tokens per decision, region features for the critics."""

    def __init__(self, core: SearchCore, patch: int):
        super().__init__(core)
        self.tokens = RegionTokens(core, patch)

    def shared(self) -> torch.Tensor:
        """(B, R, E) the per-region features (:meth:`RegionTokens.region_features`)."""
        return self.tokens.region_features()

    def decisions(self, b: torch.Tensor, a: torch.Tensor, shared: Optional[torch.Tensor] = None) -> torch.Tensor:
        """(D, R, F) the tokens of agent ``a[i]`` of environment ``b[i]``."""
        return self.tokens.actor_tokens(b, a, shared)

    def state(self, shared: Optional[torch.Tensor] = None) -> torch.Tensor:
        """(B, R, E) the critics' state."""
        return self.tokens.region_features() if shared is None else shared


def region_observer(core: SearchCore, cfg: PolicyConfig) -> ImageObserver:
    """The observer of ``cfg.region_arch``'s region policy over ``core``."""
    return TokenObserver(core, cfg.region_patch) if cfg.region_arch == "graph" else ImageObserver(core)


def region_mask(core: SearchCore) -> torch.Tensor:
    """(B, max_regions) bool: the regions of each environment's map (padding excluded)."""
    return torch.arange(core.max_regions, device=core.device)[None] < core.world_n_regions[core.world_of_env][:, None]


def agent_regions(core: SearchCore) -> torch.Tensor:
    """(B, A) finest region under each agent (-1 over an obstacle)."""
    return core.lookup(core.region, core.pos_flat())


class Options:
    """The region option of every agent of a batch: goal, region at the start, age."""

    def __init__(self, core: SearchCore, timeout: int):
        self.core, self.timeout = core, int(timeout)
        shape = (core.B, core.A)
        self.goal = torch.full(shape, -1, dtype=torch.long, device=core.device)
        self.start_region = torch.full(shape, -1, dtype=torch.long, device=core.device)
        self.age = torch.zeros(shape, dtype=torch.long, device=core.device)

    def due(self) -> torch.Tensor:
        """(B, A) bool: agents that must choose a region now."""
        here = agent_regions(self.core)
        arrived = (here == self.goal) & (self.start_region != self.goal)
        return (self.goal < 0) | (self.age >= self.timeout) | arrived

    def start(self, due: torch.Tensor, goals: torch.Tensor) -> None:
        here = agent_regions(self.core)
        self.goal = torch.where(due, goals, self.goal)
        self.start_region = torch.where(due, here, self.start_region)
        self.age = torch.where(due, torch.zeros_like(self.age), self.age)
        self.core.set_goals(self.goal)

    def tick(self) -> None:
        self.age += 1

    def end(self, envs: torch.Tensor) -> None:
        """Forget the options of environments that were reset (``envs``: (B,) bool)."""
        self.goal[envs] = -1
        self.core.set_goals(self.goal)


@dataclasses.dataclass
class Act:
    """What the controller did at one step (per agent; region fields valid where ``due``)."""

    action: torch.Tensor  # (B, A)
    action_logp: torch.Tensor  # (B, A)
    due: torch.Tensor  # (B, A) bool
    goal: torch.Tensor  # (B, A) region chosen (where due)
    goal_logp: torch.Tensor  # (B, A)
    window: torch.Tensor  # (B, A, C, K, K)
    mask: torch.Tensor  # (B, A, n_actions)
    #: the region inputs of the due agents, in torch.nonzero(due) order: (D, C, G, G) images (cnn)
    #: or (D, R, F) tokens (graph)
    images: Optional[torch.Tensor] = None


def sample(logits: torch.Tensor, generator: Optional[torch.Generator], temperature: float = 1.0,
           uniform: Optional[torch.Tensor] = None) -> tuple[torch.Tensor, torch.Tensor]:
    """An action per row from ``softmax(logits / temperature)`` and its log-probability under
    that distribution; the argmax (log-probability of the untempered policy) at temperature 0.

    :param uniform: (N,) numbers in [0, 1) to draw the rows by inverse CDF (rows given the same
        number are drawn jointly: each from its own distribution, but alike where those agree);
        by default each row draws its own.
    """
    if temperature == 0:
        a = logits.argmax(-1)
        return a, torch.log_softmax(logits, -1).gather(-1, a[:, None]).reshape(-1)
    logp = torch.log_softmax(logits / temperature, -1)
    if uniform is None:
        a = torch.multinomial(logp.exp(), 1, generator=generator).reshape(-1)
    else:
        cdf = logp.exp().cumsum(-1)
        # right=True skips choices of probability 0 (flat steps of the CDF): masked regions are never drawn
        a = torch.searchsorted(cdf, (uniform * cdf[:, -1]).unsqueeze(1), right=True).reshape(-1)
        a = a.clamp_max(logits.shape[-1] - 1)  # a rounding guard: u * total < total
    return a, logp.gather(-1, a[:, None]).reshape(-1)


class TeamController:
    """Runs a :class:`TeamPolicy` in a :class:`SearchCore`: region options, then cell moves."""

    def __init__(self, policy: TeamPolicy, core: SearchCore, *, seed: int = 0, greedy: bool = False,
                 temperature: float = 1.0, region_temperature: Optional[float] = None):
        """:param temperature: of the sampled choices (1: the policy as trained, which MAPPO's rollouts
        need; below 1 nearer its most probable choices); ``greedy`` is temperature 0.
        :param region_temperature: of the region choices alone (default: ``temperature``); the cell
        moves keep ``temperature``."""
        for name, t in (("temperature", temperature), ("region_temperature", region_temperature)):
            if t is not None and not t >= 0:
                raise ValueError(f"{name}: must be >= 0, got {t}")
        self.policy, self.core = policy, core
        self.temperature = 0.0 if greedy else float(temperature)
        self.region_temperature = self.temperature if greedy or region_temperature is None else float(region_temperature)
        self.options = Options(core, policy.cfg.option_timeout)
        self.observer = region_observer(core, policy.cfg)
        self.pools = region_structure(core, policy.cfg)
        self.generator = torch.Generator(device=core.device)
        self.generator.manual_seed(int(seed))
        self.slices = {g: torch.as_tensor(policy.spec.agents(g), dtype=torch.long, device=core.device)
                       for g in policy.spec.groups}
        self.shared_draws = policy.cfg.region_draws == "shared_by_humans"

    @torch.no_grad()
    def act(self, pooled: Optional[torch.Tensor] = None) -> Act:
        """One step's choices; ``pooled``: the observer's :meth:`~ImageObserver.shared` of this state,
        when the caller has it (a rollout computes it for the critics' state too)."""
        core, B, dev = self.core, self.core.B, self.core.device
        due = self.options.due()
        goal = torch.full((B, core.A), -1, dtype=torch.long, device=dev)
        goal_logp = torch.zeros(B, core.A, device=dev)
        images = None
        if bool(due.any()):
            due_b, due_a = torch.nonzero(due, as_tuple=True)
            images = self.observer.decisions(due_b, due_a, pooled)
            rmask = region_mask(core)
            for g, ids in self.slices.items():
                rows = torch.nonzero(torch.isin(due_a, ids)).reshape(-1)  # the group's, in nonzero(due) order
                if rows.numel() == 0:
                    continue
                b, a = due_b[rows], due_a[rows]
                logits = self.policy.groups[g].region.logits(images[rows], rmask[b], self.pools, core.world_of_env[b])
                shared = self.shared_draws and g == "humans"
                uniform = torch.rand(B, generator=self.generator, device=dev)[b] if shared else None  # one number per env
                choice, lp = sample(logits, self.generator, self.region_temperature, uniform)
                goal[b, a], goal_logp[b, a] = choice, lp
            self.options.start(due, goal)
        window, mask = core.observe_windows()
        action = torch.zeros(B, core.A, dtype=torch.long, device=dev)
        action_logp = torch.zeros(B, core.A, device=dev)
        for g, ids in self.slices.items():
            w, m = window[:, ids].flatten(0, 1), mask[:, ids].flatten(0, 1)
            a, lp = sample(self.policy.groups[g].cell(w, m), self.generator, self.temperature)
            action[:, ids], action_logp[:, ids] = a.view(B, -1), lp.view(B, -1)
        self.options.tick()
        return Act(action, action_logp, due, goal, goal_logp, window, mask, images)
