"""Export of a trained team to ONNX for the study simulator (DESIGN.md section 6; docs/EXPORT.md).

Per group (drones, humans) and level (region, cell) one single-file ONNX model (opset
:data:`OPSET` by default, dynamic batch, float masks) of the plain ``nn.Module`` the trainer
uses: ``<group>_region.onnx`` (``images``, ``pool``, ``mask`` -> ``logits``) and
``<group>_cell.onnx`` (``window``, ``mask`` -> ``logits``). The region model takes the pooling
matrix as an *input*, so one export serves every map of its fixed sizes (global size G, padded
region count R_max); the map enters only through the files of ``maps/``. A graph team's region
model (``policy.region_arch: graph``) reads ``tokens`` (batch, regions, F), ``adjacency``
(regions, regions) and ``mask`` (batch, regions), its ``regions`` axis dynamic: any map, any
region count.

Beside the models: ``export.json`` (the manifest: schema version, observation channels, action
map, option rules, region grid, groups and agent order, the models' tensors, the maps), its
JSON Schema ``export.schema.json``, and per map ``maps/<map>.npz`` (region of every cell, pool
matrix, region mask, adjacency, medoids). Each model's properties hold the manifest less its
``maps`` entry (key :data:`METADATA_KEY`), so a model file alone still describes itself.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import re
import warnings
from pathlib import Path
from typing import Any, Optional

import numpy as np
import onnx
import torch

from hmars_rl.config import from_dict, to_dict
from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.factory import build_grid, build_world
from hmars_rl.envs.region_tokens import max_degree, neighbour_lists, token_layout
from hmars_rl.errors import ConfigError
from hmars_rl.policies.checkpoint import env_of_checkpoint, load_policy, versions
from hmars_rl.policies.region import MASKED_LOGIT, region_pool_matrix
from hmars_rl.policies.region_graph import adjacency_matrices
from hmars_rl.world import World
from hmars_rl.world.grid import MOVE_NAMES, MOVES, n_moves
from hmars_rl.world.paths import distance_grid

#: Bump when a tensor, a channel or a manifest field changes meaning.
# 2: regional channels 6-7 are region_information and mates_goals (were entropy, obstacles);
# 3: the window's channel 6, mate_progress, and options.region_draws
# 4: region_arch, the graph region model (tokens, a dynamic regions axis), maps' adjacency_mean
SCHEMA_VERSION = 4
#: Default opset: the newest one Unity Sentis reads (7-15); ONNX Runtime and Unreal NNE read it too.
OPSET = 15
#: The model property that holds the manifest (as JSON, less ``maps``).
METADATA_KEY = "hmars_export"
MANIFEST, SCHEMA_FILE, MAPS_DIR = "export.json", "export.schema.json", "maps"
#: The batch size of the example inputs: a batch of 1 would freeze the batch dimension.
TRACE_BATCH = 2

IMAGE_CHANNELS = (  # (name, observation it comes from, value range, meaning)
    ("belief", "global", [0.0, 1.0], "mean mine probability p over the pixel's cells (p = 0 on obstacles)"),
    ("obstacles", "global", [0.0, 1.0], "share of the pixel's cells that are obstacles"),
    ("drones", "global", [0.0, None], "number of drones on the pixel (pixel of a cell: row*G//H, col*G//W)"),
    ("humans", "global", [0.0, None], "number of humans on the pixel"),
    ("self", "global", [0.0, 1.0], "1 on this agent's pixel, 0 elsewhere"),
    ("region_expected_mines", "regional", [0.0, None],
     "pixel mean over its cells of the sum of p over the cell's finest region (0 on obstacles)"),
    ("region_information", "regional", [0.0, None],
     "pixel mean over its cells of the expected entropy reduction, in bits, of one drone reading (pd, pfa of "
     "env_config.drones) summed over the cell's finest region (0 on obstacles; at most the region's cell count)"),
    ("mates_goals", "regional", [0.0, None],
     "pixel mean over its cells of the number of other agents of this agent's group whose goal region holds "
     "the cell (goals as held before this step's region choices; 0 on obstacles)"),
    ("self", "regional", [0.0, 1.0], "the same as image channel 4"),
)
WINDOW_CHANNELS = (
    ("belief", [0.0, 1.0], "mine probability p of the cell (0 off the map and on obstacles)"),
    ("blocked", [0.0, 1.0], "1 off the map or on an obstacle, else 0"),
    ("searched", [0.0, 1.0], "1 once any agent sensed the cell this episode (confirmation does not count)"),
    ("teammates", [0.0, None], "number of other agents on the cell"),
    ("goal_region", [0.0, 1.0], "1 on cells of the agent's goal region, 0 elsewhere or without a goal"),
    ("goal_progress", [-1.0, 1.0], "(d(agent) - d(cell)) / window_radius clipped to [-1, 1]; -1 where "
     "blocked or unreachable, 0 everywhere without a goal (d: path distance to the goal region)"),
    ("mate_progress", [-1.0, 1.0], "(e(agent) - e(cell)) / window_radius clipped to [-1, 1], e: straight-line "
     "distance in cells to the nearest other agent of the agent's group (ties: the lower agent index); 0 "
     "everywhere when the group has no other agent"),
)
OPTION_RULES = {
    "decide_when": [
        "the agent has no goal (episode start or reset)",
        "arrival: region_of_cell at the agent's cell == goal, and the region at the option's start != goal",
        "timeout: the option's age >= timeout",
    ],
    "on_decision": "goal = chosen region; start_region = region_of_cell at the agent's cell (-1 over an "
                   "obstacle); age = 0",
    "stay": "choosing the current region never arrives: it ends by timeout",
    "shared_draws": "with region_draws 'shared_by_humans', when the choices are sampled, the humans due in one "
                    "step draw one number u uniform in [0, 1) and each takes the first region whose cumulative "
                    "probability (its own model's, in region order) exceeds u * total; everyone else samples alone",
    "each_step": ["decide the options that are due (region models, images of the current state, its "
                  "mates_goals channel from the goals held before these decisions)",
                  "build windows and masks with the new goals; choose every agent's action (cell models)",
                  "age += 1 for every agent", "step the simulator"],
}


# ------------------------------------------------------------------------------ manifest


def _value_range(name: str, lo_hi: list, env: EnvConfig) -> list[float]:
    """A channel's [low, high]; an open high end (``None``) is the count it cannot exceed in ``env``,
    or stays ``None`` where the map bounds it (``region_information``: the largest region's cells)."""
    if lo_hi[1] is not None or name == "region_information":
        return lo_hi
    most = {"drones": env.drones.count, "humans": env.humans.count, "teammates": env.n_agents - 1,
            "region_expected_mines": env.targets.n_targets,
            "mates_goals": max(env.drones.count, env.humans.count) - 1}
    return [lo_hi[0], float(most[name])]


def action_table(connectivity: int) -> list[dict]:
    """Index -> name and (d_row, d_col) of every action: the moves of :data:`MOVES`, then defuse."""
    moves = [{"index": i, "name": MOVE_NAMES[i], "delta": [int(d) for d in MOVES[i]]}
             for i in range(n_moves(connectivity))]
    return moves + [{"index": len(moves), "name": "defuse", "delta": None}]


#: How a graph team's region tokens are computed (``tokens`` of the manifest; the definition is
#: :mod:`hmars_rl.envs.region_tokens`).
TOKEN_RULES = {
    "definition": "hmars_rl/envs/region_tokens.py (RegionTokens.actor_tokens)",
    "patch": "region k's bounding box (h x w cells) at scale = max(h, w, P) / P cells per pixel, centred: "
             "pixel (floor((r - r0) / scale) + (P - ceil(h / scale)) // 2, same for columns), clipped to P - 1",
    "patch_channels": "belief: mean p of the region's cells in the pixel; searched: their searched share; region: "
                      "the region's cells over the pixel's box cells; obstacles: blocked box cells over box cells",
    "units": "lengths in region widths, sqrt(free cells / regions); sizes in mean region sizes; information: the "
             "region's bits (one drone reading) over the mean region size",
    "adjacency": "the map's adjacency_mean array: row k is 1/deg(k) on k's neighbours",
}


def build_manifest(spec, env: EnvConfig, option_timeout: int, max_regions: int, *, opset: int = OPSET,
                   source: Optional[dict] = None, region_draws: str = "independent", region_arch: str = "cnn",
                   region_patch: int = 8) -> dict[str, Any]:
    """The manifest of an export (everything but ``maps``).

    :param spec: the team's :class:`~hmars_rl.policies.team.TeamSpec`.
    :param env: the environment config the team was trained in.
    :param option_timeout: steps after which a region option ends.
    :param max_regions: R_max, the padded region count of the region models.
    :param region_draws: how the team samples region choices (``PolicyConfig.region_draws``).
    :param region_arch: the team's region policy (``PolicyConfig.region_arch``); graph: ``region_patch``
        is its patch side.
    :param source: where the weights came from (checkpoint path and digest), or ``None``.
    """

    g, k, n_act = spec.global_size, spec.window, spec.n_actions
    actions = action_table(env.map.connectivity)
    obs = env.observation
    for what, net, cfg in (("actions", n_act, len(actions)), ("agents", len(spec.agent_groups), env.n_agents),
                           ("global_size", g, obs.global_size), ("window", k, 2 * obs.window_radius + 1)):
        if net != cfg:
            raise ConfigError(f"{what}: the networks have {net}, the environment config gives {cfg}")
    if [c[0] for c in IMAGE_CHANNELS] != list(spec.image_layout):
        raise ConfigError(f"image channels: the team observes {list(spec.image_layout)}, this exporter describes "
                          f"{[c[0] for c in IMAGE_CHANNELS]}")
    if [c[0] for c in WINDOW_CHANNELS] != list(spec.window_layout):
        raise ConfigError(f"window channels: the team observes {list(spec.window_layout)}, this exporter describes "
                          f"{[c[0] for c in WINDOW_CHANNELS]}")
    images = [{"index": i, "name": n, "observation": o, "range": _value_range(n, r, env), "meaning": m}
              for i, (n, o, r, m) in enumerate(IMAGE_CHANNELS)]
    window = [{"index": i, "name": n, "range": _value_range(n, r, env), "meaning": m}
              for i, (n, r, m) in enumerate(WINDOW_CHANNELS)]
    batch = "batch"
    models = {}
    tokens = list(token_layout(region_patch)) if region_arch == "graph" else []
    for group in spec.groups:
        if region_arch == "graph":
            inputs = [_tensor("tokens", [batch, "regions", len(tokens)]), _tensor("adjacency", ["regions", "regions"]),
                      _tensor("mask", [batch, "regions"])]
            outputs = [_tensor("logits", [batch, "regions"])]
        else:
            inputs = [_tensor("images", [batch, len(images), g, g]), _tensor("pool", [max_regions, g * g]),
                      _tensor("mask", [batch, max_regions])]
            outputs = [_tensor("logits", [batch, max_regions])]
        models[f"{group}_region"] = {"file": f"{group}_region.onnx", "group": group, "level": "region",
                                     "inputs": inputs, "outputs": outputs}
        models[f"{group}_cell"] = {
            "file": f"{group}_cell.onnx", "group": group, "level": "cell",
            "inputs": [_tensor("window", [batch, len(window), k, k]), _tensor("mask", [batch, n_act])],
            "outputs": [_tensor("logits", [batch, n_act])],
        }
    names = [f"drone_{i}" for i in range(env.drones.count)] + [f"human_{i}" for i in range(env.humans.count)]
    made_by = {key: v for key, v in versions().items() if key != "format"}
    return {
        "schema_version": SCHEMA_VERSION,
        "producer": {**made_by, "onnx": onnx.__version__, "opset": int(opset)},
        "source": source,
        "region_arch": region_arch,
        "sizes": {"global_size": g, "window": k, "window_radius": (k - 1) // 2, "max_regions": int(max_regions),
                  "n_actions": n_act, "image_channels": len(images), "window_channels": len(window),
                  "token_features": len(tokens), "region_patch": int(region_patch)},
        "observations": {"images": images, "window": window, "tokens": tokens,
                         "tokens_rules": TOKEN_RULES if tokens else {},
                         "window_layout": "window[c, i, j] is the cell (row + i - r, col + j - r), r = window_radius"},
        "actions": actions,
        "masked_logit": MASKED_LOGIT,
        "options": {"timeout": int(option_timeout), "region_draws": region_draws, **OPTION_RULES},
        "region_grid": {"global_size": g, "pixel_of_cell": "(row * G // H, col * G // W)",
                        "mean_pooling": "pixel (i, j) averages rows floor(i*H/G) .. ceil((i+1)*H/G) - 1 and "
                                        "columns floor(j*W/G) .. ceil((j+1)*W/G) - 1 (adaptive average pooling: "
                                        "H/G x W/G blocks when G divides H and W)",
                        "pool": "pool[k, j] = share of region k's cells whose pixel is j (= pr * G + pc); "
                                "rows k >= n_regions are 0"},
        "cell_size_m": float(env.map.cell_size_m),
        "connectivity": int(env.map.connectivity),
        "agent_order": names,
        "groups": [{"name": grp, "agents": [names[i] for i in spec.agents(grp)], "agent_indices": spec.agents(grp)}
                   for grp in spec.groups],
        "models": models,
        "env_config": to_dict(env),
    }


def _tensor(name: str, shape: list) -> dict:
    return {"name": name, "shape": shape, "dtype": "float32"}


def _obj(props: dict) -> dict:
    return {"type": "object", "additionalProperties": False, "required": list(props), "properties": props}


def manifest_schema() -> dict:
    """The JSON Schema (draft 2020-12) of ``export.json`` (version :data:`SCHEMA_VERSION`)."""
    count = {"type": "integer", "minimum": 0}
    pos = {"type": "integer", "minimum": 1}
    rng = {"type": "array", "prefixItems": [{"type": "number"}, {"type": ["number", "null"]}], "items": False,
           "minItems": 2}  # a null high end: bounded by the map, not the config
    text = {"type": "string"}
    dim = {"anyOf": [pos, {"enum": ["batch", "regions"]}]}
    tensor = _obj({"name": text, "shape": {"type": "array", "items": dim, "minItems": 1},
                   "dtype": {"const": "float32"}})
    tensors = {"type": "array", "items": tensor, "minItems": 1}
    model = _obj({"file": {"type": "string", "pattern": r"^[a-z]+_(region|cell)\.onnx$"}, "group": text,
                  "level": {"enum": ["region", "cell"]}, "inputs": tensors, "outputs": tensors})
    channel = {"index": count, "name": text, "range": rng, "meaning": text}
    image_channel = _obj({**channel, "observation": {"enum": ["global", "regional"]}})
    delta = {"anyOf": [{"type": "array", "items": {"type": "integer"}, "minItems": 2, "maxItems": 2}, {"type": "null"}]}
    map_entry = _obj({"file": text, "name": text, "height": pos, "width": pos, "n_regions": pos,
                      "cell_size_m": {"type": "number", "exclusiveMinimum": 0}, "fingerprint": text,
                      "arrays": {"type": "object"}})
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": f"urn:hmars-rl:export:{SCHEMA_VERSION}",
        "title": "hmars_rl ONNX export manifest",
        **_obj({
            "schema_version": {"const": SCHEMA_VERSION},
            "producer": _obj({"hmars_rl": text, "torch": text, "onnx": text,
                              "opset": {"type": "integer", "minimum": 15}}),
            "source": {"anyOf": [{"type": "object"}, {"type": "null"}]},
            "region_arch": {"enum": ["cnn", "graph"]},
            "sizes": _obj({k: pos for k in ("global_size", "window", "max_regions", "n_actions", "image_channels",
                                            "window_channels", "region_patch")}
                          | {"window_radius": count, "token_features": count}),
            "observations": _obj({"images": {"type": "array", "items": image_channel},
                                  "window": {"type": "array", "items": _obj(channel)},
                                  "tokens": {"type": "array", "items": text}, "tokens_rules": {"type": "object"},
                                  "window_layout": text}),
            "actions": {"type": "array", "minItems": 2,
                        "items": _obj({"index": count, "name": {"enum": [*MOVE_NAMES, "defuse"]}, "delta": delta})},
            "masked_logit": {"type": "number"},
            "options": _obj({"timeout": pos, "region_draws": {"enum": ["independent", "shared_by_humans"]},
                             "decide_when": {"type": "array", "items": text}, "on_decision": text,
                             "stay": text, "shared_draws": text, "each_step": {"type": "array", "items": text}}),
            "region_grid": _obj({"global_size": pos, "pixel_of_cell": text, "mean_pooling": text, "pool": text}),
            "cell_size_m": {"type": "number", "exclusiveMinimum": 0},
            "connectivity": {"enum": [4, 8]},
            "agent_order": {"type": "array", "items": {"type": "string", "pattern": "^(drone|human)_[0-9]+$"}},
            "groups": {"type": "array", "items": _obj({"name": {"enum": ["drones", "humans"]},
                                                       "agents": {"type": "array", "items": text},
                                                       "agent_indices": {"type": "array", "items": count}})},
            "models": {"type": "object", "additionalProperties": model, "minProperties": 1},
            "env_config": {"type": "object"},
            "maps": {"type": "object", "additionalProperties": map_entry},
        }),
    }


