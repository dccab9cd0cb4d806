"""The guidance message: one per human per step, a versioned JSON document.

:func:`message_schema` is the JSON Schema (draft 2020-12) of version :data:`SCHEMA_VERSION`;
``docs/guidance_message.schema.json`` is that schema written out (a test keeps the two equal).
Bump the version when a field changes meaning or a required field is added. A message whose
heatmap is packed (:func:`heatmap_entry` with ``packed``: base64 arrays instead of JSON lists,
for clients that ask for it) says :data:`PACKED_SCHEMA_VERSION`; the others stay 1.0.
Cells are ``[row, col]`` (row 0 at the top); metres are cells times the map's cell size;
headings are compass degrees (0 = up/north, 90 = right/east).
"""

from __future__ import annotations

import base64
import math
from typing import Any, Optional

import numpy as np

from hmars_rl.guidance.config import HEATMAP_TYPES, MODALITIES
from hmars_rl.guidance.heatmap import Heatmap
from hmars_rl.guidance.stability import REASONS
from hmars_rl.world import World
from hmars_rl.world.paths import path_cost

SCHEMA_VERSION = "1.0"
#: 1.0 plus the packed heatmap (``heatmap.packed``), which only a client that asks for it gets.
PACKED_SCHEMA_VERSION = "1.1"
SCHEMA_ID = "urn:hmars-rl:guidance-message:1"


def round_sig(values: np.ndarray, digits: int) -> np.ndarray:
    """``values`` rounded to ``digits`` significant digits (zeros stay zero)."""
    v = np.asarray(values, dtype=np.float64)
    with np.errstate(divide="ignore"):
        mag = np.where(v != 0, np.floor(np.log10(np.abs(np.where(v != 0, v, 1.0)))), 0.0)
    scale = 10.0 ** (digits - 1 - mag)
    return np.round(v * scale) / scale


def heading_deg(a, b) -> float:
    """Compass heading from cell ``a`` to cell ``b``: 0 up (north), 90 right (east)."""
    return float(math.degrees(math.atan2(b[1] - a[1], -(b[0] - a[0]))) % 360.0)


def path_entry(world: World, path: np.ndarray, *, target_cell, target_region, action: int, arrow_cells: int) -> dict:
    """The prescriptive part: the path in cells and metres and the arrow along its start."""
    path = np.asarray(path, dtype=np.int64).reshape(-1, 2)
    length = path_cost(path)
    tip = path[min(arrow_cells, len(path) - 1)]
    return {
        "cells": path.tolist(),
        "length_cells": length,
        "length_m": length * world.grid.cell_size_m,
        "target_cell": None if target_cell is None else [int(target_cell[0]), int(target_cell[1])],
        "target_region": None if target_region is None else int(target_region),
        "action": int(action),
        "arrow": {"from": path[0].tolist(), "to": tip.tolist(),
                  "heading_deg": heading_deg(path[0], tip) if len(path) > 1 else None},
    }


def b64(values: np.ndarray, dtype: str) -> str:
    """``values`` as ``dtype`` (little-endian) bytes, base64 text."""
    return base64.b64encode(np.ascontiguousarray(values, dtype=dtype).tobytes()).decode("ascii")


def heatmap_entry(world: World, hm: Heatmap, *, max_items: int, digits: int, packed: bool = False) -> dict:
    """The descriptive part: type, what is drawn and its entries (the highest ``max_items``).

    :param packed: the entries as ``packed`` (``index``: base64 little-endian uint32, the flat
        cell ``row * width + col`` or the region id; ``value``: base64 little-endian float32 of
        the same rounded values) instead of the ``cells`` / ``regions`` lists: a 4096-cell state
        PMF is some 75 kB of JSON a message, 44 kB packed, encoded some 15 and parsed some 60
        times faster (docs/SERVICE.md).
    """
    keep = np.arange(hm.n_items)
    truncated = bool(max_items and hm.n_items > max_items)
    if truncated:
        keep = np.sort(np.argpartition(-hm.values, max_items - 1)[:max_items])
    values = round_sig(hm.values[keep], digits)
    entry: dict[str, Any] = {
        "type": hm.type, "type_name": HEATMAP_TYPES[hm.type], "shown_type": hm.shown, "kind": hm.kind,
        "level": hm.level, "horizon_cells": hm.horizon_cells,
        "centre": None if hm.centre is None else list(hm.centre),
        "items": hm.n_items, "entropy_bits": hm.entropy_bits, "max": hm.max, "truncated": truncated,
    }
    if packed:
        index = hm.items[keep]
        if hm.kind == "cells":
            rc = world.grid.cells[index]
            index = rc[:, 0] * world.grid.width + rc[:, 1]
        entry["packed"] = {"index": b64(index, "<u4"), "value": b64(values, "<f4")}
    elif hm.kind == "cells":
        rc = world.grid.cells[hm.items[keep]]
        # tolist() gives Python ints and floats; zipping whole columns builds the rows some 3x
        # faster than a loop of casts (thousands of rows a message for the state PMF).
        entry["cells"] = list(map(list, zip(rc[:, 0].tolist(), rc[:, 1].tolist(), values.tolist())))
    else:
        entry["regions"] = list(map(list, zip(hm.items[keep].tolist(), values.tolist())))
    return entry


def finite_or_none(x: Optional[float]) -> Optional[float]:
    return None if x is None or not math.isfinite(x) else float(x)


