"""Per-region observations: one token per finest region, at a cost that grows with regions.

The graph region policy (``policy.region_arch: graph``) reads the map as its regions: for every
finest region a fixed-size *patch* (``P x P`` pixels over the region's bounding box) and a few
scalars, plus the region adjacency as padded neighbour lists. Map size and region count enter
only through the number of tokens.

**Patch.** Region ``k``'s bounding box (``h x w`` cells) is drawn at ``scale = max(h, w, P) / P``
cells per pixel, centred: small regions appear at one cell per pixel, large ones shrunk. Its
channels (:data:`PATCH_CHANNELS`): the mean belief and the searched share of the region's own
cells in each pixel, and two static ones, the share of the pixel's box cells that belong to the
region and the share that are obstacles.

**Cost.** The map of cells to patch pixels (one slot ``k * P * P + pixel`` per free cell) is built
once per world. The sums behind the dynamic channels (belief, searched, the drones' information)
are kept per slot and updated *incrementally*: after a step only the cells that the agents'
sensor and confirm footprints covered and the mine cells can have changed, so :meth:`sync`
gathers those few cells, takes their change against a mirror of the previous values and
scatter-adds it. Environments that did not advance by exactly one step since the last sync (a
reset, skipped steps) are recomputed from their cells. Sums are float64, so the incremental
path stays equal to a recomputation to float32 rounding.

**Scalars.** Per region (:data:`REGION_SCALARS`, shared by the agents of an environment) and per
agent (:data:`AGENT_SCALARS`); lengths are in region widths (the square root of the mean region
size), sizes in mean region sizes, so the same policy reads a 64 x 64 and a 1024 x 1024 map.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from hmars_rl.envs import rules
from hmars_rl.envs.core import SearchCore

#: The channels of a region's patch.
PATCH_CHANNELS = ("belief", "searched", "region", "obstacles")
#: Per-region scalars, the same for every agent of an environment (and the critic's state).
REGION_SCALARS = ("expected_mines", "information", "size", "valid", "drones", "humans", "open_mines", "time_left")
#: Per-agent scalars of each region.
AGENT_SCALARS = ("travel", "offset_row", "offset_col", "mates_heading", "here")
#: The default patch side.
PATCH_SIZE = 8


def token_layout(patch: int) -> tuple[str, ...]:
    """The names of an actor token's features: the flattened patch, then the scalars."""
    return tuple(f"{c}[{i}]" for c in PATCH_CHANNELS for i in range(patch * patch)) + REGION_SCALARS + AGENT_SCALARS


def patch_pixels(rows: np.ndarray, cols: np.ndarray, patch: int) -> tuple[np.ndarray, float, int, int]:
    """Pixels (row-major in ``patch x patch``) of cells ``rows, cols`` in their bounding box's patch,
    the box's cells per pixel and its top-left cell (the rule of the module docstring)."""
    r0, c0 = int(rows.min()), int(cols.min())
    h, w = int(rows.max()) - r0 + 1, int(cols.max()) - c0 + 1
    scale = max(h, w, patch) / patch
    off_r, off_c = (patch - math.ceil(h / scale)) // 2, (patch - math.ceil(w / scale)) // 2
    pr = np.minimum(np.floor((rows - r0) / scale).astype(np.int64) + off_r, patch - 1)
    pc = np.minimum(np.floor((cols - c0) / scale).astype(np.int64) + off_c, patch - 1)
    return pr * patch + pc, scale, r0, c0


def neighbour_lists(adjacency, n_regions: int, max_regions: int, degree: int) -> np.ndarray:
    """(max_regions, degree) int64 neighbours of each region from a CSR adjacency, -1 padded."""
    out = np.full((max_regions, degree), -1, dtype=np.int64)
    indptr, indices = adjacency.indptr, adjacency.indices
    for k in range(n_regions):
        nb = indices[indptr[k] : indptr[k + 1]]
        nb = nb[nb != k][:degree]
        out[k, : len(nb)] = nb
    return out