def validate_manifest(manifest: dict) -> None:
    """Raise ``jsonschema.ValidationError`` unless ``manifest`` follows :func:`manifest_schema`, and
    :class:`ConfigError` where its parts disagree (channel and action counts, tensor shapes)."""
    from jsonschema import Draft202012Validator

    schema = manifest_schema()
    Draft202012Validator.check_schema(schema)
    Draft202012Validator(schema).validate(manifest)
    sizes, obs = manifest["sizes"], manifest["observations"]
    for what, n, key in ((obs["images"], sizes["image_channels"], "image_channels"),
                         (obs["window"], sizes["window_channels"], "window_channels"),
                         (manifest["actions"], sizes["n_actions"], "n_actions")):
        if [c["index"] for c in what] != list(range(n)):
            raise ConfigError(f"sizes.{key} is {n}, the manifest lists indices {[c['index'] for c in what]}")
    g, r = sizes["global_size"], sizes["max_regions"]
    for name, m in manifest["models"].items():
        shapes = {t["name"]: t["shape"] for t in m["inputs"] + m["outputs"]}
        graph = {"tokens": ["batch", "regions", sizes["token_features"]], "adjacency": ["regions", "regions"],
                 "mask": ["batch", "regions"], "logits": ["batch", "regions"]}
        want = ((graph if manifest["region_arch"] == "graph" else
                 {"images": ["batch", sizes["image_channels"], g, g], "pool": [r, g * g], "mask": ["batch", r],
                  "logits": ["batch", r]}) if m["level"] == "region" else
                {"window": ["batch", sizes["window_channels"], sizes["window"], sizes["window"]],
                 "mask": ["batch", sizes["n_actions"]], "logits": ["batch", sizes["n_actions"]]})
        if shapes != want:
            raise ConfigError(f"models.{name}: tensors {shapes}, the sizes give {want}")


