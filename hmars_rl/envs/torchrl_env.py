"""TorchRL ``EnvBase`` face of the simulator: any batch size, agents split by group.

Keys (B = batch size, n = agents in the group):
``(group, "observation", "global"|"regional"|"window")`` (B, n, C, ., .),
``(group, "action_mask")`` (B, n, n_actions) bool, ``(group, "action")`` (B, n),
``(group, "reward")`` (B, n, 1) (the team reward, repeated), ``(group, "done"|"terminated")``
(B, n, 1), and at the root ``"state"`` (B, 7, G, G) for centralised critics plus
``"done"``, ``"terminated"``, ``"truncated"`` (B, 1). Partial resets follow TorchRL's
``"_reset"`` mask.
"""

from __future__ import annotations

from typing import Optional

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from hmars_rl.envs.core import GROUPS, SearchCore


class SearchTorchRLEnv(EnvBase):
    """The batched search task as a multi-agent TorchRL environment."""

    def __init__(self, core: SearchCore):
        super().__init__(device=core.device, batch_size=torch.Size([core.B]))
        self.core = core
        self.group_map = {g: [core.agent_names[i] for i in range(*core.group_slices[g].indices(core.A))]
                          for g in GROUPS if core.group_slices[g].stop > core.group_slices[g].start}
        self._make_specs()

    def _group_spec(self, n: int) -> Composite:
        c, B = self.core, self.core.B
        g, k = c.config.observation.global_size, c.window_size
        obs = Composite({
            "global": Unbounded((B, n, c.GLOBAL_CHANNELS, g, g)),
            "regional": Unbounded((B, n, c.REGIONAL_CHANNELS, g, g)),
            "window": Unbounded((B, n, c.WINDOW_CHANNELS, k, k)),
        }, shape=(B, n))
        return Composite({"observation": obs, "action_mask": Categorical(2, (B, n, c.n_actions), dtype=torch.bool)},
                         shape=(B, n))

    def _make_specs(self) -> None:
        c, B = self.core, self.core.B
        g = c.config.observation.global_size
        obs = {grp: self._group_spec(len(names)) for grp, names in self.group_map.items()}
        obs["state"] = Unbounded((B, c.STATE_CHANNELS, g, g))
        self.observation_spec = Composite(obs, shape=(B,))
        self.action_spec = Composite({
            grp: Composite({"action": Categorical(c.n_actions, (B, len(names)), dtype=torch.long)}, shape=(B, len(names)))
            for grp, names in self.group_map.items()
        }, shape=(B,))
        self.reward_spec = Composite({
            grp: Composite({"reward": Unbounded((B, len(names), 1))}, shape=(B, len(names)))
            for grp, names in self.group_map.items()
        }, shape=(B,))
        flag = lambda *shape: Categorical(2, shape, dtype=torch.bool)  # noqa: E731
        done = {"done": flag(B, 1), "terminated": flag(B, 1), "truncated": flag(B, 1)}
        for grp, names in self.group_map.items():
            n = len(names)
            done[grp] = Composite({"done": flag(B, n, 1), "terminated": flag(B, n, 1), "truncated": flag(B, n, 1)},
                                  shape=(B, n))
        self.done_spec = Composite(done, shape=(B,))

    def _observation_td(self) -> TensorDict:
        obs = self.core.observe()
        out = {"state": obs["state"]}
        for grp, names in self.group_map.items():
            sl, shape = self.core.group_slices[grp], (self.core.B, len(names))
            out[grp] = TensorDict({
                "observation": TensorDict({k: obs[k][:, sl] for k in ("global", "regional", "window")}, batch_size=shape),
                "action_mask": obs["action_mask"][:, sl],
            }, batch_size=shape)
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _done_entries(self, td: TensorDict, terminated: torch.Tensor, truncated: torch.Tensor) -> None:
        done = terminated | truncated
        td.set("done", done[:, None])
        td.set("terminated", terminated[:, None])
        td.set("truncated", truncated[:, None])
        for grp, names in self.group_map.items():
            n = len(names)
            for key, val in (("done", done), ("terminated", terminated), ("truncated", truncated)):
                td.set((grp, key), val[:, None, None].expand(-1, n, 1).clone())

    def _reset(self, tensordict: Optional[TensorDictBase] = None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.core.B)
        self.core.reset(mask)
        td = self._observation_td()
        zeros = torch.zeros(self.core.B, dtype=torch.bool, device=self.device)
        self._done_entries(td, zeros, zeros)
        return td

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = torch.zeros(self.core.B, self.core.A, dtype=torch.long, device=self.device)
        for grp in self.group_map:
            actions[:, self.core.group_slices[grp]] = tensordict.get((grp, "action"))
        res = self.core.step(actions)
        td = self._observation_td()
        for grp, names in self.group_map.items():
            td.set((grp, "reward"), res.reward[:, None, None].expand(-1, len(names), 1).clone())
        self._done_entries(td, res.terminated, res.truncated)
        return td

    def _set_seed(self, seed: Optional[int]) -> None:
        if seed is not None:
            self.core.seed(seed)
