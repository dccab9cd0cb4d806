"""One session of ``hmars serve``: one participant's episode, played tick by tick.

The episode is the one :func:`~hmars_rl.rollout.episode.make_episode` sets up (a batch-1
:class:`~hmars_rl.envs.core.SearchCore` and the planner), the guidance the one of
:class:`~hmars_rl.guidance.streams.TeamGuidance`; the loop is
:func:`~hmars_rl.rollout.episode.run_episode`'s with the simulated humans replaced by the client:
the planner decides on the current belief, the streams turn the decisions into one message per
human, the client moves its humans on what they were shown and sends their new cells; the
service checks each against the simulator's own move rule (:meth:`SearchCore.destinations`),
steps the core with the drones' decided actions and the humans' moves (sensing, belief update,
confirm and defuse happen there), and decides again. With compliant humans that take each
message's ``path.action`` the session plays the episode ``run_episode`` plays with
:class:`~hmars_rl.humans.follower.FollowerHuman` at compliance 1 and guidance steering (a test).

A refused tick (:class:`SessionError`) changes nothing: the client may send a corrected one.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import threading
from typing import Any, Optional

import numpy as np
import torch

from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.factory import build_world, check_start_cells, make_worlds
from hmars_rl.envs.view import planner_view
from hmars_rl.export import load_exported_team
from hmars_rl.errors import HmarsError
from hmars_rl.guidance.config import GuidanceConfig
from hmars_rl.guidance.streams import TeamGuidance
from hmars_rl.rollout.episode import make_episode
from hmars_rl.service.protocol import (
    PROTOCOL_VERSION,
    ConfigureMessage,
    OpenMessage,
    TickMessage,
)
from hmars_rl.world import World
from hmars_rl.world.grid import GridMap
from hmars_rl.world.maps import parse_ascii


class SessionError(HmarsError, ValueError):
    """A message a session refuses, with the error code of the reply (protocol.ERROR_CODES)."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


class WorldCache:
    """Worlds (map + METIS hierarchy) shared by the sessions on one map, built once, the
    ``capacity`` most recently used kept. Thread-safe: sessions open in worker threads."""

    def __init__(self, env_config: EnvConfig, capacity: int = 8):
        self.env_config, self.capacity = env_config, capacity
        self._worlds: collections.OrderedDict[tuple, World] = collections.OrderedDict()
        self._lock = threading.Lock()

    def get(self, env_config: EnvConfig, grid_rows: Optional[list[str]]) -> World:
        """The world of ``env_config.map`` (a named map), or of an ASCII grid given in the message."""
        m = env_config.map
        hierarchy = tuple(sorted(dataclasses.asdict(env_config.hierarchy).items()))
        source = m.name if grid_rows is None else hashlib.sha256("\n".join(grid_rows).encode()).hexdigest()
        key = (grid_rows is None, source, m.maps_dir, m.connectivity, m.cell_size_m, hierarchy)
        with self._lock:
            if key in self._worlds:
                self._worlds.move_to_end(key)
                return self._worlds[key]
            if grid_rows is None:
                world = make_worlds(env_config)[0]
            else:
                free = parse_ascii("\n".join(grid_rows), source="map.grid")
                grid = GridMap.from_occupancy(free, cell_size_m=m.cell_size_m, name="grid",
                                              connectivity=m.connectivity)
                world = build_world(grid, env_config.hierarchy)
            self._worlds[key] = world
            while len(self._worlds) > self.capacity:
                self._worlds.popitem(last=False)
            return world


def session_env_config(base: EnvConfig, request: OpenMessage) -> EnvConfig:
    """The simulator config of a session: ``base`` with the message's map, team, seed, limit."""
    spec = request.map
    if (spec.name is None) == (spec.grid is None):
        raise SessionError("invalid", "map: give exactly one of name (a map on the maps path) and grid (ASCII rows)")
    m = dataclasses.replace(base.map, source="file" if spec.name else base.map.source, name=spec.name,
                            cell_size_m=spec.cell_size_m,
                            connectivity=spec.connectivity if spec.connectivity is not None else base.map.connectivity)
    changes: dict[str, Any] = {
        "map": m, "seed": request.seed,
        "drones": dataclasses.replace(base.drones, count=request.team.drones),
        "humans": dataclasses.replace(base.humans, count=request.team.humans),
    }
    if request.max_steps is not None:
        changes["max_steps"] = request.max_steps
    if request.start_cells is not None:
        changes["start_cells"] = [list(c) for c in request.start_cells]
    cfg = dataclasses.replace(base, **changes)
    cfg.validate()
    return cfg