def read_model_metadata(path: str | Path) -> dict[str, Any]:
    """The manifest (less ``maps``) stored in an exported model's properties."""
    props = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
    if METADATA_KEY not in props:
        raise ConfigError(f"{path}: no '{METADATA_KEY}' property: not an hmars_rl export")
    return json.loads(props[METADATA_KEY])


def read_manifest(folder: str | Path) -> dict[str, Any]:
    """``export.json`` of an export folder, checked against this version's schema."""
    path = Path(folder) / MANIFEST
    if not path.is_file():
        raise ConfigError(f"{folder}: no {MANIFEST}: not an export folder")
    manifest = json.loads(path.read_text())
    got = manifest.get("schema_version")
    if got != SCHEMA_VERSION:
        raise ConfigError(f"{path}: schema_version {got!r}, this hmars_rl reads {SCHEMA_VERSION}")
    validate_manifest(manifest)
    return manifest


# ------------------------------------------------------------------------------ maps


def check_map_fits(world: World, max_regions: int) -> None:
    """:class:`ConfigError` naming both counts when the map has more regions than ``max_regions``."""
    k = world.finest.n_regions
    if k > max_regions:
        raise ConfigError(f"map {world.grid.name}: {k} regions, more than the export's max_regions {max_regions} "
                          "(export again with a larger max_regions, or fewer hierarchy.n_regions)")


