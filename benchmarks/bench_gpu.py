"""GPU throughput (issue 29): the simulator and MAPPO end to end on one device, one JSON.

    python benchmarks/bench_gpu.py --json results/bench_gpu.json            # on a GPU machine, <= 5 min
    python benchmarks/bench_gpu.py --quick --device cpu --json /tmp/q.json  # tiny sizes (tests/test_bench_gpu.py)

Two parts:

- ``env``: env-steps/s stepping and stepping with every observation (``hmars bench env``'s
  figures, :func:`hmars_rl.evaluation.bench_env.run_env_benchmark`) for B in {1024, 8192, 32768}
  on 64 x 64 and ``Boston_0_256``. The prior is ``uniform``: the default hotspot prior is drawn
  per environment on the CPU at every reset (1.6 ms on 64 x 64, 25 ms on 256 x 256), which at
  B = 32768 alone would take minutes; a case beyond the device's memory is reported as such.
- ``train``: 5 MAPPO iterations of the default config at a large batch (``--train-envs``
  environments x 64 steps) after a minimal imitation phase, with env-steps/s per iteration and
  the rollout and update shares (the trainer's ``timers/``).

Offline installation on a GPU machine with its own Python and CUDA torch: docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from hmars_rl.config import from_dict
from hmars_rl.evaluation.bench_env import machine, run_env_benchmark
from hmars_rl.experiment import ExperimentConfig
from hmars_rl.trainers.callbacks import Callback
from hmars_rl.trainers.trainer import RunOptions, Trainer

FULL = {"batch_sizes": [1024, 8192, 32768], "maps": ["procedural64", "Boston_0_256"], "steps": 50, "repeats": 3,
        "train_envs": 4096, "iterations": 5}
QUICK = {"batch_sizes": [2, 4], "maps": ["procedural64"], "steps": 3, "repeats": 1, "train_envs": 2, "iterations": 2}


class _Iterations(Callback):
    """Keeps every MAPPO iteration's env-steps/s and timers."""

    def __init__(self):
        self.rows: list[dict] = []

    def on_iteration_end(self, trainer, info):
        self.rows.append({"env_steps_per_s": round(info["sps"], 1), "rollout_s": round(trainer.last["timers/rollout_s"], 3),
                          "update_s": round(trainer.last["timers/update_s"], 3)})


def train_benchmark(device: str, envs: int, iterations: int, quick: bool) -> dict:
    """``iterations`` MAPPO iterations of the default config at ``envs`` environments on ``device``."""
    ppo = {"iterations": iterations, "envs": envs, "rollout_steps": 8 if quick else 64,
           "minibatch_size": 16 if quick else 8192, "critic_warmup_iterations": 1}
    env = {"max_steps": 30, "map": {"height": 24, "width": 24}, "observation": {"global_size": 12}} if quick else {}
    with tempfile.TemporaryDirectory() as runs:
        exp = from_dict(ExperimentConfig, {
            "env": env,
            "train": {"name": "bench_gpu", "runs_dir": runs, "device": device, "train_maps": 1 if quick else 8,
                      "checkpoint_every": 1000, "eval": {"maps": 0},
                      "teacher": {"envs": 1, "steps": 12, "bc_epochs": 1, "dagger_rounds": 0, "workers": 1},
                      "ppo": ppo}})
        probe = _Iterations()
        t0 = time.perf_counter()
        Trainer(exp, callbacks=[probe], options=RunOptions(progress=False), say=lambda m: None).run()
        wall = time.perf_counter() - t0
    steady = probe.rows[1:] or probe.rows  # the first iteration warms up (allocations, kernels)
    rollout = sum(r["rollout_s"] for r in steady)
    update = sum(r["update_s"] for r in steady)
    return {"envs": envs, "rollout_steps": ppo["rollout_steps"], "iterations": probe.rows,
            "median_env_steps_per_s": statistics.median(r["env_steps_per_s"] for r in steady),
            "rollout_share": round(rollout / max(rollout + update, 1e-9), 3),
            "update_share": round(update / max(rollout + update, 1e-9), 3), "wall_s_with_imitation": round(wall, 1)}


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", required=True, help="where the one JSON goes")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu", help="cuda or cpu")
    p.add_argument("--quick", action="store_true", help="tiny sizes (a CPU check that the script still runs)")
    p.add_argument("--train-envs", type=int, default=None, help="environments of the training part")
    p.add_argument("--skip-train", action="store_true", help="the env part only")
    args = p.parse_args(argv)
    sizes = QUICK if args.quick else FULL
    device = torch.device(args.device)
    t0 = time.perf_counter()
    env = run_env_benchmark(batch_sizes=sizes["batch_sizes"], steps=sizes["steps"], repeats=sizes["repeats"],
                            maps=sizes["maps"], progress=not args.quick, device=device, prior="uniform")
    out = {"benchmark": "gpu throughput", "machine": machine(device), "quick": args.quick, "env": env["rows"]}
    if not args.skip_train:
        out["train"] = train_benchmark(str(device), args.train_envs or sizes["train_envs"], sizes["iterations"], args.quick)
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps({k: out[k] for k in ("machine", "wall_s")}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
