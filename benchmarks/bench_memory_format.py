"""The policies' convolutions in NCHW and in channels-last, forward and forward + backward, per
layer and per network, at the batch sizes the rollout and the update give them (milliseconds,
median of ``--repeats``, one torch thread by default)::

    .venv/bin/python benchmarks/bench_memory_format.py --json results/bench_memory_format.json

The region and cell policies convert their input to channels-last (``hmars_rl/policies``): oneDNN
runs these few-channel convolutions (10 in, 16, 1 out) much faster in that layout. This measures
why, on the default team's shapes: the layers are called directly, once with each layout.

``--profile`` instead runs the region policy's pixel path forward and backward on 512 NCHW
images under ``torch.profiler`` and prints the share of the time in convolutions (what located
the cost on 2026-12-20).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

CL = torch.channels_last


def median_ms(fn, repeats: int) -> float:
    for _ in range(3):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def timings(module, x: torch.Tensor, repeats: int, input_grad: bool) -> dict:
    """fwd and fwd+bwd of ``module`` on ``x`` in each layout. The backward computes the input's
    gradient only with ``input_grad`` (hidden activations): in training, observations need none."""
    out = {}
    for name, fmt in (("nchw", torch.contiguous_format), ("channels_last", CL)):
        xi = x.contiguous(memory_format=fmt)
        with torch.no_grad():
            out[f"{name}_fwd_ms"] = median_ms(lambda: module(xi), repeats)
        xg = xi.detach().requires_grad_(input_grad)
        out[f"{name}_fwd_bwd_ms"] = median_ms(lambda: module(xg).sum().backward(), repeats)
    out["fwd_bwd_ratio"] = out["channels_last_fwd_bwd_ms"] / out["nchw_fwd_bwd_ms"]
    return out


def profile_nchw_region(path, image: torch.Tensor) -> None:
    """Print the profiler's top operators of three forward + backward passes, and the share of
    the time spent in convolutions."""
    from torch.profiler import ProfilerActivity, profile

    for _ in range(2):
        path(image).sum().backward()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(3):
            path(image).sum().backward()
    events = prof.key_averages()
    print(events.table(sort_by="self_cpu_time_total", row_limit=8))
    total = sum(e.self_cpu_time_total for e in events)
    conv = sum(e.self_cpu_time_total for e in events if "convolution" in e.key)
    print(f"convolutions: {conv / total:.0%} of the time")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--json", default=None)
    ap.add_argument("--profile", action="store_true", help="profile the region path in NCHW instead")
    args = ap.parse_args()
    if args.threads < 1 or args.repeats < 1:
        ap.error(f"--threads and --repeats: need at least 1, got {args.threads} and {args.repeats}")

    from hmars_rl.experiment import load_config
    from hmars_rl.policies.cell import CellPolicy
    from hmars_rl.policies.region import RegionPolicy

    torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(0)
    exp = load_config(None)
    pol, g, k = exp.train.policy, exp.env.observation.global_size, 2 * exp.env.observation.window_radius + 1
    torch.manual_seed(0)  # the layers' initial weights (timing only)
    region = RegionPolicy(9, pol.region_hidden)
    cell = CellPolicy(7, k, 6, pol.cell_hidden, pol.cell_channels)
    enc, h = region.encoder, pol.region_hidden
    if args.profile:
        profile_nchw_region(lambda x: enc(x) + region.linear(x), torch.rand(512, 10, g, g, generator=gen))
        return
    rows = []
    # 16: about the region decisions of a group in one rollout step; 256: a cloning minibatch;
    # 512: the update's region samples of a group; 1024: a cell minibatch of MAPPO.
    for n in (16, 256, 512):
        image = torch.rand(n, 10, g, g, generator=gen)
        hidden = torch.rand(n, h, g // 2, g // 2, generator=gen)
        for name, module, x in (("region conv 10->16, stride 2", enc[0], image),
                                ("region conv dilation 2", enc[2], hidden), ("region conv dilation 4", enc[4], hidden),
                                ("region conv 1x1 16->1", enc[6], hidden), ("region linear path 1x1 10->1", region.linear, image),
                                ("region encoder + linear path", lambda x: enc(x) + region.linear(x), image)):
            rows.append({"layer": name, "batch": n, **timings(module, x, args.repeats, input_grad=x is hidden)})
            print(json.dumps(rows[-1]), flush=True)
    for n in (64, 256, 1024):
        rows.append({"layer": "cell network", "batch": n,
                     **timings(cell.net, torch.rand(n, 7, k, k, generator=gen), args.repeats, input_grad=False)})
        print(json.dumps(rows[-1]), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"benchmark": "convolutions in NCHW and channels-last, ms, median", "threads": args.threads,
                       "torch": torch.__version__, "rows": rows, "when": time.strftime("%Y-%m-%d %H:%M")}, f, indent=1)


if __name__ == "__main__":
    main()