def map_arrays(world: World, global_size: int, max_regions: int, *,
               goal_distances: bool = False) -> dict[str, np.ndarray]:
    """The region arrays a simulator needs for one map, padded to ``max_regions`` regions (finest level).

    ``region_of_cell`` (H, W) int32 (-1 on obstacles), ``pool`` (R, G*G) float32, ``region_mask``
    (R,) float32 (1 on the map's regions), ``adjacency`` (R, R) uint8, ``adjacency_mean`` (R, R)
    float32 (row k: 1/deg(k) on k's neighbours, the graph region model's input), ``medoids`` (R, 2) int32
    [row, col] (-1 on padding), ``region_sizes`` (R,) int32 cells; with ``goal_distances`` also
    ``goal_distance`` (R, H, W) float32 path distance of every cell to each region (inf on obstacles,
    unreachable cells and padding), the ``d`` of the goal-progress channel.
    """
    check_map_fits(world, max_regions)
    level, grid, k = world.finest, world.grid, world.finest.n_regions
    adjacency = np.zeros((max_regions, max_regions), dtype=np.uint8)
    adjacency[:k, :k] = level.adjacency.toarray()
    medoids = np.full((max_regions, 2), -1, dtype=np.int32)
    medoids[:k] = grid.cells[level.medoid]
    sizes = np.zeros(max_regions, dtype=np.int32)
    sizes[:k] = level.sizes
    out = {
        "region_of_cell": level.region_grid(grid).astype(np.int32),
        "pool": region_pool_matrix(world, global_size, max_regions),
        "region_mask": (np.arange(max_regions) < k).astype(np.float32),
        "adjacency": adjacency, "medoids": medoids, "region_sizes": sizes,
        "adjacency_mean": adjacency_matrices(torch.from_numpy(
            neighbour_lists(level.adjacency, k, max_regions, max_degree([world]))[None]))[0].numpy(),
    }
    if goal_distances:
        dist = np.full((max_regions, *grid.shape), np.inf, dtype=np.float32)
        for r in range(k):
            dist[r] = distance_grid(grid, np.flatnonzero(level.region_of_cell == r))
        out["goal_distance"] = dist
    return out