# ------------------------------------------------------------------------------ schema


def _nullable(schema: dict) -> dict:
    return {"anyOf": [schema, {"type": "null"}]}


def _obj(props: dict, required: Optional[list] = None) -> dict:
    return {"type": "object", "additionalProperties": False, "required": required or list(props),
            "properties": props}


def message_schema() -> dict:
    """The JSON Schema of a guidance message (version :data:`SCHEMA_VERSION`)."""
    cell = {"$ref": "#/$defs/cell"}
    num = {"type": "number"}
    nonneg = {"type": "number", "minimum": 0}
    count = {"type": "integer", "minimum": 0}
    alternative = _obj({
        "cell": _nullable(cell), "region": _nullable(count), "level": _nullable(count), "value": num,
        "expected_targets": nonneg, "straight_line_m": _nullable(nonneg), "margin": num,
    })
    path = _obj({
        "cells": {"type": "array", "minItems": 1, "items": cell},
        "length_cells": nonneg, "length_m": nonneg, "target_cell": _nullable(cell),
        "target_region": _nullable(count), "action": count,
        "arrow": _obj({"from": cell, "to": cell, "heading_deg": _nullable({"type": "number", "minimum": 0,
                                                                           "exclusiveMaximum": 360})}),
    })
    heatmap = {
        "type": "object", "additionalProperties": False,
        "required": ["type", "type_name", "shown_type", "kind", "level", "horizon_cells", "centre", "items",
                     "entropy_bits", "max", "truncated"],
        "properties": {
            "type": {"enum": sorted(HEATMAP_TYPES)},
            "type_name": {"enum": list(HEATMAP_TYPES.values())},
            "shown_type": {"enum": [1, 2, 3]},
            "kind": {"enum": ["cells", "regions"]},
            "level": _nullable(count), "horizon_cells": _nullable({"type": "number", "exclusiveMinimum": 0}),
            "centre": _nullable(cell), "items": count, "entropy_bits": nonneg, "max": nonneg,
            "truncated": {"type": "boolean"},
            "cells": {"type": "array", "items": {"type": "array", "prefixItems": [count, count, nonneg],
                                                 "minItems": 3, "maxItems": 3}},
            "regions": {"type": "array", "items": {"type": "array", "prefixItems": [count, nonneg],
                                                   "minItems": 2, "maxItems": 2}},
            "packed": _obj({
                "index": {"type": "string", "contentEncoding": "base64",
                          "description": "little-endian uint32: row * width + col (cells) or the region id"},
                "value": {"type": "string", "contentEncoding": "base64",
                          "description": "little-endian float32: the entries' values, in index order"}}),
        },
        "oneOf": [
            {"properties": {"kind": {"const": "cells"}}, "required": ["cells"],
             "not": {"anyOf": [{"required": ["regions"]}, {"required": ["packed"]}]}},
            {"properties": {"kind": {"const": "regions"}}, "required": ["regions"],
             "not": {"anyOf": [{"required": ["cells"]}, {"required": ["packed"]}]}},
            {"required": ["packed"], "not": {"anyOf": [{"required": ["cells"]}, {"required": ["regions"]}]}},
        ],
    }
    rationale = _obj({
        "target": _obj({"cell": _nullable(cell), "region": _nullable(count), "level": count,
                        "expected_targets": nonneg, "distance_cells": nonneg, "distance_m": nonneg}),
        "value": num, "value_unit": {"type": "string"},
        "alternatives": {"type": "array", "items": alternative},
        "justification": _obj({"basis": {"enum": ["policy", "environment"]},
                               "scope": {"enum": ["global", "local"]}, "text": {"type": "string"}}),
    })
    stability = _obj({
        "held": {"type": "boolean"}, "new": {"type": "boolean"}, "switched": {"type": "boolean"},
        "reason": _nullable({"enum": list(REASONS)}), "since": count,
        "value_new": num, "value_held": _nullable(num), "switches": count, "raw_switches": count,
    })
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": SCHEMA_ID,
        "title": "H-MARS guidance message",
        "description": "One human's guidance at one simulator step (hmars_rl.guidance; docs/GUIDANCE.md).",
        "$defs": {"cell": {"type": "array", "items": count, "minItems": 2, "maxItems": 2}},
        **_obj({
            "schema_version": {"enum": [SCHEMA_VERSION, PACKED_SCHEMA_VERSION]},
            "t": count, "time_s": nonneg,
            "human": {"type": "string", "pattern": "^human_[0-9]+$"},
            "phase": {"enum": [1, 2, 3, "flat"]},
            "modality": {"enum": list(MODALITIES)},
            "shown": _obj({"prescriptive": {"type": "boolean"}, "descriptive": {"type": "boolean"}}),
            "path": _nullable(path),
            "heatmap": _nullable(heatmap),
            "rationale": rationale,
            "stability": stability,
        }),
    }


_VALIDATOR = None


def validate_message(message: dict) -> None:
    """Raise ``jsonschema.ValidationError`` unless ``message`` follows :func:`message_schema`."""
    global _VALIDATOR
    if _VALIDATOR is None:
        from jsonschema import Draft202012Validator

        schema = message_schema()
        Draft202012Validator.check_schema(schema)
        _VALIDATOR = Draft202012Validator(schema)
    _VALIDATOR.validate(message)
