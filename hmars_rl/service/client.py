"""The reference client of ``hmars serve``: what a study simulator does, in Python.

:class:`ServiceClient` sends one message and waits for its reply (``websockets``' synchronous
client). :func:`play_episode` opens a session and plays it to the end with simulated humans
(:class:`GuidedHuman`, one per human) that move on the guidance they are shown, on the
client's own copy of the map: the loop a game engine runs each frame it ticks. A client in
another language sends the same JSON (docs/SERVICE.md has JavaScript and C# examples).
"""

from __future__ import annotations

import base64
import dataclasses
import json
import time
from typing import Any, Optional

import numpy as np
from websockets.sync.client import connect

from hmars_rl.errors import HmarsError
from hmars_rl.humans.follower import FollowerHuman
from hmars_rl.world.grid import MOVES, GridMap, n_moves, step_is_legal
from hmars_rl.world.maps import load_map, parse_ascii


class ServiceError(HmarsError, RuntimeError):
    """The service answered ``error`` (its code and message)."""

    def __init__(self, reply: dict):
        super().__init__(f"{reply.get('code')}: {reply.get('message')}")
        self.reply = reply


class ServiceClient:
    """One WebSocket connection to the service.

    :param url: ``ws://host:port``.
    :param token: the service's shared secret, when it has one (sent as ``Authorization: Bearer``).
    :param timeout_s: how long to wait for a reply.
    """

    def __init__(self, url: str, *, token: Optional[str] = None, timeout_s: float = 60.0, max_size: int = 1 << 24):
        headers = {"Authorization": f"Bearer {token}"} if token else None
        # legacy=True: the documented way to hold a connection outside a with block.
        self.ws = connect(url, additional_headers=headers, open_timeout=timeout_s, max_size=max_size,
                          compression=None, proxy=None, legacy=True)
        self.timeout_s = timeout_s

    def send(self, message: dict | str) -> None:
        self.ws.send(message if isinstance(message, str) else json.dumps(message, separators=(",", ":")))

    def receive(self) -> dict:
        return json.loads(self.ws.recv(timeout=self.timeout_s))

    def request(self, message: dict | str, *, check: bool = True) -> dict:
        """Send ``message``, return its reply; ServiceError on an ``error`` reply when ``check``."""
        self.send(message)
        reply = self.receive()
        if check and reply.get("type") == "error":
            raise ServiceError(reply)
        return reply

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> "ServiceClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def unpack_heatmap(heatmap: dict, width: int) -> dict:
    """A packed heatmap (``heatmap_encoding: packed``) with its ``cells`` or ``regions`` lists
    as the JSON form has them (values the packed float32)."""
    if "packed" not in heatmap:
        return heatmap
    index = np.frombuffer(base64.b64decode(heatmap["packed"]["index"]), dtype="<u4").astype(np.int64)
    value = np.frombuffer(base64.b64decode(heatmap["packed"]["value"]), dtype="<f4").astype(np.float64)
    out = {k: v for k, v in heatmap.items() if k != "packed"}
    if heatmap["kind"] == "cells":
        out["cells"] = list(map(list, zip((index // width).tolist(), (index % width).tolist(), value.tolist())))
    else:
        out["regions"] = list(map(list, zip(index.tolist(), value.tolist())))
    return out


@dataclasses.dataclass
class GuidedHuman(FollowerHuman):
    """A simulated participant on the client's side, :class:`~hmars_rl.humans.follower.FollowerHuman`
    acting on the message it is shown rather than the planner's decision: it takes the shown
    path's next action with probability ``compliance`` (the defuse action included), otherwise a
    uniformly random legal move or stay; without a shown path it walks toward the hottest heatmap
    cell, else stays.

    :param compliance: probability of following the shown path at a step.
    :param seed: seed of its own generator.
    """

    compliance: float = 1.0

    def act_on_message(self, message: dict, position: list[int], free: np.ndarray, connectivity: int,
            defuse_action: int) -> dict:
        """This tick's input for the human (``{"position": ..., "action": ...}``)."""
        legal = [m for m in range(n_moves(connectivity))
                 if m == 0 or step_is_legal(free, np.array([position[0]]), np.array([position[1]]), m)[0]]
        path, heat = message.get("path"), message.get("heatmap")
        if heat is not None and "packed" in heat:
            heat = unpack_heatmap(heat, free.shape[1])
        if path is not None and self.rng.random() < self.compliance:
            move = int(path["action"])
        elif path is None and heat is not None and heat.get("cells"):
            r, c, _ = max(heat["cells"], key=lambda x: x[2])
            move = min(legal, key=lambda m: (position[0] + MOVES[m][0] - r) ** 2 + (position[1] + MOVES[m][1] - c) ** 2)
        elif path is None:
            move = 0
        else:
            move = int(self.rng.choice(legal))
        if move == defuse_action:
            return {"position": list(position), "action": "defuse"}
        if move not in legal:
            move = 0
        return {"position": [position[0] + int(MOVES[move][0]), position[1] + int(MOVES[move][1])], "action": "move"}


def client_map(open_message: dict, opened: dict, maps_dir: Optional[str] = None) -> np.ndarray:
    """The free mask the client moves its humans on: the named map loaded here, or the grid it
    sent, each cut to its largest connected component as the service cuts it."""
    spec, connectivity = open_message["map"], opened["map"]["connectivity"]
    if spec.get("grid") is not None:
        free = parse_ascii("\n".join(spec["grid"]), source="map.grid")
        return GridMap.from_occupancy(free, connectivity=connectivity).free
    return load_map(spec["name"], maps_dir=maps_dir, connectivity=connectivity).free


def play_episode(client: ServiceClient, open_message: dict, humans: Optional[dict[str, GuidedHuman]] = None, *,
                 maps_dir: Optional[str] = None, max_ticks: int = 100_000, keep_replies: bool = True) -> dict:
    """Open a session and tick it until it ends (or ``max_ticks``); a summary with every reply's
    round-trip time.

    :param humans: the model of each human by name (default: compliance 1, seeded by index).
    :param keep_replies: keep every reply in the summary (``replies``; a long soak leaves them out).
    """
    opened = client.request(open_message)
    free = client_map(open_message, opened, maps_dir)
    connectivity, defuse = opened["map"]["connectivity"], opened["map"]["defuse_action"]
    names = [a["name"] for a in opened["agents"] if a["group"] == "humans"]
    humans = humans or {n: GuidedHuman(1.0, seed=i) for i, n in enumerate(names)}
    state, round_trip_s, replies = opened, [], [opened]
    for _ in range(max_ticks):
        if state["terminated"] or state["truncated"]:
            break
        where = {a["name"]: a["position"] for a in state["agents"]}
        moves = {n: humans[n].act_on_message(state["guidance"][n], where[n], free, connectivity, defuse) for n in names}
        t0 = time.perf_counter()
        state = client.request({"type": "tick", "session": opened["session"], "t": state["t"], "humans": moves})
        round_trip_s.append(time.perf_counter() - t0)
        if keep_replies:
            replies.append(state)
    return {"session": opened["session"], "steps": state["t"], "confirmed": state["confirmed"],
            "defused": state["defused"], "terminated": state["terminated"], "truncated": state["truncated"],
            "round_trip_s": round_trip_s, "replies": replies}


def summary_without_replies(result: dict[str, Any]) -> dict[str, Any]:
    """:func:`play_episode`'s summary without the replies and times (for printing)."""
    return {k: v for k, v in result.items() if k not in ("replies", "round_trip_s")}
