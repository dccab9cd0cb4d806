"""Latency of a graph team's exported region model through onnxruntime (issue 28):
`python benchmarks/bench_graph_onnx.py EXPORT_DIR --map Boston_0_256 --json results/bench_graph_onnx.json`.

EXPORT_DIR is `hmars export CHECKPOINT --out EXPORT_DIR --map MAP` of a graph team. Random tokens
of the map's own region count, its ``adjacency_mean``, every region allowed; one intra-op thread;
median and p95 over ``--runs`` calls per batch size.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("export_dir", type=Path)
    ap.add_argument("--map", default="Boston_0_256")
    ap.add_argument("--group", default="humans")
    ap.add_argument("--batch-sizes", nargs="+", type=int, default=[1, 4])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    manifest = json.loads((args.export_dir / "export.json").read_text())
    arrays = np.load(args.export_dir / manifest["maps"][args.map]["file"])
    r, f = int(arrays["region_mask"].sum()), manifest["sizes"]["token_features"]
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    session = ort.InferenceSession(str(args.export_dir / f"{args.group}_region.onnx"), opts)
    rng = np.random.default_rng(0)
    rows = []
    for n in args.batch_sizes:
        feed = {"tokens": rng.random((n, r, f), dtype=np.float32), "adjacency": arrays["adjacency_mean"][:r, :r],
                "mask": np.ones((n, r), np.float32)}
        for _ in range(5):
            session.run(None, feed)
        times = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            session.run(None, feed)
            times.append(1000 * (time.perf_counter() - t0))
        rows.append({"batch": n, "regions": r, "median_ms": round(float(np.median(times)), 2),
                     "p95_ms": round(float(np.percentile(times, 95)), 2)})
        print(rows[-1], flush=True)
    if args.json:
        args.json.write_text(json.dumps({"benchmark": "graph region model latency (onnxruntime)", "map": args.map,
                                         "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
