"""Where a checkpoint disagrees with its teacher: agreement per level, agent and H-MARS phase.

Tabular H-MARS plays held-out procedural maps (seeds ``--first-map``..., not the training maps);
at every step the checkpoint's region policy (argmax, images taken before the step's goals are
written, as the controller takes them) and its cell policy (argmax, windows under the teacher's
goal, as in the teacher data) are asked what they would choose, and compared with the teacher's
target region and move. Agreement is reported per agent and per phase of the teacher's decision
(1 local window, 2 another region, 3 inside the current region), with the share of labels that
repeat the agent's label of the step before::

    .venv/bin/python experiments/teacher_agreement.py checkpoints/default.pt --envs 8 --json out/teacher_agreement.json
"""

from __future__ import annotations

import argparse
import json
import time

import torch

PHASES = (1, 2, 3)


def rollout(checkpoint: str, n_envs: int, first_map: int, steps: int, seed: int) -> dict[str, torch.Tensor]:
    """(T, B, A) teacher labels, the checkpoint's argmax choices and the teacher's phases."""
    import hmars_rl.planning.registry  # noqa: F401
    from hmars_rl.envs.core import SearchCore
    from hmars_rl.envs.factory import build_grid, build_world
    from hmars_rl.envs.view import planner_view
    from hmars_rl.planning import make_planner
    from hmars_rl.policies.team import agent_regions, region_mask, region_pools
    from hmars_rl.trainers.teacher import _teacher_regions
    from hmars_rl.policies.checkpoint import env_of_checkpoint, load_policy

    env, policy = env_of_checkpoint(checkpoint), load_policy(checkpoint).eval()
    worlds = [build_world(build_grid(env.map, seed_offset=first_map + i), env.hierarchy) for i in range(n_envs)]
    core = SearchCore(env, worlds, n_envs)
    core.reset(seed=seed)
    planners = [make_planner("hmars", env) for _ in range(n_envs)]
    views = [planner_view(core, b) for b in range(n_envs)]
    pools = region_pools(core)
    keep: dict[str, list] = {k: [] for k in ("goal", "region", "prev", "move", "cell", "phase")}
    prev = torch.full((n_envs, core.A), -1, dtype=torch.long)
    for _ in range(steps):
        decisions = [planners[b].plan(views[b]) for b in range(n_envs)]
        goals = _teacher_regions(decisions, core, agent_regions(core))
        moves = torch.tensor([[decisions[b][n].action for n in core.agent_names] for b in range(n_envs)])
        glob, reg = core.observe_images()
        images, rmask = torch.cat([glob, reg], 2), region_mask(core)
        region, cell = torch.full_like(goals, -1), torch.zeros_like(moves)
        core.goal_region.copy_(goals)
        window, mask = core.observe_windows()
        with torch.no_grad():
            for g in policy.spec.groups:
                for a in policy.spec.agents(g):
                    region[:, a] = policy.groups[g].region.logits(images[:, a], rmask, pools, core.world_of_env).argmax(-1)
                    cell[:, a] = policy.groups[g].cell(window[:, a], mask[:, a]).argmax(-1)
        phase = torch.tensor([[decisions[b][n].phase for n in core.agent_names] for b in range(n_envs)])
        for k, v in (("goal", goals), ("region", region), ("prev", prev), ("move", moves), ("cell", cell),
                     ("phase", phase)):
            keep[k].append(v.clone())
        prev = goals.clone()
        res = core.step(moves)
        done = res.terminated | res.truncated
        if bool(done.any()):
            core.reset(mask=done)
            prev[done] = -1
            for b in torch.nonzero(done).reshape(-1).tolist():
                views[b] = planner_view(core, b)  # the reset may have drawn another map
    out = {k: torch.stack(v) for k, v in keep.items()}
    out["agent_groups"] = list(core.agent_group)
    return out


def mean(x: torch.Tensor) -> float:
    return float(x.float().mean()) if x.numel() else float("nan")


def summarise(r: dict) -> list[dict]:
    rows = []
    for a, group in enumerate(r["agent_groups"]):
        goal, region, prev, phase = r["goal"][..., a], r["region"][..., a], r["prev"][..., a], r["phase"][..., a]
        move, cell = r["move"][..., a], r["cell"][..., a]
        valid = goal >= 0
        row = {"agent": a, "group": group, "region_samples": int(valid.sum()),
               "region_agreement": mean((goal == region)[valid]), "cell_agreement": mean(move == cell),
               "region_label_repeats": mean((goal == prev)[valid & (prev >= 0)])}
        for p in PHASES:
            at = phase == p
            row[f"phase{p}_share"] = mean(at)
            row[f"phase{p}_region_agreement"] = mean((goal == region)[valid & at])
            row[f"phase{p}_cell_agreement"] = mean((move == cell)[at])
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--envs", type=int, default=8)
    ap.add_argument("--first-map", type=int, default=5000, help="map seed offset of the first environment")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(2)
    rows = summarise(rollout(args.checkpoint, args.envs, args.first_map, args.steps, args.seed))
    print("| agent | region agreement | phase 1 / 2 / 3 (share) | region label repeats | cell agreement | "
          "cells in phase 1 / 2 / 3 |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        phases = " / ".join(f"{r[f'phase{p}_region_agreement']:.2f} ({r[f'phase{p}_share']:.2f})" for p in PHASES)
        cells = " / ".join(f"{r[f'phase{p}_cell_agreement']:.2f}" for p in PHASES)
        print(f"| {r['group']} {r['agent']} | {r['region_agreement']:.3f} | {phases} | {r['region_label_repeats']:.2f} | "
              f"{r['cell_agreement']:.3f} | {cells} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"checkpoint": args.checkpoint, "envs": args.envs, "first_map": args.first_map,
                       "steps": args.steps, "seed": args.seed, "agents": rows,
                       "when": time.strftime("%Y-%m-%d %H:%M")}, f, indent=1)


if __name__ == "__main__":
    main()
