"""``hmars export``: ONNX models, metadata and hierarchy arrays for a study simulator."""

from __future__ import annotations

import argparse
import json

from hmars_rl.cli.common import add_common, add_no_verify, check_outputs, write_json
from hmars_rl.export.onnx_export import export_checkpoint


def run(args: argparse.Namespace) -> int:
    check_outputs(args, files=("json",), folders=("out",))
    summary = export_checkpoint(args.checkpoint, args.out, map_name=args.map, maps_dir=args.maps_dir,
                                verify=not args.no_verify)
    print(json.dumps(summary, indent=1))
    write_json(args.json, summary)
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("export", help="ONNX models + metadata + hierarchy arrays for a study simulator")
    p.add_argument("checkpoint", help="a ckpt_*.pt file written by hmars train")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--map", default=None, help="the map whose hierarchy arrays to export (default: the training map)")
    add_no_verify(p)
    add_common(p)
    p.set_defaults(func=run)
