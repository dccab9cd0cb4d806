"""PettingZoo ``ParallelEnv`` face of the simulator (one environment, B = 1)."""

from __future__ import annotations

from typing import Any, Optional

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from hmars_rl.envs.core import SearchCore

OBS_KEYS = ("global", "regional", "window")


class SearchParallelEnv(ParallelEnv):
    """The search task for PettingZoo: agents ``drone_i`` and ``human_i`` act simultaneously.

    Observations are dicts of the PMF images (``global``, ``regional``, ``window``) and an
    ``action_mask`` (int8, 1 = allowed); a masked action is executed as "stay". The reward is
    the team reward, the same for every agent. Agents leave ``self.agents`` when the episode is
    terminated (every mine defused) or truncated (time limit).
    """

    metadata = {"name": "hmars_search_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, core: SearchCore):
        if core.B != 1:
            raise ValueError(f"the PettingZoo face runs one environment, the core has {core.B}")
        self.core = core
        self.possible_agents = list(core.agent_names)
        self.agents: list[str] = []
        self.render_mode = None
        self._obs_spaces = {a: self._make_obs_space() for a in self.possible_agents}
        self._act_spaces = {a: spaces.Discrete(core.n_actions) for a in self.possible_agents}

    def _make_obs_space(self) -> spaces.Dict:
        g, k, c = self.core.config.observation.global_size, self.core.window_size, self.core
        n_mines = float(c.config.targets.n_targets)
        # A region's information is at most one bit per cell: the largest region bounds it.
        largest = float(c.world_region_size.max())
        return spaces.Dict({
            "global": spaces.Box(0.0, float(c.A), (c.GLOBAL_CHANNELS, g, g), np.float32),
            "regional": spaces.Box(0.0, max(n_mines, float(c.A), largest), (c.REGIONAL_CHANNELS, g, g), np.float32),
            # The progress channel lies in [-1, 1], the others in [0, A].
            "window": spaces.Box(-1.0, float(c.A), (c.WINDOW_CHANNELS, k, k), np.float32),
            "action_mask": spaces.Box(0, 1, (c.n_actions,), np.int8),
        })

    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._act_spaces[agent]

    def _observations(self) -> dict[str, dict[str, np.ndarray]]:
        obs = self.core.observe()
        out = {}
        for i, name in enumerate(self.core.agent_names):
            if name not in self.agents:
                continue
            item = {k: obs[k][0, i].numpy().astype(np.float32) for k in OBS_KEYS}
            item["action_mask"] = obs["action_mask"][0, i].numpy().astype(np.int8)
            out[name] = item
        return out

    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None):
        self.core.reset(seed=seed)
        self.agents = list(self.possible_agents)
        return self._observations(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() called after the episode ended; call reset() first")
        vec = np.zeros((1, self.core.A), dtype=np.int64)
        for i, name in enumerate(self.core.agent_names):
            vec[0, i] = int(actions.get(name, 0))
        res = self.core.step(vec)
        reward = float(res.reward[0])
        term, trunc = bool(res.terminated[0]), bool(res.truncated[0])
        info = {"confirmed": int(res.confirmed[0]), "defused": int(res.defused[0]),
                "entropy_drop": float(res.entropy_drop[0])}
        obs = self._observations()
        rewards = {a: reward for a in self.agents}
        terminations = {a: term for a in self.agents}
        truncations = {a: trunc for a in self.agents}
        infos = {a: dict(info) for a in self.agents}
        if term or trunc:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        return self.core.observe()["state"][0].numpy()

    def close(self) -> None:
        pass
