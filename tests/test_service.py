"""hmars serve (hmars_rl.service): sessions, the WebSocket service, logs and resume, bad input,
the protocol's schemas. Every service here listens on an ephemeral loopback port inside a
``with ServiceThread(...)`` block, so none outlives its test."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("websockets")
pytest.importorskip("pydantic")

from jsonschema import Draft202012Validator  # noqa: E402
from referencing import Registry, Resource  # noqa: E402
from websockets.exceptions import ConnectionClosed, InvalidStatus  # noqa: E402

from hmars_rl.cli.main import main as cli_main  # noqa: E402
from hmars_rl.envs.config import EnvConfig, TargetConfig  # noqa: E402
from hmars_rl.envs.core import SearchCore  # noqa: E402
from hmars_rl.experiment import load_config  # noqa: E402
from hmars_rl.export import export_team  # noqa: E402
from hmars_rl.policies.checkpoint import load_policy  # noqa: E402
from hmars_rl.guidance.config import GuidanceConfig  # noqa: E402
from hmars_rl.guidance.message import message_schema  # noqa: E402
from hmars_rl.guidance.streams import TeamGuidance  # noqa: E402
from hmars_rl.rollout.episode import make_episode, run_episode  # noqa: E402
from hmars_rl.service.analysis import analyse_log  # noqa: E402
from hmars_rl.service.client import GuidedHuman, ServiceClient, play_episode, unpack_heatmap  # noqa: E402
from hmars_rl.service.log import canonical, replay  # noqa: E402
from hmars_rl.service.protocol import CLIENT_ADAPTER, client_schema, server_schema  # noqa: E402
from hmars_rl.service.server import (  # noqa: E402
    POLICY_VIOLATION,
    Service,
    ServiceConfig,
    ServiceThread,
)
from hmars_rl.service.session import Session, SessionError, WorldCache  # noqa: E402
from hmars_rl.service.workers import SessionStore  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

# 18 x 23 (not square: swapped axes fail), a wall with two gaps and a few pillars.
GRID = [
    "." * 23,
    "." * 23,
    "..@@.........@@........",
    "..@@.........@@........",
    "." * 23,
    "@@@@@@@@@..@@@@@@@..@@@",
    "." * 23,
    "....@..........@.......",
    "....@..........@.......",
    "." * 23,
    "." * 23,
    "........@@@@...........",
    "." * 23,
    "." * 23,
    "...@...........@@......",
    "." * 23,
    "." * 23,
    "." * 23,
]
STEPS = 40


def base_env(tmp_path: Path) -> EnvConfig:
    env = EnvConfig(targets=TargetConfig(n_targets=3, n_hotspots=2, hotspot_sigma=3.0), max_steps=STEPS)
    return dataclasses.replace(env, hierarchy=dataclasses.replace(env.hierarchy, cache_dir=str(tmp_path / "cache")))


def open_message(session: str, seed: int = 1, **extra) -> dict:
    msg = {"type": "open", "session": session, "map": {"grid": GRID}, "seed": seed,
           "streams": [{"human": "human_0", "modality": "both", "heatmap": 1},
                       {"human": "human_1", "modality": "prescriptive"}]}
    return {**msg, **extra}


def follow(session: Session) -> dict:
    """The tick a compliant client sends: every human takes its shown path's action."""
    free = session.world.grid.free
    out = {}
    for i, n in session.humans:
        pos = [int(x) for x in session.view.positions[i]]
        out[n] = GuidedHuman(1.0).act_on_message(session.guidance[n], pos, free, session.config.map.connectivity,
                                      session.core.defuse_action)
    return {"type": "tick", "session": session.id, "t": session.t, "humans": out}


@pytest.fixture()
def service_config(tmp_path):
    return ServiceConfig(port=0, log_dir=str(tmp_path / "logs"), workers=2)


@pytest.fixture()
def env(tmp_path):
    return base_env(tmp_path)


def sessions_of(service_cfg, env):
    return Service(service_cfg, env, GuidanceConfig())


# ------------------------------------------------------------------------------ the simulator's move rule


