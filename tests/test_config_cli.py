"""Configs round-trip and refuse bad input; the CLI turns user mistakes into one line, exit 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from hmars_rl.cli import main
from hmars_rl.config import dump_yaml, field_docs, from_dict, load_yaml, to_dict
from hmars_rl.envs.config import GroupConfig
from hmars_rl.errors import ConfigError
from hmars_rl.experiment import DEFAULT_CONFIG, ExperimentConfig, load_config


def test_default_yaml_loads_and_round_trips(tmp_path):
    cfg = load_config()
    # The YAML spells out the dataclass defaults but one: the learned team's task masks idle
    # defusing, while the simulator's default keeps the plain mask the tabular planners are tested on.
    assert cfg.env.defuse.mask_idle and not from_dict(ExperimentConfig, {}).env.defuse.mask_idle
    assert cfg == from_dict(ExperimentConfig, {"env": {"defuse": {"mask_idle": True}}})
    path = tmp_path / "again.yaml"
    dump_yaml(cfg, path)
    assert load_yaml(ExperimentConfig, path) == cfg
    assert from_dict(ExperimentConfig, yaml.safe_load(dump_yaml(cfg))) == cfg


#: The leaves where configs/default.yaml differs from the dataclass defaults, on purpose.
DEFAULT_YAML_OVERRIDES = {"env.defuse.mask_idle"}


def test_default_yaml_names_only_its_overrides_of_the_dataclass_defaults():
    """The dataclasses hold the defaults; configs/default.yaml (what `make train` runs) names only
    the fields it sets otherwise, and a leaf that restates or drifts from them fails here, by name."""
    written = yaml.safe_load(DEFAULT_CONFIG.read_text())
    defaults = to_dict(ExperimentConfig())
    differ, restated = [], []

    def walk(node, default, path):
        for k, v in node.items():
            assert isinstance(default, dict) and k in default, f"{path}{k}: no such field"
            if isinstance(v, dict) and isinstance(default[k], dict) and default[k]:
                walk(v, default[k], f"{path}{k}.")
            elif v != default[k]:
                differ.append(f"{path}{k}: default.yaml {v!r}, dataclass {default[k]!r}")
            else:
                restated.append(f"{path}{k}")

    walk(written, defaults, "")
    assert restated == [], f"configs/default.yaml restates dataclass defaults: {restated}"
    assert sorted(d.split(":")[0] for d in differ) == sorted(DEFAULT_YAML_OVERRIDES), differ


@pytest.mark.parametrize("path", ["configs/long.yaml", "configs/streets.yaml", "experiments/configs/region_hidden32.yaml",
                                  "experiments/configs/validation.yaml", "experiments/configs/no_mask_idle.yaml",
                                  "experiments/configs/independent_draws.yaml", "experiments/configs/validation_window7.yaml"])
def test_benchmark_configs_differ_from_the_default_only_where_they_say(path):
    root = Path(__file__).resolve().parent.parent
    cfg, default = to_dict(load_config(root / path)), to_dict(load_config())
    changed = {f"{s}.{k}" for s in ("env", "train") for k, v in cfg[s].items() if v != default[s][k]}
    expected = {"configs/long.yaml": {"train.name", "train.train_maps", "train.checkpoint_every", "train.teacher",
                                      "train.ppo"},
                "configs/streets.yaml": {"env.map", "env.max_steps", "train.name", "train.train_maps",
                                         "train.street_maps", "train.policy",
                                         "train.teacher", "train.ppo", "train.eval"},
                "experiments/configs/region_hidden32.yaml": {"train.name", "train.policy", "train.eval"},
                "experiments/configs/validation.yaml": {"train.eval"},
                "experiments/configs/no_mask_idle.yaml": {"env.defuse", "train.eval"},
                "experiments/configs/independent_draws.yaml": {"env.defuse", "train.eval", "train.policy"},
                "experiments/configs/validation_window7.yaml": {"env.observation", "train.eval"}}[path]
    assert changed == expected
    assert load_config(root / path).train.ppo.epochs == 1  # the default's schedule, no pin


def test_every_field_has_a_docstring():
    import dataclasses

    def walk(cls):
        for f in dataclasses.fields(cls):
            assert f.metadata.get("doc"), f"{cls.__name__}.{f.name} has no docstring"
            default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
            if dataclasses.is_dataclass(default):
                walk(type(default))

    walk(ExperimentConfig)
    assert "detection" in field_docs(GroupConfig)["pd"]


@pytest.mark.parametrize("data,match", [
    ({"env": {"max_steps": "many"}}, r"env\.max_steps: expected an integer, got 'many'"),
    ({"env": {"drones": {"pd": 1.2}}}, r"env\.drones\.pd: must lie in \[0, 1\], got 1\.2"),
    ({"env": {"humans": {"pfa": -0.1}}}, r"env\.humans\.pfa"),
    ({"env": {"nmae": 3}}, r"env\.nmae: unknown key"),
    ({"env": {"defuse": {"mode": "triple"}}}, r"env\.defuse\.mode: expected one of"),
    ({"env": {"humans": {"count": 1}}}, r"defuse\.mode: 'dyadic' needs 2 agents .* has 1"),
    ({"env": {"map": {"source": "file"}}}, r"env\.map\.name: required"),
    ({"env": {"start_cells": [[0, 0]]}}, r"env\.start_cells: 1 cells given for 4 agents"),
    ({"env": {"drones": {"speed": True}}}, r"env\.drones\.speed: expected an integer"),
])
def test_bad_configs_name_the_field_and_value(data, match):
    with pytest.raises(ConfigError, match=match):
        from_dict(ExperimentConfig, data)


def test_partial_section_keeps_the_field_default():
    cfg = from_dict(ExperimentConfig, {"env": {"humans": {"pd": 0.7}}})
    assert cfg.env.humans.pd == 0.7 and cfg.env.humans.can_defuse  # not GroupConfig's bare default


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hmars_rl.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300)


def test_cli_bad_inputs_give_one_line_and_exit_2(tmp_path):
    bad_map = tmp_path / "bad.map"
    bad_map.write_text("type octile\nheight 3\nwidth 4\nmap\n....\n....\n")  # truncated: 2 of 3 rows
    blocked = tmp_path / "blocked.map"
    blocked.write_text("type octile\nheight 2\nwidth 2\nmap\n@@\n@@\n")
    bad_cfg = tmp_path / "bad.yaml"
    bad_cfg.write_text("env:\n  humans:\n    pd: 2.0\n")
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text("env:\n  colour: blue\n")
    inside = tmp_path / "inside.yaml"
    inside.write_text("env:\n  start_cells: [[0, 0], [0, 0], [0, 0], [0, 0]]\n")
    cases = [
        (["world", str(bad_map)], "bad.map"),
        (["world", str(blocked)], "no free cell"),
        (["world", "No_such_map_9"], "movingai.com/benchmarks"),
        (["world", "--config", str(bad_cfg)], "env.humans.pd"),
        (["world", "--config", str(unknown)], "env.colour: unknown key"),
        (["demo", "--config", str(inside), "--out", str(tmp_path / "o"), "--quiet"], "env.start_cells[2]: [0, 0] (a walking agent) is inside an obstacle"),
    ]
    for args, needle in cases:
        res = run_cli(*args)
        assert res.returncode == 2, (args, res.stderr)
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("hmars: error:"), (args, res.stderr)
        assert needle in lines[0], (args, lines[0])
        assert "Traceback" not in res.stderr


def test_world_command_prints_and_writes_json(tmp_path):
    out = tmp_path / "world.json"
    assert main(["world", "den312d", "--no-cache", "--json", str(out), "--render", str(tmp_path / "p.png")]) == 0
    data = json.loads(out.read_text())
    assert data["map"] == "den312d" and data["free_cells"] > 0
    assert data["regions"] == [round(data["free_cells"] ** 0.5)]
    assert data["edge_cut"][0] > 0
    assert (tmp_path / "p.png").stat().st_size > 10_000


def test_demo_command_writes_pictures(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--steps", "20", "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["simulation"]["env_steps"] == 20 * 16
    assert (out / "partition.png").is_file() and (out / "belief.png").is_file()


def test_setting_a_nested_field_of_one_default_config_leaves_the_next_default_alone():
    first = ExperimentConfig()
    first.train.collector.num_collectors = 7
    first.env.defuse.radius = 9.0
    second = ExperimentConfig()
    assert second.train.collector.num_collectors != 7 and second.env.defuse.radius != 9.0
    assert load_config().train.collector.num_collectors != 7
