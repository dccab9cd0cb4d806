"""The simulator's throughput against a reference checkout, measured in the same run (issue 29).

    python benchmarks/bench_env_vs_ref.py --ref /path/to/main --json results/bench_env_vs_main.json

Each case (map, B) runs ``--rounds`` times in fresh processes, alternating the reference tree and
this one (``PYTHONPATH`` selects which ``hmars_rl`` is imported), so that both see the same load;
the best round of each counts. Both the wall time and the process's CPU time are kept: on a
shared machine the CPU time is the steadier figure. The timed loop is ``hmars bench env``'s
(random actions, resets of finished episodes, ``observe()`` every step for ``step+observe``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import torch

# In a child these come from the tree its PYTHONPATH names (the reference or this one).
from hmars_rl.envs.core import SearchCore
from hmars_rl.envs.factory import build_grid, build_world
from hmars_rl.evaluation.bench_env import bench_config

HERE = Path(__file__).resolve().parents[1]
CASES = [("procedural64", 1024), ("Boston_0_256", 64)]


def child(map_name: str, batch: int, steps: int, observed: int, threads: int) -> dict:
    """One tree's figures for one case (runs in the child process)."""
    torch.set_num_threads(threads)
    cfg = bench_config(map_name, None)
    core = SearchCore(cfg, [build_world(build_grid(cfg.map), cfg.hierarchy)], batch)
    core.reset(seed=0)
    actions = torch.randint(0, core.n_actions, (steps, batch, core.A), generator=torch.Generator().manual_seed(0))

    def loop(n: int, observe: bool) -> tuple[float, float]:
        w0, c0 = time.perf_counter(), time.process_time()
        for a in actions[:n]:
            res = core.step(a)
            done = res.terminated | res.truncated
            if done.any():
                core.reset(done)
            if observe:
                core.observe()
        return time.perf_counter() - w0, time.process_time() - c0

    loop(3, True)  # warm-up
    out = {}
    for key, n, observe in (("step", steps, False), ("step+observe", observed, True)):
        wall, cpu = loop(n, observe)
        out[key] = {"env_steps_per_s_wall": round(batch * n / wall, 1), "env_steps_per_s_cpu": round(batch * n / cpu, 1)}
    return out


def run_tree(tree: Path, args, map_name: str, batch: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, __file__, "--child", map_name, str(batch), "--steps", str(args.steps),
           "--observed", str(args.observed), "--threads", str(args.threads), "--json", "-"]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ref", help="the reference checkout (e.g. a worktree of main)")
    p.add_argument("--json", required=True)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=60, help="timed steps of the stepping figure")
    p.add_argument("--observed", type=int, default=10, help="timed steps of the step+observe figure")
    p.add_argument("--threads", type=int, default=2, help="torch threads in each child")
    p.add_argument("--child", nargs=2, metavar=("MAP", "B"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child[0], int(args.child[1]), args.steps, args.observed, args.threads)))
        return 0
    trees = {"ref": Path(args.ref).resolve(), "this": HERE}
    rows = []
    for map_name, batch in CASES:
        best: dict = {"ref": {}, "this": {}}
        for _ in range(args.rounds):
            for name, tree in trees.items():
                got = run_tree(tree, args, map_name, batch)
                for key, figs in got.items():
                    mine = best[name].setdefault(key, {})
                    for f, v in figs.items():
                        mine[f] = max(mine.get(f, 0.0), v)
        ratio = {key: {f: round(best["this"][key][f] / best["ref"][key][f], 2) for f in best["this"][key]}
                 for key in best["this"]}
        rows.append({"map": map_name, "batch_size": batch, "ref": best["ref"], "this": best["this"], "ratio": ratio})
        print(json.dumps(rows[-1]))
    out = {"benchmark": "env throughput against a reference tree", "ref": str(trees["ref"]),
           "load_average": os.getloadavg(), "rounds": args.rounds, "threads": args.threads, "rows": rows}
    Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
