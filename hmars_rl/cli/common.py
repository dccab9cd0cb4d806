"""What every verb shares: the common options, the config with --map applied, JSON output."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any, Optional

from hmars_rl.experiment import ExperimentConfig, load_config



def write_json(path: Optional[str], payload: Any) -> None:
    """Write ``payload`` as indented JSON to ``path`` (creating folders), when a path is given."""
    if path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(payload, indent=2, sort_keys=False) + "\n")


def env_config_for_map(args: argparse.Namespace) -> ExperimentConfig:
    """The config of --config, with --map / --maps-dir applied."""
    cfg = load_config(args.config)
    if getattr(args, "map", None):
        cfg.env.map = dataclasses.replace(cfg.env.map, source="file", name=args.map)
    if getattr(args, "maps_dir", None):
        cfg.env.map = dataclasses.replace(cfg.env.map, maps_dir=args.maps_dir)
    return cfg


def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="YAML config (default: configs/default.yaml)")
    p.add_argument("--json", default=None, metavar="PATH", help="also write the results as JSON")
    p.add_argument("--maps-dir", default=None, help="folder searched first for named maps")
