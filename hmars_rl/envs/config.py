"""The simulator's config: map, hierarchy, targets, the two agent groups, defusing, reward."""

from __future__ import annotations

import dataclasses
from typing import Literal, Optional

from hmars_rl.config import check, check_probability, fld

#: The agent groups, in the simulator's agent order (drones first).
GROUPS = ("drones", "humans")


@dataclasses.dataclass
class MapConfig:
    """Which map the team searches."""

    source: Literal["procedural", "file"] = fld("procedural", "procedural: a seeded generator; file: a named or given map")
    name: Optional[str] = fld(None, "map name (e.g. Boston_0_256) or path, for source=file")
    generator: Literal["city", "random", "rooms"] = fld("city", "procedural generator")
    height: int = fld(64, "rows of a procedural map")
    width: int = fld(64, "columns of a procedural map")
    seed: int = fld(0, "seed of the procedural generator")
    params: dict = fld({}, "extra generator parameters (e.g. block_size, street_width, density)")
    cell_size_m: float = fld(3.0, "edge of one cell in metres")
    connectivity: Literal[4, 8] = fld(4, "4: N/E/S/W moves; 8: octile moves without corner cutting")
    maps_dir: Optional[str] = fld(None, "folder searched first for named maps")

    def validate(self) -> None:
        if self.source == "file":
            check(bool(self.name), "name: required when map.source is 'file'")
        check(self.height >= 2 and self.width >= 2, f"height, width: must be >= 2, got {self.height}x{self.width}")
        check(self.cell_size_m > 0, f"cell_size_m: must be positive, got {self.cell_size_m!r}")


@dataclasses.dataclass
class HierarchyConfig:
    """The METIS region hierarchy."""

    levels: int = fld(2, "levels including cells: 2 = regions -> cells, 3 = regions -> sub-regions -> cells")
    n_regions: Optional[int] = fld(None, "regions at the finest region level; null = round(N^(1/L)) branching")
    seed: int = fld(0, "METIS seed (same map + seed -> same regions)")
    cache: bool = fld(True, "cache hierarchies on disk, keyed by a hash of map and parameters")
    cache_dir: Optional[str] = fld(None, "cache folder; null = ~/.cache/hmars_rl/hierarchy")

    def validate(self) -> None:
        check(self.levels >= 2, f"levels: must be >= 2, got {self.levels}")
        check(self.n_regions is None or self.n_regions >= 1, f"n_regions: must be >= 1, got {self.n_regions}")


@dataclasses.dataclass
class TargetConfig:
    """The hidden mines and the prior belief they are drawn from."""

    n_targets: int = fld(8, "mines per episode, drawn from the prior without replacement")
    prior: Literal["uniform", "hotspot", "image"] = fld("hotspot", "prior belief over cells")
    n_hotspots: int = fld(3, "Gaussian blobs of the hotspot prior (new centres every episode)")
    hotspot_sigma: float = fld(6.0, "blob standard deviation, cells")
    hotspot_floor: float = fld(0.2, "share of prior mass spread uniformly over the map")
    prior_image: Optional[str] = fld(None, "NPY/PNG image (map-sized) for prior=image")

    def validate(self) -> None:
        check(self.n_targets >= 1, f"n_targets: must be >= 1, got {self.n_targets}")
        check(self.prior != "image" or bool(self.prior_image), "prior_image: required when targets.prior is 'image'")
        check(self.n_hotspots >= 1, f"n_hotspots: must be >= 1, got {self.n_hotspots}")
        check(self.hotspot_sigma > 0, f"hotspot_sigma: must be > 0, got {self.hotspot_sigma}")
        check(0 <= self.hotspot_floor < 1, f"hotspot_floor: must lie in [0, 1), got {self.hotspot_floor}")


@dataclasses.dataclass
class GroupConfig:
    """One agent group (drones or humans): how many, how they move, sense and act."""

    count: int = fld(2, "agents in the group")
    speed: int = fld(1, "cells moved per step in the chosen direction")
    sensor_radius: float = fld(2.0, "noisy sensor footprint radius, cells (Euclidean)")
    line_of_sight: bool = fld(False, "a footprint cell is sensed only if no obstacle lies in between")
    pd: float = fld(0.9, "detection probability: P(positive reading | mine)")
    pfa: float = fld(0.05, "false-alarm rate: P(positive reading | no mine)")
    confirm_radius: float = fld(0.0, "cells within this radius are seen for certain (mines confirmed); < 1 = own cell only if > 0")
    can_defuse: bool = fld(False, "whether the group has the defuse action")
    fly_over_obstacles: bool = fld(False, "moves ignore obstacles (drones); still bounded by the map")

    def validate(self, name: str = "") -> None:
        at = (lambda f: f"{name}.{f}") if name else (lambda f: f)
        check(self.count >= 0, f"{at('count')}: must be >= 0, got {self.count}")
        check(self.speed >= 1, f"{at('speed')}: must be >= 1, got {self.speed}")
        check(self.sensor_radius >= 0, f"{at('sensor_radius')}: must be >= 0, got {self.sensor_radius}")
        check(self.confirm_radius >= 0, f"{at('confirm_radius')}: must be >= 0, got {self.confirm_radius}")
        check_probability(self.pd, at("pd"))
        check_probability(self.pfa, at("pfa"))
        check(self.pfa <= self.pd, f"{at('pfa')}: the false-alarm rate {self.pfa} is above the detection probability "
                                   f"pd {self.pd}: a positive reading would count against a mine")


