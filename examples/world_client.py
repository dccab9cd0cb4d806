"""The world of the search, in numpy alone: what a study simulator that runs the world itself
computes each step, written from docs/SIMULATOR.md and docs/EXPORT.md (no import of hmars_rl).

With the exported models and docs/EXPORT.md's reference client (``Team``) on top, it is a whole
client: :meth:`World.sim` is the ``sim`` state that client reads. ``tests/test_world_client.py``
plays it closed loop against the Python simulator (Boston_0_256, 300 steps): the same belief to
1e-5, the same masks, searched cells, positions and mines, the model inputs to 1e-5 (the two
region-sum channels to 5e-5 of their value) and the same actions.

The rules, in the order of one step (docs/SIMULATOR.md, "One step, in order"):

1. actions the mask forbids (or out of range) are executed as stay;
2. each agent moves ``speed`` sub-steps in its direction and stops at the first illegal one;
3. every agent reads its footprint; the readings of the step are fused per cell by adding their
   log-likelihood ratios, then Bayes' rule once in odds form (float32), the result clamped once;
4. humans see their confirm footprint for certain (p = 1 on mines, 0 elsewhere);
5. a confirmed mine with ``team_size`` defusers in range taking defuse advances; after
   ``defuse.steps`` such steps in a row it is defused (p = 0).

The noise of the readings is the client's own: ``uniform`` hands one draw in [0, 1) per
reading (:meth:`World.readings` gives their order); a reading is positive when its draw is
below ``pd`` on a mine, ``pfa`` elsewhere. The mines are the client's too (:meth:`World.reset`
takes them: any draw of ``n_targets`` distinct cells with the prior as weights, without
replacement, follows the simulator's law; its exact draw is torch's).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

#: (d_row, d_col) of the moves; 4-connected maps use the first five, 8-connected all nine.
MOVES = [(0, 0), (-1, 0), (0, 1), (1, 0), (0, -1), (-1, 1), (1, 1), (1, -1), (-1, -1)]
#: Finite evidence stops at this log-odds (p within about 1e-6 of 0 or 1).
LOGIT_LIMIT = 13.8
#: One reading's log-likelihood ratio is capped at this (a perfect sensor's would be infinite).
LLR_CAP = 2 * LOGIT_LIMIT
GROUPS = ("drones", "humans")


# ------------------------------------------------------------------------------ footprints


def footprint_offsets(radius: float) -> np.ndarray:
    """(F, 2) offsets within Euclidean ``radius`` (d^2 <= radius^2 + 1e-9), ordered by d^2, then
    d_row, then d_col: (0, 0) first."""
    r = math.floor(radius)
    dr, dc = np.mgrid[-r:r + 1, -r:r + 1]
    keep = dr ** 2 + dc ** 2 <= radius ** 2 + 1e-9
    offs = np.stack([dr[keep], dc[keep]], 1)
    return offs[np.lexsort((offs[:, 1], offs[:, 0], (offs ** 2).sum(1)))]


def sight_line(dr: int, dc: int) -> list[tuple[int, int]]:
    """The cells strictly between the centre of (0, 0) and that of (dr, dc): the points
    ``t / n`` of the way, t = 1 .. n - 1, n = max(|dr|, |dc|), each coordinate rounded half to
    even (Python's ``round``), less the two end cells."""
    n = max(abs(dr), abs(dc))
    pts = {(round(dr * t / n), round(dc * t / n)) for t in range(1, n)} if n > 1 else set()
    return sorted(pts - {(0, 0), (dr, dc)})


def visible(free: np.ndarray, row: int, col: int, offsets: np.ndarray, line_of_sight: bool) -> np.ndarray:
    """(F,) which footprint cells around (row, col) are on the map, free and, with line of
    sight, have no blocked (or off-map) cell on their sight line. (row, col) may be blocked."""
    h, w = free.shape
    out = np.zeros(len(offsets), dtype=bool)
    for i, (dr, dc) in enumerate(offsets.tolist()):
        r, c = row + dr, col + dc
        if not (0 <= r < h and 0 <= c < w and free[r, c]):
            continue
        # A sight-line cell off the map (possible only from an origin off the map) counts as the
        # map's nearest edge cell, as the simulator clips it.
        if line_of_sight and any(not free[min(max(row + a, 0), h - 1), min(max(col + b, 0), w - 1)]
                                 for a, b in sight_line(dr, dc)):
            continue
        out[i] = True
    return out


# ------------------------------------------------------------------------------ prior


def water_fill(weights: np.ndarray, n_targets: float) -> np.ndarray:
    """``min(1, c * weights)`` summing to ``n_targets`` (float64): a plain rescale when no cell
    passes 1, else the k hottest cells at 1 and the rest rescaled to ``n_targets - k``, k the
    smallest count for which the hottest unsaturated cell stays at or below 1 (+ 1e-12)."""
    w = np.asarray(weights, dtype=np.float64)
    if n_targets == 0:
        return np.zeros_like(w)
    c0 = n_targets / w.sum()
    if c0 * w.max() <= 1.0:
        return c0 * w
    ws = np.sort(w[w > 0])[::-1]
    rest = np.cumsum(ws[::-1])[::-1]
    k = np.arange(min(len(ws), math.floor(n_targets) + 1))
    c = (n_targets - k) / rest[k]
    k_sat = int(k[np.argmax(c * ws[k] <= 1.0 + 1e-12)])
    return np.minimum(1.0, c[k_sat] * w)


def prior(free: np.ndarray, targets: dict, seed: int) -> np.ndarray:
    """(H, W) float32 belief of a reset with ``seed``, for ``env_config.targets`` (uniform or
    hotspot; the hotspot centres from ``numpy.random.default_rng(seed)``, its first draws)."""
    n = targets["n_targets"]
    if targets["prior"] == "uniform":
        return water_fill(free.astype(np.float64), n).astype(np.float32)
    if targets["prior"] != "hotspot":
        raise ValueError(f"prior {targets['prior']!r}: an image prior is the image, water-filled")
    rng = np.random.default_rng(seed)
    cells = np.argwhere(free)
    k, sigma = targets["n_hotspots"], targets["hotspot_sigma"]
    centres = cells[rng.choice(len(cells), size=k, replace=len(cells) < k)]
    rows, cols = np.arange(free.shape[0]), np.arange(free.shape[1])
    blobs = np.zeros(free.shape)
    for r, c in centres:
        blobs += np.outer(np.exp(-((rows - r) ** 2) / (2 * sigma ** 2)), np.exp(-((cols - c) ** 2) / (2 * sigma ** 2)))
    blobs = blobs / blobs[free].sum()
    floor = targets["hotspot_floor"]
    weights = ((1 - floor) * blobs + floor / free.sum()) * free
    return water_fill(weights, n).astype(np.float32)


# ------------------------------------------------------------------------------ belief


def reading_llr(pd: float, pfa: float) -> tuple[np.float32, np.float32]:
    """The log-likelihood ratios of a positive and a negative reading, float32, capped at
    +-LLR_CAP (an impossible reading, 0 / 0, counts 0)."""
    def log(x: float) -> float:
        return math.log(x) if x > 0 else -math.inf

    out = []
    for v in (log(pd) - log(pfa), log(1 - pd) - log(1 - pfa)):
        out.append(np.float32(0.0 if math.isnan(v) else min(max(v, -LLR_CAP), LLR_CAP)))
    return out[0], out[1]


def update_odds(p: np.ndarray, evidence: np.ndarray) -> np.ndarray:
    """Bayes' rule in odds form, float32: ``p L / (p L + 1 - p)``, ``L = exp(clip(evidence, -80,
    80))``, clamped to ``logit = +-LOGIT_LIMIT``; cells at exactly 0 or 1 stay."""
    p, evidence = np.asarray(p, np.float32), np.asarray(evidence, np.float32)
    num = p * np.exp(np.clip(evidence, np.float32(-80), np.float32(80)))
    out = num / (num + (np.float32(1) - p))
    lo = 1.0 / (1.0 + math.exp(LOGIT_LIMIT))
    return np.where((p > 0) & (p < 1), np.clip(out, np.float32(lo), np.float32(1.0 - lo)), p)


# ------------------------------------------------------------------------------ the world


class World:
    """One episode's world on a map.

    :param free: (H, W) bool, the map's ``free`` cells: the largest connected component of its
        passable cells (from ``maps/<map>.npz``: ``region_of_cell >= 0``), not the parsed file.
    :param env: ``env_config`` of ``export.json`` (groups, defuse, connectivity).
    """

    def __init__(self, free: np.ndarray, env: dict):
        self.free, self.env = np.asarray(free, bool), env
        self.h, self.w = self.free.shape
        self.n_moves = 5 if env["map"]["connectivity"] == 4 else 9
        self.defuse_action = self.n_moves
        self.group = [g for g in GROUPS for _ in range(env[g]["count"])]
        cfg = [env[g] for g in self.group]
        self.speed = np.array([c["speed"] for c in cfg])
        self.fly = np.array([c["fly_over_obstacles"] for c in cfg])
        self.can_defuse = np.array([c["can_defuse"] for c in cfg])
        self.sensor = [(footprint_offsets(c["sensor_radius"]), c["line_of_sight"], *reading_llr(c["pd"], c["pfa"]),
                        np.float32(c["pd"]), np.float32(c["pfa"])) for c in cfg]
        self.confirm = [footprint_offsets(c["confirm_radius"]) if c["confirm_radius"] > 0 else None for c in cfg]

    # ------------------------------------------------------------------ state

    def reset(self, belief: np.ndarray, mines: np.ndarray, positions: np.ndarray) -> None:
        """Start an episode: the prior (:func:`prior`), the (M, 2) mine cells and (A, 2) start cells."""
        self.belief = np.asarray(belief, np.float32).copy()
        self.mines = np.asarray(mines, np.int64).reshape(-1, 2)
        self.mine_here = np.zeros((self.h, self.w), bool)
        self.mine_here[self.mines[:, 0], self.mines[:, 1]] = True
        self.confirmed = np.zeros(len(self.mines), bool)
        self.defused = np.zeros(len(self.mines), bool)
        self.progress = np.zeros(len(self.mines), np.int64)
        self.searched = np.zeros((self.h, self.w), bool)
        self.pos = np.asarray(positions, np.int64).copy()
        self.t = 0

    def sim(self) -> dict:
        """The state docs/EXPORT.md's reference client reads (``belief``, ``free``, ``searched``,
        ``pos``, ``action_mask``)."""
        return {"belief": self.belief, "free": self.free, "searched": self.searched, "pos": self.pos,
                "action_mask": self.action_mask()}

    # ------------------------------------------------------------------ rules

    def legal(self, a: int, row: int, col: int, move: int) -> bool:
        """Move ``move`` from (row, col) for agent ``a``: on the map and, for a walker, onto a free
        cell, a diagonal with both side cells free too. Stay is always legal."""
        if move == 0:
            return True
        dr, dc = MOVES[move]
        r, c = row + dr, col + dc
        if not (0 <= r < self.h and 0 <= c < self.w):
            return False
        if self.fly[a]:
            return True
        return bool(self.free[r, c] and (dr == 0 or dc == 0 or (self.free[row + dr, col] and self.free[row, col + dc])))

    def defusable(self, idle_mask: bool) -> np.ndarray:
        """(A, M) agent a could work on mine m: it can defuse, the mine is confirmed and not
        defused, within ``defuse.radius`` (d^2 <= radius^2 + 1e-9); with ``idle_mask`` only mines
        with at least ``team_size`` such agents (the mask under ``defuse.mask_idle``)."""
        d = self.env["defuse"]
        diff = self.pos[:, None, :] - self.mines[None, :, :]
        reach = (diff ** 2).sum(-1) <= d["radius"] ** 2 + 1e-9
        ok = self.can_defuse[:, None] & (self.confirmed & ~self.defused)[None, :] & reach
        if idle_mask:
            ok &= (ok.sum(0) >= self.team_size())[None, :]
        return ok

    def team_size(self) -> int:
        return 2 if self.env["defuse"]["mode"] == "dyadic" else 1

    def action_mask(self) -> np.ndarray:
        """(A, n_moves + 1) bool: the legal first sub-steps, stay, and defuse where it may advance."""
        out = np.zeros((len(self.pos), self.n_moves + 1), bool)
        for a, (r, c) in enumerate(self.pos.tolist()):
            out[a, : self.n_moves] = [self.legal(a, r, c, m) for m in range(self.n_moves)]
        out[:, -1] = self.defusable(self.env["defuse"]["mask_idle"]).any(1)
        return out

    def readings(self) -> list[tuple[int, int, int, bool]]:
        """Every reading of this step, in the order the noise draws are taken: agents in order
        (drones first), each agent's footprint in :func:`footprint_offsets` order, seen or not;
        each ``(agent, row, col, seen)``."""
        out = []
        for a, (r, c) in enumerate(self.pos.tolist()):
            offs, los = self.sensor[a][0], self.sensor[a][1]
            for (dr, dc), s in zip(offs.tolist(), visible(self.free, r, c, offs, los)):
                out.append((a, r + dr, c + dc, bool(s)))
        return out

    def step(self, actions: np.ndarray, uniform: Callable[[int], np.ndarray]) -> dict:
        """One step with the (A,) ``actions``; ``uniform(n)`` gives the n noise draws of the
        readings. Returns the counts of newly confirmed and defused mines."""
        mask = self.action_mask()
        actions = np.asarray(actions, np.int64)
        ok = (actions >= 0) & (actions < mask.shape[1])
        ok[ok] = mask[np.flatnonzero(ok), actions[ok]]
        actions = np.where(ok, actions, 0)
        # 2. move: sub-step by sub-step, each legal from where the agent stands then
        for a, m in enumerate(actions.tolist()):
            move = m if m < self.n_moves else 0
            for _ in range(int(self.speed[a])):
                r, c = self.pos[a]
                if move == 0 or not self.legal(a, r, c, move):
                    break
                self.pos[a] += MOVES[move]
        # 3. sense: one draw per reading, evidence summed per cell in reading order (float32)
        reads = self.readings()
        u = uniform(len(reads))
        cells, llr = [], []
        for (a, r, c, seen), x in zip(reads, u):
            if not seen:
                continue
            _, _, pos_llr, neg_llr, pd, pfa = self.sensor[a]
            positive = x < (pd if self.mine_here[r, c] else pfa)
            cells.append(r * self.w + c)
            llr.append(pos_llr if positive else neg_llr)
        flat = self.belief.reshape(-1)
        if cells:
            cells_a = np.array(cells)
            evidence = np.zeros(flat.size, np.float32)
            np.add.at(evidence, cells_a, np.array(llr, np.float32))
            touched = np.unique(cells_a)
            flat[touched] = update_odds(flat[touched], evidence[touched])
            self.searched.reshape(-1)[touched] = True
        # 4. confirm: certain sight of the confirm footprint (line of sight as the sensor's)
        seen_now = np.zeros((self.h, self.w), bool)
        for a, (r, c) in enumerate(self.pos.tolist()):
            if self.confirm[a] is not None:
                offs = self.confirm[a]
                vis = visible(self.free, r, c, offs, self.sensor[a][1])
                seen_now[offs[vis, 0] + r, offs[vis, 1] + c] = True
        self.belief[seen_now] = self.mine_here[seen_now].astype(np.float32)
        new = seen_now[self.mines[:, 0], self.mines[:, 1]] & ~self.confirmed & ~self.defused
        self.confirmed |= new
        # 5. defuse: enough defusers in range taking defuse this step, else the progress resets
        working = self.defusable(False) & (actions == self.defuse_action)[:, None]
        open_mine = self.confirmed & ~self.defused
        enough = working.sum(0) >= self.team_size()
        self.progress = np.where(open_mine & enough, self.progress + 1, 0)
        done = open_mine & (self.progress >= self.env["defuse"]["steps"])
        self.defused |= done
        for r, c in self.mines[done].tolist():
            self.belief[r, c] = 0.0
            self.mine_here[r, c] = False
        self.t += 1
        return {"confirmed": int(new.sum()), "defused": int(done.sum()), "actions": actions}
