"""Which level of the learned team loses mines: its cells under the teacher's regions.

On held-out procedural maps (the seeds of ``hmars eval``), three teams play the same episodes:

- ``teacher``: tabular H-MARS, both levels;
- ``teacher regions + learned cells``: H-MARS picks every agent's goal region each step, the
  checkpoint's cell policy picks the moves (sampled) towards it;
- ``learned``: the checkpoint's whole team.

If the middle row is close to the teacher, the cell level is fine and the region level is what
loses mines, and the reverse. Prints a table and writes JSON::

    .venv/bin/python experiments/diagnose_levels.py checkpoints/default.pt --maps 20 --json out/diagnose_levels.json
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import json

import numpy as np
import torch

MODES = ("teacher", "teacher regions + learned cells", "learned")


def _episode(job: tuple) -> dict:
    import hmars_rl.planning.registry  # noqa: F401
    from hmars_rl.envs.core import SearchCore
    from hmars_rl.envs.factory import build_grid, build_world
    from hmars_rl.envs.view import planner_view
    from hmars_rl.planning import make_planner
    from hmars_rl.policies.team import agent_regions, sample
    from hmars_rl.trainers.teacher import _teacher_regions
    from hmars_rl.policies.checkpoint import load_policy

    env, offset, seed, steps, checkpoint, mode = job
    torch.set_num_threads(1)
    world = build_world(build_grid(env.map, seed_offset=offset), env.hierarchy)
    cfg = dataclasses.replace(env, max_steps=steps, seed=seed)
    core = SearchCore(cfg, [world], 1)
    core.reset(seed=seed)
    gen = torch.Generator().manual_seed(seed)
    if mode == "learned":
        planner = make_planner("learned", cfg, checkpoint=checkpoint, paths=False, greedy=False, seed=seed).attach(core)
    else:
        planner = make_planner("hmars", cfg)
        policy = load_policy(checkpoint).eval() if mode != "teacher" else None
    defused = confirmed = 0
    for _ in range(steps):
        view = planner_view(core, 0)
        decisions = planner.plan(view)
        action = torch.tensor([[decisions[n].action for n in core.agent_names]])
        if mode == "teacher regions + learned cells":
            core.goal_region.copy_(_teacher_regions([decisions], core, agent_regions(core)))
            window, mask = core.observe_windows()
            with torch.no_grad():
                for g in policy.spec.groups:
                    ids = torch.as_tensor(policy.spec.agents(g))
                    a, _ = sample(policy.groups[g].cell(window[0, ids], mask[0, ids]), gen, False)
                    action[0, ids] = a
        res = core.step(action)
        defused += int(res.defused[0])
        confirmed += int(res.confirmed[0])
        if bool(res.terminated[0] | res.truncated[0]):
            break
    return {"mode": mode, "map": offset, "defused": defused, "confirmed": confirmed}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint")
    ap.add_argument("--maps", type=int, default=20)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    from hmars_rl.stats import mean_ci
    from hmars_rl.stats import paired_ratio
    from hmars_rl.experiment import load_config
    from hmars_rl.policies.checkpoint import env_of_checkpoint

    env = env_of_checkpoint(args.checkpoint)
    held = dataclasses.replace(env, map=dataclasses.replace(env.map, seed=load_config().train.eval.heldout_seed))
    jobs = [(held, i, i, args.steps, args.checkpoint, m) for i in range(args.maps) for m in MODES]
    with cf.ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(_episode, jobs))
    by = {m: [r for r in rows if r["mode"] == m] for m in MODES}
    teacher = [r["defused"] for r in by["teacher"]]
    out = {"checkpoint": args.checkpoint, "maps": args.maps, "steps": args.steps, "modes": {}}
    print("| team | defused | confirmed | defused / teacher |\n|---|---|---|---|")
    for m in MODES:
        d = [r["defused"] for r in by[m]]
        c = [r["confirmed"] for r in by[m]]
        ratio = paired_ratio(d, teacher)
        out["modes"][m] = {"defused": mean_ci(d), "confirmed": mean_ci(c), "defused_vs_teacher": ratio}
        print(f"| {m} | {np.mean(d):.2f} | {np.mean(c):.2f} | {ratio['ratio']:.2f} "
              f"[{ratio['ci95'][0]:.2f}, {ratio['ci95'][1]:.2f}] |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