def test_destinations_are_where_a_step_takes_each_agent(env):
    world = WorldCache(env).get(env, GRID)
    core = SearchCore(dataclasses.replace(env, seed=3), [world], 1)
    core.reset(seed=3)
    for _ in range(5):  # from a few places, drones flying, humans walking
        dest = core.destinations(0)
        saved = core.state_dict()
        for m in range(core.n_moves):
            core.load_state_dict(saved)
            core.step(torch.full((1, core.A), m))
            assert torch.equal(core.pos[0], dest[:, m]), f"move {m}"
        core.load_state_dict(saved)
        core.step(torch.randint(1, core.n_moves, (1, core.A), generator=torch.Generator().manual_seed(_)))


# ------------------------------------------------------------------------------ sessions


def test_a_session_with_compliant_humans_plays_run_episodes_episode(env):
    """The service's loop is run_episode's with the client as the humans: with humans that take
    the shown action, the same cells, mines and rewards step by step."""
    worlds = WorldCache(env)
    msg = CLIENT_ADAPTER.validate_python(open_message("a", seed=5))
    session = Session(msg, env, GuidanceConfig(), worlds)
    served = [(session.view.positions.copy(), session.confirmed, session.defused)]
    while not session.over:
        reply = session.tick(CLIENT_ADAPTER.validate_python(follow(session)))
        served.append((session.view.positions.copy(), reply["confirmed"], reply["defused"]))

    cfg = dataclasses.replace(env, seed=5)
    ep = make_episode(cfg, "hmars", world=session.world, compliance=1.0)
    team = TeamGuidance(GuidanceConfig(), cfg, session.world, ep.core.agent_names, ep.core.agent_group)
    team.set_modality("human_0", "both")
    team.set_heatmap("human_0", 1)
    team.set_modality("human_1", "prescriptive")
    reference = []
    hook = team.hook()

    def on_step(view, decisions):
        reference.append(view.positions.copy())
        hook(view, decisions)

    log = run_episode(ep.core, ep.planner, humans=ep.humans, seed=5, on_step=on_step)
    reference.append(ep.core.pos[0].numpy().copy())
    assert len(served) == len(reference) == log.steps + 1
    for t, ((pos, _, _), ref) in enumerate(zip(served, reference)):
        assert np.array_equal(pos, ref), f"step {t}: {pos.tolist()} != {ref.tolist()}"
    assert [c for _, c, _ in served[1:]] == log.confirmed
    assert [d for _, _, d in served[1:]] == log.defused
    assert session.confirmed > 0  # the episode did something