def _drones() -> GroupConfig:
    # MARS's drone sensor: 10% false positives, 1% misses.
    return GroupConfig(count=2, speed=2, sensor_radius=3.0, line_of_sight=False, pd=0.99, pfa=0.10,
                       confirm_radius=0.0, can_defuse=False, fly_over_obstacles=True)


def _humans() -> GroupConfig:
    return GroupConfig(count=2, speed=1, sensor_radius=2.0, line_of_sight=True, pd=0.9, pfa=0.05,
                       confirm_radius=1.0, can_defuse=True, fly_over_obstacles=False)


@dataclasses.dataclass
class DefuseConfig:
    """How a confirmed mine is defused."""

    mode: Literal["single", "dyadic"] = fld("dyadic", "single: one human; dyadic: two humans together (paper 4.3)")
    radius: float = fld(1.5, "a defusing human must be within this many cells of the mine")
    steps: int = fld(3, "consecutive steps of defusing needed")
    mask_idle: bool = fld(False, "make defuse legal only where it advances a mine: with enough defusers (two when "
                                 "dyadic) in range of one open mine; a lone human at a mine then waits by staying")

    def validate(self) -> None:
        check(self.radius >= 0, f"radius: must be >= 0, got {self.radius}")
        check(self.steps >= 1, f"steps: must be >= 1, got {self.steps}")

    @property
    def team_size(self) -> int:
        return 1 if self.mode == "single" else 2


@dataclasses.dataclass
class RewardConfig:
    """Weights of the shared team reward."""

    confirm: float = fld(1.0, "per newly confirmed mine")
    defuse: float = fld(5.0, "per defused mine")
    entropy: float = fld(0.05, "per nat of belief entropy removed")
    time_penalty: float = fld(0.01, "subtracted every step")


@dataclasses.dataclass
class ObservationConfig:
    """Sizes of the PMF-image observations."""

    global_size: int = fld(32, "side of the downsampled global/regional views and the critic state")
    window_radius: int = fld(5, "egocentric window is (2r+1) x (2r+1) cells")

    def validate(self) -> None:
        check(self.global_size >= 1, f"global_size: must be >= 1, got {self.global_size}")
        check(self.window_radius >= 0, f"window_radius: must be >= 0, got {self.window_radius}")


@dataclasses.dataclass
class EnvConfig:
    """The search simulator."""

    map: MapConfig = fld(MapConfig(), "the map")
    hierarchy: HierarchyConfig = fld(HierarchyConfig(), "METIS regions")
    targets: TargetConfig = fld(TargetConfig(), "mines and prior")
    drones: GroupConfig = fld(_drones(), "the robot group")
    humans: GroupConfig = fld(_humans(), "the human group")
    start: Literal["together", "random"] = fld("together", "together: all agents on one random free cell; random: each its own")
    start_cells: Optional[list[list[int]]] = fld(None, "fixed [row, col] per agent (drones first), overrides start")
    defuse: DefuseConfig = fld(DefuseConfig(), "defusing rules")
    reward: RewardConfig = fld(RewardConfig(), "team reward")
    observation: ObservationConfig = fld(ObservationConfig(), "observation sizes")
    max_steps: int = fld(300, "steps before the episode is truncated")
    seed: int = fld(0, "seed of targets, sensor noise and start cells")

    def validate(self) -> None:
        self.drones.validate("drones")
        self.humans.validate("humans")
        check(self.n_agents >= 1, "drones.count + humans.count: need at least one agent, got 0")
        check(self.max_steps >= 1, f"max_steps: must be >= 1, got {self.max_steps}")
        if self.defuse.mode == "dyadic":
            n = self.humans.count if self.humans.can_defuse else 0
            n += self.drones.count if self.drones.can_defuse else 0
            check(n >= 2, f"defuse.mode: 'dyadic' needs 2 agents that can defuse, the config has {n}")
        if self.start_cells is not None:
            check(len(self.start_cells) == self.n_agents,
                  f"start_cells: {len(self.start_cells)} cells given for {self.n_agents} agents")
            for i, cell in enumerate(self.start_cells):
                check(len(cell) == 2, f"start_cells[{i}]: expected [row, col], got {cell!r}")

    @property
    def n_agents(self) -> int:
        return self.drones.count + self.humans.count