def write_map(folder: Path, world: World, global_size: int, max_regions: int, *,
              goal_distances: bool = True) -> dict:
    """Write ``maps/<map>.npz`` under ``folder``; its manifest entry."""
    arrays = map_arrays(world, global_size, max_regions, goal_distances=goal_distances)
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", world.grid.name)
    rel = f"{MAPS_DIR}/{name}.npz"
    (folder / MAPS_DIR).mkdir(parents=True, exist_ok=True)
    np.savez_compressed(folder / rel, **arrays)
    h, w = world.grid.shape
    return {"file": rel, "name": world.grid.name, "height": h, "width": w, "n_regions": world.finest.n_regions,
            "cell_size_m": float(world.grid.cell_size_m), "fingerprint": world.grid.fingerprint(),
            "arrays": {key: {"shape": list(a.shape), "dtype": str(a.dtype)} for key, a in arrays.items()}}


def _load_world(env: EnvConfig, map_name: Optional[str], maps_dir) -> World:
    """The checkpoint's training map (the first of its pool), or map file ``map_name`` with the
    training config's cell size, connectivity and hierarchy parameters."""

    cfg = env.map
    if map_name is not None:
        cfg = dataclasses.replace(cfg, source="file", name=str(map_name),
                                  maps_dir=str(maps_dir) if maps_dir is not None else cfg.maps_dir)
    return build_world(build_grid(cfg), env.hierarchy)