def test_sessions_on_one_world_tick_in_parallel_threads_as_they_tick_alone(env):
    """The sessions of a service share a world (its planner tables) and tick in parallel threads."""
    worlds = WorldCache(env)

    def play(seed: int, barrier=None) -> list[str]:
        s = Session(CLIENT_ADAPTER.validate_python(open_message(f"p{seed}", seed)), env, GuidanceConfig(), worlds)
        out = []
        while not s.over:
            if barrier is not None:
                barrier.wait(30)
            out.append(canonical(s.tick(CLIENT_ADAPTER.validate_python(follow(s)))["agents"]))
        return out

    alone = {seed: play(seed) for seed in (11, 12)}
    together: dict[int, list[str]] = {}
    barrier = threading.Barrier(2)
    threads = [threading.Thread(target=lambda k=k: together.__setitem__(k, play(k, barrier))) for k in (11, 12)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(120)
    assert len(alone[11]) == len(alone[12]) == STEPS
    assert together == alone


def test_a_learned_team_session_replays_from_its_log(tmp_path, env):
    """The learned planner behind a session, and its log replayed (as a restart does) to the
    same state: resume needs every planner to be deterministic for a seed."""
    store = SessionStore(tmp_path / "logs", False, env, GuidanceConfig())
    msg = open_message("L", 2, planner="learned", checkpoint=str(ROOT / "checkpoints" / "default.pt"))
    store.open(CLIENT_ADAPTER.validate_python(msg))
    session = store.sessions["L"][0]
    for _ in range(6):
        store.apply("L", CLIENT_ADAPTER.validate_python(follow(session)))
    store.close()
    again, lines = replay(tmp_path / "logs" / "L.jsonl", store.open_session)
    assert lines == 7 and again.t == 6
    assert canonical(again.last_reply) == canonical(session.last_reply)
    with pytest.raises(SessionError, match="needs a checkpoint path or an export folder"):
        Session(CLIENT_ADAPTER.validate_python(open_message("M", planner="learned")), env, GuidanceConfig(),
                WorldCache(env))


def close(a, b, tol: float = 1e-5) -> bool:
    """Equal JSON trees, floats to ``tol`` (an action's probability through onnxruntime and torch)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(close(a[k], b[k], tol) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(close(x, y, tol) for x, y in zip(a, b))
    if isinstance(a, float):
        return isinstance(b, float) and abs(a - b) <= tol
    return a == b


def test_a_session_of_an_export_folder_plays_as_the_checkpoint_it_came_from(tmp_path, env):
    """``exported``: the ONNX models act (onnxruntime), with the checkpoint's moves and guidance."""
    checkpoint = str(ROOT / "checkpoints" / "default.pt")
    worlds = WorldCache(env)
    torch_session = Session(CLIENT_ADAPTER.validate_python(open_message("T", 4, planner="learned", checkpoint=checkpoint)),
                            env, GuidanceConfig(), worlds)
    export_team(load_policy(checkpoint), env, torch_session.world, tmp_path / "export")
    onnx_session = Session(CLIENT_ADAPTER.validate_python(open_message("T", 4, planner="learned",
                                                                       exported=str(tmp_path / "export"))),
                           env, GuidanceConfig(), worlds)
    for _ in range(12):
        tick = follow(torch_session)
        assert follow(onnx_session) == tick
        want, got = torch_session.tick(CLIENT_ADAPTER.validate_python(tick)), \
            onnx_session.tick(CLIENT_ADAPTER.validate_python(tick))
        assert got["agents"] == want["agents"] and close(got["guidance"], want["guidance"])
    with pytest.raises(SessionError, match="only the learned planner takes one"):
        Session(CLIENT_ADAPTER.validate_python(open_message("U", exported=str(tmp_path))), env, GuidanceConfig(), worlds)
    with pytest.raises(SessionError, match="one of them"):
        Session(CLIENT_ADAPTER.validate_python(open_message("U", planner="learned", checkpoint=checkpoint,
                                                            exported=str(tmp_path))), env, GuidanceConfig(), worlds)


def test_a_refused_tick_changes_nothing_and_names_the_problem(env):
    session = Session(CLIENT_ADAPTER.validate_python(open_message("b")), env, GuidanceConfig(), WorldCache(env))
    good = follow(session)
    at = [int(x) for x in session.view.positions[session.humans[0][0]]]
    before = canonical(session.state())
    free = session.world.grid.free
    wall = [int(x) for x in np.argwhere(~free)[0]]
    cases = {
        "off the 18x23 map": [18, 3],
        "inside an obstacle": wall,
        "2 cells from": [at[0] + 2 if at[0] + 2 < 18 else at[0] - 2, at[1]],
    }
    for needle, cell in cases.items():
        bad = json.loads(json.dumps(good))
        bad["humans"]["human_0"] = {"position": cell, "action": "move"}
        if needle == "2 cells from" and not free[cell[0], cell[1]]:
            continue
        with pytest.raises(SessionError, match=needle) as exc:
            session.tick(CLIENT_ADAPTER.validate_python(bad))
        assert exc.value.code == "bad_move"
        assert canonical(session.state()) == before
    stale = {**good, "t": 7}
    with pytest.raises(SessionError, match="the session is at t=0"):
        session.tick(CLIENT_ADAPTER.validate_python(stale))
    missing = {**good, "humans": {"human_0": good["humans"]["human_0"]}}
    with pytest.raises(SessionError, match="missing human_1"):
        session.tick(CLIENT_ADAPTER.validate_python(missing))
    assert canonical(session.state()) == before
    assert session.tick(CLIENT_ADAPTER.validate_python(good))["t"] == 1


def test_modality_and_heatmap_change_mid_session(env):
    session = Session(CLIENT_ADAPTER.validate_python(open_message("c")), env, GuidanceConfig(), WorldCache(env))
    assert session.guidance["human_1"]["heatmap"] is None and session.guidance["human_0"]["heatmap"]["type"] == 1
    reply = session.configure(CLIENT_ADAPTER.validate_python(
        {"type": "configure", "session": "c", "human": "human_1", "modality": "descriptive", "heatmap": 2}))
    assert (reply["modality"], reply["heatmap"], reply["from_t"]) == ("descriptive", 2, 1)
    session.tick(CLIENT_ADAPTER.validate_python(follow(session)))
    g = session.guidance["human_1"]
    assert g["path"] is None and g["heatmap"]["type"] == 2 and g["heatmap"]["kind"] == "regions"
    with pytest.raises(SessionError, match="not a human of this session"):
        session.configure(CLIENT_ADAPTER.validate_python(
            {"type": "configure", "session": "c", "human": "human_7", "modality": "both"}))


def test_a_packed_session_sends_the_json_sessions_heatmaps_as_base64(env):
    """heatmap_encoding packed: the same episode, each heatmap's entries as base64 arrays that
    decode to the JSON form's (values as float32), schema version 1.1, valid by the schemas."""
    guidance = message_schema()
    server = Draft202012Validator(server_schema(), registry=Registry().with_resource(
        guidance["$id"], Resource.from_contents(guidance)))
    plain = Session(CLIENT_ADAPTER.validate_python(open_message("j")), env, GuidanceConfig(), WorldCache(env))
    packed = Session(CLIENT_ADAPTER.validate_python(open_message("j", heatmap_encoding="packed")), env,
                     GuidanceConfig(), WorldCache(env))
    packed.configure(CLIENT_ADAPTER.validate_python({"type": "configure", "session": "j", "human": "human_1",
                                                     "modality": "descriptive", "heatmap": 2}))
    plain.configure(CLIENT_ADAPTER.validate_python({"type": "configure", "session": "j", "human": "human_1",
                                                    "modality": "descriptive", "heatmap": 2}))
    width, kinds = plain.world.grid.width, set()
    for _ in range(6):
        tick = CLIENT_ADAPTER.validate_python(follow(plain))
        a, b = plain.tick(tick), packed.tick(tick)
        server.validate(b)
        for human, msg in a["guidance"].items():
            other = b["guidance"][human]
            assert other["schema_version"] == "1.1" and msg["schema_version"] == "1.0"
            hm, packed_hm = msg["heatmap"], other["heatmap"]
            assert "packed" in packed_hm and "cells" not in packed_hm and "regions" not in packed_hm
            kinds.add(hm["kind"])
            rows = unpack_heatmap(packed_hm, width)[hm["kind"]]
            want = np.array(hm[hm["kind"]], dtype=np.float64)
            got = np.array(rows, dtype=np.float64)
            np.testing.assert_array_equal(got[:, :-1], want[:, :-1])  # the same cells / regions
            np.testing.assert_array_equal(got[:, -1], want[:, -1].astype(np.float32))
            strip = {k: v for k, v in hm.items() if k not in ("cells", "regions")}
            assert {k: v for k, v in packed_hm.items() if k != "packed"} == strip
            assert {k: v for k, v in other.items() if k not in ("heatmap", "schema_version")} == \
                {k: v for k, v in msg.items() if k not in ("heatmap", "schema_version")}
    assert kinds == {"cells", "regions"}


# ------------------------------------------------------------------------------ the service


def test_sessions_over_websockets_log_resume_and_analyse(service_config, env):
    """Two sessions at once over the wire give the in-process episodes; a new service resumes
    both from their logs at the last tick; a log replays offline into leadership and fluency."""
    results = {}

    def play(sid, seed, ticks):
        with ServiceClient(url) as client:
            results[sid] = play_episode(client, open_message(sid, seed), max_ticks=ticks)

    with ServiceThread(sessions_of(service_config, env)) as port:
        url = f"ws://127.0.0.1:{port}"
        threads = [threading.Thread(target=play, args=(sid, seed, ticks)) for sid, seed, ticks
                   in (("s1", 2, STEPS), ("s2", 3, 12))]
        for th in threads:
            th.start()
        for th in threads:
            th.join(120)
    assert set(results) == {"s1", "s2"}
    assert results["s1"]["steps"] == STEPS or results["s1"]["terminated"]
    assert results["s2"]["steps"] == 12

    # The same episode in process.
    local = Session(CLIENT_ADAPTER.validate_python(open_message("s1", 2)), env, GuidanceConfig(), WorldCache(env))
    while not local.over:
        local.tick(CLIENT_ADAPTER.validate_python(follow(local)))
    last = results["s1"]["replies"][-1]
    assert canonical({**local.state(), "guidance": {}}) == canonical({**{k: last[k] for k in local.state()},
                                                                       "guidance": {}})

    logs = Path(service_config.log_dir)
    assert sorted(p.name for p in logs.glob("*.jsonl")) == ["s1.jsonl", "s2.jsonl"]
    assert len((logs / "s2.jsonl").read_text().splitlines()) == 1 + 12
    # A crash in the middle of writing a line: that tick's reply never left, it is dropped.
    with open(logs / "s2.jsonl", "a") as f:
        f.write('{"kind": "tick", "request": {"type": "ti')

    with ServiceThread(sessions_of(service_config, env)) as port:
        with ServiceClient(f"ws://127.0.0.1:{port}") as client:
            r = client.request({"type": "resume", "session": "s2"})
            assert r["type"] == "resumed" and r["t"] == 12
            assert canonical({k: v for k, v in r.items() if k not in ("type", "id")}) == canonical(
                {k: v for k, v in results["s2"]["replies"][-1].items() if k not in ("type", "id", "replayed")})
            s2 = Session(CLIENT_ADAPTER.validate_python(open_message("s2", 3)), env, GuidanceConfig(), WorldCache(env))
            for _ in range(12):
                s2.tick(CLIENT_ADAPTER.validate_python(follow(s2)))
            nxt = client.request(follow(s2))
            assert nxt["t"] == 13 and canonical(nxt["agents"]) == canonical(s2.tick(
                CLIENT_ADAPTER.validate_python(follow(s2)))["agents"])
            closed = client.request({"type": "close", "session": "s1"})
            assert closed["type"] == "closed"

    analysis = analyse_log(logs / "s1.jsonl", SessionStore(logs, False, env, GuidanceConfig()).open_session)
    replies = results["s1"]["replies"]
    assert analysis["steps"] == len(replies) - 1 and analysis["defused"] == replies[-1]["defused"]
    # Fluency's human idle share against the replies: a step where neither human's cell changed
    # and neither defused is idle (a defuse counts only while a mine advanced; none here is idle
    # by the replies alone, so compare the moves-only bound).
    moved = [any(a["position"] != b["position"] for a, b in zip(r0["agents"], r1["agents"]) if a["group"] == "humans")
             for r0, r1 in zip(replies[:-1], replies[1:])]
    assert analysis["fluency"]["human_idle"] <= 1 - np.mean(moved) + 1e-12
    assert analysis["fluency"]["steps"] == len(moved)
    assert 0.0 <= analysis["heatmap_share"]["human_0"] <= 1.0 and analysis["heatmap_share"]["human_1"] == 0.0


def test_sessions_in_worker_processes_play_as_in_process(service_config, env):
    """Two sessions placed on two worker processes give the episodes of this process."""
    cfg = dataclasses.replace(service_config, processes=True, workers=2)
    service = sessions_of(cfg, env)
    with ServiceThread(service, start_timeout_s=300) as port:
        with ServiceClient(f"ws://127.0.0.1:{port}") as client:
            played = {sid: play_episode(client, open_message(sid, seed), max_ticks=8)
                      for sid, seed in (("w1", 4), ("w2", 6))}
        assert sorted(service.workers.owner.values()) == [0, 1]
    for sid, seed in (("w1", 4), ("w2", 6)):
        local = Session(CLIENT_ADAPTER.validate_python(open_message(sid, seed)), env, GuidanceConfig(), WorldCache(env))
        for _ in range(8):
            local.tick(CLIENT_ADAPTER.validate_python(follow(local)))
        assert canonical(played[sid]["replies"][-1]) == canonical(local.last_reply)


def test_bad_input_gets_an_error_and_leaves_sessions_and_service_running(service_config, env):
    cfg = dataclasses.replace(service_config, max_message_bytes=200_000, max_messages_per_s=20.0, burst=20)
    with ServiceThread(sessions_of(cfg, env)) as port:
        url = f"ws://127.0.0.1:{port}"
        with ServiceClient(url) as client:
            opened = client.request(open_message("x"))
            local = Session(CLIENT_ADAPTER.validate_python(open_message("x")), env, GuidanceConfig(), WorldCache(env))
            assert canonical(opened) == canonical(local.last_reply)
            good = follow(local)

            def error(message) -> dict:
                reply = client.request(message, check=False)
                assert reply["type"] == "error", reply
                return reply

            assert error("{not json")["code"] == "malformed"
            assert error("[1, 2]")["code"] == "malformed"
            big = error(json.dumps({**good, "pad": "x" * 300_000}))
            assert big["code"] == "too_large" and "limit is 200,000" in big["message"]
            r = error({**good, "colour": "red"})
            assert (r["code"], r["message"]) == ("invalid", "colour: unknown field")
            r = error({**good, "humans": {"human_0": {**good["humans"]["human_0"], "speed": 2},
                                          "human_1": good["humans"]["human_1"]}})
            assert r["message"] == "humans.human_0.speed: unknown field"
            assert error({**good, "t": "0"})["message"].startswith("t: Input should be a valid integer")
            assert error({"type": "jump"})["message"].startswith("type: unknown message type 'jump'")
            assert error({**good, "session": "nobody"})["code"] == "unknown_session"
            off = {**good, "humans": {**good["humans"], "human_1": {"position": [3, 99]}}}
            assert "off the 18x23 map" in error(off)["message"]
            assert error(open_message("x"))["code"] == "session_exists"
            # The session went on untouched: the good tick gives the in-process reply.
            assert canonical(client.request(good)) == canonical({**local.tick(CLIENT_ADAPTER.validate_python(good))})

        # Disconnect in the middle of a tick: the tick is applied and logged; its repeat is answered again.
        second = follow(local)
        client = ServiceClient(url)
        client.send(second)
        client.close()
        expected = local.tick(CLIENT_ADAPTER.validate_python(second))
        with ServiceClient(url) as client:
            again = client.request(second)
            assert again["replayed"] is True and again["t"] == 2
            assert canonical({**again, "replayed": False}) == canonical(expected)
            assert client.request({"type": "resume", "session": "x"})["t"] == 2

        # A flood closes that connection only; the session and the service go on.
        flood = ServiceClient(url)
        with pytest.raises(ConnectionClosed) as closed:
            for _ in range(500):
                flood.send({"type": "resume", "session": "x"})
            for _ in range(500):
                flood.receive()
        assert closed.value.rcvd is not None and closed.value.rcvd.code == POLICY_VIOLATION
        assert "flood" in closed.value.rcvd.reason
        with ServiceClient(url) as client:
            nxt = follow(local)
            assert canonical(client.request(nxt)) == canonical(local.tick(CLIENT_ADAPTER.validate_python(nxt)))


def test_a_wrong_token_gets_no_connection(service_config, env):
    cfg = dataclasses.replace(service_config, token="s3cret")
    with ServiceThread(sessions_of(cfg, env)) as port:
        url = f"ws://127.0.0.1:{port}"
        for token in (None, "guess"):
            with pytest.raises(InvalidStatus) as exc:
                ServiceClient(url, token=token, timeout_s=10)
            assert exc.value.response.status_code == 401
        with ServiceClient(f"{url}/?token=s3cret") as client:
            assert client.request({"type": "resume", "session": "none"}, check=False)["code"] == "unknown_session"
        with ServiceClient(url, token="s3cret") as client:
            assert client.request(open_message("tok"))["t"] == 0


# ------------------------------------------------------------------------------ schemas


def test_the_schema_files_are_the_codes():
    for name, schema in (("service_client.schema.json", client_schema()), ("service_server.schema.json", server_schema())):
        Draft202012Validator.check_schema(schema)
        assert json.loads((ROOT / "docs" / name).read_text()) == schema, f"docs/{name}: run hmars serve --schemas docs"


def test_real_messages_follow_the_schemas(env):
    guidance = message_schema()
    registry = Registry().with_resource(guidance["$id"], Resource.from_contents(guidance))
    server = Draft202012Validator(server_schema(), registry=registry)
    client = Draft202012Validator(client_schema())
    session = Session(CLIENT_ADAPTER.validate_python(open_message("v")), env, GuidanceConfig(), WorldCache(env))
    server.validate(session.last_reply)
    for _ in range(3):
        tick = follow(session)
        client.validate(tick)
        server.validate(session.tick(CLIENT_ADAPTER.validate_python(tick)))
    client.validate(open_message("v"))
    bad = session.last_reply | {"guidance": {"human_0": {"t": "x"}}}
    assert not server.is_valid(bad)
    assert not client.is_valid({**follow(session), "extra": 1})


def test_cli_writes_the_schemas_and_refuses_a_bad_port(tmp_path, capsys):
    assert cli_main(["serve", "--schemas", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "service_client.schema.json").read_text()) == client_schema()
    assert cli_main(["serve", "--port", "70000", "--log-dir", str(tmp_path / "l")]) == 2
    assert "--port" in capsys.readouterr().err


# ------------------------------------------------------------------------------ speed-ups change no answer

#: sha256 of the log :func:`boston_log` writes, as main wrote it at 2e4d5bd (before the second
#: round of issue 30 made the tick faster): 50 ticks and a configure of a seed-3 H-MARS session
#: on Boston_0_256, 2 drones and 2 humans of compliance 0.9, one with the state-PMF heatmap (4096
#: cells a message). A change meant to alter the answers updates it; a speed-up must not.
BOSTON_LOG_SHA256 = "07e10aaadabd9a474535da4b3dfdd683d80c6cdbe1b39a1dee6ec90c7b3aba6e"


def boston_log(log_dir: Path, cache_dir: Path, ticks: int = 50) -> bytes:
    exp = load_config()
    env = dataclasses.replace(exp.env, hierarchy=dataclasses.replace(exp.env.hierarchy, cache_dir=str(cache_dir)))
    store = SessionStore(log_dir, False, env, exp.guidance)
    store.open(CLIENT_ADAPTER.validate_python({
        "type": "open", "session": "d", "map": {"name": "Boston_0_256"}, "team": {"drones": 2, "humans": 2},
        "planner": "hmars", "seed": 3, "max_steps": 300,
        "streams": [{"human": "human_1", "modality": "descriptive", "heatmap": 1}]}))
    session = store.sessions["d"][0]
    humans = {n: GuidedHuman(0.9, seed=10 + i) for i, n in enumerate(["human_0", "human_1"])}
    free = session.world.grid.free
    for k in range(ticks):
        if k == ticks // 2:
            store.apply("d", CLIENT_ADAPTER.validate_python({"type": "configure", "session": "d", "human": "human_0",
                                                             "heatmap": 2, "modality": "dynamic"}))
        where = {a["name"]: a["position"] for a in session.state()["agents"]}
        moves = {n: h.act_on_message(session.guidance[n], where[n], free, session.config.map.connectivity,
                                     session.core.defuse_action) for n, h in humans.items()}
        store.apply("d", CLIENT_ADAPTER.validate_python({"type": "tick", "session": "d", "t": session.t,
                                                         "humans": moves}))
    store.apply("d", CLIENT_ADAPTER.validate_python({"type": "close", "session": "d"}))
    return (log_dir / "d.jsonl").read_bytes()


def test_a_fixed_seed_boston_session_logs_byte_for_byte_what_it_logged_before_the_speed_ups(tmp_path):
    log = boston_log(tmp_path / "logs", tmp_path / "cache")
    lines = log.decode().splitlines(keepends=True)
    assert len(lines) == 1 + 50 + 1 + 1  # open, the ticks, the configure, close
    assert json.loads(lines[-2])["reply"]["t"] == 50
    # The open request echoes every field of the protocol, the optional heatmap_encoding added
    # since included: the line as main wrote it is this one without it (same order, same numbers).
    first = json.loads(lines[0])
    assert first["request"].pop("heatmap_encoding") == "json" and first["request"].pop("exported") is None
    lines[0] = json.dumps(first, separators=(",", ":")) + "\n"
    assert hashlib.sha256("".join(lines).encode()).hexdigest() == BOSTON_LOG_SHA256
