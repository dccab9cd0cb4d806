"""Guidance streams per human: config, the four descriptive types, hysteresis, messages, minimaps, CLI."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from jsonschema import Draft202012Validator, ValidationError
from PIL import Image

from hmars_rl.cli import main
from hmars_rl.config import dump_yaml, from_dict, load_yaml, to_dict
from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.factory import make_core
from hmars_rl.envs.view import planner_view
from hmars_rl.errors import ConfigError, HmarsError
from hmars_rl.rollout.episode import run_episode
from hmars_rl.guidance.compare import comparison_markdown, run_guidance_comparison
from hmars_rl.guidance.config import GuidanceConfig
from hmars_rl.guidance.heatmap import build_heatmap, disc_cells, resolve_type, shown_entropy_bits, shows_target
from hmars_rl.guidance.message import PACKED_SCHEMA_VERSION, SCHEMA_VERSION, heading_deg, message_schema, round_sig, validate_message
from hmars_rl.guidance.minimap import HIDDEN_RGB, for_gif, minimap, pmf_scale, stream_frame
from hmars_rl.guidance.render import BELIEF_OBSTACLE_RGB
from hmars_rl.guidance.stability import Stabiliser
from hmars_rl.world.paths import advance_path
from hmars_rl.guidance.streams import GuidanceError, TeamGuidance, check_decision
from hmars_rl.planning import make_planner
from hmars_rl.planning.base import Alternative, Decision

DOCS = Path(__file__).resolve().parents[1] / "docs"


# --------------------------------------------------------------------------------------
# A small non-square environment and one recorded episode


def small_env(**over) -> EnvConfig:
    cfg = EnvConfig()
    cfg.map = dataclasses.replace(cfg.map, height=40, width=52, seed=1)
    cfg.hierarchy = dataclasses.replace(cfg.hierarchy, cache=False)
    cfg.targets = dataclasses.replace(cfg.targets, n_targets=4, hotspot_sigma=3.0)
    cfg.max_steps = 60
    for k, v in over.items():
        setattr(cfg, k, v)
    return cfg


@pytest.fixture(scope="module")
def env_cfg() -> EnvConfig:
    return small_env()


@pytest.fixture(scope="module")
def core(env_cfg):
    return make_core(env_cfg, 1)


@pytest.fixture(scope="module")
def world(core):
    return core.worlds[0]


@pytest.fixture(scope="module")
def episode(core, env_cfg):
    """One H-MARS episode with two differently configured humans: messages and a copy of each view."""
    gcfg = from_dict(GuidanceConfig, {"streams": [{"human": "human_1", "modality": "dynamic", "heatmap": 1}],
                                      "max_heatmap_items": 300})
    team = TeamGuidance.for_view(gcfg, env_cfg, planner_view(core))
    messages: list[dict[str, dict]] = []
    # Planner settings pinned (the defaults before the H-MARS tuning): the assertions below need
    # an episode whose recommendation settles for a while, so the dynamic heatmap comes and goes.
    planner = make_planner("hmars", env_cfg, local_threshold={"drones": 0.5, "humans": 0.5},
                           travel_penalty={"drones": 0.002, "humans": 0.003})
    log = run_episode(core, planner, seed=3, max_steps=60,
                      on_step=team.hook(lambda view, m: messages.append(m)))
    return team, messages, log


def decision(cell, *, phase=3, value=1.0, alts=(), path=None, region=None, values=None, group="humans",
             name="human_0") -> Decision:
    path = np.array(path if path is not None else [cell], dtype=np.int64)
    return Decision(agent=name, group=group, action=0, phase=phase, target_cell=tuple(cell), target_region=region,
                    path=path, value=value, values=dict(values or {}), alternatives=tuple(alts))


# --------------------------------------------------------------------------------------
# Config


def test_config_defaults_round_trip_through_yaml(tmp_path):
    cfg = from_dict(GuidanceConfig, {"modality": "dynamic", "heatmap": 3,
                                     "streams": [{"human": "human_1", "modality": "prescriptive"}],
                                     "changes": [{"step": 10, "human": "human_0", "heatmap": 2}]})
    path = tmp_path / "g.yaml"
    dump_yaml(cfg, path)
    assert load_yaml(GuidanceConfig, path) == cfg
    assert from_dict(GuidanceConfig, yaml.safe_load(dump_yaml(GuidanceConfig()))) == GuidanceConfig()
    for f in dataclasses.fields(GuidanceConfig):
        assert f.metadata.get("doc"), f.name


@pytest.mark.parametrize("data,match", [
    ({"modality": "telepathic"}, r"modality: expected one of"),
    ({"heatmap": 7}, r"heatmap: expected one of"),
    ({"streams": [{"human": "human_0", "modality": "loud"}]}, r"streams\[0\]\.modality"),
    ({"changes": [{"step": 3, "human": "human_0"}]}, r"changes\[0\]\.modality, heatmap: .* sets neither"),
    ({"horizon_cells": 0}, r"horizon_cells: must be > 0, got 0"),
    ({"switch_margin": -0.5}, r"switch_margin: must be >= 0, got -0.5"),
    ({"justification": "vibes"}, r"justification: expected one of"),
    ({"streams": [{"human": "human_0"}, {"human": "human_0"}]}, r"streams: human 'human_0' has more than one"),
])
def test_bad_guidance_configs_name_the_field(data, match):
    with pytest.raises(ConfigError, match=match):
        from_dict(GuidanceConfig, data)


def test_validate_catches_values_set_in_python():
    with pytest.raises(ConfigError, match=r"modality: unknown modality 'sideways' \(known: prescriptive"):
        GuidanceConfig(modality="sideways").validate()
    with pytest.raises(ConfigError, match=r"heatmap: unknown descriptive type 5 \(known: 1 \(state_pmf\)"):
        GuidanceConfig(heatmap=5).validate()
    with pytest.raises(ConfigError, match="heatmap: unknown descriptive type True"):
        GuidanceConfig(heatmap=True).validate()


def test_unknown_human_in_the_config_is_refused(core, env_cfg):
    view = planner_view(core)
    for data, where in (({"streams": [{"human": "human_7"}]}, r"guidance\.streams\[0\]\.human: 'human_7'"),
                        ({"changes": [{"step": 1, "human": "drone_0", "modality": "both"}]},
                         r"guidance\.changes\[0\]\.human: 'drone_0' is not a human .*humans: human_0, human_1")):
        with pytest.raises(ConfigError, match=where):
            TeamGuidance.for_view(from_dict(GuidanceConfig, data), env_cfg, view)
    team = TeamGuidance.for_view(GuidanceConfig(), env_cfg, view)
    with pytest.raises(GuidanceError, match="'human_2' is not a human"):
        team.set_modality("human_2", "both")
    with pytest.raises(ConfigError, match="unknown modality 'x'"):
        team.set_modality("human_0", "x")
    with pytest.raises(ConfigError, match="unknown descriptive type 'five'"):
        team.set_heatmap("human_0", "five")


# --------------------------------------------------------------------------------------
# The four descriptive types and their load


def test_types_show_what_section_4_2_says(world):
    grid, lv = world.grid, world.finest
    p = np.random.default_rng(0).random(grid.n_free) * 0.02
    pos = tuple(int(x) for x in grid.cells[grid.n_free // 2])
    t1 = build_heatmap(world, p, 1, phase=2, position=pos)
    assert t1.kind == "cells" and t1.n_items == grid.n_free and np.array_equal(t1.values, p)
    t2 = build_heatmap(world, p, 2, phase=3, position=pos)
    assert t2.kind == "regions" and t2.n_items == lv.n_regions
    assert np.allclose(t2.values, lv.expected_targets(p)) and math.isclose(t2.values.sum(), p.sum())
    t3 = build_heatmap(world, p, 3, phase=2, position=pos, horizon_cells=4.0)
    rc = grid.cells[t3.items]
    assert ((rc - pos) ** 2).sum(1).max() <= 16
    assert np.array_equal(t3.values, p[t3.items]) and t3.centre == pos
    # Every free cell within the horizon is shown, none beyond it.
    d2 = ((grid.cells - pos) ** 2).sum(1)
    assert set(t3.items.tolist()) == set(np.flatnonzero(d2 <= 16).tolist())
    # Type 4: regional in phase 2, local PMF in phases 1 and 3; flat decides by the horizon.
    assert build_heatmap(world, p, 4, phase=2, position=pos).shown == 2
    assert build_heatmap(world, p, 4, phase=1, position=pos).shown == 3
    assert build_heatmap(world, p, 4, phase=3, position=pos).shown == 3
    assert resolve_type(4, "flat", position=(0, 0), target_cell=(3, 4), horizon_cells=5.0) == 3
    assert resolve_type(4, "flat", position=(0, 0), target_cell=(3, 5), horizon_cells=5.0) == 2


def test_entropy_of_what_is_shown():
    assert shown_entropy_bits(np.ones(64)) == pytest.approx(6.0)
    assert shown_entropy_bits(np.array([0.0, 0.3, 0.0])) == 0.0
    assert shown_entropy_bits(np.zeros(5)) == 0.0
    assert shown_entropy_bits(np.array([1.0, 1.0, 2.0])) == pytest.approx(1.5)


def test_coverage_and_salience(world):
    grid = world.grid
    p = np.full(grid.n_free, 0.01)
    pos = tuple(int(x) for x in grid.cells[0])
    near = disc_cells(world, pos, 1.0)
    far_cell = tuple(int(x) for x in grid.cells[np.argmax(((grid.cells - pos) ** 2).sum(1))])
    far = disc_cells(world, far_cell, 1.0)
    p[far] = 0.2
    local = build_heatmap(world, p, 3, phase=3, position=pos, horizon_cells=3.0)
    assert shows_target(world, local, p, near) == (1.0, pytest.approx(1.0))  # uniform nearby: the top value
    assert shows_target(world, local, p, far) == (0.0, 0.0)  # beyond the horizon: nothing of it shown
    whole = build_heatmap(world, p, 1, phase=3, position=pos)
    assert shows_target(world, whole, p, far) == (1.0, pytest.approx(1.0))
    regional = build_heatmap(world, p, 2, phase=2, position=pos)
    cov, sal = shows_target(world, regional, p, far)
    assert cov == 1.0 and 0 < sal <= 1
    assert all(math.isnan(x) for x in shows_target(world, whole, np.zeros_like(p), far))


# --------------------------------------------------------------------------------------
# Hysteresis


def straight_world():
    """A 9 x 30 open map with one region level (8 regions)."""
    from hmars_rl.world import World
    from hmars_rl.world.grid import GridMap
    from hmars_rl.world.hierarchy import build_hierarchy

    grid = GridMap.from_occupancy(np.ones((9, 30), dtype=bool), name="open9x30")
    return World(grid, build_hierarchy(grid, n_regions=8))


def row_path(r, c0, c1):
    return [(r, c) for c in range(c0, c1 + 1)] if c1 >= c0 else [(r, c) for c in range(c0, c1 - 1, -1)]


def test_hysteresis_keeps_a_target_until_a_better_one_beats_the_margin():
    w = straight_world()
    st = Stabiliser(w, margin=0.1, margin_abs=0.0)
    a = decision((4, 20), value=1.0, path=row_path(4, 5, 20))
    assert st.update(0, (4, 5), a).reason == "first"
    # The planner now prefers (4, 2) at 1.05 and rates the held (4, 20) at 1.0: within 10%.
    b = decision((4, 2), value=1.05, path=row_path(4, 6, 2), alts=[Alternative(1.0, (4, 20))])
    ev = st.update(1, (4, 6), b)
    assert ev.held and not ev.switched and ev.shown.target_cell == (4, 20) and ev.value_held == 1.0
    assert ev.shown.path[0].tolist() == [4, 6] and ev.shown.path[-1].tolist() == [4, 20]
    assert st.switches == 0 and st.raw_switches == 1 and st.holds == 1
    # 1.2 > 1.0 * 1.1: switch.
    c = decision((4, 2), value=1.2, path=row_path(4, 7, 2), alts=[Alternative(1.0, (4, 20))])
    ev = st.update(2, (4, 7), c)
    assert ev.switched and ev.reason == "better" and ev.shown.target_cell == (4, 2)
    assert st.switches == 1 and st.reasons["better"] == 1
    # The held target is not among the alternatives: the smallest listed value bounds it.
    d = decision((4, 28), value=1.25, path=row_path(4, 7, 28), alts=[Alternative(1.2, (0, 0)), Alternative(1.19, (8, 8))])
    ev = st.update(3, (4, 7), d)
    assert ev.held and ev.value_held == 1.19
    assert st.per_minute(st.switches, 2.0) == pytest.approx(1 / (4 * 2 / 60))


def test_no_switch_when_the_target_is_reached_or_defused_and_off_shows_raw():
    w = straight_world()
    st = Stabiliser(w)
    st.update(0, (4, 5), decision((4, 7), path=row_path(4, 5, 7)))
    ev = st.update(1, (4, 7), decision((4, 12), value=0.1, path=row_path(4, 7, 12)))  # standing on the old target
    assert ev.reason == "reached" and not ev.switched
    ev = st.update(2, (4, 8), decision((4, 9), values={"defuse": 1.0}, phase=1))
    assert ev.reason == "defuse" and not ev.switched and ev.shown.family == "defuse"
    # Same target within the match radius: the held one stays, no event.
    st.update(3, (4, 8), decision((4, 20), path=row_path(4, 8, 20)))
    ev = st.update(4, (4, 9), decision((4, 21), value=5.0, path=row_path(4, 9, 21)))
    assert not ev.new and ev.shown.target_cell == (4, 20)
    off = Stabiliser(w, enabled=False)
    off.update(0, (4, 5), decision((4, 20), path=row_path(4, 5, 20)))
    ev = off.update(1, (4, 6), decision((4, 2), value=1.0, path=row_path(4, 6, 2), alts=[Alternative(0.99, (4, 20))]))
    assert ev.switched and ev.reason == "off" and ev.shown.target_cell == (4, 2)


def test_a_change_of_family_or_no_alternatives_switches_at_once():
    w = straight_world()
    reg = w.finest.region_grid(w.grid)
    west, east = int(reg[4, 0]), int(reg[4, 29])
    assert reg[4, 14] not in (west, east)
    st = Stabiliser(w)
    st.update(0, (4, 14), decision((4, 20), path=row_path(4, 14, 20)))
    phase2 = dict(phase=2, values={"level": 0.0, "region": float(west)}, region=west)
    ev = st.update(1, (4, 14), decision((4, 1), value=0.1, path=row_path(4, 14, 1), **phase2))
    assert ev.reason == "family" and ev.switched and ev.shown.region_key == (0, west)
    # Phase 2 against phase 2: the held region's value comes from the matching alternative.
    east2 = dict(phase=2, values={"level": 0.0, "region": float(east)}, region=east)
    ev = st.update(2, (4, 13), decision((4, 28), value=0.105, path=row_path(4, 13, 28), **east2,
                                        alts=[Alternative(0.1, target_region=west, details={"level": 0.0})]))
    assert ev.held and ev.value_held == 0.1 and ev.shown.region_key == (0, west)
    ev = st.update(3, (4, 12), decision((4, 28), value=0.5, path=row_path(4, 12, 28), **east2))
    assert ev.reason == "unrated" and ev.switched


def test_advance_path_trims_joins_and_reroutes():
    w = straight_world()
    path = np.array(row_path(4, 2, 12))
    assert advance_path(w.grid, path, (4, 5)).tolist() == [list(c) for c in row_path(4, 5, 12)]
    joined = advance_path(w.grid, path, (3, 6))  # one step off the path: back onto it by one move
    assert joined[0].tolist() == [3, 6] and joined[1].tolist() == [4, 6] and joined[-1].tolist() == [4, 12]
    far = advance_path(w.grid, path, (0, 0))
    assert far[0].tolist() == [0, 0] and far[-1].tolist() == [4, 12]
    assert np.abs(np.diff(far, axis=0)).sum(1).max() == 1


# --------------------------------------------------------------------------------------
# Messages and the schema


def test_docs_schema_is_the_code_schema():
    written = json.loads((DOCS / "guidance_message.schema.json").read_text())
    assert written == message_schema()
    Draft202012Validator.check_schema(written)
    assert written["properties"]["schema_version"]["enum"] == [SCHEMA_VERSION, PACKED_SCHEMA_VERSION]


def test_every_message_of_an_episode_validates(episode):
    team, messages, log = episode
    assert len(messages) == log.steps and all(set(m) == {"human_0", "human_1"} for m in messages)
    for step in messages:
        for m in step.values():
            validate_message(m)
    assert {m["human_0"]["phase"] for m in messages} >= {2}
    assert any(m["human_0"]["phase"] in (1, 3) for m in messages)


def test_messages_carry_the_stream_settings_and_a_rationale(episode, world):
    team, messages, _ = episode
    h0 = [m["human_0"] for m in messages]
    h1 = [m["human_1"] for m in messages]
    assert all(m["modality"] == "both" and m["shown"] == {"prescriptive": True, "descriptive": True} for m in h0)
    assert all(m["heatmap"]["type"] == 4 for m in h0)
    for m in h0:
        assert m["heatmap"]["shown_type"] == (2 if m["phase"] == 2 else 3)
        assert m["heatmap"]["kind"] == ("regions" if m["phase"] == 2 else "cells")
        p = m["path"]
        defusing = m["rationale"]["justification"]["text"].startswith("Confirmed mine")
        assert p["cells"][-1] == p["target_cell"] or (defusing and len(p["cells"]) == 1)
        assert p["length_m"] == pytest.approx(p["length_cells"] * world.grid.cell_size_m)
        j = m["rationale"]["justification"]
        assert j["basis"] == "environment" and j["scope"] == ("global" if m["phase"] == 2 else "local")
        assert j["text"]
    # human_1: dynamic modality with the whole-map PMF, capped at 300 entries.
    assert all(m["modality"] == "dynamic" and m["path"] is not None for m in h1)
    shown = [m for m in h1 if m["heatmap"] is not None]
    assert 0 < len(shown) < len(h1)  # the heatmap comes and goes
    assert all(m["heatmap"]["type"] == 1 and m["heatmap"]["truncated"] and len(m["heatmap"]["cells"]) == 300
               and m["heatmap"]["items"] == world.grid.n_free for m in shown)
    hidden = [m for m in h1 if m["heatmap"] is None and not m["rationale"]["justification"]["text"].startswith("Confirmed")]
    assert hidden and all(m["rationale"]["justification"]["basis"] == "policy" for m in hidden)
    # Phase-2 rationale lists the next-best regions with values below the chosen one.
    p2 = [m for m in h0 if m["phase"] == 2 and m["rationale"]["alternatives"]]
    assert p2
    for m in p2:
        r = m["rationale"]
        assert r["target"]["region"] is not None and r["target"]["expected_targets"] > 0
        assert all(a["region"] is not None for a in r["alternatives"])
        # An alternative beats the shown target only when something held it: the hysteresis or
        # the planner's own commitment to a phase-2 destination.
        if any(a["margin"] < -1e-9 for a in r["alternatives"]):
            assert m["stability"]["held"] or "also considered" in r["justification"]["text"]


def test_schema_rejects_broken_messages(episode):
    _, messages, _ = episode
    good = messages[0]["human_0"]
    for broken in (
        {**good, "phase": 5},
        {**good, "modality": "loud"},
        {k: v for k, v in good.items() if k != "rationale"},
        {**good, "extra": 1},
        {**good, "schema_version": "0.9"},
        {**good, "heatmap": {**good["heatmap"], "type": 9}},
    ):
        with pytest.raises(ValidationError):
            validate_message(broken)


def test_message_helpers():
    assert round_sig(np.array([0.0123456, 123456.0, 0.0, -2.71828]), 3).tolist() == [0.0123, 123000.0, 0.0, -2.72]
    assert heading_deg((5, 5), (4, 5)) == 0.0  # up
    assert heading_deg((5, 5), (5, 6)) == 90.0  # right
    assert heading_deg((5, 5), (6, 5)) == 180.0
    assert heading_deg((5, 5), (5, 4)) == 270.0


def test_a_path_off_the_map_or_a_missing_decision_is_refused(world):
    h, w = world.grid.shape
    with pytest.raises(GuidanceError, match=rf"human_0: path cell 1 \(row={h}, col=3\) is off the {h}x{w} map"):
        check_decision(world, "human_0", decision((0, 3), path=[(h - 1, 3), (h, 3)]))
    with pytest.raises(GuidanceError, match=r"target cell \(row=-1, col=0\) is off"):
        check_decision(world, "human_0", decision((-1, 0), path=[(0, 0)]))
    with pytest.raises(GuidanceError, match="non-empty"):
        check_decision(world, "human_0", decision((0, 0), path=np.zeros((0, 2))))
    with pytest.raises(GuidanceError, match="human_1: no decision this step"):
        check_decision(world, "human_1", None)
    assert issubclass(GuidanceError, HmarsError)


# --------------------------------------------------------------------------------------
# Streams during an episode


def test_modality_changes_during_an_episode_and_any_planner_works(env_cfg):
    core = make_core(env_cfg, 1)
    gcfg = from_dict(GuidanceConfig, {"modality": "prescriptive",
                                      "changes": [{"step": 5, "human": "human_0", "modality": "descriptive",
                                                   "heatmap": 3}]})
    team = TeamGuidance.for_view(gcfg, env_cfg, planner_view(core))
    seen = []

    def sink(view, messages):
        if int(view.t[0]) == 8:
            team.set_modality("human_1", "both")
            team.set_heatmap("human_1", "regional")
        seen.append(messages)

    run_episode(core, make_planner("greedy", env_cfg), seed=1, max_steps=12, on_step=team.hook(sink))
    h0 = [m["human_0"] for m in seen]
    assert all(m["path"] is not None and m["heatmap"] is None for m in h0[:5])
    assert all(m["path"] is None and m["heatmap"]["type"] == 3 for m in h0[5:])
    h1 = [m["human_1"] for m in seen]
    assert all(m["heatmap"] is None for m in h1[:9]) and all(m["heatmap"]["type"] == 2 for m in h1[9:])
    assert all(m["phase"] == "flat" for m in h0) and all(validate_message(m) is None for m in h0 + h1)


def test_steering_makes_the_human_act_on_the_shown_recommendation():
    w = straight_world()
    cfg = EnvConfig()
    team = TeamGuidance(GuidanceConfig(switch_margin=0.5), cfg, w, ["drone_0", "human_0"], ["drones", "humans"])

    class View:
        world = w
        belief = np.full((9, 30), 0.01, dtype=np.float32)
        positions = np.array([[0, 0], [4, 5]])
        t = np.array([0])

    team.step(View, {"human_0": decision((4, 20), path=row_path(4, 5, 20)), "drone_0": decision((0, 0), group="drones")})
    View.positions = np.array([[0, 0], [4, 6]])
    View.t = np.array([1])
    new = decision((4, 2), value=1.2, path=row_path(4, 6, 2), alts=[Alternative(1.0, (4, 20))])
    new = dataclasses.replace(new, action=3)
    msgs = team.step(View, {"human_0": new, "drone_0": decision((0, 0), group="drones")})
    assert msgs["human_0"]["stability"]["held"] and msgs["human_0"]["path"]["target_cell"] == [4, 20]
    steered = team.steered({"human_0": new})
    assert steered["human_0"].target_cell == (4, 20) and steered["human_0"].values["guidance_held"] == 1.0
    from hmars_rl.planning.base import move_action

    assert steered["human_0"].action == move_action((4, 6), (4, 7)) == msgs["human_0"]["path"]["action"]


def test_summary_counts_switches_per_minute(episode):
    team, messages, log = episode
    s = team.summary()
    for name, h in s["humans"].items():
        assert h["switches"] == messages[-1][name]["stability"]["switches"]
        assert h["raw_switches"] == messages[-1][name]["stability"]["raw_switches"]
        assert h["switches_per_min"] == pytest.approx(h["switches"] / (log.steps * 2.0 / 60))
        assert h["path_changes"] <= h["raw_path_changes"] + h["switches"]


# --------------------------------------------------------------------------------------
# Minimaps


def test_minimap_frames_show_map_heatmap_arrow_and_team(core, env_cfg, tmp_path):
    from matplotlib import colormaps

    team = TeamGuidance.for_view(from_dict(GuidanceConfig, {"heatmap": 1}), env_cfg, planner_view(core))
    frames = {}

    def sink(view, messages):
        if not frames and len(messages["human_0"]["path"]["cells"]) > 8:  # a step with a path to draw
            for px in (256, 512):
                frames[px] = stream_frame(team, view, "human_0", px=px, zoom="map")

    run_episode(core, make_planner("hmars", env_cfg), seed=3, max_steps=30, on_step=team.hook(sink))
    assert frames
    grid = core.worlds[0].grid
    for px in (256, 512):
        im = frames[px]
        assert im.width == px  # the longer side (52 columns)
        a = np.asarray(im).astype(int)
        top = a.shape[0] - round(grid.height * px / grid.width)  # caption + bar heights
        assert top > 0
        obstacle = np.array(BELIEF_OBSTACLE_RGB) * 255
        assert (np.abs(a - obstacle).max(-1) <= 2).sum() > 50  # obstacles drawn in their grey
        vir = (colormaps["viridis"](np.linspace(0, 1, 8))[:, :3] * 255)
        assert sum((np.abs(a - v).max(-1) <= 10).sum() for v in vir) > 200  # the heatmap is viridis
        assert (a == 255).all(-1).sum() > 40  # the white arrow / path
        assert (np.abs(a - [255, 140, 0]).max(-1) <= 10).sum() > 20  # the human
    im = frames[256]
    im.save(tmp_path / "f.png")
    assert Image.open(tmp_path / "f.png").size == im.size
    # On the fixed GIF palette the human stays orange (an adaptive palette turned it yellow).
    g = np.asarray(for_gif(im).convert("RGB")).astype(int)
    assert (np.abs(g - [255, 140, 0]).max(-1) == 0).sum() > 20


def test_minimap_type_3_zooms_on_the_human_and_hides_the_rest(world):
    grid = world.grid
    p = np.full(grid.n_free, 0.01)
    pos = tuple(int(x) for x in grid.cells[grid.n_free // 3])
    hm = build_heatmap(world, p, 3, phase=3, position=pos, horizon_cells=4.0)

    class View:
        positions = np.array([pos])
        agent_groups = ("humans",)
        belief = np.zeros(grid.shape, dtype=np.float32)
        mine_cells = np.zeros(0, dtype=np.int64)
        mine_confirmed = np.zeros(0, dtype=bool)
        mine_defused = np.zeros(0, dtype=bool)

    im = minimap(world, View, 0, hm, px=256)
    assert im.width == 256 and abs(im.height - 256) < 80  # a square crop of the map, plus the strips
    whole = minimap(world, View, 0, hm, px=256, zoom="map")
    a = np.asarray(whole).astype(int)
    assert (np.abs(a - np.array(HIDDEN_RGB) * 255).max(-1) <= 2).sum() > 1000  # free cells outside the horizon
    with pytest.raises(ValueError, match="zoom"):
        minimap(world, View, 0, hm, zoom="close")


def test_pmf_scale_ignores_confirmed_mines():
    p = np.full(1000, 0.001)
    p[:3] = 1.0
    assert pmf_scale(p) == pytest.approx(0.001)
    assert pmf_scale(np.zeros(4)) == 1.0


# --------------------------------------------------------------------------------------
# The command line and the comparison


@pytest.fixture(scope="module")
def small_config(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cfg") / "small.yaml"
    env = to_dict(small_env())
    env["max_steps"] = 30
    path.write_text(yaml.safe_dump({"env": env}))
    return path


def test_guide_command_writes_messages_minimaps_and_fig2(small_config, tmp_path):
    out = tmp_path / "g"
    summary_json = tmp_path / "s.json"
    rc = main(["guide", "--config", str(small_config), "--planner", "hmars", "--humans", "2", "--out", str(out),
               "--json", str(summary_json), "--steps", "16", "--frame-every", "4", "--px", "256", "--quiet",
               "--stream", "human_1=prescriptive", "--validate", "--fig2-step", "8"])
    assert rc == 0
    s = json.loads(summary_json.read_text())
    assert s["messages"] == 32 and s["guidance"]["humans"]["human_1"]["modality"] == "prescriptive"
    lines = (out / "messages.jsonl").read_text().splitlines()
    assert len(lines) == 32 and json.loads(lines[1])["human"] == "human_1"
    assert (out / "fig2_belief_t0008.png").is_file()
    for h in ("human_0", "human_1"):
        gif = Image.open(out / f"minimap_{h}.gif")
        assert gif.n_frames == 4 and gif.width == 256
        assert list(out.glob(f"minimap_{h}_t*.png"))
    assert json.loads((out / "summary.json").read_text()) == s


@pytest.mark.parametrize("extra,needle", [
    (["--modality", "loud"], "--modality: unknown modality 'loud'"),
    (["--type", "7"], "--type: unknown descriptive type 7"),
    (["--stream", "human_5=both"], "guidance.streams[0].human: 'human_5' is not a human"),
    (["--stream", "human_0"], "--stream: expected HUMAN=MODALITY[,TYPE]"),
    (["--humans", "0"], "--humans: must be >= 1, got 0"),
    (["--humans", "1"], "defuse.mode: 'dyadic' needs 2 agents"),
    (["--compliance", "2"], "--compliance: must lie in [0, 1]"),
])
def test_guide_bad_input_is_one_line_and_exit_2(small_config, tmp_path, capsys, extra, needle):
    rc = main(["guide", "--config", str(small_config), "--out", str(tmp_path / "o"), "--quiet", "--steps", "2",
               "--no-frames", *extra])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("hmars: error:") and needle in lines[0], err


def test_guide_schema_and_compare(small_config, tmp_path, capsys):
    assert main(["guide", "--schema", str(tmp_path / "s.json")]) == 0
    assert json.loads((tmp_path / "s.json").read_text()) == message_schema()
    rc = main(["guide", "--config", str(small_config), "--compare", "--episodes", "2", "--steps", "12", "--quiet",
               "--out", str(tmp_path), "--json", str(tmp_path / "c.json"), "--markdown", str(tmp_path / "c.md")])
    assert rc == 0
    result = json.loads((tmp_path / "c.json").read_text())
    assert set(result["types"]) == {"state_pmf", "regional", "local_pmf", "dynamic"}
    assert (tmp_path / "guidance_compare.png").is_file()
    t = result["types"]
    assert t["state_pmf"]["all"]["items"]["mean"] > t["regional"]["all"]["items"]["mean"]
    assert t["state_pmf"]["all"]["coverage"]["mean"] == pytest.approx(1.0)
    md = (tmp_path / "c.md").read_text()
    assert md.count("\n| ") == 5 and "Stability" in md
    assert "| 4. dynamic |" in capsys.readouterr().out


def test_comparison_measures_every_type_on_the_same_steps(world, env_cfg):
    res = run_guidance_comparison(world, env_cfg, episodes=1, steps=10, seed=2, progress=False)
    n = {name: row["all"]["items"]["n"] for name, row in res["types"].items()}
    assert len(set(n.values())) == 1 and n["dynamic"] == 10 * env_cfg.humans.count
    assert "| 1. state pmf |" in comparison_markdown(res)


def test_a_view_of_another_map_is_refused(world):
    team = TeamGuidance(GuidanceConfig(), EnvConfig(), straight_world(), ["human_0"], ["humans"])

    class View:
        t = np.array([0])

    View.world = world
    with pytest.raises(GuidanceError, match="another map"):
        team.step(View, {"human_0": decision((0, 0))})