class Session:
    """A participant's episode (module docstring).

    :param request: the validated ``open`` message (with its session id filled in).
    :param base: the service's simulator config (sensors, mines, defusing, rewards).
    :param guidance: the service's guidance config (the streams' defaults).
    :param worlds: the service's world cache.
    """

    def __init__(self, request: OpenMessage, base: EnvConfig, guidance: GuidanceConfig, worlds: WorldCache):
        if request.planner == "learned" and (request.checkpoint is None) == (request.exported is None):
            raise SessionError("invalid", "checkpoint, exported: the learned planner needs a checkpoint path or an "
                                          "export folder (one of them)")
        for key in ("checkpoint", "exported"):
            if request.planner != "learned" and getattr(request, key):
                raise SessionError("invalid", f"{key}: only the learned planner takes one, not {request.planner!r}")
        self.id = str(request.session)
        self.request = request
        cfg = session_env_config(base, request)
        world = worlds.get(cfg, request.map.grid)
        check_start_cells(cfg, [world])
        params = {}
        if request.planner == "learned":
            params = ({"checkpoint": request.checkpoint} if request.checkpoint else
                      {"policy": load_exported_team(request.exported)})
        ep = make_episode(cfg, request.planner, world=world, planner_params=params, compliance=None)
        self.config, self.world, self.core, self.planner = cfg, world, ep.core, ep.planner
        self.core.reset(seed=cfg.seed)
        self.view = planner_view(self.core, 0)
        self.team = TeamGuidance(guidance, cfg, world, self.core.agent_names, self.core.agent_group,
                                 packed=request.heatmap_encoding == "packed")
        for s in request.streams:
            self.configure_stream(s.human, s.modality, s.heatmap, s.hysteresis)
        self.humans = [(i, n) for i, (n, g) in enumerate(zip(self.core.agent_names, self.core.agent_group))
                       if g == "humans"]
        self.confirmed = self.defused = 0
        self.reward = 0.0
        self.terminated = self.truncated = False
        self.closed = False
        self.last_tick: Optional[dict] = None  # the last applied tick message (a repeat is answered again)
        self.last_reply: dict = {}
        self.decisions = self.planner.plan(self.view)
        self.guidance = self.team.step(self.view, self.decisions)
        self.last_reply = self.opened_reply()

    # ------------------------------------------------------------------ read-outs

    @property
    def t(self) -> int:
        return int(self.core.t[0])

    @property
    def over(self) -> bool:
        return self.terminated or self.truncated

    def state(self) -> dict:
        """Where the session stands (the fields every step reply shares, protocol.StepState)."""
        core, v = self.core, self.view
        w = core.W
        agents = [{"name": n, "group": g, "position": [int(p[0]), int(p[1])], "action": int(a)}
                  for n, g, p, a in zip(core.agent_names, core.agent_group, v.positions.tolist(),
                                        core.last_action[0].tolist())]
        mines = [{"cell": [int(c // w), int(c % w)], "defused": bool(d)}
                 for c, ok, d in zip(v.mine_cells.tolist(), v.mine_confirmed.tolist(), v.mine_defused.tolist()) if ok]
        return {"session": self.id, "t": self.t, "agents": agents, "mines": mines, "confirmed": self.confirmed,
                "defused": self.defused, "reward": self.reward, "terminated": self.terminated,
                "truncated": self.truncated, "guidance": self.guidance}

    def opened_reply(self) -> dict:
        g = self.world.grid
        info = {"name": g.name, "height": g.height, "width": g.width, "cell_size_m": float(g.cell_size_m),
                "connectivity": int(g.connectivity), "free_cells": int(g.n_free),
                "regions": int(self.world.finest.n_regions), "defuse_action": int(self.core.defuse_action)}
        return {"type": "opened", "id": self.request.id, "protocol": PROTOCOL_VERSION, "map": info,
                "planner": self.request.planner, "seed": self.config.seed, **self.state()}

    # ------------------------------------------------------------------ inputs

    def configure_stream(self, human: str, modality: Optional[str], heatmap: Optional[int],
                         hysteresis: Optional[bool]) -> None:
        if human not in self.team.streams:
            raise SessionError("invalid", f"human: {human!r} is not a human of this session "
                                          f"(humans: {', '.join(self.team.humans)})")
        if modality is not None:
            self.team.set_modality(human, modality)
        if heatmap is not None:
            self.team.set_heatmap(human, heatmap)
        if hysteresis is not None:
            self.team.stream(human).stabiliser.enabled = bool(hysteresis)

    def configure(self, msg: ConfigureMessage) -> dict:
        """Change a stream from the next tick on; the ``configured`` reply."""
        if msg.modality is None and msg.heatmap is None and msg.hysteresis is None:
            raise SessionError("invalid", "configure: set at least one of modality, heatmap, hysteresis")
        self.configure_stream(msg.human, msg.modality, msg.heatmap, msg.hysteresis)
        s = self.team.stream(msg.human)
        return {"type": "configured", "id": msg.id, "session": self.id, "human": msg.human, "modality": s.modality,
                "heatmap": s.heatmap, "hysteresis": bool(s.stabiliser.enabled), "from_t": self.t + 1}

    def human_actions(self, msg: TickMessage) -> dict[int, int]:
        """The simulator action of every human from its new cell; SessionError naming the first bad one."""
        names = {n for _, n in self.humans}
        missing, extra = sorted(names - set(msg.humans)), sorted(set(msg.humans) - names)
        if missing or extra:
            raise SessionError("invalid", f"humans: {'missing ' + ', '.join(missing) if missing else ''}"
                                          f"{'; ' if missing and extra else ''}"
                                          f"{'not in this session: ' + ', '.join(extra) if extra else ''}"
                                          f" (humans: {', '.join(sorted(names))})")
        grid = self.world.grid
        h, w = grid.shape
        dest = self.core.destinations(0).numpy()
        speed = self.config.humans.speed
        out = {}
        for i, name in self.humans:
            inp = msg.humans[name]
            r, c = inp.position
            at = [int(x) for x in self.view.positions[i]]
            where = f"humans.{name}.position [{r}, {c}]"
            if not (0 <= r < h and 0 <= c < w):
                raise SessionError("bad_move", f"{where} is off the {h}x{w} map")
            if not grid.free[r, c]:
                raise SessionError("bad_move", f"{where} is inside an obstacle (or outside the searchable area)")
            if inp.action == "defuse":
                if [r, c] != at:
                    raise SessionError("bad_move", f"{where}: a defusing human stays where it stands, {at}")
                out[i] = int(self.core.defuse_action)
                continue
            hit = np.flatnonzero((dest[i] == (r, c)).all(1))
            if hit.size == 0:
                far = max(abs(r - at[0]), abs(c - at[1]))
                why = (f"{far} cells from {at} in one tick (at most {speed})" if far > speed
                       else f"not one legal move from {at} (a wall or a blocked corner in between)")
                raise SessionError("bad_move", f"{where}: {why}")
            out[i] = int(hit[0])
        return out

    def tick(self, msg: TickMessage) -> dict:
        """Apply one tick (module docstring); the ``ticked`` reply. A repeat of the last tick
        (same t and moves, e.g. resent after a lost connection) gets the same reply again."""
        if self.closed:
            raise SessionError("session_over", f"session {self.id} is closed")
        raw = msg.model_dump(mode="json", exclude={"id"})
        if self.last_tick is not None and msg.t == self.t - 1 and raw == self.last_tick:
            return {**self.last_reply, "id": msg.id, "replayed": True}
        if self.over:
            raise SessionError("session_over", f"session {self.id} ended at t={self.t} "
                                               f"({'every mine defused' if self.terminated else 'max_steps reached'})")
        if msg.t != self.t:
            raise SessionError("stale_tick", f"t: the tick starts from t={msg.t}, the session is at t={self.t}")
        humans = self.human_actions(msg)
        actions = np.zeros(self.core.A, dtype=np.int64)
        for i, name in enumerate(self.core.agent_names):
            if i in humans:
                actions[i] = humans[i]
            else:
                actions[i] = self.decisions[name].action
        res = self.core.step(torch.from_numpy(actions)[None])
        self.confirmed += int(res.confirmed[0])
        self.defused += int(res.defused[0])
        self.reward = float(res.reward[0])
        self.terminated, self.truncated = bool(res.terminated[0]), bool(res.truncated[0])
        if self.over:
            self.guidance = {}
        else:
            self.decisions = self.planner.plan(self.view)
            self.guidance = self.team.step(self.view, self.decisions)
        self.last_tick = raw
        self.last_reply = {"type": "ticked", "id": msg.id, "replayed": False, **self.state()}
        return self.last_reply

    def resumed(self, request_id: Optional[str]) -> dict:
        """The ``resumed`` reply: the last state again, with the guidance of the current step."""
        return {"type": "resumed", "id": request_id, **self.state()}
