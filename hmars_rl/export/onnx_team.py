"""An export folder (``hmars export``) as a team the simulator's controller runs.

:class:`ExportedTeam` puts the folder's ONNX actors, run by onnxruntime, behind the interface of a
:class:`~hmars_rl.policies.team.TeamPolicy` that :class:`~hmars_rl.policies.team.TeamController`
uses (``spec``, ``cfg``, ``groups[g].region.logits``, ``groups[g].cell``), so
``make_planner("learned", env, policy=load_exported_team(FOLDER))`` plays the exported models
through the same option rules, observations and guidance as a checkpoint: what a study runs
from an export is what was exported, not the checkpoint it came from.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import onnxruntime as ort
import torch

from hmars_rl.envs.core import SearchCore
from hmars_rl.errors import ConfigError
from hmars_rl.export.onnx_export import read_manifest
from hmars_rl.policies.config import PolicyConfig
from hmars_rl.policies.team import TeamSpec


def _session(path: Path) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1  # one decision is small; a session per participant shares the cores
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


class _RegionModel:
    """A group's region model: ``logits(x, mask, structure, world)`` as the torch region policies'."""

    def __init__(self, path: Path, graph: bool, max_regions: int):
        self.session, self.graph, self.max_regions = _session(path), graph, max_regions

    def logits(self, x: torch.Tensor, mask: torch.Tensor, structure: torch.Tensor,
               world: torch.Tensor | None = None) -> torch.Tensor:
        if world is not None:
            if bool((world != world[0]).any()):
                raise ValueError("an exported team plans one map at a time; got decisions on several")
            structure = structure[int(world[0])]
        n, r = mask.shape
        if self.graph:  # the regions axis is dynamic
            feeds = {"tokens": x.float().numpy(), "adjacency": structure.float().numpy(),
                     "mask": mask.float().numpy()}
        else:  # padded to the export's max_regions: the extra rows pool nothing and are masked
            if r > self.max_regions:
                raise ConfigError(f"this map has {r} regions, more than the export's max_regions {self.max_regions}")
            pool = np.zeros((self.max_regions, structure.shape[-1]), dtype=np.float32)
            pool[:r] = structure.float().numpy()
            full = np.zeros((n, self.max_regions), dtype=np.float32)
            full[:, :r] = mask.float().numpy()
            feeds = {"images": x.float().numpy(), "pool": pool, "mask": full}
        return torch.from_numpy(self.session.run(None, feeds)[0][:, :r].copy())


class _CellModel:
    """A group's cell model: ``(window, mask) -> logits`` as the torch cell policy's."""

    def __init__(self, path: Path):
        self.session = _session(path)

    def __call__(self, window: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        out = self.session.run(None, {"window": window.float().numpy(), "mask": mask.float().numpy()})[0]
        return torch.from_numpy(out.copy())


@dataclasses.dataclass
class ExportedTeam:
    """The exported actors of every group (see the module docstring); ``folder`` is the export."""

    folder: str
    spec: TeamSpec
    cfg: PolicyConfig
    groups: dict[str, Any]

    def eval(self) -> "ExportedTeam":
        return self


def load_exported_team(folder: str | Path) -> ExportedTeam:
    """The team of export folder ``folder`` (its ``export.json`` checked against this version's schema).

    :raises ConfigError: not an export folder, another schema version, or a model file missing.
    """
    folder = Path(folder)
    manifest = read_manifest(folder)
    sizes, obs = manifest["sizes"], manifest["observations"]
    names = manifest["agent_order"]
    spec = TeamSpec(agent_groups=tuple("drones" if n.startswith("drone_") else "humans" for n in names),
                    n_actions=sizes["n_actions"], window_channels=sizes["window_channels"], window=sizes["window"],
                    image_channels=sizes["image_channels"], state_channels=SearchCore.STATE_CHANNELS,
                    global_size=sizes["global_size"], image_layout=tuple(c["name"] for c in obs["images"]),
                    window_layout=tuple(c["name"] for c in obs["window"]))
    opts = manifest["options"]
    cfg = PolicyConfig(option_timeout=opts["timeout"], region_arch=manifest["region_arch"],
                       region_patch=sizes["region_patch"], region_draws=opts["region_draws"])
    graph = manifest["region_arch"] == "graph"
    groups = {}
    for group in spec.groups:
        files = {level: folder / manifest["models"][f"{group}_{level}"]["file"] for level in ("region", "cell")}
        for path in files.values():
            if not path.is_file():
                raise ConfigError(f"{folder}: the manifest names {path.name}, which is not there")
        groups[group] = SimpleNamespace(region=_RegionModel(files["region"], graph, sizes["max_regions"]),
                                        cell=_CellModel(files["cell"]))
    return ExportedTeam(str(folder), spec, cfg, groups)
