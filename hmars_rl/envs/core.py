"""The batched search simulator: B environments x A agents, all state as torch tensors.

One step for all environments at once: move, sense (noisy Bayes update), confirm (certain sight
within a confirm radius), defuse (single or dyadic), team reward, and ``terminated`` (every mine
defused) kept apart from ``truncated`` (time limit). Agents are ordered drones first, then
humans. Cells are addressed by their flat index ``row * W + col``; every per-cell tensor has one
extra *dummy* slot at index ``H * W`` that off-map lookups point to (never free, never a mine),
so footprints near the border need no special case.

The PettingZoo, TorchRL and planner faces (``pettingzoo_env``, ``torchrl_env``, ``view``) all wrap this one core.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from hmars_rl.envs import rules
from hmars_rl.envs.config import GROUPS, EnvConfig, GroupConfig
from hmars_rl.errors import ConfigError
from hmars_rl.world import World
from hmars_rl.world import belief as bel
from hmars_rl.world.grid import MOVES, n_moves, step_is_legal
from hmars_rl.world.maps import load_image
from hmars_rl.world.memory import CORE_BYTES_PER_CELL, ENV_BYTES_PER_CELL, check_memory


@dataclasses.dataclass(frozen=True)
class StepResult:
    """What one batched step returns; every tensor has the batch size B first."""

    reward: torch.Tensor  # (B,) team reward
    terminated: torch.Tensor  # (B,) bool: every mine defused
    truncated: torch.Tensor  # (B,) bool: time limit reached first
    confirmed: torch.Tensor  # (B,) int: mines newly confirmed this step
    defused: torch.Tensor  # (B,) int: mines newly defused this step
    entropy_drop: torch.Tensor  # (B,) nats of belief entropy removed this step


#: Above this many cells per block, avg_pool2d's own loop is the faster one.
_SLICED_BLOCK_CELLS = 16


def block_mean(images: torch.Tensor, kh: int, kw: int) -> torch.Tensor:
    """(..., H, W) -> (..., H / kh, W / kw): the mean of each kh x kw block, as ``F.avg_pool2d``.

    Small blocks are summed as kh * kw strided slices in row-major order, then divided once: on
    CPU this is 3-4 times faster than avg_pool2d on the observations' (32, C, 64, 64) images,
    and for 2 x 2 blocks it gives avg_pool2d's numbers bit for bit (tests/test_env.py)."""
    *lead, h, w = images.shape
    if kh * kw > _SLICED_BLOCK_CELLS:
        flat = images.reshape(-1, 1, h, w)
        return F.avg_pool2d(flat, (kh, kw)).view(*lead, h // kh, w // kw)
    blocks = images.reshape(*lead, h // kh, kh, w // kw, kw)
    total = blocks[..., 0, :, 0]
    for i in range(kh):
        for j in range(kw):
            if i or j:
                total = total + blocks[..., i, :, j]
    return total / (kh * kw)


def _rows(table: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``table[index]`` along the first dimension (index_select is much faster than indexing)."""
    return torch.index_select(table, 0, index.reshape(-1)).reshape(index.shape + table.shape[1:])


class _Readings:
    """The cells every agent of some groups reads in one step, laid out side by side.

    Agent a reads the cells ``footprint_offsets(radius of its group)`` around it; all agents'
    readings form one (B, R) batch, so a step senses with a handful of tensor ops. Which
    footprint cells are seen from each cell of each world (on the map, free, in line of sight)
    is precomputed per world as a (n_worlds * HW, F) table: the map is static.
    """

    def __init__(self, core: "SearchCore", radius_of: dict[str, float], with_sight: bool):
        dev, W = core.device, core.W
        self.groups = [g for g in GROUPS if g in radius_of and core.group_count[g] > 0]
        agent, off, pd, pfa, self.tables = [], [], [], [], {}
        for g in self.groups:
            cfg = core.group_cfg[g]
            offs = bel.footprint_offsets(radius_of[g])
            for a in range(*core.group_slices[g].indices(core.A)):
                agent += [a] * len(offs)
                off += (offs[:, 0] * W + offs[:, 1]).tolist()
                pd += [cfg.pd] * len(offs)
                pfa += [cfg.pfa] * len(offs)
            tables = []
            for w in core.worlds:
                rows, cols = np.divmod(np.arange(core.HW), W)
                tables.append(bel.footprint_visibility(w.grid.free, rows, cols, radius_of[g],
                                                       cfg.line_of_sight and with_sight))
            self.tables[g] = torch.from_numpy(np.concatenate(tables)).to(dev)
        self.agent = torch.tensor(agent, dtype=torch.long, device=dev)
        self.offset = torch.tensor(off, dtype=torch.long, device=dev)
        self.pd = torch.tensor(pd, dtype=torch.float32, device=dev)
        self.pfa = torch.tensor(pfa, dtype=torch.float32, device=dev)
        llr = [(bel.reading_log_odds(np.array(True), a, b), bel.reading_log_odds(np.array(False), a, b))
               for a, b in zip(pd, pfa)]
        # A perfect sensor (pd or pfa at 0 or 1) gives infinite evidence; the simulator caps it
        # so that its update stays the lean finite-evidence kernel (bel.update_odds).
        cap = 2 * bel.NOISY_LOGIT_LIMIT
        self.llr_pos = torch.tensor([float(x) for x, _ in llr], dtype=torch.float32, device=dev).nan_to_num(0.0).clamp(-cap, cap)
        self.llr_neg = torch.tensor([float(y) for _, y in llr], dtype=torch.float32, device=dev).nan_to_num(0.0).clamp(-cap, cap)

    def cells(self, core: "SearchCore", pos_flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Flat cells (B, R) read this step (unseen ones point to the dummy slot), the seen mask
        and the cells' indices into the flattened (B * (HW + 1)) per-cell tables."""
        base = core.world_base[:, None]
        parts = [_rows(self.tables[g], base + pos_flat[:, core.group_slices[g]]).reshape(core.B, -1)
                 for g in self.groups]
        seen = parts[0] if len(parts) == 1 else torch.cat(parts, 1)
        flat = torch.index_select(pos_flat, 1, self.agent).add_(self.offset)
        flat = torch.where(seen, flat, core.dummy_slot)
        return flat, seen, flat + core.row_base


class SearchCore:
    """The batched simulator.

    :param config: the validated environment config.
    :param worlds: one world (shared by all environments) or a pool, one drawn per reset;
        all of the same height and width.
    :param batch_size: number of environments B.
    """

    #: The channels of the region policy's images, ``global`` then ``regional`` (see :meth:`observe`);
    #: saved with checkpoints, so that a team trained on another layout is refused.
    IMAGE_LAYOUT = ("belief", "obstacles", "drones", "humans", "self",
                    "region_expected_mines", "region_information", "mates_goals", "self")
    #: The channels of the cell policy's window (see :meth:`observe`); saved with checkpoints too.
    WINDOW_LAYOUT = ("belief", "blocked", "searched", "teammates", "goal_region", "goal_progress",
                     "mate_progress")
    #: Channels of each observation (see :meth:`observe`); the faces' specs read these.
    GLOBAL_CHANNELS, REGIONAL_CHANNELS, WINDOW_CHANNELS, STATE_CHANNELS = 5, 4, len(WINDOW_LAYOUT), 7

    def __init__(self, config: EnvConfig, worlds: Sequence[World], batch_size: int = 1,
                 device: str | torch.device = "cpu"):
        if batch_size < 1:
            raise ConfigError(f"batch_size: must be >= 1, got {batch_size}")
        if not worlds:
            raise ConfigError("worlds: need at least one world")
        shapes = {w.grid.shape for w in worlds}
        if len(shapes) != 1:
            raise ConfigError(f"worlds: all maps of a batch must have one shape, got {sorted(shapes)}")
        (h, w), = shapes
        check_memory(f"{batch_size} simulator(s) on {len(worlds)} {h}x{w} map(s)",
                     h * w * (len(worlds) * CORE_BYTES_PER_CELL + batch_size * ENV_BYTES_PER_CELL))
        self.config = config
        self.worlds = list(worlds)
        self.B = batch_size
        self.device = torch.device(device)
        self.H, self.W = worlds[0].grid.shape
        self.HW = self.H * self.W
        self.connectivity = config.map.connectivity
        self.n_moves = n_moves(self.connectivity)
        self.defuse_action = self.n_moves  # the last action index
        self.n_actions = self.n_moves + 1
        self.group_cfg: dict[str, GroupConfig] = {"drones": config.drones, "humans": config.humans}
        self.group_count = {"drones": config.drones.count, "humans": config.humans.count}
        nd, nh = config.drones.count, config.humans.count
        self.group_slices = {"drones": slice(0, nd), "humans": slice(nd, nd + nh)}
        self.agent_names = [f"drone_{i}" for i in range(nd)] + [f"human_{i}" for i in range(nh)]
        self.agent_group = ["drones"] * nd + ["humans"] * nh
        self.A = len(self.agent_names)
        self._build_static()
        self._alloc_state()
        self.torch_rng = torch.Generator(device=self.device)
        self.seed(config.seed)
        #: Whether :meth:`set_goals` checks the region ids' range. On by default on the CPU; on
        #: a GPU the check reads the ids back to the host (a sync every step), so it is off
        #: there unless set (a debugging aid).
        self.check_goals = self.device.type == "cpu"

    # ------------------------------------------------------------------ static tables

    def _build_static(self) -> None:
        dev = self.device
        per_agent = [self.group_cfg[g] for g in self.agent_group]
        self.speed = torch.tensor([g.speed for g in per_agent], device=dev)
        self.max_speed = max(g.speed for g in per_agent)
        self.fly = torch.tensor([g.fly_over_obstacles for g in per_agent], device=dev)
        self.can_defuse = torch.tensor([g.can_defuse for g in per_agent], device=dev)
        self.is_drone = torch.tensor([g == "drones" for g in self.agent_group], device=dev)
        # (A, A) float: 1 where agents i != j belong to the same group (see mates_goals).
        same = self.is_drone[:, None] == self.is_drone[None, :]
        self.mates = (same & ~torch.eye(len(self.agent_group), dtype=torch.bool, device=dev)).float()
        self.mate_lists = [torch.nonzero(row).view(-1).tolist() for row in self.mates.cpu()]
        self.move_delta = torch.as_tensor(MOVES[: self.n_moves].copy(), device=dev)
        r = self.config.observation.window_radius
        dr, dc = torch.meshgrid(torch.arange(-r, r + 1, device=dev), torch.arange(-r, r + 1, device=dev), indexing="ij")
        self.window_offsets = torch.stack([dr.reshape(-1), dc.reshape(-1)], 1)
        free, region, nreg, moves = [], [], [], []
        rows, cols = np.divmod(np.arange(self.HW), self.W)
        open_sky = np.ones((self.H, self.W), dtype=bool)
        for w in self.worlds:
            f = np.zeros(self.HW + 1, dtype=bool)
            f[: self.HW] = w.grid.free.reshape(-1)
            free.append(torch.from_numpy(f))
            reg = torch.full((self.HW + 1,), -1, dtype=torch.long)
            reg[: self.HW][torch.from_numpy(f[: self.HW])] = torch.from_numpy(w.finest.region_of_cell.astype(np.int64))
            region.append(reg)
            nreg.append(w.finest.n_regions)
            # Legal moves from every cell, walking and flying (grid.step_is_legal is the rule).
            walk = np.stack([step_is_legal(w.grid.free, rows, cols, m) for m in range(self.n_moves)], 1)
            fly = np.stack([step_is_legal(open_sky, rows, cols, m) for m in range(self.n_moves)], 1)
            walk[:, 0] = fly[:, 0] = True  # staying is always allowed
            moves.append(torch.from_numpy(np.stack([walk, fly])))
        self.world_free = torch.stack(free).to(dev)
        self.world_region = torch.stack(region).to(dev)
        self.world_n_regions = torch.tensor(nreg, device=dev)
        self.world_moves = torch.stack(moves).to(dev)  # (n_worlds, 2, HW, n_moves)
        self.max_regions = int(max(nreg))
        # Cells per finest region of each world (padding regions count 1, they hold nothing).
        self.world_region_size = torch.stack([
            torch.bincount(reg[reg >= 0], minlength=self.max_regions).clamp_min(1).float() for reg in region]).to(dev)
        self.sensing = _Readings(self, {g: c.sensor_radius for g, c in self.group_cfg.items()}, with_sight=True)
        confirm = {g: c.confirm_radius for g, c in self.group_cfg.items()
                   if c.confirm_radius > 0 and self.group_count[g] > 0}
        self.confirming = _Readings(self, confirm, with_sight=True) if confirm else None
        self._goal_dist: Optional[torch.Tensor] = None
        self._region_images: Optional[torch.Tensor] = None
        self._block_slot_table: torch.Tensor | None = None
        self._obstacles_pooled: torch.Tensor | None = None
        self._fixed_prior_table: torch.Tensor | None = None

    def goal_distance_table(self) -> torch.Tensor:
        """(n_worlds * max_regions + 1, HW + 1) path distance of every cell to each finest region.

        Row ``world * max_regions + region``; the last row (no goal) and obstacles, the dummy
        slot and padding regions are ``inf``. Built on first use from each world's
        :attr:`~hmars_rl.world.World.region_distances` (computed once per world: about 0.1 s for
        a 64x64 map, 2 s for a 256x256 one).
        """
        if self._goal_dist is None:
            check_memory(f"the goal-distance table of {len(self.worlds)} {self.H}x{self.W} map(s)",
                         len(self.worlds) * self.max_regions * self.HW * 4)
            table = np.full((len(self.worlds) * self.max_regions + 1, self.HW + 1), np.inf, dtype=np.float32)
            for wi, w in enumerate(self.worlds):
                flat = w.grid.cells[:, 0] * self.W + w.grid.cells[:, 1]
                rows = wi * self.max_regions + np.arange(w.finest.n_regions)
                table[rows[:, None], flat[None, :]] = w.region_distances
            self._goal_dist = torch.from_numpy(table).to(self.device)
        return self._goal_dist

    def _alloc_state(self) -> None:
        B, A, M, dev = self.B, self.A, self.config.targets.n_targets, self.device
        self.world_of_env = torch.zeros(B, dtype=torch.long, device=dev)
        self.world_base = torch.zeros(B, dtype=torch.long, device=dev)  # world_of_env * HW
        self.free = self.world_free[self.world_of_env].clone()
        self.region = self.world_region[self.world_of_env].clone()
        self.region_slot = self._region_slots(self.region)
        self.belief = torch.zeros(B, self.HW + 1, device=dev)
        self.searched = torch.zeros(B, self.HW + 1, dtype=torch.bool, device=dev)
        self.target = torch.zeros(B, self.HW + 1, dtype=torch.bool, device=dev)
        self.pos = torch.zeros(B, A, 2, dtype=torch.long, device=dev)
        self.mine_cell = torch.zeros(B, M, dtype=torch.long, device=dev)
        self.mine_confirmed = torch.zeros(B, M, dtype=torch.bool, device=dev)
        self.mine_defused = torch.zeros(B, M, dtype=torch.bool, device=dev)
        self.mine_progress = torch.zeros(B, M, dtype=torch.long, device=dev)
        self.goal_region = torch.full((B, A), -1, dtype=torch.long, device=dev)
        self.t = torch.zeros(B, dtype=torch.long, device=dev)
        self.last_action = torch.zeros(B, A, dtype=torch.long, device=dev)
        # Scratch per cell: evidence sums and first-copy marks; only cells written this step are read.
        self._evidence = torch.zeros(B, self.HW + 1, device=dev)
        self._scratch = torch.zeros(B, self.HW + 1, device=dev)
        self._order = torch.zeros(B, 0, device=dev)
        self._mask: Optional[torch.Tensor] = None
        # Flat views of the per-cell tables: the step reads and writes them through one index
        # into the (B * (HW + 1)) memory (index_select is several times faster than gather).
        self.row_base = torch.arange(B, device=dev)[:, None] * (self.HW + 1)
        self.dummy_slot = torch.tensor(self.HW, device=dev)
        # The drones' information per cell (region_information's input), refreshed lazily
        # where the belief changed since (``_touched``: flat indices), or wholly (``None``).
        self._info: torch.Tensor | None = None
        self._touched: list[torch.Tensor] = []
        self._touched_n = 0

    # ------------------------------------------------------------------ save / restore

    _STATE = ("world_of_env", "world_base", "free", "region", "region_slot", "belief", "searched", "target", "pos",
              "mine_cell", "mine_confirmed", "mine_defused", "mine_progress", "goal_region", "t", "last_action")

    def state_dict(self) -> dict:
        """Everything a resumed run needs to continue these episodes bit for bit (tensors and RNG states)."""
        out = {k: getattr(self, k).clone() for k in self._STATE}
        out["torch_rng"] = self.torch_rng.get_state()
        out["np_rng"] = self.np_rng.bit_generator.state
        return out

    def load_state_dict(self, state: dict) -> None:
        for k in self._STATE:
            if getattr(self, k).shape != state[k].shape:
                raise ValueError(f"simulator state {k}: saved shape {tuple(state[k].shape)}, "
                                 f"this simulator has {tuple(getattr(self, k).shape)}")
            getattr(self, k).copy_(state[k])
        self.torch_rng.set_state(state["torch_rng"])
        self.np_rng.bit_generator.state = state["np_rng"]
        self._mask = None
        self._info = None

    # ------------------------------------------------------------------ helpers

    def seed(self, seed: int) -> None:
        """Reseed every random stream of the simulator (no global RNG is used)."""
        self.torch_rng.manual_seed(int(seed))
        self.np_rng = np.random.default_rng(int(seed))

    def flat(self, cells: torch.Tensor) -> torch.Tensor:
        """Flat indices of (..., 2) cells; cells off the map point to the dummy slot."""
        r, c = cells[..., 0], cells[..., 1]
        inside = (r >= 0) & (r < self.H) & (c >= 0) & (c < self.W)
        return torch.where(inside, r * self.W + c, torch.full_like(r, self.HW))

    def set_goals(self, goals: torch.Tensor) -> None:
        """The controller's input: each agent's goal region, ``(B, A)`` region ids of its env's
        world, -1 for none. The window's goal channels and the regional ``mates_goals`` read it;
        the simulator itself only clears it on reset.

        :raises ValueError: a wrong shape, or a region id outside ``[-1, max_regions)`` (where :attr:`check_goals`).
        """
        if tuple(goals.shape) != tuple(self.goal_region.shape):
            raise ValueError(f"set_goals: goals of shape {tuple(goals.shape)}, the core has {tuple(self.goal_region.shape)} (B, A)")
        if self.check_goals and bool(((goals < -1) | (goals >= self.max_regions)).any()):
            raise ValueError(f"set_goals: region ids must lie in [-1, {self.max_regions}), got {goals.min().item()}..{goals.max().item()}")
        self.goal_region.copy_(goals)

    def pos_flat(self) -> torch.Tensor:
        """(B, A) flat cell of every agent."""
        return self.pos[..., 0] * self.W + self.pos[..., 1]

    def lookup(self, table: torch.Tensor, flat: torch.Tensor) -> torch.Tensor:
        """table[b, flat[b, ...]] for a (B, HW + 1) table and a (B, ...) index."""
        return torch.gather(table, 1, flat.reshape(self.B, -1)).reshape(flat.shape)

    def _move_table_rows(self, pos: Optional[torch.Tensor] = None, world: Optional[torch.Tensor] = None) -> torch.Tensor:
        """(N, A) row of every agent in the flattened (world, walk/fly, cell) move table (default:
        the agents of every environment where they stand)."""
        pos = self.pos if pos is None else pos
        world = self.world_of_env if world is None else world
        kind = self.fly.long()[None, :]
        return (world[:, None] * 2 + kind) * self.HW + pos[..., 0] * self.W + pos[..., 1]

    # ------------------------------------------------------------------ reset

    def reset(self, mask: Optional[torch.Tensor] = None, seed: Optional[int] = None) -> None:
        """Start new episodes in the environments where ``mask`` is True (all when None)."""
        if seed is not None:
            self.seed(seed)
        idx = torch.arange(self.B, device=self.device) if mask is None else torch.nonzero(mask.reshape(-1)).reshape(-1)
        if idx.numel() == 0:
            return
        n = idx.numel()
        if len(self.worlds) > 1:
            self.world_of_env[idx] = torch.randint(len(self.worlds), (n,), generator=self.torch_rng, device=self.device)
            self.world_base[idx] = self.world_of_env[idx] * self.HW
            # With one world the per-env maps never change: no copy on reset.
            self.free[idx] = self.world_free[self.world_of_env[idx]]
            self.region[idx] = self.world_region[self.world_of_env[idx]]
            self.region_slot[idx] = self._region_slots(self.region[idx])
        if self.config.targets.prior == "hotspot":  # new hotspots every episode, drawn on the CPU
            prior = torch.stack([self._prior(int(w)) for w in self.world_of_env[idx].tolist()])
        else:
            prior = torch.index_select(self._fixed_priors(), 0, self.world_of_env[idx])
        self.belief[idx] = 0
        self.belief[idx, : self.HW] = prior
        self._touch_rows(idx)
        # Mines: n_targets distinct cells drawn with weights = prior (so the prior is the belief).
        self.mine_cell[idx] = torch.multinomial(prior, self.config.targets.n_targets, replacement=False, generator=self.torch_rng)
        self.target[idx] = False
        rows = idx[:, None].expand_as(self.mine_cell[idx])
        self.target[rows, self.mine_cell[idx]] = True
        self.mine_confirmed[idx] = False
        self.mine_defused[idx] = False
        self.mine_progress[idx] = 0
        self.searched[idx] = False
        self.goal_region[idx] = -1
        self.t[idx] = 0
        self.last_action[idx] = 0
        self.pos[idx] = self._start_positions(idx)
        self._mask = None  # positions changed: the cached action mask is stale

    def _fixed_priors(self) -> torch.Tensor:
        """(n_worlds, HW) each world's prior where it is the same every episode (uniform, image),
        built once: a reset of many environments on a GPU then copies on the device."""
        if self._fixed_prior_table is None:
            self._fixed_prior_table = torch.stack([self._prior(w) for w in range(len(self.worlds))])
        return self._fixed_prior_table

    def _prior(self, world: int) -> torch.Tensor:
        cfg, free = self.config.targets, self.worlds[world].grid.free
        if cfg.prior == "hotspot":
            p = bel.hotspot_prior(free, cfg.n_targets, n_hotspots=cfg.n_hotspots, sigma=cfg.hotspot_sigma,
                                  floor=cfg.hotspot_floor, rng=self.np_rng)
        elif cfg.prior == "uniform":
            p = bel.uniform_prior(free, cfg.n_targets)
        else:
            p = bel.image_prior(free, self._prior_image(), cfg.n_targets)
        return torch.as_tensor(p.reshape(-1), dtype=torch.float32, device=self.device)

    def _prior_image(self) -> np.ndarray:
        if not hasattr(self, "_prior_image_cache"):
            from pathlib import Path

            path = Path(self.config.targets.prior_image)
            if not path.is_file():
                raise ConfigError(f"targets.prior_image: file not found: {path}")
            img = np.load(path) if path.suffix == ".npy" else (~load_image(path)).astype(float)
            self._prior_image_cache = np.asarray(img, dtype=np.float64)
        return self._prior_image_cache

    def _start_positions(self, idx: torch.Tensor) -> torch.Tensor:
        n = idx.numel()
        if self.config.start_cells is not None:
            return torch.tensor(self.config.start_cells, device=self.device).expand(n, self.A, 2).clone()
        # Uniform over free cells of each env's map, via a multinomial over the free mask.
        weights = self.free[idx, : self.HW].float()
        k = 1 if self.config.start == "together" else self.A
        cells = torch.multinomial(weights, k, replacement=True, generator=self.torch_rng)
        cells = cells.expand(n, self.A) if k == 1 else cells
        return torch.stack([cells // self.W, cells % self.W], -1)

    # ------------------------------------------------------------------ step

    def action_mask(self) -> torch.Tensor:
        """(B, A, n_actions) bool: legal moves (first sub-step), stay, and defuse where possible."""
        if self._mask is None:
            moves = _rows(self.world_moves.view(-1, self.n_moves), self._move_table_rows())
            # Under mask_idle only mines with a full team in range can advance.
            defusable = self._defusable(respect_idle_mask=self.config.defuse.mask_idle)
            self._mask = torch.cat([moves, defusable.any(-1, keepdim=True)], -1)
        return self._mask

    def _defusable(self, respect_idle_mask: bool = False) -> torch.Tensor:
        """(B, A, M) whether agent a could work on mine m now (ability, mine state, range;
        :func:`hmars_rl.envs.rules.defusable`)."""
        d = self.config.defuse
        return rules.defusable(self.pos[..., 0], self.pos[..., 1], self.mine_cell // self.W, self.mine_cell % self.W,
                               self.mine_confirmed & ~self.mine_defused, self.can_defuse, d.radius,
                               team_size=d.team_size, respect_idle_mask=respect_idle_mask)

    def step(self, actions: torch.Tensor) -> StepResult:
        """Advance every environment by one step; ``actions`` is (B, A) long.

        Illegal actions (masked or out of range) are executed as "stay". Environments whose
        episode has ended keep stepping until reset; callers reset them.
        """
        actions = torch.as_tensor(actions, device=self.device).long().reshape(self.B, self.A)
        in_range = (actions >= 0) & (actions < self.n_actions)
        safe = actions * in_range
        ok = in_range & torch.gather(self.action_mask(), 2, safe[..., None])[..., 0]
        actions = safe * ok
        self.last_action.copy_(actions)
        self._move(actions)
        pos_flat = self.pos_flat()
        entropy_drop = self._sense(*self.sensing.cells(self, pos_flat))
        newly_confirmed = torch.zeros(self.B, dtype=torch.long, device=self.device)
        if self.confirming is not None:
            confirm_drop, newly_confirmed = self._confirm(*self.confirming.cells(self, pos_flat))
            entropy_drop = entropy_drop + confirm_drop
        newly_defused = self._defuse(actions)
        self.t += 1
        self._mask = None
        rw = self.config.reward
        reward = (rw.confirm * newly_confirmed + rw.defuse * newly_defused + rw.entropy * entropy_drop
                  - rw.time_penalty)
        terminated = self.mine_defused.all(1)
        truncated = (self.t >= self.config.max_steps) & ~terminated
        return StepResult(reward.float(), terminated, truncated, newly_confirmed, newly_defused, entropy_drop)

    def _move(self, actions: torch.Tensor) -> None:
        move = torch.where(actions < self.n_moves, actions, torch.zeros_like(actions))
        # In place: planner views share this memory.
        self.pos.copy_(self._advance(self.pos, self.world_of_env, move))

    def _advance(self, pos: torch.Tensor, world: torch.Tensor, move: torch.Tensor) -> torch.Tensor:
        """(N, A, 2) the cells that move indices ``move`` (N, A) take agents at ``pos`` (N, A, 2) on
        worlds ``world`` (N,) to: ``speed`` sub-steps each, stopping where a sub-step is illegal."""
        table = self.world_moves.view(-1)
        delta = _rows(self.move_delta, move)
        moving = move != 0
        for sub in range(self.max_speed):
            legal = torch.take(table, self._move_table_rows(pos, world) * self.n_moves + move)
            go = (self.speed > sub)[None, :] & legal & moving
            pos = pos + delta * go[..., None]
        return pos

    def destinations(self, env: int = 0) -> torch.Tensor:
        """(A, n_moves, 2) the cell each move action (0 = stay) would take each agent of environment
        ``env`` to in the next step, by the rule :meth:`step` moves with: how a client that moves
        the humans itself is checked against the simulator's rules."""
        n = self.n_moves
        pos = self.pos[env].expand(n, self.A, 2)
        move = torch.arange(n, device=self.device)[:, None].expand(n, self.A)
        world = self.world_of_env[env].expand(n)
        return self._advance(pos, world, move).permute(1, 0, 2)

    def _read(self, table: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """``table[b, cell]`` of a (B, HW + 1) table at flat indices ``idx`` (:meth:`_Readings.cells`)."""
        return torch.index_select(table.view(-1), 0, idx.view(-1)).view(idx.shape)

    def _write(self, table: torch.Tensor, idx: torch.Tensor, values: torch.Tensor) -> None:
        """``table[b, cell] = values`` at flat indices ``idx``; of repeated cells the last copy wins."""
        table.view(-1).scatter_(0, idx.view(-1), values.reshape(-1))

    def _touch(self, idx: torch.Tensor) -> None:
        """Note that the belief changed at flat indices ``idx``: the per-cell caches refresh there."""
        if self._info is None:
            return
        self._touched.append(idx.reshape(-1))
        self._touched_n += idx.numel()
        if self._touched_n > self._info.numel() // 4:  # cheaper to recompute all at once
            self._info = None

    def _touch_rows(self, envs: torch.Tensor) -> None:
        if self._info is not None:
            cells = torch.arange(self.HW + 1, device=self.device)
            self._touch(self.row_base[envs] + cells)

    def _first_copies(self, idx: torch.Tensor) -> torch.Tensor:
        """(B, R) True on one copy of every distinct cell of ``idx`` (for per-cell sums)."""
        order = self._arange_like(idx)
        self._write(self._scratch, idx, order)
        return self._read(self._scratch, idx) == order

    def _arange_like(self, flat: torch.Tensor) -> torch.Tensor:
        n = flat.shape[1]
        if self._order.shape[1] < n:
            self._order = torch.arange(n, device=self.device, dtype=torch.float32).expand(self.B, n).contiguous()
        return self._order[:, :n]

    def _sense(self, flat: torch.Tensor, seen: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """Noisy readings of every agent's footprint, fused by adding log-likelihood ratios;
        returns the (B,) entropy removed.

        Summing the evidence per cell makes overlapping footprints exact (independent readings
        multiply their likelihoods) in one batched update. Unseen cells point to the dummy slot,
        whose values are never read back.
        """
        rd = self.sensing
        p = self._read(self.belief, idx)
        mine = self._read(self.target, idx)
        u = torch.rand(flat.shape, generator=self.torch_rng, device=self.device)
        llr = torch.where(u < torch.where(mine, rd.pd, rd.pfa), rd.llr_pos, rd.llr_neg)
        # Each touched cell receives exactly this step's summed evidence, in reading order.
        evidence = self._evidence.view(-1)
        evidence.scatter_(0, idx.view(-1), 0.0)
        evidence.scatter_add_(0, idx.view(-1), llr.view(-1))
        p_new = bel.update_odds(p, self._read(self._evidence, idx))
        self._write(self.belief, idx, p_new)
        self._write(self.searched, idx, seen)
        self.searched[:, self.HW] = False
        self._touch(idx)
        once = self._first_copies(idx) & seen
        return ((bel.binary_entropy(p) - bel.binary_entropy(p_new)) * once).sum(1)

    def _confirm(self, flat: torch.Tensor, seen: torch.Tensor, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Certain sight within the confirm radius: p -> 1 on mines, 0 elsewhere.

        Returns the (B,) entropy removed (a certain cell has none left) and the (B,) count of
        newly confirmed mines.
        """
        p = self._read(self.belief, idx)
        truth = self._read(self.target, idx)
        self._write(self.belief, idx, truth.float())
        self.belief[:, self.HW] = 0
        self._touch(idx)
        drop = (bel.binary_entropy(p) * (self._first_copies(idx) & seen)).sum(1)
        # Unseen readings point to the dummy slot, which holds no mine.
        hit = (self.mine_cell[:, :, None] == flat[:, None, :]).any(-1)
        new = hit & ~self.mine_confirmed & ~self.mine_defused
        self.mine_confirmed |= new
        return drop, new.sum(1)

    def _defuse(self, actions: torch.Tensor) -> torch.Tensor:
        working = self._defusable() & (actions == self.defuse_action)[:, :, None]
        enough = rules.mine_advances(working, self.config.defuse.team_size)
        open_mine = self.mine_confirmed & ~self.mine_defused
        self.mine_progress.copy_(torch.where(open_mine & enough, self.mine_progress + 1, torch.zeros_like(self.mine_progress)))
        done = open_mine & (self.mine_progress >= self.config.defuse.steps)
        self.mine_defused |= done
        cells = torch.where(done, self.mine_cell, torch.full_like(self.mine_cell, self.HW))
        self.belief.scatter_(1, cells, torch.zeros_like(cells, dtype=self.belief.dtype))
        self.target.scatter_(1, cells, torch.zeros_like(cells, dtype=torch.bool))
        self.target[:, self.HW] = False
        self._touch(cells + self.row_base)
        return done.sum(1)

    # ------------------------------------------------------------------ observations

    def grid_view(self, table: torch.Tensor) -> torch.Tensor:
        """A (B, HW + 1) table as (B, H, W) images (a view, no copy)."""
        return table[:, : self.HW].view(self.B, self.H, self.W)

    def _pool_blocks(self) -> Optional[tuple[int, int]]:
        """The (rows, cols) of the blocks the map pools into, or None where G does not divide it."""
        g = self.config.observation.global_size
        return (self.H // g, self.W // g) if self.H % g == 0 and self.W % g == 0 else None

    def _pool(self, images: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, C, G, G) block averages (adaptive pooling where G does not divide)."""
        blocks = self._pool_blocks()
        if blocks:  # the same numbers, several times faster
            return block_mean(images, *blocks)
        g = self.config.observation.global_size
        return F.adaptive_avg_pool2d(images, (g, g))

    def _small_blocks(self) -> tuple[int, int] | None:
        """:meth:`_pool_blocks` where :func:`block_mean` sums strided slices (at most
        ``_SLICED_BLOCK_CELLS`` cells a block): there a pooled 0/1 image is its block counts
        divided once, so counts computed another way give its numbers bit for bit."""
        blocks = self._pool_blocks()
        return blocks if blocks and blocks[0] * blocks[1] <= _SLICED_BLOCK_CELLS else None

    def _count_blocks(self) -> tuple[int, int] | None:
        """:meth:`_pool_blocks` where a pooled 0/1 image is exactly its block counts divided once:
        :func:`block_mean`'s blocks (``total / (kh * kw)``), or blocks of a power-of-two number of
        cells (avg_pool2d's division by it is exact however it is done); at most 255 cells (a byte)."""
        blocks = self._pool_blocks()
        if blocks is None:
            return None
        n = blocks[0] * blocks[1]
        return blocks if (n <= _SLICED_BLOCK_CELLS or n & (n - 1) == 0) and n <= 255 else None

    def _pool_mask(self, mask: torch.Tensor) -> torch.Tensor:
        """(B, H, W) bool -> (B, G, G): :meth:`_pool` of the mask as a float image."""
        blocks = self._count_blocks()
        if blocks is None:
            return self._pool(mask.float()[:, None])[:, 0]
        (kh, kw), g = blocks, self.config.observation.global_size
        # Strided byte slices add several times faster than a float pool or a reduction.
        cells = mask.view(torch.uint8).reshape(mask.shape[0], g, kh, g, kw)
        counts = cells[:, :, 0, :, 0].clone()
        for i in range(kh):
            for j in range(kw):
                if i or j:
                    counts += cells[:, :, i, :, j]
        return counts.float() / (kh * kw)

    def _agent_maps(self, which: torch.Tensor) -> torch.Tensor:
        """(B, G, G) count of the agents selected by ``which`` (A,) on the pooled grid."""
        g = self.config.observation.global_size
        out = torch.zeros(self.B, g * g, device=self.device)
        out.scatter_add_(1, self._pixel_of(self.pos), which[None, :].float().expand(self.B, -1).contiguous())
        return out.view(self.B, g, g)

    def _region_slots(self, region: torch.Tensor) -> torch.Tensor:
        """Region ids with obstacles (and the dummy slot) sent to one overflow slot, max_regions."""
        return torch.where(region >= 0, region, torch.full_like(region, self.max_regions))

    def region_expected_targets(self, envs: Optional[torch.Tensor] = None) -> torch.Tensor:
        """(B, max_regions) expected mines per finest region: the sum of p over its cells (the rows
        of environments ``envs`` only, when given)."""
        return self._region_sums(self._env_rows(self.belief, envs), envs)

    def _env_rows(self, table: torch.Tensor, envs: Optional[torch.Tensor]) -> torch.Tensor:
        return table if envs is None else table[envs]

    def _region_sums(self, per_cell: torch.Tensor, envs: Optional[torch.Tensor] = None) -> torch.Tensor:
        """(B or E, max_regions) sums over each finest region of a (B or E, HW + 1) per-cell table."""
        out = torch.zeros(per_cell.shape[0], self.max_regions + 1, device=self.device)
        out.scatter_add_(1, self._env_rows(self.region_slot, envs), per_cell)
        return out[:, : self.max_regions]

    def region_information(self, envs: Optional[torch.Tensor] = None) -> torch.Tensor:
        """(B, max_regions) the drones' region objective: the expected entropy reduction of one drone
        reading, summed over each region's cells, in bits (H-MARS's phase 2 for drones, ``M_R``);
        the rows of environments ``envs`` only, when given."""
        return self._region_sums(self._env_rows(self._cell_information(), envs), envs)

    def _information_bits(self, belief: torch.Tensor) -> torch.Tensor:
        d = self.config.drones
        # Bits, not the nats of rules.cell_information: this is an input channel of the trained
        # region policy (the shipped checkpoint learned on bits), so its scale stays. Converted
        # per cell, before the region sums, so that the numbers stay those it was trained on.
        return rules.cell_information(belief, d.pd, d.pfa) / math.log(2.0)

    def _cell_information(self) -> torch.Tensor:
        """(B, HW + 1) :meth:`_information_bits` of the belief, recomputed only where the belief
        changed since the last call (about 126 cells per env and step instead of all: the
        formula is elementwise, so a cell's number does not depend on which others are computed)."""
        if self._info is None:
            self._info = self._information_bits(self.belief)
        elif self._touched:
            idx = torch.cat(self._touched) if len(self._touched) > 1 else self._touched[0]
            self._info.view(-1).scatter_(0, idx, self._information_bits(torch.index_select(self.belief.view(-1), 0, idx)))
        self._touched, self._touched_n = [], 0
        return self._info

    def mates_goals(self) -> torch.Tensor:
        """(B, A, G, G) per agent, the pooled number of *other* agents of its group whose goal region
        (``goal_region``, -1: none) holds each cell: what its teammates are heading for.

        The teacher plans the agents of a group in turn and claims each one's region from the next,
        so a region choice depends on the mates' goals; the region policy sees them here.
        """
        B, A = self.B, self.A
        goal = self.goal_region
        if not self._pool_blocks():
            region = self.region[:, : self.HW]
            heading = ((region[:, None, :] == goal[:, :, None]) & (goal[:, :, None] >= 0)).float()  # (B, A, HW)
            pooled = self._pool(heading.view(B, A, self.H, self.W))
            return torch.einsum("ij,bjgh->bigh", self.mates, pooled)
        images = self.region_images()
        slot = torch.where(goal >= 0, goal, torch.full_like(goal, self.max_regions))
        rows = self.world_of_env[:, None] * images.shape[1] + slot
        pooled = torch.index_select(images.view(-1, images.shape[2] * images.shape[3]), 0, rows.view(-1))
        pooled = pooled.view(B, A, *images.shape[2:])
        # The mates' images added in agent order (for up to two mates any order gives the same numbers).
        out = torch.zeros_like(pooled)
        for i, mates in enumerate(self.mate_lists):
            for j in mates:
                out[:, i] += pooled[:, j]
        return out

    def region_images(self) -> torch.Tensor:
        """(n_worlds, max_regions + 1, G, G): each finest region's cells pooled as :meth:`_pool`
        pools a 0/1 image of them (the last slot, no region, is zero), for G dividing the map.

        Built on first use by counting each region's cells per block: the counts are exact, so
        one division gives the pooled indicator's numbers bit for bit, at a fraction of the
        cost of pooling a (B, A, H, W) indicator at every step."""
        if self._region_images is None:
            g = self.config.observation.global_size
            kh, kw = self._pool_blocks()
            rows = torch.arange(self.HW, device=self.device) // self.W
            cols = torch.arange(self.HW, device=self.device) % self.W
            block = (rows // kh) * g + cols // kw
            counts = torch.zeros(len(self.worlds), (self.max_regions + 1) * g * g, device=self.device)
            slots = self._region_slots(self.world_region[:, : self.HW])  # obstacles to the last slot
            counts.scatter_add_(1, slots * g * g + block[None], torch.ones_like(slots, dtype=torch.float32))
            counts = counts.view(len(self.worlds), self.max_regions + 1, g, g)
            counts[:, self.max_regions] = 0.0  # no goal: no cells (obstacles were counted there)
            self._region_images = counts / (kh * kw)
        return self._region_images

    def _block_slots(self) -> torch.Tensor:
        """(n_worlds, kh * kw, G * G) region slot (:meth:`_region_slots`) of the cell (i, j) of each
        pooled pixel's block, the cells in the order :func:`block_mean` adds them."""
        if self._block_slot_table is None:
            (kh, kw), g = self._small_blocks(), self.config.observation.global_size
            slots = self._region_slots(self.world_region[:, : self.HW]).view(-1, g, kh, g, kw)
            self._block_slot_table = slots.permute(0, 2, 4, 1, 3).reshape(len(self.worlds), kh * kw, g * g).contiguous()
        return self._block_slot_table

    def observe(self) -> dict[str, torch.Tensor]:
        """The PMF-image observations of every agent and the critics' global state.

        - ``global`` (B, A, 5, G, G): belief, obstacles, drones, humans, self
        - ``regional`` (B, A, 4, G, G): expected mines of each cell's region, the drones' expected
          information of each cell's region (:meth:`region_information`), the goals of the agent's
          group mates (:meth:`mates_goals`), self
        - ``window`` (B, A, 7, K, K): belief, obstacles/off-map, searched, teammates, goal region,
          progress toward the goal region (:meth:`_goal_progress`), progress toward the nearest
          group mate (:meth:`_mate_progress`)
        - ``action_mask`` (B, A, n_actions) bool
        - ``state`` (B, 7, G, G): belief, obstacles, drones, humans, confirmed open mines,
          searched, time left
        """
        pooled = self.pooled_maps()
        glob, regional = self.observe_images(pooled)
        return {"global": glob, "regional": regional, "window": self._windows(),
                "action_mask": self.action_mask(), "state": self.state(pooled)}

    def pooled_maps(self) -> torch.Tensor:
        """(B, 3, G, G) pooled belief, obstacles and searched: shared by images and state."""
        g = self.config.observation.global_size
        out = torch.empty(self.B, 3, g, g, device=self.device)
        out[:, 0] = self._pool(self.grid_view(self.belief)[:, None])[:, 0]
        out[:, 1] = torch.index_select(self._obstacle_images(), 0, self.world_of_env)
        out[:, 2] = self._pool_mask(self.grid_view(self.searched))
        return out

    def _obstacle_images(self) -> torch.Tensor:
        """(n_worlds, G, G) each world's pooled obstacles (the map is static: pooled once)."""
        if self._obstacles_pooled is None:
            obstacles = (~self.world_free[:, : self.HW]).float().view(-1, 1, self.H, self.W)
            self._obstacles_pooled = self._pool(obstacles)[:, 0].contiguous()
        return self._obstacles_pooled

    def _team_maps(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self._agent_maps(self.is_drone), self._agent_maps(~self.is_drone)

    def observe_images(self, pooled: Optional[torch.Tensor] = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``global`` (B, A, 5, G, G) and ``regional`` (B, A, 4, G, G): the region policy's input
        (views into one tensor; every agent's rows of :meth:`region_inputs`)."""
        B, A, g, nglob = self.B, self.A, self.config.observation.global_size, self.GLOBAL_CHANNELS
        pooled = self.pooled_maps() if pooled is None else pooled
        drones, humans = self._team_maps()
        # The per-environment channels are broadcast over the agents: written once each.
        out = torch.empty(B, A, nglob + self.REGIONAL_CHANNELS, g, g, device=self.device)
        out[:, :, :2] = pooled[:, None, :2]
        out[:, :, 2] = drones[:, None]
        out[:, :, 3] = humans[:, None]
        selves = self._all_agent_pixels()
        out[:, :, nglob - 1] = selves
        out[:, :, nglob : nglob + 2] = self._regional_maps(None)[:, None]
        out[:, :, nglob + 2] = self.mates_goals()
        out[:, :, nglob + 3] = selves
        return out[:, :, :nglob], out[:, :, nglob:]

    def region_inputs(self, b: torch.Tensor, a: torch.Tensor, pooled: Optional[torch.Tensor] = None) -> torch.Tensor:
        """(D, 9, G, G) ``global`` then ``regional`` channels (:attr:`IMAGE_LAYOUT`) of agent ``a[i]``
        of environment ``b[i]``: the images of the agents choosing a region, and nothing for the
        others. The per-environment channels are computed for the environments in ``b`` only (the
        drones' information channel is the costliest part of an observation).

        :param pooled: :meth:`pooled_maps` when the caller has them already (see :meth:`state`).
        """
        g, nglob = self.config.observation.global_size, self.GLOBAL_CHANNELS
        pooled = self.pooled_maps() if pooled is None else pooled
        drones, humans = self._team_maps()
        envs, row = torch.unique(b, return_inverse=True)
        selves = self._agent_pixels(b, a)
        out = torch.empty(len(b), nglob + self.REGIONAL_CHANNELS, g, g, device=self.device)
        out[:, :2] = pooled[b, :2]
        out[:, 2] = drones[b]
        out[:, 3] = humans[b]
        out[:, nglob - 1] = selves
        out[:, nglob : nglob + 2] = self._regional_maps(envs)[row]
        out[:, nglob + 2] = self.mates_goals()[b, a]
        out[:, nglob + 3] = selves
        return out

    def _agent_pixels(self, b: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """(D, G, G) one-hot pooled pixel of agent ``a[i]`` of environment ``b[i]`` (its ``self`` channel)."""
        g = self.config.observation.global_size
        out = torch.zeros(len(b), g * g, device=self.device)
        out.scatter_(1, self._pixel_of(self.pos[b, a])[:, None], 1.0)
        return out.view(-1, g, g)

    def _all_agent_pixels(self) -> torch.Tensor:
        """(B, A, G, G) :meth:`_agent_pixels` of every agent."""
        g = self.config.observation.global_size
        out = torch.zeros(self.B * self.A, g * g, device=self.device)
        out.scatter_(1, self._pixel_of(self.pos).view(-1, 1), 1.0)
        return out.view(self.B, self.A, g, g)

    def _pixel_of(self, cells: torch.Tensor) -> torch.Tensor:
        """Flat pooled pixel (row-major in G x G) of (..., 2) cells, as :meth:`_pool` pools them."""
        g = self.config.observation.global_size
        return ((cells[..., 0] * g) // self.H) * g + (cells[..., 1] * g) // self.W

    def _regional_maps(self, envs: torch.Tensor | None) -> torch.Tensor:
        """(E, 2, G, G) of environments ``envs`` (all when None): each cell painted with its finest
        region's expected mines and the drones' information of the region, then pooled."""
        per_region = torch.stack([self.region_expected_targets(envs), self.region_information(envs)], 1)  # (E, 2, R)
        n = per_region.shape[0]
        padded = torch.cat([per_region, torch.zeros(n, 2, 1, device=self.device)], 2)
        blocks = self._small_blocks()
        if blocks is None:
            slots = self._env_rows(self.region_slot, envs)[:, None].expand(-1, 2, -1)
            painted = torch.gather(padded, 2, slots)  # (E, 2, HW + 1)
            return self._pool(painted[:, :, : self.HW].reshape(n, 2, self.H, self.W))
        # Pool without painting: add each block's cells' region values in block_mean's order.
        (kh, kw), g = blocks, self.config.observation.global_size
        worlds = self._env_rows(self.world_of_env, envs)
        slots = self._block_slots()
        if len(self.worlds) == 1:
            slots = slots.expand(n, -1, -1)
        else:
            slots = torch.index_select(slots, 0, worlds)
        total = torch.gather(padded, 2, slots[:, None, 0].expand(-1, 2, -1))
        for k in range(1, kh * kw):
            total = total + torch.gather(padded, 2, slots[:, None, k].expand(-1, 2, -1))
        return (total / (kh * kw)).view(n, 2, g, g)

    def observe_windows(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``window`` (B, A, 7, K, K) and ``action_mask`` (B, A, n_actions): the cell policy's input."""
        return self._windows(), self.action_mask()

    def state(self, pooled: Optional[torch.Tensor] = None) -> torch.Tensor:
        """(B, 7, G, G) the centralised critics' input (see :meth:`observe`)."""
        B, g = self.B, self.config.observation.global_size
        pooled = self.pooled_maps() if pooled is None else pooled
        drones, humans = self._team_maps()
        out = torch.empty(B, self.STATE_CHANNELS, g, g, device=self.device)
        out[:, :2] = pooled[:, :2]
        out[:, 2] = drones
        out[:, 3] = humans
        out[:, 4] = self._open_mines_image()
        out[:, 5] = pooled[:, 2]
        out[:, 6] = (1 - self.t.float() / self.config.max_steps).view(B, 1, 1)
        return out

    def _open_mines_image(self) -> torch.Tensor:
        """(B, G, G) the pooled 0/1 image of the confirmed, not yet defused mines."""
        B, g = self.B, self.config.observation.global_size
        open_mine = self.mine_confirmed & ~self.mine_defused
        blocks = self._count_blocks()
        if blocks is not None:
            pixel = self._pixel_of(torch.stack([self.mine_cell // self.W, self.mine_cell % self.W], -1))
            counts = torch.zeros(B, g * g, device=self.device).scatter_add_(1, pixel, open_mine.float())
            return (counts / (blocks[0] * blocks[1])).view(B, g, g)
        image = torch.zeros(B, self.HW + 1, device=self.device)
        open_cells = torch.where(open_mine, self.mine_cell, torch.full_like(self.mine_cell, self.HW))
        image.scatter_(1, open_cells, torch.ones_like(open_cells, dtype=torch.float32))
        return self._pool(self.grid_view(image)[:, None])[:, 0]

    def _windows(self) -> torch.Tensor:
        B, A = self.B, self.A
        k = 2 * self.config.observation.window_radius + 1
        cells = self.pos[:, :, None, :] + self.window_offsets  # (B, A, K*K, 2)
        flat = self.flat(cells)
        idx = flat.view(B, -1) + self.row_base
        # Agents on each window cell, counted against the A positions (no per-cell table).
        teammates = (flat[..., None] == self.pos_flat()[:, None, None, :]).sum(-1).float()
        own = (cells[..., 0] == self.pos[:, :, None, 0]) & (cells[..., 1] == self.pos[:, :, None, 1])
        region = self._read(self.region, idx).view(flat.shape)
        goal = (region == self.goal_region[:, :, None]) & (self.goal_region[:, :, None] >= 0)
        out = torch.empty(B, A, len(self.WINDOW_LAYOUT), flat.shape[-1], device=self.device)
        out[:, :, 0] = self._read(self.belief, idx).view(flat.shape)
        out[:, :, 1] = ~self._read(self.free, idx).view(flat.shape)
        out[:, :, 2] = self._read(self.searched, idx).view(flat.shape)
        out[:, :, 3] = teammates - own.float()
        out[:, :, 4] = goal
        out[:, :, 5] = self._goal_progress(flat)
        out[:, :, 6] = self._mate_progress(cells)
        return out.view(B, A, len(self.WINDOW_LAYOUT), k, k)

    def _goal_progress(self, flat: torch.Tensor) -> torch.Tensor:
        """(B, A, K*K) how much nearer the goal region each window cell is than the agent, in
        window radii, clipped to [-1, 1]; -1 where blocked, 0 everywhere without a goal.

        The goal-region channel alone is blank while the goal lies outside the window; this
        one points the way (a distance field's gradient), so the cell policy can travel.
        """
        r = float(max(1, self.config.observation.window_radius))
        has_goal = self.goal_region >= 0
        row = torch.where(has_goal, self.world_of_env[:, None] * self.max_regions + self.goal_region,
                          torch.full_like(self.goal_region, len(self.worlds) * self.max_regions))
        table = self.goal_distance_table()
        dist = torch.index_select(table.view(-1), 0, (row[..., None] * table.shape[1] + flat).view(-1)).view(flat.shape)
        here = dist[..., self.window_offsets.shape[0] // 2]
        # A flyer over a building has no distance of its own: measure from the window's best cell.
        ref = torch.where(torch.isfinite(here), here, dist.amin(-1))
        progress = ((ref[..., None] - dist) / r).clamp(-1.0, 1.0)
        progress = torch.where(torch.isfinite(dist), progress, torch.full_like(progress, -1.0))
        return torch.where(has_goal[..., None], progress, torch.zeros_like(progress))

    def _mate_progress(self, cells: torch.Tensor) -> torch.Tensor:
        """(B, A, K*K) how much nearer the agent's nearest group mate each window cell is than the
        agent, in window radii (straight-line distances), clipped to [-1, 1]; 0 without a mate.

        A mate more than the window radius away is invisible in the teammates channel; with
        dyadic defusing two humans then each held the defuse action at a mine of its own for
        the rest of the episode (CHANGELOG.md). This channel points the way to the partner.
        """
        r = float(max(1, self.config.observation.window_radius))
        pos = self.pos.float()
        d2 = ((pos[:, :, None] - pos[:, None]) ** 2).sum(-1)  # (B, A, A)
        d2 = torch.where(self.mates > 0, d2, torch.full_like(d2, math.inf))
        nearest = d2.argmin(-1)  # ties: the lower index
        mate = torch.gather(pos, 1, nearest[..., None].expand(-1, -1, 2))  # (B, A, 2)
        here = torch.sqrt(torch.gather(d2, 2, nearest[..., None]))  # (B, A, 1)
        there = torch.sqrt(((cells.float() - mate[:, :, None]) ** 2).sum(-1))  # (B, A, K*K)
        progress = ((here - there) / r).clamp(-1.0, 1.0)
        has_mate = self.mates.sum(1) > 0
        return torch.where(has_mate[None, :, None], progress, torch.zeros_like(progress))

    # ------------------------------------------------------------------ read-outs

    @property
    def window_size(self) -> int:
        return 2 * self.config.observation.window_radius + 1

    def entropy(self) -> torch.Tensor:
        """(B,) total belief entropy in nats."""
        return bel.binary_entropy(self.belief[:, : self.HW]).sum(1)


def sample_legal_actions(mask: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Uniformly random legal actions for a (B, A, n_actions) mask: the random team."""
    flat = mask.reshape(-1, mask.shape[-1]).float()
    return torch.multinomial(flat, 1, generator=generator).reshape(mask.shape[:-1])