def export_map(export_dir: str | Path, map_name: str, *, maps_dir=None, goal_distances: bool = True) -> dict:
    """Add the arrays of another map to an existing export (its G and R_max are fixed).

    :return: the map's manifest entry (``export.json`` is rewritten with it).
    :raises ConfigError: not an export folder, or the map has more regions than the export's R_max.
    """
    folder = Path(export_dir)
    manifest = read_manifest(folder)
    world = _load_world(from_dict(EnvConfig, manifest["env_config"]), map_name, maps_dir)
    sizes = manifest["sizes"]
    r_max = sizes["max_regions"]
    if manifest["region_arch"] == "graph":  # its region axis is dynamic: the map's own count fits
        r_max = max(r_max, world.finest.n_regions)
    entry = write_map(folder, world, sizes["global_size"], r_max, goal_distances=goal_distances)
    manifest["maps"][entry["name"]] = entry
    _write_json(folder / MANIFEST, manifest)
    return entry


# ------------------------------------------------------------------------------ models


def _export_onnx(module: torch.nn.Module, args: tuple, inputs: list[dict], path: Path, props: dict, opset: int) -> None:
    """One plain module -> one ONNX file; ``inputs`` are the manifest's tensors (a "batch" dim is dynamic)."""
    names = [t["name"] for t in inputs]
    dynamic = {t["name"]: {i: d for i, d in enumerate(t["shape"]) if d in ("batch", "regions")} for t in inputs}
    dynamic = {k: v for k, v in dynamic.items() if v}
    regions = "regions" in dynamic.get("mask", {}).values()
    buf = io.BytesIO()
    with warnings.catch_warnings():
        # The TorchScript exporter (dynamo=False: the dynamo one needs onnxscript, not installed)
        # warns that it is deprecated and that shapes are traced: both expected here.
        warnings.simplefilter("ignore")
        torch.onnx.export(module, args, buf, dynamo=False, opset_version=opset, input_names=names,
                          output_names=["logits"],
                          dynamic_axes={**dynamic, "logits": {0: "batch", 1: "regions"} if regions else {0: "batch"}})
    model = onnx.load_from_string(buf.getvalue())
    onnx.helper.set_model_props(model, props)
    model.producer_name, model.doc_string = "hmars_rl", f"hmars_rl {props['model']}: see docs/EXPORT.md"
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, str(path))