def max_degree(worlds) -> int:
    """The largest region degree of some worlds (at least 1)."""
    return max(1, max(int(np.diff(w.finest.adjacency.indptr).max(initial=0)) for w in worlds))


class RegionTokens:
    """The region tokens of a :class:`SearchCore`'s environments (see the module docstring).

    :param core: the simulator it observes (it only reads it).
    :param patch: the patch side P.
    """

    def __init__(self, core: SearchCore, patch: int = PATCH_SIZE):
        if patch < 2:
            raise ValueError(f"patch: must be >= 2, got {patch}")
        self.core, self.P = core, int(patch)
        self.R, self.PP = core.max_regions, self.P * self.P
        self.n_slots = self.R * self.PP
        self._build_static()
        B, dev = core.B, core.device
        self.belief_sum = torch.zeros(B, self.n_slots + 1, dtype=torch.float64, device=dev)
        self.searched_sum = torch.zeros(B, self.n_slots + 1, dtype=torch.float64, device=dev)
        self.info_sum = torch.zeros(B, self.R + 1, dtype=torch.float64, device=dev)
        self.mirror_belief = torch.zeros(B, core.HW + 1, device=dev)
        self.mirror_searched = torch.zeros(B, core.HW + 1, dtype=torch.bool, device=dev)
        self._scratch = torch.zeros(B, core.HW + 1, device=dev)
        self.t_seen = torch.full((B,), -2, dtype=torch.long, device=dev)
        self.world_seen = torch.full((B,), -1, dtype=torch.long, device=dev)
        self.mines_seen = torch.full_like(core.mine_cell, -1)
        d = core.config.drones
        self.pd, self.pfa = d.pd, d.pfa

    # ------------------------------------------------------------------ static, once per world

    def _build_static(self) -> None:
        core, P, R = self.core, self.P, self.R
        n = len(core.worlds)
        slot = np.full((n, core.HW + 1), self.n_slots, dtype=np.int64)
        count = np.zeros((n, self.n_slots), dtype=np.float64)
        static = np.zeros((n, R, 2, self.PP), dtype=np.float32)
        size = np.zeros((n, R), dtype=np.float32)
        medoid = np.zeros((n, R, 2), dtype=np.float32)
        self.degree = max_degree(core.worlds)
        neighbours = np.full((n, R, self.degree), -1, dtype=np.int64)
        scale = np.ones(n, dtype=np.float32)
        for wi, w in enumerate(core.worlds):
            grid, fin = w.grid, w.finest
            cells, region = grid.cells, fin.region_of_cell.astype(np.int64)
            flat = cells[:, 0] * core.W + cells[:, 1]
            order = np.argsort(region, kind="stable")
            bounds = np.searchsorted(region[order], np.arange(fin.n_regions + 1))
            for k in range(fin.n_regions):
                mine = order[bounds[k] : bounds[k + 1]]
                rows, cols = cells[mine, 0], cells[mine, 1]
                pix, _, r0, c0 = patch_pixels(rows, cols, P)
                slot[wi, flat[mine]] = k * self.PP + pix
                np.add.at(count[wi], k * self.PP + pix, 1.0)
                # The box's cells (free or not) by pixel: the static channels' denominators.
                h, wd = int(rows.max()) - r0 + 1, int(cols.max()) - c0 + 1
                br, bc = np.divmod(np.arange(h * wd), wd)
                box_pix = patch_pixels(br + r0, bc + c0, P)[0]  # the same box, so the same pixels
                area = np.bincount(box_pix, minlength=self.PP).astype(np.float32)
                blocked = ~grid.free[br + r0, bc + c0]
                static[wi, k, 0] = np.bincount(pix, minlength=self.PP) / np.maximum(area, 1.0)
                static[wi, k, 1] = np.bincount(box_pix, weights=blocked, minlength=self.PP) / np.maximum(area, 1.0)
            mean_size = grid.n_free / fin.n_regions
            size[wi, : fin.n_regions] = fin.sizes / mean_size
            scale[wi] = math.sqrt(mean_size)
            medoid[wi, : fin.n_regions] = cells[fin.medoid]
            neighbours[wi] = neighbour_lists(fin.adjacency, fin.n_regions, R, self.degree)
        dev = core.device
        self.world_slot = torch.from_numpy(slot).to(dev)
        # Each world's free cells (padded with the dummy slot) and their slots and regions: a
        # recomputation reads these cells only.
        n_free = max(w.grid.n_free for w in core.worlds)
        free = np.full((n, n_free), core.HW, dtype=np.int64)
        for wi, w in enumerate(core.worlds):
            free[wi, : w.grid.n_free] = w.grid.cells[:, 0] * core.W + w.grid.cells[:, 1]
        self.world_free_cells = torch.from_numpy(free).to(dev)
        free_slot = np.take_along_axis(slot, free, 1)
        self.world_free_slot = torch.from_numpy(free_slot).to(dev)
        self.world_free_region = torch.from_numpy(np.where(free_slot < self.n_slots, free_slot // self.PP, R)).to(dev)
        self.world_inv_float = torch.from_numpy(np.where(count > 0, 1.0 / np.maximum(count, 1.0), 0.0)).float().to(dev)
        self.world_static = torch.from_numpy(static).view(n, R, 2 * self.PP).to(dev)
        self.world_size = torch.from_numpy(size).to(dev)
        self.world_scale = torch.from_numpy(scale).to(dev)
        self.world_medoid = torch.from_numpy(medoid).to(dev)
        #: (n_worlds, R, degree) neighbours of each region, -1 padded: the policy's adjacency.
        self.world_neighbours = torch.from_numpy(neighbours).to(dev)
        self.world_valid = torch.arange(R, device=dev)[None] < core.world_n_regions[:, None]

    # ------------------------------------------------------------------ the sums

    def _information(self, p: torch.Tensor) -> torch.Tensor:
        # Bits, as the simulator's region_information (the teacher's drone objective).
        return rules.cell_information(p, self.pd, self.pfa) / math.log(2.0)

    def refresh(self, envs: torch.Tensor) -> None:
        """Recompute the sums of environments ``envs`` (indices) from all their cells."""
        if envs.numel() == 0:
            return
        core = self.core
        e, dev = envs.numel(), core.device
        every = e == core.B  # envs is sorted and distinct (torch.nonzero): every environment
        rows = (lambda t: t) if every else (lambda t: torch.index_select(t, 0, envs))
        worlds = core.world_of_env[envs]
        one = len(core.worlds) == 1  # one world's tables broadcast, no copy per environment
        of_world = (lambda t: t[:1].expand(e, -1)) if one else (lambda t: torch.index_select(t, 0, worlds))
        cells, slot = of_world(self.world_free_cells), of_world(self.world_free_slot)
        belief, searched = rows(core.belief), rows(core.searched)
        p, seen = torch.gather(belief, 1, cells), torch.gather(searched, 1, cells).float()
        # float32 sums over a pixel's few cells, kept in float64 from here on
        sums = [torch.zeros(e, self.n_slots + 1, device=dev).scatter_add_(1, slot, p).double(),
                torch.zeros(e, self.n_slots + 1, device=dev).scatter_add_(1, slot, seen).double(),
                torch.zeros(e, self.R + 1, device=dev).scatter_add_(1, of_world(self.world_free_region),
                                                                    self._information(p)).double()]
        for table, value in zip((self.belief_sum, self.searched_sum, self.info_sum, self.mirror_belief,
                                 self.mirror_searched), sums + [belief, searched]):
            if every:
                table.copy_(value)
            else:
                table.index_copy_(0, envs, value)

    def _touched(self) -> torch.Tensor:
        """(B, F) flat cells a step can have changed: the footprints at the agents' cells, the mines."""
        core = self.core
        pos = core.pos_flat()
        parts = [core.sensing.cells(core, pos)[0], core.mine_cell]
        if core.confirming is not None:
            parts.append(core.confirming.cells(core, pos)[0])
        return torch.cat(parts, 1)

    def _incremental(self) -> None:
        core = self.core
        flat = self._touched()
        order = torch.arange(flat.shape[1], device=core.device, dtype=torch.float32).expand_as(flat)
        self._scratch.scatter_(1, flat, order)
        once = (torch.gather(self._scratch, 1, flat) == order) & (flat < core.HW)  # one copy per cell
        new_b, old_b = torch.gather(core.belief, 1, flat), torch.gather(self.mirror_belief, 1, flat)
        new_s, old_s = torch.gather(core.searched, 1, flat), torch.gather(self.mirror_searched, 1, flat)
        slot = torch.take(self.world_slot, core.world_of_env[:, None] * (core.HW + 1) + flat)
        w = once.double()
        self.belief_sum.scatter_add_(1, slot, (new_b.double() - old_b.double()) * w)
        self.searched_sum.scatter_add_(1, slot, (new_s.double() - old_s.double()) * w)
        region = torch.where(slot < self.n_slots, slot // self.PP, torch.full_like(slot, self.R))
        self.info_sum.scatter_add_(1, region, (self._information(new_b).double()
                                               - self._information(old_b).double()) * w)
        self.mirror_belief.scatter_(1, flat, new_b)
        self.mirror_searched.scatter_(1, flat, new_s)

    def sync(self) -> None:
        """Bring the sums up to the simulator's state: incrementally where an environment advanced
        by one step since the last sync, from all its cells elsewhere."""
        core = self.core
        same = (core.world_of_env == self.world_seen) & (core.mine_cell == self.mines_seen).all(1)
        stepped = same & (core.t == self.t_seen + 1)
        stale = ~(same & (core.t == self.t_seen)) & ~stepped
        if bool(stepped.any()):
            self._incremental()  # for every row: unchanged rows add zeros, stale ones are overwritten next
        self.refresh(torch.nonzero(stale).reshape(-1))
        self.t_seen.copy_(core.t)
        self.world_seen.copy_(core.world_of_env)
        self.mines_seen.copy_(core.mine_cell)

    # ------------------------------------------------------------------ the tokens

    def patches(self) -> torch.Tensor:
        """(B, R, 4 * P * P) every region's patch (:data:`PATCH_CHANNELS`, flattened row-major); no sync."""
        out = torch.empty(self.core.B, self.R, len(PATCH_CHANNELS) * self.PP, device=self.core.device)
        self._write_patches(out)
        return out

    def _write_patches(self, out: torch.Tensor) -> None:
        """Fill ``out[..., :4 P^2]`` in place (one pass per channel: no temporaries of that size)."""
        B, R, PP = self.core.B, self.R, self.PP
        inv = self._per_env(self.world_inv_float).view(-1, R, PP)
        for c, sums in enumerate((self.belief_sum, self.searched_sum)):
            part = out[..., c * PP : (c + 1) * PP]
            part.copy_(sums[:, : self.n_slots].view(B, R, PP))  # float64 -> float32 in the copy
            part.mul_(inv)
        out[..., 2 * PP : 4 * PP].copy_(self._per_env(self.world_static).expand(B, -1, -1))

    def _per_env(self, table: torch.Tensor) -> torch.Tensor:
        """A per-world table's rows for every environment (one world: its row, broadcast, no copy)."""
        return table if table.shape[0] == 1 else torch.index_select(table, 0, self.core.world_of_env)

    def _group_counts(self, which: torch.Tensor, region: torch.Tensor) -> torch.Tensor:
        out = torch.zeros(self.core.B, self.R + 1, device=self.core.device)
        slot = torch.where(region >= 0, region, torch.full_like(region, self.R))
        out.scatter_add_(1, slot, which[None, :].float().expand_as(slot).contiguous())
        return out[:, : self.R]

    def region_scalars(self) -> torch.Tensor:
        """(B, R, 8) :data:`REGION_SCALARS` of every region."""
        core, B, R = self.core, self.core.B, self.R
        w = core.world_of_env
        mean_size = self.world_scale[w] ** 2  # (B,) cells of a mean region
        expected = self.belief_sum[:, : self.n_slots].view(B, R, self.PP).sum(-1).float()
        information = (self.info_sum[:, :R].float() / mean_size[:, None])
        here = core.lookup(core.region, core.pos_flat())
        drones, humans = self._group_counts(core.is_drone, here), self._group_counts(~core.is_drone, here)
        open_cells = torch.where(core.mine_confirmed & ~core.mine_defused, core.mine_cell,
                                 torch.full_like(core.mine_cell, core.HW))
        mine_region = core.lookup(core.region, open_cells)
        open_mines = self._group_counts(torch.ones(core.mine_cell.shape[1], dtype=torch.bool, device=core.device),
                                        mine_region)
        valid = self.world_valid[w].float()
        time_left = (1 - core.t.float() / core.config.max_steps)[:, None].expand(B, R)
        return torch.stack([expected, information, self.world_size[w], valid, drones, humans, open_mines,
                            time_left * valid], 2)

    def region_features(self) -> torch.Tensor:
        """(B, R, 4 P^2 + 8) the per-region part of every token; also the critics' state. Syncs first."""
        self.sync()
        start = len(PATCH_CHANNELS) * self.PP
        out = torch.empty(self.core.B, self.R, start + len(REGION_SCALARS), device=self.core.device)
        self._write_patches(out)
        out[..., start:] = self.region_scalars()
        return out

    def agent_scalars(self, b: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """(D, R, 5) :data:`AGENT_SCALARS` of agent ``a[i]`` of environment ``b[i]``.

        ``travel`` is the path distance from the agent's cell to the region (Euclidean to its
        medoid where the agent has no path, a flyer over a building); ``here`` marks the region
        nearest by it (the agent's own region when it stands on a free cell).
        """
        core, R = self.core, self.R
        w = core.world_of_env[b]
        scale = self.world_scale[w][:, None]
        pos = core.pos[b, a]  # (D, 2)
        table = core.goal_distance_table()
        rows = w[:, None] * R + torch.arange(R, device=core.device)[None]
        flat = (pos[:, 0] * core.W + pos[:, 1])[:, None].expand_as(rows)
        path = table[rows, flat]
        offset = self.world_medoid[w] - pos[:, None].float()  # (D, R, 2)
        travel = torch.where(torch.isfinite(path), path, offset.norm(dim=-1))
        valid = self.world_valid[w]
        travel = torch.where(valid, travel, torch.zeros_like(travel))
        here = torch.zeros_like(travel)
        nearest = torch.where(valid, travel, torch.full_like(travel, math.inf)).argmin(1)
        here.scatter_(1, nearest[:, None], 1.0)
        goal = core.goal_region  # (B, A)
        heading = torch.zeros(core.B, core.A, R + 1, device=core.device)
        heading.scatter_(2, torch.where(goal >= 0, goal, torch.full_like(goal, R))[..., None], 1.0)
        mates = torch.einsum("ij,bjr->bir", core.mates, heading[..., :R])[b, a]
        return torch.stack([travel / scale, offset[..., 0] / scale, offset[..., 1] / scale, mates, here], 2) \
            * valid[..., None]

    def actor_tokens(self, b: torch.Tensor, a: torch.Tensor, region: torch.Tensor | None = None) -> torch.Tensor:
        """(D, R, F) the tokens agent ``a[i]`` of environment ``b[i]`` decides on (F: :func:`token_layout`).

        :param region: :meth:`region_features` of this state, when the caller has it already.
        """
        region = self.region_features() if region is None else region
        return torch.cat([region[b], self.agent_scalars(b, a)], 2)