def _write_json(path: Path, data: dict) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n")


def export_team(policy, env: EnvConfig, world: World, out_dir: str | Path, *, max_regions: Optional[int] = None,
                opset: int = OPSET, source: Optional[dict] = None, goal_distances: bool = True) -> dict:
    """Export a :class:`~hmars_rl.policies.team.TeamPolicy`'s actors and one map's arrays.

    :param policy: the team (its ``spec`` fixes G, K and the action count).
    :param env: the environment config it was trained in (channels' ranges, agents, cell size).
    :param world: the map whose arrays go to ``maps/``.
    :param max_regions: R_max of the region models; default the map's region count.
    :param opset: ONNX opset (>= 15).
    :param source: recorded in the manifest (``export_checkpoint`` gives path and digest).
    :return: summary: ``out_dir``, ``manifest``, ``schema``, ``models`` and ``maps`` (name -> path), ``sizes``.
    """
    if opset < 15:
        raise ConfigError(f"opset: must be >= 15, got {opset}")
    spec, folder = policy.spec, Path(out_dir)
    r_max = int(max_regions) if max_regions is not None else world.finest.n_regions
    check_map_fits(world, r_max)
    graph = policy.cfg.region_arch == "graph"
    manifest = build_manifest(spec, env, policy.cfg.option_timeout, r_max, opset=opset, source=source,
                              region_draws=policy.cfg.region_draws, region_arch=policy.cfg.region_arch,
                              region_patch=policy.cfg.region_patch)
    folder.mkdir(parents=True, exist_ok=True)
    g, k, n = spec.global_size, spec.window, TRACE_BATCH
    gen = torch.Generator().manual_seed(0)
    region_args = (torch.rand(n, spec.image_channels, g, g, generator=gen), torch.rand(r_max, g * g, generator=gen),
                   torch.ones(n, r_max))
    if graph:  # traced at r_max + 1 regions (the axis is dynamic: any count works)
        region_args = (torch.rand(n, r_max + 1, manifest["sizes"]["token_features"], generator=gen),
                       torch.rand(r_max + 1, r_max + 1, generator=gen), torch.ones(n, r_max + 1))
    cell_args = (torch.rand(n, spec.window_channels, k, k, generator=gen), torch.ones(n, spec.n_actions))
    models = {}
    for name, m in manifest["models"].items():
        net = getattr(policy.groups[m["group"]], m["level"])
        args = region_args if m["level"] == "region" else cell_args
        props = {METADATA_KEY: json.dumps(manifest), "schema_version": str(SCHEMA_VERSION), "model": name,
                 "group": m["group"], "level": m["level"]}
        _export_onnx(net, args, m["inputs"], folder / m["file"], props, opset)
        models[name] = str(folder / m["file"])
    entry = write_map(folder, world, g, r_max, goal_distances=goal_distances)
    _write_json(folder / MANIFEST, {**manifest, "maps": {entry["name"]: entry}})
    _write_json(folder / SCHEMA_FILE, manifest_schema())
    return {"out_dir": str(folder), "manifest": str(folder / MANIFEST), "schema": str(folder / SCHEMA_FILE),
            "models": models, "maps": {entry["name"]: str(folder / entry["file"])}, "sizes": manifest["sizes"]}


def export_checkpoint(checkpoint: str, out_dir: str, *, map_name: Optional[str] = None, maps_dir=None,
                      max_regions: Optional[int] = None, opset: int = OPSET, goal_distances: bool = True,
                      verify: bool = True) -> dict:
    """``hmars export CHECKPOINT --out DIR``: a checkpoint's actors as ONNX plus one map's arrays.

    :param checkpoint: a ``ckpt_*.pt`` file of ``hmars train``.
    :param out_dir: folder to write (created; files of an earlier export are overwritten).
    :param map_name: map name or file for ``maps/`` (default: the checkpoint's training map).
    :param maps_dir: folder searched first for ``map_name``.
    :param max_regions: R_max; default the map's region count.
    :param verify: refuse a checkpoint without a valid digest (see :func:`~hmars_rl.policies.checkpoint.load_checkpoint`).
    :return: see :func:`export_team`.
    :raises CheckpointError: the checkpoint is missing, damaged or of another version.
    :raises ConfigError: the map has more regions than ``max_regions``.
    """

    policy = load_policy(checkpoint, verify=verify)
    env = env_of_checkpoint(checkpoint, verify=verify)
    world = _load_world(env, map_name, maps_dir)
    source = {"checkpoint": str(checkpoint), "sha256": hashlib.sha256(Path(checkpoint).read_bytes()).hexdigest()}
    return export_team(policy, env, world, out_dir, max_regions=max_regions, opset=opset, source=source,
                       goal_distances=goal_distances)
